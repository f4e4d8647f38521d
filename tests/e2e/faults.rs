//! Faults injected into real runs: a coordinator killed and resumed from a
//! cut-short log, a frozen worker. Nothing finished runs again, nothing is
//! lost, and the report is the one an uninterrupted run writes.
//!
//! Past 500 lines on purpose: tests, each one scenario read top to bottom
//! beside the helpers they share.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::{Duration, Instant};

use ata_common::mcap_io::read_salvaged;
use ata_common::runlog::{
    JOB_EVENT, JOB_RESULT, JobEvent, JobEventKind, JobPlanned, JobResult, PLAN,
};

use crate::harness::{Proc, eventually, text, wait_for_file};
use crate::pipeline::{TINY, files_of};
use crate::runs::{
    LIMIT, ata, coordinator, exactly_once, local_run, python, read_log, rss_kb, run_locally,
    worker, write_experiment,
};

/// Results and lease events of one segment, read as `ata resume` reads it.
fn segment(path: &Path) -> (Vec<JobResult>, Vec<JobEvent>, Option<String>) {
    let (messages, cut) = read_salvaged(path).unwrap();
    let mut results = Vec::new();
    let mut events = Vec::new();
    for m in &messages {
        if m.topic == JOB_RESULT.name {
            results.push(m.decode(&JOB_RESULT).unwrap());
        } else if m.topic == JOB_EVENT.name {
            events.push(m.decode(&JOB_EVENT).unwrap());
        }
    }
    (results, events, cut)
}

#[test]
fn a_killed_coordinator_resumes_from_its_cut_log_and_reruns_nothing_finished() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), TINY);
    let (mut first, endpoint) = coordinator(dir.path(), &exp, "r");
    let mut workers: Vec<Proc> = ["w1", "w2"]
        .iter()
        .map(|id| worker(dir.path(), &endpoint, id, &["--run", "r"]))
        .collect();
    let log0 = dir.path().join("runs/r/log-000.mcap");
    // Kill the coordinator once a third of the jobs are logged.
    eventually(
        LIMIT,
        || first.output(),
        || (segment(&log0).0.len() >= 10).then_some(()),
    );
    first.signal("KILL");
    first.wait(LIMIT);
    // And lose the end of its log, as a crash in the middle of a write
    // would: the last chunk is cut.
    let bytes = std::fs::read(&log0).unwrap();
    std::fs::write(&log0, &bytes[..bytes.len() - 40]).unwrap();
    let (kept, _, cut) = segment(&log0);
    assert!(cut.is_some(), "the segment reads as cut short");
    let finished: BTreeSet<String> = kept.iter().map(|r| r.job.to_string()).collect();

    // A new coordinator on the same endpoint (from bus.json); the workers
    // reconnect by themselves and finish the run.
    let mut second = Proc::spawn(
        ata().args(["resume"]).arg(dir.path().join("runs/r")),
        dir.path().join("resume.log"),
    );
    assert!(second.wait(LIMIT * 2).success(), "{}", second.output());
    for w in &mut workers {
        assert!(w.wait(LIMIT).success(), "{}", w.output());
    }
    let (results, events, cut) = segment(&dir.path().join("runs/r/log-001.mcap"));
    assert_eq!(cut, None, "the resumed coordinator closed its segment");
    // The cut segment was sealed: the same results in a whole file that
    // the mcap package reads, the cut original kept beside it.
    let (sealed, _, cut) = segment(&log0);
    assert_eq!(cut, None, "log-000.mcap was sealed");
    assert_eq!(sealed, kept);
    assert_eq!(
        std::fs::read(dir.path().join("runs/r/log-000.mcap.cut")).unwrap(),
        bytes[..bytes.len() - 40]
    );
    // The mcap package reads it to the end (a segment's results are not
    // every planned job's: check_mcap.py is for whole runs).
    python(|cmd| {
        cmd.arg("-c")
            .arg("import sys; from mcap.reader import make_reader; n = sum(1 for _ in make_reader(open(sys.argv[1], 'rb')).iter_messages()); print(n, 'messages')")
            .arg(&log0);
    });
    let rerun: Vec<&str> = events
        .iter()
        .filter(|e| e.event == JobEventKind::Leased && finished.contains(e.job.as_str()))
        .map(|e| e.job.as_str())
        .collect();
    assert_eq!(rerun, Vec::<&str>::new(), "finished jobs leased again");
    // Every job has exactly one result over both segments.
    let mut count: BTreeMap<String, usize> = BTreeMap::new();
    for r in kept.iter().chain(&results) {
        *count.entry(r.job.to_string()).or_default() += 1;
    }
    assert_eq!(count.len(), 32, "{count:?}");
    assert!(count.values().all(|&n| n == 1), "{count:?}");
    // Jobs the workers were running when the coordinator died went on:
    // their leases were adopted, not re-run.
    let adopted = events
        .iter()
        .filter(|e| {
            e.event == JobEventKind::Leased
                && e.reason.as_deref() == Some("re-announced by the worker that holds it")
        })
        .count();
    eprintln!(
        "resume: {} results kept from the cut segment, {} jobs run after it ({adopted} of them adopted from running workers), 0 finished jobs re-run",
        kept.len(),
        results.len()
    );

    // The report equals an uninterrupted run's.
    run_locally(dir.path(), &exp, "u", &["32/32 jobs done"]);
    assert_eq!(
        files_of(&dir.path().join("runs/r/report")),
        files_of(&dir.path().join("runs/u/report")),
        "{}",
        text(second.output().as_bytes())
    );
    // And `ata report` of the two segments says the same.
    let out = crate::harness::run(
        ata()
            .arg("report")
            .arg(dir.path().join("runs/r"))
            .arg("--out")
            .arg(dir.path().join("again")),
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(
        files_of(&dir.path().join("again")),
        files_of(&dir.path().join("runs/u/report"))
    );
}

