use super::*;
use crate::ids::{ArtifactHash, Attempt, Incarnation, JobId, TaskId, WorkerId};
use crate::protocol::coordinator_to_worker::Lease;
use crate::protocol::jobs::{DemosSpec, SleepSpec};
use crate::protocol::worker_to_coordinator::Held;

fn hello() -> Hello {
    Hello {
        worker: WorkerId::new("w-1").unwrap(),
        incarnation: Incarnation(0x1234),
        host: "h".into(),
        cores: 2,
        pid: 7,
        backend: Backend::Cpu,
        device: Some("cpu (burn flex)".into()),
        arithmetic: None,
        free_slots: 1,
        cached: vec![ArtifactHash::of(b"a")],
        holding: Vec::new(),
    }
}

#[test]
fn round_trip_with_tail() {
    let bytes = encode(&hello(), b"tail bytes");
    let (back, tail): (Hello, _) = decode(&bytes).unwrap();
    assert_eq!(back, hello());
    assert_eq!(tail, b"tail bytes");
}

#[test]
fn a_held_lease_says_whether_it_has_run_without_changing_older_hellos() {
    let held = |ran| Held {
        job: JobId::from_parts(&["a"]).unwrap(),
        attempt: Attempt(1),
        ran,
    };
    let with = |ran| Hello {
        holding: vec![held(ran)],
        ..hello()
    };
    // Not yet run: the bytes a worker without the flag sends, both ways.
    let running = encode(&with(false), &[]);
    assert!(!String::from_utf8_lossy(&running).contains("\"ran\""));
    assert_eq!(decode::<Hello>(&running).unwrap().0, with(false));
    let ran = encode(&with(true), &[]);
    assert_eq!(decode::<Hello>(&ran).unwrap().0, with(true));
    assert_ne!(running, ran);
}

#[test]
fn lease_round_trip() {
    let reply = LeaseReply::Job(Box::new(Lease {
        job: JobId::from_parts(&["demos", "milk"]).unwrap(),
        attempt: Attempt(2),
        spec: JobSpec::Demos(DemosSpec {
            task: TaskId::parse("milk").unwrap(),
            count: 3,
            seed: 9,
            grasp: Default::default(),
            switches: Default::default(),
            perturb: 0.0,
            suite: Default::default(),
        }),
        heartbeat_ms: 1000,
    }));
    let (back, _): (LeaseReply, _) = decode(&encode(&reply, &[])).unwrap();
    assert_eq!(back, reply);
    let sleep = JobSpec::Sleep(SleepSpec {
        ms: 1,
        inputs: vec![ArtifactRef::Output(JobId::from_parts(&["a"]).unwrap())],
        output_bytes: 0,
        fail_attempts: 0,
        seed: 0,
    });
    let (back, _): (JobSpec, _) = decode(&encode(&sleep, &[])).unwrap();
    assert_eq!(back, sleep);
}

#[test]
fn other_version_is_refused_naming_both() {
    let bytes = encode_as(PROTOCOL_VERSION + 1, &hello(), &[]);
    assert_eq!(version_of(&bytes).unwrap(), PROTOCOL_VERSION + 1);
    let err = decode::<Hello>(&bytes).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains(&format!("{}", PROTOCOL_VERSION + 1))
            && text.contains(&format!("{PROTOCOL_VERSION}")),
        "{text}"
    );
}

#[test]
fn garbage_is_an_error_not_a_panic() {
    for bytes in [
        &b""[..],
        &b"\x01"[..],
        &b"\xff\xff\xff\xff{}"[..],
        &b"\x02\x00\x00\x00{}"[..],
        &b"\x0c\x00\x00\x00{\"protocol\":"[..],
    ] {
        assert!(decode::<Hello>(bytes).is_err(), "{bytes:?}");
    }
    // Right version, wrong body.
    let bytes = encode(&LeaseReply::Done, &[]);
    assert!(decode::<Hello>(&bytes).is_err());
}

/// A chunk at its full size decodes; one byte past the limit does not,
/// whatever it holds, and the error says so.
#[test]
fn messages_past_the_limit_are_refused() {
    let upload = Upload {
        worker: WorkerId::new("w").unwrap(),
        hash: ArtifactHash::of(b"x"),
        index: 0,
        count: 1,
        total_len: CHUNK_BYTES as u64,
    };
    let full = encode(&upload, &vec![7; CHUNK_BYTES]);
    assert!(full.len() <= MAX_MESSAGE_BYTES);
    assert!(decode::<Upload>(&full).is_ok());
    let over = encode(&upload, &vec![7; MAX_MESSAGE_BYTES]);
    let err = decode::<Upload>(&over).unwrap_err();
    assert!(matches!(err, ProtocolError::Oversized { .. }), "{err}");
    assert!(
        err.to_string().contains("over the protocol's limit"),
        "{err}"
    );
}

/// A job's log past the limit keeps its end and says what was cut; a short
/// one is left as it is.
#[test]
fn a_long_job_log_keeps_its_end() {
    assert_eq!(clip_job_log("short".into()), "short");
    // Two-byte characters and an 11-byte end: the last MAX bytes start at
    // byte 13, inside a character, so the cut moves on to 14.
    let long = format!("{} the errors", "é".repeat(MAX_JOB_LOG_BYTES / 2 + 1));
    let clipped = clip_job_log(long.clone());
    assert!(clipped.ends_with("é the errors"), "{}", &clipped[..80]);
    assert!(
        clipped.starts_with("[the first 14 bytes"),
        "{}",
        &clipped[..80]
    );
    assert!(clipped.len() < MAX_JOB_LOG_BYTES + 200);
}

