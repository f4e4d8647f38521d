//! A peer inside the run's bus that sends what no worker would: garbage,
//! truncated and oversized messages on every key the coordinator listens
//! to, a hello of another protocol version again and again, uploads that
//! cannot be or are never finished, a fetch whose hash is a path, a worker
//! token that names no process, and replays of the real workers' progress
//! and of reports the coordinator has already recorded. The run beside it
//! must not notice: every result once, every curve point once, the
//! coordinator's memory flat, and each kind of drop named in its log.

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ata_common::bus::{self, BusArgs, Role};
use ata_common::ids::{ArtifactHash, RunId, WorkerId};
use ata_common::mcap_io::{read_all, read_salvaged};
use ata_common::protocol::jobs::Backend;
use ata_common::protocol::{
    Hello, MAX_MESSAGE_BYTES, Outcome, PROTOCOL_VERSION, Progress, Report, ReportAck, Upload,
    decode, encode, encode_as, keys,
};
use ata_common::runlog::{CURVE, CurveRecord, JOB_RESULT, JobResult, WorkerEventKind};

use crate::pipeline::TINY;
use crate::runs::{LIMIT, coordinator, exactly_once, read_log, rss_kb, worker, write_experiment};

const RUN: &str = "intruded";

/// Oversized bytes the intruder sends over the whole run, at most.
const OVERSIZED_BUDGET: u64 = 400 << 20;

/// What the intruder did, for the assertions.
#[derive(Debug, Default)]
struct Sent {
    rounds: u64,
    oversized_bytes: u64,
    replayed_progress: u64,
    replayed_reports: u64,
    /// Replayed reports the coordinator answered `Duplicate`.
    duplicates: u64,
    /// Replies to the fetch whose hash is a path.
    traversal_replies: u64,
}

fn hello(worker: &str) -> Hello {
    Hello {
        worker: WorkerId::new(worker).unwrap(),
        incarnation: ata_common::ids::Incarnation(7),
        host: "nowhere".into(),
        cores: 1,
        pid: 1,
        backend: Backend::Cpu,
        device: None,
        arithmetic: None,
        free_slots: 1,
        cached: Vec::new(),
        holding: Vec::new(),
    }
}

/// Sends one query and returns the first reply, waiting `timeout` at most.
async fn ask(session: &zenoh::Session, key: &str, payload: Vec<u8>) -> Option<Vec<u8>> {
    bus::query(session, key, payload, Duration::from_millis(400))
        .await
        .ok()
        .flatten()
}