/// A run carried to a fresh machine with its log alone, as a long run
/// committed to git between sessions is: `ata resume` on a directory that
/// holds nothing but the stopped run's log segment runs again exactly the
/// finished jobs whose artifacts an unfinished job reads (and theirs, up
/// the graph), keeps every other result, and reports what an
/// uninterrupted run reports.
#[test]
fn a_run_moved_with_its_log_alone_makes_again_what_the_rest_reads_and_reports_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), TINY);
    let (mut first, endpoint) = coordinator(dir.path(), &exp, "r");
    let mut w = worker(dir.path(), &endpoint, "w1", &["--run", "r"]);
    let log0 = dir.path().join("runs/r/log-000.mcap");
    eventually(
        LIMIT,
        || first.output(),
        || (segment(&log0).0.len() >= 8).then_some(()),
    );
    first.signal("KILL");
    first.wait(LIMIT);
    w.signal("KILL");
    w.wait(LIMIT);
    let (kept, _, _) = segment(&log0);
    let moved = dir.path().join("moved/r");
    std::fs::create_dir_all(&moved).unwrap();
    std::fs::copy(&log0, moved.join("log-000.mcap")).unwrap();

    let mut second = Proc::spawn(
        ata().arg("resume").arg(&moved).args(["--local", "2"]),
        dir.path().join("resume.log"),
    );
    assert!(second.wait(LIMIT * 2).success(), "{}", second.output());
    let (results, _, cut) = segment(&moved.join("log-001.mcap"));
    assert_eq!(cut, None);
    let planned: Vec<JobPlanned> = [log0, moved.join("log-001.mcap")]
        .iter()
        .flat_map(|path| read_salvaged(path).unwrap().0)
        .filter(|m| m.topic == PLAN.name)
        .map(|m| m.decode(&PLAN).unwrap())
        .collect();
    // What had to run again: a kept job with an artifact that a job
    // without a kept result depends on, then the same over the jobs
    // reopened, up the graph.
    let finished: BTreeSet<&str> = kept.iter().map(|r| r.job.as_str()).collect();
    let mut expected: BTreeSet<&str> = BTreeSet::new();
    loop {
        let more: Vec<&str> = kept
            .iter()
            .filter(|r| r.output.artifact().is_some() && !expected.contains(r.job.as_str()))
            .filter(|r| {
                planned.iter().any(|p| {
                    p.deps.iter().any(|d| d == &r.job)
                        && (!finished.contains(p.job.as_str()) || expected.contains(p.job.as_str()))
                })
            })
            .map(|r| r.job.as_str())
            .collect();
        if more.is_empty() {
            break;
        }
        expected.extend(more);
    }
    assert!(!expected.is_empty(), "the cut left nothing to make again");
    let rerun: BTreeSet<&str> = results
        .iter()
        .map(|r| r.job.as_str())
        .filter(|j| finished.contains(j))
        .collect();
    assert_eq!(rerun, expected, "{}", second.output());
    assert!(
        second
            .output()
            .contains(&format!("{} finished jobs run again", expected.len())),
        "{}",
        second.output()
    );
    // Every job has a result, each once but the ones made again.
    let mut count: BTreeMap<&str, usize> = BTreeMap::new();
    for r in kept.iter().chain(&results) {
        *count.entry(r.job.as_str()).or_default() += 1;
    }
    assert_eq!(count.len(), 32, "{count:?}");
    for (job, n) in &count {
        assert_eq!(*n, 1 + usize::from(expected.contains(job)), "{job}");
    }
    // Made again from the same seed, the same bytes.
    for r in &results {
        if let Some(old) = kept.iter().find(|k| k.job == r.job) {
            assert_eq!(old.output.artifact(), r.output.artifact(), "{}", r.job);
        }
    }
    eprintln!(
        "moved with its log alone: {} results kept, {} jobs made again, {} run after the cut",
        kept.len(),
        expected.len(),
        results.len() - expected.len()
    );
    run_locally(dir.path(), &exp, "u", &["32/32 jobs done"]);
    // The same report as a run never moved, but for the sentence that
    // counts the re-makes (in report.md and report.html alike).
    let remade = format!(
        " {} of them were made again in a later segment, their artifacts missing from the store or damaged there: each counts once, by its first result.",
        expected.len()
    );
    let moved_files: Vec<(String, Vec<u8>)> = files_of(&moved.join("report"))
        .into_iter()
        .map(|(name, bytes)| {
            if !name.starts_with("report.") {
                return (name, bytes);
            }
            let text = String::from_utf8(bytes).unwrap();
            assert!(text.contains(&remade), "{name} does not count the re-makes");
            (name, text.replace(&remade, "").into_bytes())
        })
        .collect();
    assert_eq!(moved_files, files_of(&dir.path().join("runs/u/report")));
}

