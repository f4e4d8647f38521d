//! The scheduler's rules, with fake workers and a fake clock.
//!
//! Past 500 lines on purpose: tests, each one scenario read top to bottom
//! beside the helpers they share.

use std::collections::BTreeMap;

use super::*;
use ata_common::ids::{ArtifactHash, Attempt, Incarnation, JobId, WorkerId};
use ata_common::protocol::jobs::SleepSpec;
use ata_common::protocol::worker_to_coordinator::Held;
use ata_common::protocol::{
    ArtifactRef, Backend, Hello, JobFailure, JobOutput, JobSpec, LeaseReply, Outcome,
};
use ata_common::runlog::{WorkerEvent, WorkerEventKind};

fn id(name: &str) -> JobId {
    JobId::from_parts(&[name]).unwrap()
}

fn worker(name: &str) -> WorkerId {
    WorkerId::new(name).unwrap()
}

fn sleep(inputs: &[&str]) -> JobSpec {
    JobSpec::Sleep(SleepSpec {
        ms: 0,
        inputs: inputs.iter().map(|i| ArtifactRef::Output(id(i))).collect(),
        output_bytes: 1,
        fail_attempts: 0,
        seed: 0,
    })
}

fn job(name: &str, deps: &[&str]) -> PlannedJob {
    PlannedJob::new(id(name), sleep(deps), Needs::default())
}

/// The test's one process of worker `name`.
fn inc(name: &str) -> Incarnation {
    Incarnation(name.bytes().fold(17, |h, b| h * 31 + u64::from(b)))
}

fn hello(name: &str) -> Hello {
    Hello {
        worker: worker(name),
        incarnation: inc(name),
        host: "test".into(),
        cores: 2,
        pid: 1,
        backend: Backend::Cpu,
        device: None,
        arithmetic: None,
        free_slots: 1,
        cached: Vec::new(),
        holding: Vec::new(),
    }
}

fn holding(name: &str, held: &[(&str, u32)]) -> Hello {
    Hello {
        holding: held
            .iter()
            .map(|(j, a)| Held {
                job: id(j),
                attempt: Attempt(*a),
                ran: false,
            })
            .collect(),
        ..hello(name)
    }
}

fn leased(reply: &LeaseReply) -> (JobId, Attempt) {
    match reply {
        LeaseReply::Job(lease) => (lease.job.clone(), lease.attempt),
        other => panic!("expected a lease, got {other:?}"),
    }
}

fn output(tag: &[u8]) -> Outcome {
    Outcome::Finished(JobOutput::Sleep {
        artifact: Some(ArtifactHash::of(tag)),
    })
}

fn finish(s: &mut Scheduler, job: &JobId, attempt: Attempt, tag: &[u8]) {
    s.assert_consistent();
    assert_eq!(s.classify_report(job, attempt), ReportDecision::Record);
    s.apply_report(job, attempt, output(tag));
    s.assert_consistent();
}

fn diamond() -> Scheduler {
    // a -> b, a -> c, (b, c) -> d
    Scheduler::new(
        SchedulerConfig::default(),
        vec![
            job("a", &[]),
            job("b", &["a"]),
            job("c", &["a"]),
            job("d", &["b", "c"]),
        ],
    )
    .unwrap()
}

#[test]
fn a_stop_leases_nothing_more_and_is_drained_once_the_running_jobs_report() {
    let mut s = diamond();
    let t = Millis(0);
    let (a, att) = leased(&s.hello(t, &hello("w1")));
    s.handle(t, SchedulerEvent::Stop);
    assert!(!s.drained(), "a still runs");
    // Its report still counts, and readies b and c, which nobody gets.
    finish(&mut s, &a, att, b"a");
    assert!(s.drained());
    for w in ["w1", "w2"] {
        assert!(matches!(
            s.handle(t, SchedulerEvent::Hello(&hello(w))),
            Some(LeaseReply::Wait { .. })
        ));
    }
    assert_eq!(s.counts().ready, 2);
    assert!(!s.finished());
    s.assert_consistent();
}

#[test]
fn a_stop_with_nothing_leased_is_drained_at_once() {
    let mut s = diamond();
    s.handle(Millis(0), SchedulerEvent::Stop);
    assert!(s.drained());
}