async fn intrude(endpoint: String, log: PathBuf, stop: Arc<AtomicBool>) -> Sent {
    let config = bus::config(
        &BusArgs {
            connect: vec![endpoint],
            ..BusArgs::default()
        },
        Role::Probe,
    )
    .unwrap();
    let session = bus::open(config).await.unwrap();
    let run = RunId::new(RUN).unwrap();
    let progress = session
        .declare_subscriber(keys::all_progress(&run))
        .await
        .unwrap();
    let _token = session
        .liveliness()
        .declare_token(format!("ata/{RUN}/worker/intruder/not-an-incarnation"))
        .await
        .unwrap();
    let queried = [
        keys::lease(&run),
        keys::report(&run),
        keys::upload(&run),
        keys::status(&run),
        keys::fetch(&run, &ArtifactHash::of(b"nothing")),
    ];
    let garbage = b"\xde\xad\xbe\xef not a message".to_vec();
    let whole = encode(&hello("intruder"), &[]);
    let truncated = whole[..whole.len() / 2].to_vec();
    let oversized = vec![b'x'; MAX_MESSAGE_BYTES + 1];
    // Past the bus's bound: zenoh drops it before anything assembles it.
    let giant = vec![b'y'; 3 * MAX_MESSAGE_BYTES];
    let mut sent = Sent::default();
    let mut seen_progress: HashSet<Vec<u8>> = HashSet::new();
    let mut identity: BTreeMap<String, Progress> = BTreeMap::new();
    let mut replayed: BTreeSet<String> = BTreeSet::new();
    while !stop.load(Ordering::Relaxed) {
        sent.rounds += 1;
        let round = sent.rounds;
        for key in &queried {
            ask(&session, key, garbage.clone()).await;
            ask(&session, key, truncated.clone()).await;
        }
        // A whole message of the wrong kind: a hello as a report.
        ask(&session, &keys::report(&run), whole.clone()).await;
        // Oversized on one key a round, in turn, within the budget.
        if sent.oversized_bytes < OVERSIZED_BUDGET {
            let key = &queried[round as usize % queried.len()];
            let big = if round % 2 == 0 { &giant } else { &oversized };
            ask(&session, key, big.clone()).await;
            let progress_key = format!("ata/{RUN}/progress/no-such-job");
            let _ = session.put(&progress_key, big.clone()).await;
            sent.oversized_bytes += 2 * big.len() as u64;
        }
        let progress_key = format!("ata/{RUN}/progress/no-such-job");
        let _ = session.put(&progress_key, garbage.clone()).await;
        let _ = session.put(&progress_key, truncated.clone()).await;
        // A peer of another protocol version, asking again and again.
        ask(
            &session,
            &keys::lease(&run),
            encode_as(PROTOCOL_VERSION + 1, &hello("intruder-old"), &[]),
        )
        .await;
        // An upload that cannot be (three chunks for ten bytes) and one
        // that is started and never finished.
        let impossible = Upload {
            worker: WorkerId::new("intruder").unwrap(),
            hash: ArtifactHash::of(b"0123456789"),
            index: 0,
            count: 3,
            total_len: 10,
        };
        ask(&session, &keys::upload(&run), encode(&impossible, b"0123")).await;
        let abandoned = Upload {
            hash: ArtifactHash::of(format!("abandoned {round}").as_bytes()),
            count: 2,
            total_len: (ata_common::protocol::CHUNK_BYTES + 1) as u64,
            ..impossible
        };
        ask(&session, &keys::upload(&run), encode(&abandoned, b"x")).await;
        // A fetch whose hash is a path out of the store.
        let traversal = encode(
            &serde_json::json!({ "hash": "../bus.json", "index": 0 }),
            &[],
        );
        if ask(&session, &queried[4], traversal).await.is_some() {
            sent.traversal_replies += 1;
        }
        // Replays: every progress message a worker published, twice.
        while let Ok(Some(sample)) = progress.try_recv() {
            let bytes = sample.payload().to_bytes().into_owned();
            if !seen_progress.insert(bytes.clone()) {
                continue;
            }
            if let Ok((p, _)) = decode::<Progress>(&bytes) {
                identity.insert(p.job.to_string(), p);
                for _ in 0..2 {
                    let _ = session.put(sample.key_expr().clone(), bytes.clone()).await;
                    sent.replayed_progress += 1;
                }
            }
        }
        // And every report already recorded, as its worker sent it.
        for result in recorded(&log) {
            let Some(p) = identity.get(result.job.as_str()) else {
                continue;
            };
            if p.attempt != result.attempt || !replayed.insert(result.job.to_string()) {
                continue;
            }
            let report = Report {
                worker: result.worker.clone(),
                incarnation: p.incarnation,
                job: result.job.clone(),
                attempt: result.attempt,
                outcome: Outcome::Finished(result.output.clone()),
                elapsed_ms: result.elapsed_ms,
                log: "replayed".into(),
                process_cpu_ms: None,
            };
            for _ in 0..2 {
                sent.replayed_reports += 1;
                let ack = ask(&session, &keys::report(&run), encode(&report, &[])).await;
                if let Some(Ok((ReportAck::Duplicate, _))) = ack.as_deref().map(decode::<ReportAck>)
                {
                    sent.duplicates += 1;
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let _ = session.close().await;
    sent
}

/// The results in the run log so far (the segment is open: salvaged).
fn recorded(log: &Path) -> Vec<JobResult> {
    let Ok((messages, _)) = read_salvaged(log) else {
        return Vec::new();
    };
    messages
        .iter()
        .filter(|m| m.topic == JOB_RESULT.name)
        .filter_map(|m| m.decode(&JOB_RESULT).ok())
        .collect()
}

#[test]
fn a_peer_sending_bad_traffic_on_every_key_changes_nothing_in_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), TINY);
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, RUN);
    let run_dir = dir.path().join("runs").join(RUN);
    let log = run_dir.join("log-000.mcap");
    let stop = Arc::new(AtomicBool::new(false));
    let intruder = {
        let (endpoint, log, stop) = (endpoint.clone(), log.clone(), stop.clone());
        std::thread::spawn(move || {
            tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .unwrap()
                .block_on(intrude(endpoint, log, stop))
        })
    };
    let mut good = worker(dir.path(), &endpoint, "good", &["--run", RUN]);
    good.wait_for_output("joined", LIMIT);
    let mut rss = Vec::new();
    let start = Instant::now();
    while !coord.exited() {
        assert!(start.elapsed() < 3 * LIMIT, "the run took too long");
        rss.push(rss_kb(coord.pid()));
        std::thread::sleep(Duration::from_millis(200));
    }
    stop.store(true, Ordering::Relaxed);
    let sent = intruder.join().unwrap();
    let said = coord.output();
    assert!(coord.wait(LIMIT).success(), "{said}");
    assert!(good.wait(LIMIT).success(), "{}", good.output());
    eprintln!("intruder: {sent:?}");

    // The run: every planned job's result once, every curve point once.
    let read = read_log(&log);
    exactly_once(&read);
    let mut points = BTreeSet::new();
    for m in read_all(&log).unwrap() {
        if m.topic == CURVE.name {
            let c: CurveRecord = m.decode(&CURVE).unwrap();
            assert!(
                points.insert((c.job.to_string(), c.attempt, c.epoch)),
                "curve point logged twice: {} attempt {} epoch {}",
                c.job,
                c.attempt,
                c.epoch
            );
        }
    }
    assert!(!points.is_empty(), "the run streamed no curve");
    // The peer of another version: refused each time, logged once.
    let refused: Vec<_> = read
        .workers
        .iter()
        .filter(|w| w.event == WorkerEventKind::Refused)
        .collect();
    assert_eq!(refused.len(), 1, "{refused:?}");
    assert_eq!(refused[0].worker.as_str(), "intruder-old");
    // Nothing unfinished left in the store, nothing read through a path.
    let leftovers: Vec<_> = std::fs::read_dir(run_dir.join("artifacts"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".upload"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    assert_eq!(sent.traversal_replies, 0);

    // The intruder did what it says, and each kind of drop is named.
    assert!(sent.rounds >= 5, "{sent:?}");
    assert!(
        sent.replayed_progress > 0 && sent.replayed_reports > 0,
        "{sent:?}"
    );
    assert_eq!(sent.duplicates, sent.replayed_reports, "{sent:?}");
    for key in [
        "lease",
        "report",
        "upload",
        "status",
        "fetch",
        "progress",
        "worker token",
    ] {
        assert!(
            said.contains(&format!("key=\"{key}\"")),
            "no drop on {key} named:\n{said}"
        );
    }
    for reason in ["over the protocol's limit", "too short", "cannot decode"] {
        assert!(said.contains(reason), "{reason} not named:\n{said}");
    }
    assert!(
        said.contains("messages dropped over the run, by key"),
        "{said}"
    );

    // Memory: hundreds of MB of oversized messages went through the
    // coordinator's links. Keeping them would take its RSS past 300 MB;
    // it stays within 128 MB of where it was when the worker joined (26
    // to 83 MB when measured: zenoh's reassembly buffers and the
    // allocator's arenas, not the messages).
    assert!(sent.oversized_bytes >= 300 << 20, "{sent:?}");
    let samples: Vec<u64> = rss.into_iter().filter(|&r| r > 0).collect();
    let (first, peak) = (samples[0], *samples.iter().max().unwrap());
    eprintln!("intruder: coordinator RSS {first} kB when the worker joined, peak {peak} kB");
    assert!(
        peak < first + 128 * 1024,
        "RSS grew from {first} kB to {peak} kB"
    );
}