#[test]
fn a_frozen_worker_loses_its_lease_and_its_late_result_is_ignored() {
    let dir = tempfile::tempdir().unwrap();
    // Progress deadline 4 s (a busy machine may delay a live worker's 1 s
    // heartbeat, not by 4 s): the frozen worker stays frozen until its job
    // is re-queued and leased to the other worker.
    let exp = write_experiment(
        dir.path(),
        "name = \"freeze\"\nseed = 0\n[scheduler]\nprogress_timeout_ms = 4000\n[synthetic]\nsources = 6\ntargets = 0\npretrain_ms = 3000\nfinetune_ms = 0\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "f");
    let log = dir.path().join("runs/f/log-000.mcap");
    let mut frozen = worker(dir.path(), &endpoint, "frozen", &["--run", "f"]);
    frozen.wait_for_output("leased", LIMIT);
    frozen.signal("STOP");
    let mut other = worker(dir.path(), &endpoint, "other", &["--run", "f"]);
    // Wait until the frozen worker's job is leased again, to the other.
    let leased = |e: &JobEvent, who: &str| {
        e.event == JobEventKind::Leased && e.worker.as_ref().is_some_and(|w| w.as_str() == who)
    };
    let job = eventually(
        LIMIT,
        || coord.output(),
        || {
            let (_, events, _) = segment(&log);
            let job = events
                .iter()
                .find(|e| leased(e, "frozen"))
                .map(|e| e.job.clone())?;
            events
                .iter()
                .any(|e| e.job == job && leased(e, "other"))
                .then_some(job)
        },
    );
    // Thawed while the other worker runs it (or just ran it): the frozen
    // worker finishes its stale attempt and reports it; the report is
    // refused (stale, or a duplicate once the other's result is in), and
    // only its log is kept.
    frozen.signal("CONT");
    frozen.wait_for_output(&format!("result not recorded job={job} attempt=1"), LIMIT);
    wait_for_file(&dir.path().join(format!("runs/f/jobs/{job}.1.log")), LIMIT);
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    assert!(other.wait(LIMIT).success(), "{}", other.output());
    frozen.wait(LIMIT);
    let (results, events, _) = segment(&log);
    let mut per_job: BTreeMap<String, Vec<&JobResult>> = BTreeMap::new();
    for r in &results {
        per_job.entry(r.job.to_string()).or_default().push(r);
    }
    assert_eq!(per_job.len(), 6);
    assert!(per_job.values().all(|r| r.len() == 1), "{per_job:?}");
    let kept = per_job[job.as_str()][0];
    assert_eq!(
        (kept.worker.as_str(), kept.attempt.0),
        ("other", 2),
        "the re-leased attempt counts"
    );
    assert!(
        events
            .iter()
            .any(|e| e.job == job && e.event == JobEventKind::Requeued),
        "{events:?}"
    );
}

#[test]
fn two_runs_on_one_bus_never_see_each_others_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let synthetic = |name: &str| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        write_experiment(
            &d,
            &format!(
                "name = \"{name}\"\nseed = 0\n[synthetic]\nsources = 3\ntargets = 1\npretrain_ms = 200\nfinetune_ms = 100\n"
            ),
        )
    };
    // Run A's coordinator is the bus; run B's coordinator joins it, and
    // both runs' workers connect to A's router.
    let (mut a, endpoint) = coordinator(dir.path(), &synthetic("a"), "ra");
    let mut b = Proc::spawn(
        ata()
            .arg("run")
            .arg(synthetic("b"))
            .args([
                "--listen",
                "tcp/127.0.0.1:0",
                "--connect",
                &endpoint,
                "--run-id",
                "rb",
                "--out",
            ])
            .arg(dir.path().join("runs")),
        dir.path().join("rb.coordinator.log"),
    );
    b.wait_for_output("coordinator listening", LIMIT);
    let mut workers = vec![
        worker(dir.path(), &endpoint, "for-a", &["--run", "ra"]),
        worker(dir.path(), &endpoint, "for-b", &["--run", "rb"]),
    ];
    assert!(a.wait(LIMIT).success(), "{}", a.output());
    assert!(b.wait(LIMIT).success(), "{}", b.output());
    for w in &mut workers {
        assert!(w.wait(LIMIT).success(), "{}", w.output());
    }
    for (run, who) in [("ra", "for-a"), ("rb", "for-b")] {
        let results = exactly_once(&read_log(
            &dir.path().join(format!("runs/{run}/log-000.mcap")),
        ));
        assert_eq!(results.len(), 6);
        assert!(
            results.values().all(|r| r.worker.as_str() == who),
            "{run}: {results:?}"
        );
    }
}

/// `soak`: 2,000 short jobs while workers join, leave (SIGTERM) and are
/// killed (SIGKILL) at random: every result exactly once, and the
/// coordinator's memory flat. About 20 s on the 2-core machine (2000 jobs
/// in 18 s, 13 workers started, 6 killed, 4 stopped, RSS 28.3 MB at 500
/// jobs and 29.0 MB at its peak after), so it runs with the others.
#[test]
fn soak_2000_jobs_with_workers_joining_leaving_and_killed() {
    soak(2000);
}

fn soak(jobs: u32) {
    use ata_common::rng::Rng;
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        &format!(
            "name = \"soak\"\nseed = 0\n[scheduler]\ngrace_ms = 500\n[synthetic]\nsources = {jobs}\ntargets = 0\npretrain_ms = 20\nfinetune_ms = 0\n"
        ),
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "soak");
    let log = dir.path().join("runs/soak/log-000.mcap");
    let mut rng = Rng::new(7);
    let mut live: Vec<Proc> = Vec::new();
    let mut started = 0;
    let (mut kills, mut leaves) = (0, 0);
    let mut samples = Vec::new();
    let start = Instant::now();
    loop {
        if coord.exited() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(900),
            "soak took too long"
        );
        // Keep one to four workers; now and then stop one, by either signal.
        while live.len() < 1 + rng.below(4) {
            started += 1;
            live.push(worker(
                dir.path(),
                &endpoint,
                &format!("w{started}"),
                &["--run", "soak"],
            ));
        }
        std::thread::sleep(Duration::from_millis(300 + rng.below(700) as u64));
        if live.len() > 1 && rng.below(3) == 0 {
            let mut victim = live.swap_remove(rng.below(live.len()));
            if rng.below(2) == 0 {
                victim.signal("KILL");
                kills += 1;
            } else {
                victim.signal("TERM");
                leaves += 1;
            }
            victim.wait(LIMIT);
        }
        let done = segment(&log).0.len();
        samples.push((done, rss_kb(coord.pid())));
    }
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    for mut w in live {
        // A worker started as the run ended may still be connecting to the
        // coordinator that is gone (a worker waits for one to come up): it
        // holds nothing, so stop it. Every worker that joined must see for
        // itself that the run is over.
        if !w.output().contains("joined") {
            w.signal("TERM");
        }
        w.wait(LIMIT);
    }
    let results = exactly_once(&read_log(&log));
    assert_eq!(results.len(), jobs as usize);
    eprintln!(
        "soak: {jobs} jobs in {:.0} s, {started} workers started, {kills} killed, {leaves} stopped",
        start.elapsed().as_secs_f64()
    );
    // Memory: after the first quarter of the jobs, the coordinator's RSS
    // grows by less than 20% to the end.
    let after_quarter: Vec<u64> = samples
        .iter()
        .filter(|(done, rss)| *done >= jobs as usize / 4 && *rss > 0)
        .map(|(_, rss)| *rss)
        .collect();
    let (first, peak) = (after_quarter[0], *after_quarter.iter().max().unwrap());
    eprintln!("soak: coordinator RSS {first} kB at a quarter of the jobs, peak {peak} kB after");
    assert!(
        peak * 10 < first * 12,
        "RSS grew from {first} kB to {peak} kB"
    );
}