#[test]
fn dependency_order_and_resolved_inputs() {
    let mut s = diamond();
    let t = Millis(0);
    let (a, att) = leased(&s.hello(t, &hello("w1")));
    assert_eq!(a, id("a"));
    // Nothing else is ready while a runs.
    assert!(matches!(
        s.hello(t, &holding("w2", &[])),
        LeaseReply::Wait { .. }
    ));
    finish(&mut s, &a, att, b"a");
    let reply = s.hello(t, &hello("w1"));
    let LeaseReply::Job(lease) = &reply else {
        panic!("{reply:?}")
    };
    assert_eq!(lease.job, id("b"));
    assert_eq!(
        lease.spec.inputs(),
        vec![&ArtifactRef::Hash(ArtifactHash::of(b"a"))]
    );
    let (c, c_att) = leased(&s.hello(t, &hello("w2")));
    assert_eq!(c, id("c"));
    finish(&mut s, &id("b"), lease.attempt, b"b");
    assert!(matches!(
        s.hello(t, &holding("w1", &[])),
        LeaseReply::Wait { .. }
    ));
    finish(&mut s, &c, c_att, b"c");
    let (d, d_att) = leased(&s.hello(t, &hello("w1")));
    assert_eq!(d, id("d"));
    finish(&mut s, &d, d_att, b"d");
    assert!(s.finished());
    assert_eq!(s.hello(t, &hello("w2")), LeaseReply::Done);
}

#[test]
fn plan_errors() {
    let dup = Scheduler::new(
        SchedulerConfig::default(),
        vec![job("a", &[]), job("a", &[])],
    );
    assert!(matches!(dup, Err(PlanError::Duplicate(_))));
    let missing = Scheduler::new(SchedulerConfig::default(), vec![job("b", &["a"])]);
    assert!(matches!(missing, Err(PlanError::MissingDep { .. })));
    let cycle = Scheduler::new(
        SchedulerConfig::default(),
        vec![job("a", &["b"]), job("b", &["a"])],
    );
    assert!(matches!(cycle, Err(PlanError::Cycle(_))));
}

#[test]
fn leasing_by_backend_and_slots() {
    let mut gpu = job("gpu", &[]);
    gpu.needs.backend = Some(Backend::Wgpu);
    let mut big = job("big", &[]);
    big.needs.slots = 2;
    let mut s = Scheduler::new(
        SchedulerConfig::default(),
        vec![gpu, big, job("small", &[])],
    )
    .unwrap();
    let t = Millis(0);
    // A one-slot CPU worker can take neither the GPU job nor the big one.
    assert_eq!(leased(&s.hello(t, &hello("cpu1"))).0, id("small"));
    assert!(matches!(
        s.hello(t, &holding("cpu2", &[])),
        LeaseReply::Wait { .. }
    ));
    let two_slots = Hello {
        free_slots: 2,
        ..hello("cpu3")
    };
    assert_eq!(leased(&s.hello(t, &two_slots)).0, id("big"));
    let wgpu = Hello {
        backend: Backend::Wgpu,
        ..hello("gpu1")
    };
    assert_eq!(leased(&s.hello(t, &wgpu)).0, id("gpu"));
}

/// The first worker that names its arithmetic fixes the run's; a worker
/// of another class is refused (and logged once), one that names none or
/// the same is served; a resumed run keeps its log's class.
#[test]
fn a_run_keeps_to_one_class_of_cpu_arithmetic() {
    let of = |name: &str, a: Option<&str>| Hello {
        arithmetic: a.map(str::to_owned),
        ..hello(name)
    };
    let jobs = || vec![job("a", &[]), job("b", &[]), job("c", &[])];
    let mut s = Scheduler::new(SchedulerConfig::default(), jobs()).unwrap();
    let t = Millis(0);
    assert_eq!(s.arithmetic(), None);
    assert!(matches!(s.hello(t, &of("old", None)), LeaseReply::Job(_)));
    assert_eq!(
        s.arithmetic(),
        None,
        "a worker that does not say fixes nothing"
    );
    assert!(matches!(
        s.hello(t, &of("v3", Some("x86-64-v3"))),
        LeaseReply::Job(_)
    ));
    assert_eq!(s.arithmetic(), Some("x86-64-v3"));
    s.drain_effects();
    for _ in 0..3 {
        let LeaseReply::Refused { reason } = s.hello(t, &of("v2", Some("x86-64-v2"))) else {
            panic!("a worker of another class was served")
        };
        assert!(
            reason.contains("x86-64-v2") && reason.contains("x86-64-v3"),
            "{reason}"
        );
    }
    let refusals: Vec<_> = s
        .drain_effects()
        .into_iter()
        .filter(|e| matches!(e, Effect::Worker(w) if w.event == WorkerEventKind::Refused))
        .collect();
    assert_eq!(refusals.len(), 1, "logged once: {refusals:?}");
    assert!(matches!(
        s.hello(t, &of("v3b", Some("x86-64-v3"))),
        LeaseReply::Job(_)
    ));

    // Resumed: the log's class is the run's before anyone joins.
    let mut resumed = Scheduler::new(SchedulerConfig::default(), jobs()).unwrap();
    resumed.keep_arithmetic("x86-64-v3".into());
    assert!(matches!(
        resumed.hello(t, &of("v2", Some("x86-64-v2"))),
        LeaseReply::Refused { .. }
    ));
}