/// Random bytes and single-byte mutations of real messages: every decode
/// returns (an error or a value), none panics; whatever does decode is a
/// message that encodes and decodes back to itself; random bytes never
/// pass for a message. Seeded, so a failure repeats.
#[test]
fn random_and_mutated_messages_never_panic() {
    use crate::rng::Rng;
    use serde::Serialize;
    use serde::de::DeserializeOwned;
    let mut rng = Rng::new(0x5eed);
    let valid = [
        encode(&hello(), &[]),
        encode(&LeaseReply::Wait { retry_ms: 5 }, &[]),
        encode(&ReportAck::Recorded, b"tail"),
        encode(
            &Fetch {
                hash: ArtifactHash::of(b"x"),
                index: 3,
            },
            &[],
        ),
        encode(&StatusQuery::default(), &[]),
        encode(&coordinator_to_worker::UploadAck::Chunk, &[]),
    ];
    // The valid messages themselves come back whole.
    assert_eq!(decode::<Hello>(&valid[0]).unwrap(), (hello(), &[][..]));
    assert_eq!(
        decode::<ReportAck>(&valid[2]).unwrap(),
        (ReportAck::Recorded, &b"tail"[..])
    );
    /// Decodes `bytes` as a `T`; a value must survive encoding again.
    fn check<T: DeserializeOwned + Serialize + PartialEq + std::fmt::Debug>(bytes: &[u8]) -> bool {
        match decode::<T>(bytes) {
            Ok((value, tail)) => {
                let again = encode(&value, tail);
                assert_eq!(decode::<T>(&again).unwrap(), (value, tail), "{bytes:?}");
                true
            }
            Err(_) => false,
        }
    }
    // Every decoder either side runs on bytes from the bus; how many of
    // them took the bytes for a message.
    let decode_all = |bytes: &[u8]| {
        let _ = version_of(bytes);
        [
            check::<Hello>(bytes),
            check::<Report>(bytes),
            check::<Upload>(bytes),
            check::<Fetch>(bytes),
            check::<Progress>(bytes),
            check::<StatusQuery>(bytes),
            check::<LeaseReply>(bytes),
            check::<ReportAck>(bytes),
            check::<coordinator_to_worker::UploadAck>(bytes),
            check::<coordinator_to_worker::FetchReply>(bytes),
            check::<coordinator_to_worker::StatusReport>(bytes),
        ]
        .iter()
        .filter(|ok| **ok)
        .count()
    };
    let (mut random_decoded, mut mutated, mut mutated_decoded) = (0, 0, 0);
    for case in 0..50_000u32 {
        if case % 2 == 0 {
            let len = rng.below(64);
            let bytes: Vec<u8> = (0..len).map(|_| rng.below(256) as u8).collect();
            random_decoded += decode_all(&bytes);
        } else {
            // One to four byte flips of a real message, sometimes cut.
            let mut b = valid[rng.below(valid.len())].clone();
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(b.len());
                b[i] = rng.below(256) as u8;
            }
            if rng.below(4) == 0 {
                b.truncate(rng.below(b.len() + 1));
            }
            mutated += 1;
            mutated_decoded += usize::from(decode_all(&b) > 0);
        }
    }
    assert_eq!(random_decoded, 0, "random bytes decoded as messages");
    // Most flips break a message; some land where it still parses (a
    // digit of a number, a letter of a string, the tail).
    assert!(
        mutated_decoded > 0 && mutated_decoded < mutated / 2,
        "{mutated_decoded} of {mutated} mutated messages decoded"
    );
}

/// docs/orchestrator.md's wire format names the version this build speaks.
#[test]
fn the_documented_protocol_version_is_this_one() {
    let doc = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/orchestrator.md"
    ))
    .unwrap();
    let stated = format!("{{\"protocol\": {PROTOCOL_VERSION}, \"body\": ...}}");
    assert!(
        doc.contains(&stated),
        "docs/orchestrator.md does not show `{stated}`: update it with the version"
    );
}

/// The status reply's typed fields keep the wire form they had as strings:
/// `"run": "r"`, `"backend": "cpu"`.
#[test]
fn the_status_report_keeps_its_wire_form() {
    let report = coordinator_to_worker::StatusReport {
        run: crate::ids::RunId::new("r").unwrap(),
        experiment: "e".into(),
        jobs: [("done".to_owned(), 2)].into_iter().collect(),
        remade: 0,
        workers: vec![coordinator_to_worker::WorkerStatus {
            worker: WorkerId::new("w").unwrap(),
            backend: Backend::Cpu,
            jobs: vec![],
            alive: true,
        }],
        failures: vec![],
        elapsed_s: 1.0,
        eta_s: None,
    };
    let bytes = encode(&report, &[]);
    let json = String::from_utf8_lossy(&bytes[4..]).into_owned();
    assert!(json.contains(r#""run":"r""#), "{json}");
    assert!(json.contains(r#""backend":"cpu""#), "{json}");
    let (back, _): (coordinator_to_worker::StatusReport, _) = decode(&bytes).unwrap();
    assert_eq!(back, report);
}