/// A small filesystem mounted for one test, unmounted when dropped.
struct Tmpfs(std::path::PathBuf);

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_stops_the_coordinator_with_the_reason_and_nothing_unwritten_is_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small");
    std::fs::create_dir_all(&small).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1m", "tmpfs"])
        .arg(&small)
        .output();
    if !mounted.as_ref().is_ok_and(|o| o.status.success()) {
        eprintln!("skipped: cannot mount a small tmpfs here (needs root): {mounted:?}");
        return;
    }
    let _guard = Tmpfs(small.clone());
    // Six 300 kB artifacts cannot fit in 1 MiB with the log.
    let exp = write_experiment(
        dir.path(),
        "name = \"full\"\nseed = 0\n[synthetic]\nsources = 6\ntargets = 1\npretrain_ms = 50\nfinetune_ms = 10\nartifact_bytes = 300000\n",
    );
    let out = crate::harness::run(
        ata()
            .arg("run")
            .arg(&exp)
            .args(["--local", "1", "--run-id", "full", "--out"])
            .arg(&small),
        LIMIT,
    );
    let err = text(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("No space left on device"), "{err}");
    // Every result the log holds has its artifact, whole, in the store
    // (the fine-tunes have none: one may finish between the pre-trainings
    // before the disk fills, as the scheduler's timing has it).
    let run_dir = small.join("full");
    let (results, _, _) = segment(&run_dir.join("log-000.mcap"));
    assert!(results.len() < 12, "{} results", results.len());
    for r in &results {
        let Some(hash) = r.output.artifact() else {
            assert!(
                r.job.as_str().contains("finetune"),
                "{} has no artifact",
                r.job
            );
            continue;
        };
        let bytes = std::fs::read(run_dir.join("artifacts").join(hash.to_string())).unwrap();
        assert_eq!(
            &ata_common::ids::ArtifactHash::of(&bytes),
            hash,
            "{}",
            r.job
        );
    }
    eprintln!(
        "disk full: stopped after {} results: {}",
        results.len(),
        err.lines().last().unwrap_or("")
    );
    // Space freed: `ata resume` finishes the run, every result once.
    let grown = std::process::Command::new("mount")
        .args(["-o", "remount,size=64m"])
        .arg(&small)
        .status()
        .unwrap();
    assert!(grown.success());
    let out = crate::harness::run(
        ata().arg("resume").arg(&run_dir).args(["--local", "1"]),
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let mut per_job: BTreeMap<String, usize> = BTreeMap::new();
    for log in ["log-000.mcap", "log-001.mcap"] {
        for r in segment(&run_dir.join(log)).0 {
            *per_job.entry(r.job.to_string()).or_default() += 1;
        }
    }
    assert_eq!(per_job.len(), 12, "{per_job:?}");
    assert!(per_job.values().all(|&n| n == 1), "{per_job:?}");
}

/// `ata router` listening on `port` of loopback.
fn router(dir: &Path, port: u16, nth: u32) -> Proc {
    let mut proc = Proc::spawn(
        ata().args(["router", "--listen", &format!("tcp/127.0.0.1:{port}")]),
        dir.join(format!("router-{nth}.log")),
    );
    proc.wait_for_output("router listening", LIMIT);
    proc
}

/// A run through a separate router: coordinator and one worker connect to
/// it, the router is killed (`kill -9`) while the worker runs its first
/// job and started again on the same endpoint `down` later. Returns the
/// run's log once it completed.
fn run_through_a_restarted_router(grace_ms: u64, down: Duration) -> crate::runs::Log {
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let exp = write_experiment(
        dir.path(),
        &format!(
            "name = \"router\"\nseed = 0\n[scheduler]\ngrace_ms = {grace_ms}\n[synthetic]\nsources = 2\ntargets = 1\npretrain_ms = 8000\nfinetune_ms = 500\n"
        ),
    );
    let mut first = router(dir.path(), port, 1);
    let mut coord = Proc::spawn(
        ata()
            .arg("run")
            .arg(&exp)
            .args(["--connect", &endpoint, "--listen", "tcp/127.0.0.1:0"])
            .args(["--run-id", "r", "--out"])
            .arg(dir.path().join("runs")),
        dir.path().join("coordinator.log"),
    );
    coord.wait_for_output("coordinator listening", LIMIT);
    let mut w = worker(dir.path(), &endpoint, "w", &["--run", "r"]);
    // Mid-job (the job lasts 8 s) the router dies and stays down for
    // `down`: the outage's length, not a synchronisation.
    w.wait_for_output("leased", LIMIT);
    first.signal("KILL");
    first.wait(LIMIT);
    std::thread::sleep(down);
    let mut second = router(dir.path(), port, 2);
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    assert!(w.wait(LIMIT).success(), "{}", w.output());
    second.signal("TERM");
    assert!(second.wait(LIMIT).success(), "{}", second.output());
    crate::runs::read_log(&dir.path().join("runs/r/log-000.mcap"))
}