#[test]
fn locality_prefers_the_worker_with_the_input_cached() {
    let mut s = Scheduler::new(
        SchedulerConfig::default(),
        vec![
            job("p1", &[]),
            job("p2", &[]),
            job("f1", &["p1"]),
            job("f2", &["p2"]),
        ],
    )
    .unwrap();
    let t = Millis(0);
    let (p1, a1) = leased(&s.hello(t, &hello("w1")));
    let (p2, a2) = leased(&s.hello(t, &hello("w2")));
    finish(&mut s, &p1, a1, b"p1");
    finish(&mut s, &p2, a2, b"p2");
    // Plan order alone would give f1 to w2; w2 holds p2's output.
    let w2 = Hello {
        cached: vec![ArtifactHash::of(b"p2")],
        ..hello("w2")
    };
    assert_eq!(leased(&s.hello(t, &w2)).0, id("f2"));
}

/// Among equally deep jobs, one that reads nothing goes before one that
/// must fetch its input, whatever the plan order; with the input cached,
/// plan order decides again.
#[test]
fn a_job_that_reads_nothing_goes_before_one_that_must_fetch() {
    let data = ArtifactHash::of(b"dataset");
    let reads = PlannedJob::new(
        id("reads"),
        JobSpec::Sleep(SleepSpec {
            ms: 0,
            inputs: vec![ArtifactRef::Hash(data.clone())],
            output_bytes: 1,
            fail_attempts: 0,
            seed: 0,
        }),
        Needs::default(),
    );
    let plan = vec![reads, job("bare", &[])];
    let t = Millis(0);
    let mut s = Scheduler::new(SchedulerConfig::default(), plan.clone()).unwrap();
    assert_eq!(leased(&s.hello(t, &hello("w1"))).0, id("bare"));
    let mut s = Scheduler::new(SchedulerConfig::default(), plan).unwrap();
    let holds = Hello {
        cached: vec![data],
        ..hello("w1")
    };
    assert_eq!(leased(&s.hello(t, &holds)).0, id("reads"));
}

#[test]
fn a_started_chain_goes_before_a_job_with_more_inputs_cached() {
    // Three datasets, a pre-training on them and its fine-tune, then
    // another pre-training on the same datasets.
    let mut s = Scheduler::new(
        SchedulerConfig::default(),
        vec![
            job("d1", &[]),
            job("d2", &[]),
            job("d3", &[]),
            job("p1", &["d1", "d2", "d3"]),
            job("f1", &["p1", "d1"]),
            job("p2", &["d1", "d2", "d3"]),
        ],
    )
    .unwrap();
    let t = Millis(0);
    let mut cached = Vec::new();
    for name in ["d1", "d2", "d3", "p1"] {
        let w1 = Hello {
            cached: cached.clone(),
            ..hello("w1")
        };
        let (job, attempt) = leased(&s.hello(t, &w1));
        assert_eq!(job, id(name));
        finish(&mut s, &job, attempt, name.as_bytes());
        if name != "p1" {
            cached.push(ArtifactHash::of(name.as_bytes()));
        }
    }
    // w2 holds the datasets but not p1's checkpoint: p2 has every input
    // there and f1 lacks one, yet f1 finishes a chain under way.
    let w2 = Hello {
        cached,
        ..hello("w2")
    };
    assert_eq!(leased(&s.hello(t, &w2)).0, id("f1"));
}

