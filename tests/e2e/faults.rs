//! Faults injected into real runs: a coordinator killed and resumed from a
//! cut-short log, a frozen worker. Nothing finished runs again, nothing is
//! lost, and the report is the one an uninterrupted run writes.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::{Duration, Instant};

use ata_common::mcap_io::read_salvaged;
use ata_common::runlog::{JOB_EVENT, JOB_RESULT, JobEvent, JobEventKind, JobResult};

use crate::harness::{Proc, text, wait_for_file};
use crate::pipeline::{TINY, files_of};
use crate::runs::{LIMIT, ata, coordinator, run_locally, worker, write_experiment};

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
    let start = Instant::now();
    while segment(&log0).0.len() < 10 {
        assert!(start.elapsed() < LIMIT, "{}", first.output());
        std::thread::sleep(Duration::from_millis(100));
    }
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
    assert_eq!(count.len(), 30, "{count:?}");
    assert!(count.values().all(|&n| n == 1), "{count:?}");
    eprintln!(
        "resume: {} results kept from the cut segment, {} jobs run after it, 0 finished jobs re-run",
        kept.len(),
        results.len()
    );

    // The report equals an uninterrupted run's.
    run_locally(dir.path(), &exp, "u", &["30/30 jobs done"]);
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

#[test]
fn a_frozen_worker_loses_its_lease_and_its_late_result_is_ignored() {
    let dir = tempfile::tempdir().unwrap();
    // Progress deadline 1.5 s, jobs of 3 s: the frozen worker's job is
    // re-queued long before it could finish.
    let exp = write_experiment(
        dir.path(),
        "name = \"freeze\"\nseed = 0\n[scheduler]\nprogress_timeout_ms = 1500\n[synthetic]\nsources = 6\ntargets = 0\npretrain_ms = 3000\nfinetune_ms = 0\n",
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
    let start = Instant::now();
    let job = loop {
        let (_, events, _) = segment(&log);
        let first = events
            .iter()
            .find(|e| leased(e, "frozen"))
            .map(|e| e.job.clone());
        if let Some(job) = first
            && events.iter().any(|e| e.job == job && leased(e, "other"))
        {
            break job;
        }
        assert!(start.elapsed() < LIMIT, "{}", coord.output());
        std::thread::sleep(Duration::from_millis(50));
    };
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