#[test]
fn a_router_restarted_within_the_grace_period_loses_nothing_and_runs_nothing_twice() {
    use ata_common::runlog::WorkerEventKind;
    // Down 2 s: past the link lease (2.5 s, counted from the last
    // keep-alive), inside the 10 s grace period.
    let log = run_through_a_restarted_router(10_000, Duration::from_secs(2));
    exactly_once(&log);
    assert!(
        log.workers.iter().any(|e| e.event == WorkerEventKind::Lost)
            && log
                .workers
                .iter()
                .any(|e| e.event == WorkerEventKind::Returned),
        "the worker was lost and came back: {:?}",
        log.workers
    );
    let requeued = log
        .events
        .iter()
        .filter(|e| e.event == JobEventKind::Requeued)
        .count();
    assert_eq!(requeued, 0, "{:?}", log.events);
    let leases = log
        .events
        .iter()
        .filter(|e| e.event == JobEventKind::Leased)
        .count();
    assert_eq!(leases, 4, "each job leased once: {:?}", log.events);
}

#[test]
fn a_router_back_after_the_grace_period_requeues_and_records_each_result_once() {
    // Down 6 s against a 1 s grace period: the running job is re-queued
    // while the router is away; the worker, back, runs it again.
    let log = run_through_a_restarted_router(1_000, Duration::from_secs(6));
    exactly_once(&log);
    assert!(
        log.events.iter().any(|e| e.event == JobEventKind::Requeued),
        "{:?}",
        log.events
    );
}

#[test]
fn a_corrupted_cached_artifact_is_removed_refetched_and_the_run_completes() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"corrupt\"\nseed = 0\n[synthetic]\nsources = 1\ntargets = 3\npretrain_ms = 100\nfinetune_ms = 1500\nartifact_bytes = 100000\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "c");
    let mut w = worker(dir.path(), &endpoint, "w", &["--run", "c"]);
    let log = dir.path().join("runs/c/log-000.mcap");
    // Once the pre-training's artifact is in the worker's cache, flip its
    // bytes there: the next fine-tune that reads it must notice.
    let hash = eventually(
        LIMIT,
        || coord.output(),
        || {
            let r = segment(&log).0.first()?.clone();
            Some(r.output.artifact().expect("an artifact").clone())
        },
    );
    let cached = dir.path().join("cache-w").join(hash.as_str());
    let mut bytes = std::fs::read(&cached).unwrap();
    bytes[0] ^= 0xff;
    std::fs::write(&cached, &bytes).unwrap();
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    assert!(w.wait(LIMIT).success(), "{}", w.output());
    let all = read_log(&log);
    let results = exactly_once(&all);
    assert_eq!(results.len(), 4);
    let noticed: Vec<&JobEvent> = all
        .events
        .iter()
        .filter(|e| {
            e.reason
                .as_deref()
                .unwrap_or("")
                .contains("does not hash to its name")
        })
        .collect();
    assert!(
        !noticed.is_empty(),
        "no job saw the corruption: {:?}",
        all.events
    );
    // Re-queued as the infrastructure's fault, then fetched and run.
    assert!(
        noticed.iter().any(|e| e.event == JobEventKind::Requeued),
        "{noticed:?}"
    );
    assert_eq!(
        std::fs::read(&cached)
            .map(|b| ata_common::ids::ArtifactHash::of(&b))
            .ok(),
        Some(hash),
        "the cache holds the good bytes again"
    );
}

/// A 6 x 6 graph of sleeping jobs: long enough to crash a coordinator in
/// the middle, short enough for a test.
const SIX_BY_SIX: &str = r#"
name = "six"
seed = 0
[synthetic]
sources = 6
targets = 6
pretrain_ms = 400
finetune_ms = 150
artifact_bytes = 2000
"#;

/// Processes a test did not start itself (a coordinator's local workers),
/// killed when the test ends, however it ends.
struct Orphans(Vec<u32>);

impl Orphans {
    fn alive(&self) -> usize {
        self.0
            .iter()
            .filter(|pid| Path::new(&format!("/proc/{pid}")).exists())
            .count()
    }
}

impl Drop for Orphans {
    fn drop(&mut self) {
        for pid in &self.0 {
            let _ = std::process::Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
        }
    }
}

/// The pids of the local workers a coordinator says it started.
fn local_worker_pids(coordinator_log: &str) -> Vec<u32> {
    coordinator_log
        .lines()
        .filter(|l| l.contains("started local worker"))
        .filter_map(|l| {
            let rest = &l[l.find("pid=")? + 4..];
            rest.split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse()
                .ok()
        })
        .collect()
}