/// A hello from `name` holding these (job, attempt, ran) with one slot free.
fn holding_ran(name: &str, held: &[(&str, Attempt, bool)]) -> Hello {
    Hello {
        holding: held
            .iter()
            .map(|&(j, attempt, ran)| Held {
                job: id(j),
                attempt,
                ran,
            })
            .collect(),
        ..hello(name)
    }
}

#[test]
fn a_hello_waits_for_the_report_that_readies_the_next_job_of_its_chain() {
    // a -> b; c and d stand alone.
    let mut s = Scheduler::new(
        SchedulerConfig::default(),
        vec![
            job("a", &[]),
            job("c", &[]),
            job("d", &[]),
            job("b", &["a"]),
        ],
    )
    .unwrap();
    let t = Millis(0);
    let (a, a_att) = leased(&s.hello(t, &hello("w1")));
    assert_eq!(a, id("a"));
    // a still runs and a second slot is free: nothing to wait for.
    let (c, c_att) = leased(&s.hello(t, &holding_ran("w1", &[("a", a_att, false)])));
    assert_eq!(c, id("c"));
    // a has run, its report on the way: b will go before d, so w1 waits.
    let ran = holding_ran("w1", &[("a", a_att, true), ("c", c_att, false)]);
    assert!(matches!(s.hello(t, &ran), LeaseReply::Wait { .. }));
    assert_eq!(s.state(&id("d")), Some(&JobState::Ready));
    // Another worker is not held back.
    assert_eq!(leased(&s.hello(t, &hello("w2"))).0, id("d"));
    finish(&mut s, &a, a_att, b"a");
    let after = holding_ran("w1", &[("c", c_att, false)]);
    assert_eq!(leased(&s.hello(t, &after)).0, id("b"));
}

#[test]
fn a_hello_does_not_wait_for_a_report_that_readies_nothing() {
    // (p, q) -> r; s stands alone.
    let mut s = Scheduler::new(
        SchedulerConfig::default(),
        vec![
            job("p", &[]),
            job("q", &[]),
            job("s", &[]),
            job("r", &["p", "q"]),
        ],
    )
    .unwrap();
    let t = Millis(0);
    let (p, p_att) = leased(&s.hello(t, &hello("w1")));
    assert_eq!(leased(&s.hello(t, &hello("w2"))).0, id("q"));
    // p has run but r still needs q: w1 takes s at once.
    let ran = holding_ran("w1", &[(p.as_str(), p_att, true)]);
    assert_eq!(leased(&s.hello(t, &ran)).0, id("s"));
}