/// The README's crash recovery: `ata run --local 2`, the coordinator
/// `kill -9`ed, `ata resume --local 2` while the crashed coordinator's two
/// workers are still alive and reconnect. Before incarnations, the new
/// local workers took the same ids and jobs failed for good.
#[test]
fn a_resume_with_local_workers_beside_the_crashed_ones_runs_every_job_once() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), SIX_BY_SIX);
    let mut first = Proc::spawn(
        &mut local_run(dir.path(), &exp, "r"),
        dir.path().join("first.log"),
    );
    let log0 = dir.path().join("runs/r/log-000.mcap");
    wait_for_file(&log0, LIMIT);
    eventually(
        LIMIT,
        || first.output(),
        || (segment(&log0).0.len() >= 10).then_some(()),
    );
    first.signal("KILL");
    first.wait(LIMIT);
    let old = Orphans(local_worker_pids(&first.output()));
    assert_eq!(old.0.len(), 2, "{}", first.output());
    assert_eq!(old.alive(), 2, "the crashed coordinator's workers live on");
    let kept = segment(&log0).0.len();

    let mut second = Proc::spawn(
        ata().args(["resume"]).arg(dir.path().join("runs/r")).args([
            "--local",
            "2",
            "--worker-threads",
            "1",
        ]),
        dir.path().join("resume.log"),
    );
    assert!(second.wait(LIMIT * 2).success(), "{}", second.output());
    let out = second.output();
    assert!(out.contains("42/42 jobs done, 0 failed"), "{out}");
    // The old workers were told the run is over, as the new ones were.
    eventually(
        LIMIT,
        || "the old local workers to exit".to_owned(),
        || (old.alive() == 0).then_some(()),
    );
    let (results, events, cut) = segment(&dir.path().join("runs/r/log-001.mcap"));
    assert_eq!(cut, None);
    let failed: Vec<_> = events
        .iter()
        .filter(|e| e.event == JobEventKind::Failed)
        .collect();
    assert!(failed.is_empty(), "{failed:?}");
    let mut count: BTreeMap<String, usize> = BTreeMap::new();
    for r in segment(&log0).0.iter().chain(&results) {
        *count.entry(r.job.to_string()).or_default() += 1;
    }
    assert_eq!(count.len(), 42, "{count:?}");
    assert!(count.values().all(|&n| n == 1), "{count:?}");
    // Both generations of workers took part under their own ids.
    let log1 = read_log(&dir.path().join("runs/r/log-001.mcap"));
    let joined: BTreeSet<&str> = log1.workers.iter().map(|w| w.worker.as_str()).collect();
    for id in ["local-0", "local-1", "local-s1-0", "local-s1-1"] {
        assert!(joined.contains(id), "{id} not in {joined:?}");
    }
    eprintln!(
        "resume beside live workers: {kept} results before the crash, {} after, 0 failed, every job once",
        results.len()
    );
}

/// `ata run --local 2` of four 3-second pre-trainings, each with a short
/// fine-tune, in `dir/runs/ID`, once both workers have started a job.
fn run_until_both_workers_run(dir: &Path, id: &str) -> Proc {
    let exp = dir.join(format!("{id}.toml"));
    std::fs::write(
        &exp,
        format!("name = \"{id}\"\nseed = 0\n[synthetic]\nsources = 4\ntargets = 1\npretrain_ms = 3000\nfinetune_ms = 50\n"),
    )
    .unwrap();
    let run = Proc::spawn(&mut local_run(dir, &exp, id), dir.join(format!("{id}.log")));
    // The workers' own logs, not the run log: its chunks reach the disk
    // later than the 3-second jobs take.
    let logs = ["local-0", "local-1"].map(|w| dir.join(format!("runs/{id}/workers/{w}.log")));
    eventually(
        LIMIT,
        || run.output(),
        || {
            logs.iter()
                .all(|l| std::fs::read_to_string(l).is_ok_and(|t| t.contains("leased")))
                .then_some(())
        },
    );
    run
}

/// The first stop signal drains: nothing more is leased, the two jobs
/// running deliver, the coordinator stops and says how to carry on, and
/// the resume runs only what never ran. A second signal stops at once:
/// the coordinator records nothing more (the jobs running are lost).
#[test]
fn a_first_stop_lets_the_running_jobs_deliver_and_a_second_stops_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut first = run_until_both_workers_run(dir.path(), "d");
    first.signal("TERM");
    assert!(!first.wait(LIMIT).success());
    let out = first.output();
    assert!(
        out.contains("waiting for the 2 leased job(s) to deliver"),
        "{out}"
    );
    assert!(
        out.contains("stopped with every leased job delivered"),
        "{out}"
    );
    assert!(out.contains("ata resume"), "{out}");
    let (results, events, cut) = segment(&dir.path().join("runs/d/log-000.mcap"));
    assert_eq!(cut, None);
    let leased: Vec<String> = events
        .iter()
        .filter(|e| e.event == JobEventKind::Leased)
        .map(|e| e.job.to_string())
        .collect();
    assert_eq!(
        leased.len(),
        2,
        "nothing leased after the signal: {leased:?}"
    );
    let delivered: BTreeSet<String> = results.iter().map(|r| r.job.to_string()).collect();
    assert_eq!(
        delivered,
        leased.iter().cloned().collect(),
        "every job running at the signal delivered"
    );
    let mut resume = Proc::spawn(
        ata().arg("resume").arg(dir.path().join("runs/d")).args([
            "--local",
            "2",
            "--worker-threads",
            "1",
        ]),
        dir.path().join("resume.log"),
    );
    assert!(resume.wait(LIMIT).success(), "{}", resume.output());
    assert!(
        resume.output().contains("8/8 jobs done, 0 failed"),
        "{}",
        resume.output()
    );
    let (after, _, _) = segment(&dir.path().join("runs/d/log-001.mcap"));
    let mut count: BTreeMap<String, usize> = BTreeMap::new();
    for r in results.iter().chain(&after) {
        *count.entry(r.job.to_string()).or_default() += 1;
    }
    assert_eq!(count.len(), 8, "{count:?}");
    assert!(
        count.values().all(|&n| n == 1),
        "nothing ran twice: {count:?}"
    );

    // Twice: the second signal does not wait for the 3-second jobs.
    let mut twice = run_until_both_workers_run(dir.path(), "n");
    twice.signal("TERM");
    twice.wait_for_output("leasing nothing more", LIMIT);
    twice.signal("TERM");
    assert!(!twice.wait(LIMIT).success());
    let out = twice.output();
    assert!(out.contains("stopped at once"), "{out}");
    let (results, _, cut) = segment(&dir.path().join("runs/n/log-000.mcap"));
    assert_eq!(cut, None);
    assert!(
        results.is_empty(),
        "{} results recorded:\n{out}",
        results.len()
    );
}

/// Two processes started with the same `--id`: the second is refused with
/// a message naming both, the first runs the whole graph, every job once.
#[test]
fn a_second_worker_with_the_same_id_is_refused_naming_both() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), SIX_BY_SIX);
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "r");
    let mut first = worker(dir.path(), &endpoint, "same", &["--run", "r"]);
    first.wait_for_output("joined", LIMIT);
    // Its first lease is out before the second says hello.
    let log0 = dir.path().join("runs/r/log-000.mcap");
    eventually(
        LIMIT,
        || coord.output(),
        || (!segment(&log0).1.is_empty()).then_some(()),
    );
    let mut second = Proc::spawn(
        std::process::Command::new(crate::harness::binary("ata-worker"))
            .args([
                "--threads",
                "1",
                "--connect",
                &endpoint,
                "--run",
                "r",
                "--id",
                "same",
                "--cache",
            ])
            .arg(dir.path().join("cache-second")),
        dir.path().join("second.log"),
    );
    let status = second.wait(LIMIT);
    assert!(!status.success(), "the duplicate exits with an error");
    let said = second.output();
    assert!(
        said.contains("worker id same is taken by a live process")
            && said.contains(&format!("pid {}", first.pid()))
            && said.contains(&format!("pid {}", second.pid())),
        "{said}"
    );
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    assert!(first.wait(LIMIT).success(), "{}", first.output());
    let log = read_log(&log0);
    exactly_once(&log);
    assert!(
        log.events.iter().all(|e| e.event != JobEventKind::Requeued),
        "nothing was re-queued"
    );
    assert!(
        log.workers
            .iter()
            .any(|w| w.event == ata_common::runlog::WorkerEventKind::Refused
                && w.reason
                    .as_deref()
                    .is_some_and(|r| r.contains("needs its own --id"))),
        "the refusal is in the run log"
    );
}

/// The run directory's files, by name, sorted.
fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// One coordinator per run directory: a resume while the first lives, and
/// two resumes of the crashed run started together; each loser is refused
/// at once naming the holder, and touches nothing.
#[test]
fn two_coordinators_never_share_a_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"one\"\nseed = 0\n[synthetic]\nsources = 4\ntargets = 1\npretrain_ms = 1500\nfinetune_ms = 300\n",
    );
    let (mut first, endpoint) = coordinator(dir.path(), &exp, "r");
    let mut w = worker(dir.path(), &endpoint, "w1", &["--run", "r"]);
    let run_dir = dir.path().join("runs/r");
    let log0 = run_dir.join("log-000.mcap");
    eventually(
        LIMIT,
        || first.output(),
        || (!segment(&log0).0.is_empty()).then_some(()),
    );
    // While the first coordinator lives.
    let before = names_in(&run_dir);
    let out = crate::harness::run(ata().arg("resume").arg(&run_dir), LIMIT);
    assert!(!out.status.success());
    let said = text(&out.stderr);
    assert!(
        said.contains("held by another coordinator")
            && said.contains(&format!("`ata run` pid {}", first.pid()))
            && !said.contains("Address already in use"),
        "{said}"
    );
    assert_eq!(
        names_in(&run_dir),
        before,
        "the refused resume touched nothing"
    );
    let status = crate::harness::run(ata().arg("status").arg(&run_dir), LIMIT);
    assert!(
        text(&status.stdout).contains(&format!("held by `ata run` pid {}", first.pid())),
        "{}",
        text(&status.stdout)
    );

    // The crash, then two resumes at once.
    first.signal("KILL");
    first.wait(LIMIT);
    let resumes: Vec<Proc> = ["a", "b"]
        .iter()
        .map(|n| {
            Proc::spawn(
                ata().arg("resume").arg(&run_dir),
                dir.path().join(format!("resume-{n}.log")),
            )
        })
        .collect();
    let mut outcomes = Vec::new();
    for mut r in resumes {
        let ok = r.wait(LIMIT * 2).success();
        outcomes.push((ok, r.output()));
    }
    let winners = outcomes.iter().filter(|(ok, _)| *ok).count();
    assert_eq!(winners, 1, "{outcomes:?}");
    let (_, lost) = outcomes.iter().find(|(ok, _)| !ok).unwrap();
    assert!(
        lost.contains("held by another coordinator") && lost.contains("`ata resume` pid"),
        "{lost}"
    );
    assert!(w.wait(LIMIT).success(), "{}", w.output());
    // One new segment, written by the winner; none by the loser.
    let segments: Vec<String> = names_in(&run_dir)
        .into_iter()
        .filter(|n| n.starts_with("log-"))
        .collect();
    assert!(
        segments
            .iter()
            .all(|n| n.starts_with("log-000") || n == "log-001.mcap")
            && segments.contains(&"log-001.mcap".to_string()),
        "{segments:?}"
    );
    let mut count: BTreeMap<String, usize> = BTreeMap::new();
    for seg in ["log-000.mcap", "log-001.mcap"] {
        for r in segment(&run_dir.join(seg)).0 {
            *count.entry(r.job.to_string()).or_default() += 1;
        }
    }
    let planned = read_log(&log0).planned.len();
    assert_eq!(count.len(), planned, "{count:?}");
    assert!(count.values().all(|&n| n == 1), "{count:?}");
}