#[test]
fn bounded_retries_keep_every_reason_and_skip_dependents() {
    let mut s = Scheduler::new(
        SchedulerConfig {
            max_attempts: 2,
            ..SchedulerConfig::default()
        },
        vec![job("a", &[]), job("b", &["a"]), job("c", &["b"])],
    )
    .unwrap();
    let t = Millis(0);
    let fail = |msg: &str| Outcome::Failed(JobFailure::job(msg, true));
    let (a, att) = leased(&s.hello(t, &hello("w1")));
    s.apply_report(&a, att, fail("first"));
    assert_eq!(s.state(&a), Some(&JobState::Ready));
    let (a, att2) = leased(&s.hello(t, &hello("w1")));
    assert_eq!(att2, Attempt(2));
    s.apply_report(&a, att2, fail("second"));
    match s.state(&a) {
        Some(JobState::Failed { reason }) => {
            assert!(
                reason.contains("first") && reason.contains("second"),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(s.state(&id("b")), Some(JobState::Skipped { .. })));
    assert!(matches!(s.state(&id("c")), Some(JobState::Skipped { .. })));
    assert!(s.finished());
    assert_eq!(s.failures().len(), 2);
    s.assert_consistent();
}

#[test]
fn non_retryable_failure_fails_at_once() {
    let mut s = Scheduler::new(SchedulerConfig::default(), vec![job("a", &[])]).unwrap();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    s.apply_report(&a, att, Outcome::Failed(JobFailure::job("bad task", false)));
    assert!(matches!(s.state(&a), Some(JobState::Failed { .. })));
}

#[test]
fn lost_worker_requeues_after_grace_without_using_the_retry_budget() {
    let config = SchedulerConfig {
        max_attempts: 1,
        grace_ms: 3000,
        ..SchedulerConfig::default()
    };
    let mut s = Scheduler::new(config, vec![job("a", &[])]).unwrap();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    s.worker_lost(Millis(100), (&worker("w1"), inc("w1")));
    s.tick(Millis(2000));
    assert!(
        matches!(s.state(&a), Some(JobState::Leased(_))),
        "within grace"
    );
    s.tick(Millis(3100));
    assert_eq!(s.state(&a), Some(&JobState::Ready));
    let (_, att2) = leased(&s.hello(Millis(3200), &hello("w2")));
    assert_eq!(att2, Attempt(2));
    // The lost worker's late result is stale; the new lease's counts.
    assert_eq!(s.classify_report(&a, att), ReportDecision::Stale);
    finish(&mut s, &a, att2, b"a");
    assert_eq!(s.classify_report(&a, att2), ReportDecision::Duplicate);
    assert!(s.finished());
}

#[test]
fn a_worker_back_within_grace_keeps_its_job() {
    // A router restart: every token vanishes, the workers come back.
    let mut s = Scheduler::new(SchedulerConfig::default(), vec![job("a", &[])]).unwrap();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    s.worker_lost(Millis(10), (&worker("w1"), inc("w1")));
    let back = Hello {
        free_slots: 0,
        ..holding("w1", &[("a", att.0)])
    };
    assert!(matches!(
        s.hello(Millis(1500), &back),
        LeaseReply::Wait { .. }
    ));
    s.tick(Millis(10_000));
    assert!(matches!(s.state(&a), Some(JobState::Leased(_))));
    finish(&mut s, &a, att, b"a");
    assert!(s.finished());
    let effects = s.drain_effects();
    assert!(effects.iter().any(|e| matches!(
        e,
        Effect::Worker(WorkerEvent {
            event: ata_common::runlog::WorkerEventKind::Returned,
            ..
        })
    )));
}

#[test]
fn a_lease_the_worker_never_got_is_requeued_at_its_next_hello() {
    let mut s = Scheduler::new(SchedulerConfig::default(), vec![job("a", &[])]).unwrap();
    let (a, _) = leased(&s.hello(Millis(0), &hello("w1")));
    // The reply was lost: w1 asks again holding nothing, and gets `a` anew.
    let (again, att) = leased(&s.hello(Millis(5), &holding("w1", &[])));
    assert_eq!((again, att), (a, Attempt(2)));
}

#[test]
fn silent_lease_expires_by_progress_deadline() {
    let config = SchedulerConfig {
        progress_timeout_ms: 5000,
        ..SchedulerConfig::default()
    };
    let mut s = Scheduler::new(config, vec![job("a", &[])]).unwrap();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    s.progress(Millis(4000), (&worker("w1"), inc("w1")), &a, att);
    s.tick(Millis(8000));
    assert!(matches!(s.state(&a), Some(JobState::Leased(_))));
    s.tick(Millis(9000));
    assert_eq!(s.state(&a), Some(&JobState::Ready));
    s.assert_consistent();
}

#[test]
fn infrastructure_failures_are_bounded_too() {
    let config = SchedulerConfig {
        max_infra_requeues: 2,
        ..SchedulerConfig::default()
    };
    let mut s = Scheduler::new(config, vec![job("a", &[])]).unwrap();
    for round in 0..3u64 {
        let name = format!("w{round}");
        leased(&s.hello(Millis(round * 10_000), &hello(&name)));
        s.worker_lost(Millis(round * 10_000 + 1), (&worker(&name), inc(&name)));
        s.tick(Millis(round * 10_000 + 5000));
    }
    assert!(matches!(s.state(&id("a")), Some(JobState::Failed { .. })));
    s.assert_consistent();
}

#[test]
fn the_same_events_give_the_same_leases() {
    let run = || {
        let mut s = diamond();
        let mut order = Vec::new();
        for step in 0..8u64 {
            let name = format!("w{}", step % 2);
            if let LeaseReply::Job(lease) = s.hello(Millis(step), &hello(&name)) {
                order.push(lease.job.clone());
                finish(
                    &mut s,
                    &lease.job,
                    lease.attempt,
                    lease.job.as_str().as_bytes(),
                );
            }
        }
        order
    };
    assert_eq!(run(), run());
    assert_eq!(run().len(), 4);
}

#[test]
fn a_restored_run_keeps_finished_jobs_and_adopts_running_ones() {
    // The old coordinator finished a (attempt 1) and had b leased as
    // attempt 2 and c as attempt 1 when it died.
    let mut s = diamond();
    let results = vec![(
        id("a"),
        Attempt(1),
        worker("w1"),
        JobOutput::Sleep {
            artifact: Some(ArtifactHash::of(b"a")),
        },
    )];
    let last: BTreeMap<JobId, u32> = [(id("b"), 2), (id("c"), 1)].into_iter().collect();
    assert_eq!(s.restore(&results, &last), 1);
    s.assert_consistent();
    assert!(matches!(s.state(&id("a")), Some(JobState::Done(_))));
    assert_eq!(s.state(&id("b")), Some(&JobState::Ready));
    // w1 still runs b's attempt 2: its lease is adopted, its result counts.
    let reply = s.hello(
        Millis(0),
        &Hello {
            free_slots: 0,
            ..holding("w1", &[("b", 2)])
        },
    );
    assert!(matches!(reply, LeaseReply::Wait { .. }));
    assert!(matches!(s.state(&id("b")), Some(JobState::Leased(l)) if l.attempt == Attempt(2)));
    finish(&mut s, &id("b"), Attempt(2), b"b");
    // An older attempt of c is not adopted; a fresh lease goes on after
    // the old coordinator's numbers.
    assert!(!s.adopt(Millis(0), &worker("w2"), inc("w2"), &id("c"), Attempt(0)));
    let (job, attempt) = leased(&s.hello(Millis(0), &hello("w2")));
    assert_eq!((job, attempt), (id("c"), Attempt(2)));
    s.assert_consistent();
}

/// A run whose store was lost (its log carried alone to a fresh machine):
/// a finished job runs again only when an unfinished job reads its
/// artifact, and then its own inputs are needed again too.
#[test]
fn a_restored_run_without_its_artifacts_makes_again_only_what_is_still_read() {
    // a -> b -> d, a -> c: a and b finished, c finished, d not.
    let chain = || {
        Scheduler::new(
            SchedulerConfig::default(),
            vec![
                job("a", &[]),
                job("b", &["a"]),
                job("c", &["a"]),
                job("d", &["b"]),
            ],
        )
        .unwrap()
    };
    let done = |name: &str| {
        (
            id(name),
            Attempt(1),
            worker("w1"),
            JobOutput::Sleep {
                artifact: Some(ArtifactHash::of(name.as_bytes())),
            },
        )
    };
    let results = vec![done("a"), done("b"), done("c")];
    // Every artifact still there: nothing reopened, d ready.
    let mut s = chain();
    s.restore(&results, &BTreeMap::new());
    assert_eq!(s.reopen_missing(|_| true), Vec::<JobId>::new());
    assert_eq!(s.state(&id("d")), Some(&JobState::Ready));
    // None there: d reads b, so b runs again, and b reads a, so a too; c
    // stays done, nothing unfinished reads it.
    let mut s = chain();
    s.restore(&results, &BTreeMap::new());
    s.drain_effects();
    assert_eq!(s.reopen_missing(|_| false), vec![id("a"), id("b")]);
    s.assert_consistent();
    assert_eq!(s.state(&id("a")), Some(&JobState::Ready));
    assert_eq!(s.state(&id("b")), Some(&JobState::Blocked));
    assert_eq!(s.state(&id("d")), Some(&JobState::Blocked));
    assert!(matches!(s.state(&id("c")), Some(JobState::Done(_))));
    // Only a's artifact lost: b's is there and d reads b alone.
    let mut s = chain();
    s.restore(&results, &BTreeMap::new());
    let a = ArtifactHash::of(b"a");
    assert_eq!(s.reopen_missing(|h| h != &a), Vec::<JobId>::new());
    // The reopened jobs run in order and the run completes, the old
    // attempts' numbers going on.
    let mut s = chain();
    s.restore(&results, &BTreeMap::new());
    s.reopen_missing(|_| false);
    for name in ["a", "b", "d"] {
        let (job, attempt) = leased(&s.hello(Millis(0), &hello("w1")));
        assert_eq!(job, id(name));
        assert!(attempt.0 >= 1, "{attempt:?}");
        finish(&mut s, &job, attempt, name.as_bytes());
    }
    s.assert_consistent();
    assert_eq!(s.counts().closed(), 4);
}

#[test]
fn a_failed_attempt_is_never_adopted() {
    let mut s = diamond();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    s.apply_report(&a, att, Outcome::Failed(JobFailure::job("boom", true)));
    assert_eq!(s.state(&a), Some(&JobState::Ready));
    // The worker's re-sent failure (its ack was lost) must not count twice.
    assert!(!s.adopt(Millis(0), &worker("w1"), inc("w1"), &a, att));
    assert_eq!(s.classify_report(&a, att), ReportDecision::Stale);
    s.assert_consistent();
}

/// `name`'s hello from another process than [`hello`]'s.
fn other_process(name: &str, pid: u32) -> Hello {
    Hello {
        incarnation: Incarnation(inc(name).0 ^ 0xdead),
        pid,
        ..hello(name)
    }
}

#[test]
fn a_second_live_process_under_one_id_is_refused_and_changes_nothing() {
    let mut s = Scheduler::new(
        SchedulerConfig::default(),
        vec![job("a", &[]), job("b", &[])],
    )
    .unwrap();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    s.drain_effects();
    // The scenario of a resume with --local beside the old local workers:
    // the second process's hello does not list the first one's lease.
    let reply = s.hello(Millis(10), &other_process("w1", 99));
    let LeaseReply::Refused { reason } = reply else {
        panic!("expected a refusal, got {reply:?}");
    };
    assert!(
        reason.contains("pid 1") && reason.contains("pid 99") && reason.contains("--id"),
        "names both processes: {reason}"
    );
    // Nothing re-queued, nothing leased to it, the first keeps its lease.
    assert!(
        matches!(s.state(&a), Some(JobState::Leased(l)) if l.attempt == att && l.incarnation == inc("w1"))
    );
    assert_eq!(s.state(&id("b")), Some(&JobState::Ready));
    let effects = s.drain_effects();
    assert!(
        effects.iter().all(|e| matches!(
            e,
            Effect::Worker(WorkerEvent {
                event: ata_common::runlog::WorkerEventKind::Refused,
                ..
            })
        )),
        "{effects:?}"
    );
    // Its progress does not keep the lease alive; the holder's does.
    s.progress(
        Millis(20_000),
        (&worker("w1"), Incarnation(inc("w1").0 ^ 0xdead)),
        &a,
        att,
    );
    s.tick(Millis(30_500));
    assert_eq!(
        s.state(&a),
        Some(&JobState::Ready),
        "no progress from the holder"
    );
    // A token that vanishes for the refused process changes nothing.
    let mut s = Scheduler::new(SchedulerConfig::default(), vec![job("a", &[])]).unwrap();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    s.hello(Millis(1), &other_process("w1", 99));
    s.worker_lost(
        Millis(2),
        (&worker("w1"), Incarnation(inc("w1").0 ^ 0xdead)),
    );
    s.tick(Millis(10_000));
    assert!(matches!(s.state(&a), Some(JobState::Leased(_))));
    // The holder's repeated hellos keep it.
    let again = Hello {
        free_slots: 0,
        ..holding("w1", &[("a", att.0)])
    };
    assert!(matches!(
        s.hello(Millis(11_000), &again),
        LeaseReply::Wait { .. }
    ));
    finish(&mut s, &a, att, b"a");
    assert!(s.finished());
    s.assert_consistent();
}

#[test]
fn a_new_process_takes_over_a_lost_id_and_the_old_leases_are_requeued() {
    let mut s = Scheduler::new(
        SchedulerConfig::default(),
        vec![job("a", &[]), job("b", &[])],
    )
    .unwrap();
    let (a, att) = leased(&s.hello(Millis(0), &hello("w1")));
    // The process dies; a restart under the same id says hello before the
    // grace period is over.
    s.worker_lost(Millis(10), (&worker("w1"), inc("w1")));
    let reply = s.hello(Millis(20), &other_process("w1", 2));
    // a went back to the queue at once and is leased to the new process
    // as the next attempt.
    let (job, attempt) = leased(&reply);
    assert_eq!((job, attempt), (a.clone(), Attempt(att.0 + 1)));
    assert!(matches!(s.state(&a), Some(JobState::Leased(l)) if l.incarnation != inc("w1")));
    // The old process's late result is stale; the old token's loss (seen
    // late) does not touch the new process.
    assert_eq!(s.classify_report(&a, att), ReportDecision::Stale);
    s.worker_lost(Millis(30), (&worker("w1"), inc("w1")));
    s.tick(Millis(10_000));
    assert!(matches!(s.state(&a), Some(JobState::Leased(l)) if l.attempt == attempt));
    finish(&mut s, &a, attempt, b"a");
    s.assert_consistent();
}

/// A sleep job of `ms` milliseconds reading its dependencies' outputs.
fn timed(name: &str, deps: &[&str], ms: u64) -> PlannedJob {
    let mut spec = sleep(deps);
    if let JobSpec::Sleep(s) = &mut spec {
        s.ms = ms;
    }
    PlannedJob::new(id(name), spec, Needs::default())
}

/// Runs a plan of sleep jobs to its end on one-slot `workers`, each job
/// taking its `ms` on the fake clock and each free worker asking (in the
/// order given) as soon as it is free. Returns the makespan and when each
/// job was leased.
fn simulate(plan: Vec<PlannedJob>, workers: &[&str]) -> (u64, BTreeMap<JobId, u64>) {
    let mut s = Scheduler::new(SchedulerConfig::default(), plan).unwrap();
    let mut running: Vec<Option<(u64, JobId, Attempt)>> = vec![None; workers.len()];
    let mut started = BTreeMap::new();
    let mut now = 0;
    while !s.finished() {
        for (slot, w) in running.iter_mut().zip(workers) {
            if slot.is_some() {
                continue;
            }
            if let LeaseReply::Job(lease) = s.hello(Millis(now), &hello(w)) {
                let JobSpec::Sleep(spec) = &lease.spec else {
                    panic!("a sleep plan");
                };
                started.insert(lease.job.clone(), now);
                *slot = Some((now + spec.ms, lease.job.clone(), lease.attempt));
            }
        }
        now = running
            .iter()
            .flatten()
            .map(|(end, _, _)| *end)
            .min()
            .expect("a job runs while the run is not finished");
        for slot in running.iter_mut() {
            if let Some((end, job, attempt)) = slot.take_if(|(end, _, _)| *end == now) {
                assert_eq!(end, now);
                finish(&mut s, &job, attempt, job.as_str().as_bytes());
            }
        }
    }
    (now, started)
}

/// A gate readies a long chain (a pre-training and its fine-tune) while
/// another chain's short deep jobs are ready: the run's tail case.
fn late_long_chain(shorts: usize) -> Vec<PlannedJob> {
    let mut plan = vec![
        timed("r", &[], 1_000),
        timed("gate", &[], 2_000),
        timed("a", &["r"], 1_000),
    ];
    for i in 0..shorts {
        plan.push(timed(&format!("b{i}"), &["a"], 10_000));
    }
    plan.push(timed("long", &["gate"], 100_000));
    plan.push(timed("long.next", &["long"], 10_000));
    plan
}

#[test]
fn in_the_tail_the_longest_chain_starts_before_deeper_short_jobs() {
    // Six short jobs (depth 2) and a 110 s chain (depth 1) ready at 2 s
    // on two workers: depth first would run the shorts first and end at
    // about 2 + 3 x 10 + 110 s; the work left is within twice the chain
    // per worker, so the chain starts at once and the shorts fill the
    // other worker.
    let (makespan, started) = simulate(late_long_chain(6), &["w1", "w2"]);
    assert_eq!(started[&id("long")], 2_000);
    assert_eq!(makespan, 2_000 + 110_000);
}

#[test]
fn depth_first_holds_until_the_tail() {
    // Sixty short jobs: 600 s of them against a 110 s chain. The deep
    // shorts go first (chains under way stay few), the chain once the
    // work left per worker is twice it, and the run ends within one short
    // job of the best possible: half of all work.
    let (makespan, started) = simulate(late_long_chain(60), &["w1", "w2"]);
    let first_short = started[&id("b0")];
    assert!(first_short < started[&id("long")], "{started:?}");
    let all: u64 = 1_000 + 2_000 + 1_000 + 60 * 10_000 + 110_000;
    assert!(makespan <= all / 2 + 10_000, "makespan {makespan}");
}

#[test]
fn one_slot_keeps_depth_first_in_the_tail() {
    // One worker ends at the sum of the work whatever the order, so it
    // finishes the chain under way (the shorts) before the long one.
    let (makespan, started) = simulate(late_long_chain(6), &["w1"]);
    assert!(started[&id("b5")] < started[&id("long")], "{started:?}");
    assert_eq!(makespan, 1_000 + 2_000 + 1_000 + 60_000 + 110_000);
}