/// Every file under `dir` with its bytes, by relative path, but the lock
/// file (each coordinator that takes the lock writes its name there).
fn tree_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if !p.ends_with("coordinator.lock") {
                let name = p.strip_prefix(dir).unwrap().display().to_string();
                out.push((name, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// A finished run resumed again and again: it says so, exits 0, writes no
/// segment (nothing but the lock's holder line), and rebuilds only a
/// missing report.
#[test]
fn a_finished_run_resumed_three_times_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), TINY);
    run_locally(dir.path(), &exp, "f", &["32/32 jobs done"]);
    let run_dir = dir.path().join("runs/f");
    let before = tree_of(&run_dir);
    for _ in 0..3 {
        let out = crate::harness::run(ata().arg("resume").arg(&run_dir), LIMIT);
        assert!(out.status.success(), "{}", text(&out.stderr));
        assert!(
            text(&out.stdout).contains("is finished: all 32 jobs have a result"),
            "{}",
            text(&out.stdout)
        );
    }
    assert!(
        tree_of(&run_dir) == before,
        "a resume of a finished run wrote something"
    );
    assert!(!run_dir.join("log-001.mcap").exists());
    // Without its report, the resume writes the report and nothing else.
    let report = std::fs::read(run_dir.join("report/report.md")).unwrap();
    std::fs::remove_dir_all(run_dir.join("report")).unwrap();
    let out = crate::harness::run(ata().arg("resume").arg(&run_dir), LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(
        std::fs::read(run_dir.join("report/report.md")).unwrap(),
        report
    );
    assert!(!run_dir.join("log-001.mcap").exists());
}

/// An artifact damaged in the coordinator's store is treated as a missing
/// one: a resume and a reuse each move it aside (or leave the earlier
/// run's be), say so, and make it again by the job that produced it.
#[test]
fn a_damaged_stored_artifact_is_made_again_by_resume_and_by_reuse() {
    let dir = tempfile::tempdir().unwrap();
    let spec = |targets: u32| {
        format!(
            "name = \"damaged\"\nseed = 0\n[synthetic]\nsources = 1\ntargets = {targets}\npretrain_ms = 100\nfinetune_ms = 1500\nartifact_bytes = 100000\n"
        )
    };
    let exp = write_experiment(dir.path(), &spec(3));
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "c");
    let mut w = worker(dir.path(), &endpoint, "w", &["--run", "c"]);
    let run_dir = dir.path().join("runs/c");
    let log0 = run_dir.join("log-000.mcap");
    let (producer, hash) = eventually(
        LIMIT,
        || coord.output(),
        || {
            let r = segment(&log0).0.first()?.clone();
            Some((
                r.job.clone(),
                r.output.artifact().expect("an artifact").clone(),
            ))
        },
    );
    coord.signal("KILL");
    coord.wait(LIMIT);
    w.signal("KILL");
    w.wait(LIMIT);
    let stored = run_dir.join("artifacts").join(hash.as_str());
    let good = std::fs::read(&stored).unwrap();
    let mut bad = good.clone();
    bad[0] ^= 0xff;
    std::fs::write(&stored, &bad).unwrap();

    let mut resume = Proc::spawn(
        ata().arg("resume").arg(&run_dir).args(["--local", "1"]),
        dir.path().join("resume.log"),
    );
    // While it runs, `ata status` counts the job it makes again.
    resume.wait_for_output("coordinator listening", LIMIT);
    let status = loop {
        let out = crate::harness::run(ata().arg("status").arg(&run_dir), LIMIT);
        let said = text(&out.stdout);
        if said.contains("made again") || resume.exited() {
            break said;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        status.contains("1 finished jobs made again"),
        "ata status said:\n{status}"
    );
    assert!(resume.wait(LIMIT * 2).success(), "{}", resume.output());
    let said = resume.output();
    assert!(
        said.contains(&format!("artifact {} was damaged", hash.short())),
        "{said}"
    );
    assert_eq!(
        std::fs::read(run_dir.join("artifacts/damaged").join(hash.as_str())).unwrap(),
        bad,
        "the damaged bytes were moved aside"
    );
    assert_eq!(std::fs::read(&stored).unwrap(), good, "made again, whole");
    let (again, _, _) = segment(&run_dir.join("log-001.mcap"));
    assert!(again.iter().any(|r| r.job == producer), "its job ran again");
    let mut jobs = BTreeSet::new();
    for seg in ["log-000.mcap", "log-001.mcap"] {
        jobs.extend(segment(&run_dir.join(seg)).0.into_iter().map(|r| r.job));
    }
    assert_eq!(
        jobs.len(),
        read_log(&log0).planned.len(),
        "every job has a result"
    );

    // The finished run damaged again, then reused by a run that reads the
    // artifact in a job of its own (a fourth target).
    std::fs::write(&stored, &bad).unwrap();
    std::fs::create_dir_all(dir.path().join("more")).unwrap();
    let more = write_experiment(&dir.path().join("more"), &spec(4));
    let out = crate::harness::run(
        ata()
            .arg("run")
            .arg(&more)
            .arg("--reuse")
            .arg(&run_dir)
            .args(["--local", "1", "--run-id", "d", "--out"])
            .arg(dir.path().join("runs")),
        LIMIT * 2,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let said = text(&out.stderr);
    assert!(
        said.contains(&format!("artifact {}", hash.short())) && said.contains("is damaged"),
        "{said}"
    );
    assert_eq!(
        std::fs::read(&stored).unwrap(),
        bad,
        "the earlier run's store is left as it is"
    );
    let log = read_log(&dir.path().join("runs/d/log-000.mcap"));
    let results = exactly_once(&log);
    assert!(
        results.contains_key(producer.as_str()),
        "the producer ran in the new run"
    );
}
