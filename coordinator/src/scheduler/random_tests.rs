//! The scheduler driven by random event sequences: workers that ask, run,
//! report, lie about what they hold (a lease reply lost on the way),
//! report twice, vanish and return, restart as new processes, and a clock
//! that jumps past every timeout. After every event the scheduler's
//! indexes agree with its states, a closed job stays closed, no job is
//! recorded finished twice, and a job is ready or done only when its
//! dependencies are; at the end one honest worker finishes the run.

use std::collections::BTreeMap;

use ata_common::ids::{ArtifactHash, Attempt, Incarnation, JobId, WorkerId};
use ata_common::protocol::jobs::SleepSpec;
use ata_common::protocol::worker_to_coordinator::Held;
use ata_common::protocol::{
    ArtifactRef, Backend, Hello, JobFailure, JobOutput, JobSpec, LeaseReply, Outcome,
};
use ata_common::rng::Rng;
use ata_common::runlog::JobEventKind;

use super::*;

/// One simulated worker id and what its current process believes it holds.
struct SimWorker {
    name: WorkerId,
    incarnation: u64,
    held: Vec<(JobId, Attempt)>,
}

impl SimWorker {
    fn hello(&self, free_slots: u32) -> Hello {
        Hello {
            worker: self.name.clone(),
            incarnation: Incarnation(self.incarnation),
            host: "sim".into(),
            cores: 1,
            pid: self.incarnation as u32,
            backend: Backend::Cpu,
            device: None,
            arithmetic: None,
            free_slots,
            cached: Vec::new(),
            holding: self
                .held
                .iter()
                .map(|(job, attempt)| Held {
                    job: job.clone(),
                    attempt: *attempt,
                    // Some say they have run: the hello may then wait.
                    ran: attempt.0 % 2 == 1,
                })
                .collect(),
        }
    }
}

fn plan(rng: &mut Rng, jobs: usize) -> Vec<PlannedJob> {
    let ids: Vec<JobId> = (0..jobs)
        .map(|i| JobId::from_parts(&[&format!("j{i:02}")]).unwrap())
        .collect();
    (0..jobs)
        .map(|i| {
            let mut inputs = Vec::new();
            for _ in 0..rng.below(3) {
                if i > 0 {
                    let dep = ArtifactRef::Output(ids[rng.below(i)].clone());
                    if !inputs.contains(&dep) {
                        inputs.push(dep);
                    }
                }
            }
            let spec = JobSpec::Sleep(SleepSpec {
                ms: 0,
                inputs,
                output_bytes: 1,
                fail_attempts: 0,
                seed: 0,
            });
            PlannedJob::new(ids[i].clone(), spec, Needs::default())
        })
        .collect()
}

fn outcome(rng: &mut Rng, job: &JobId) -> Outcome {
    match rng.below(6) {
        0 => Outcome::Failed(JobFailure::job("flaky", true)),
        1 => Outcome::Failed(JobFailure::infrastructure("lost an artifact")),
        2 if rng.below(4) == 0 => Outcome::Failed(JobFailure::job("broken", false)),
        _ => Outcome::Finished(JobOutput::Sleep {
            artifact: Some(ArtifactHash::of(job.as_str().as_bytes())),
        }),
    }
}

/// Everything that must hold between any two events.
struct Invariants {
    closed: BTreeMap<JobId, JobState>,
    finished_events: BTreeMap<JobId, u32>,
}

impl Invariants {
    fn check(&mut self, s: &mut Scheduler, context: &str) {
        s.assert_consistent();
        for effect in s.drain_effects() {
            if let Effect::Job(e) = effect
                && e.event == JobEventKind::Finished
            {
                *self.finished_events.entry(e.job.clone()).or_default() += 1;
                assert_eq!(
                    self.finished_events[&e.job], 1,
                    "{context}: {} finished twice",
                    e.job
                );
            }
        }
        let planned: Vec<PlannedJob> = s.planned().into_iter().cloned().collect();
        let done = |s: &Scheduler, id: &JobId| matches!(s.state(id), Some(JobState::Done(_)));
        for job in &planned {
            let state = s.state(job.id()).unwrap().clone();
            if matches!(
                state,
                JobState::Ready | JobState::Leased(_) | JobState::Done(_)
            ) {
                assert!(
                    job.deps().iter().all(|d| done(s, d)),
                    "{context}: {} is {} before its dependencies are done",
                    job.id(),
                    state.name()
                );
            }
            if let Some(before) = self.closed.get(job.id()) {
                assert_eq!(&state, before, "{context}: closed job {} changed", job.id());
            } else if !matches!(
                state,
                JobState::Blocked | JobState::Ready | JobState::Leased(_)
            ) {
                if matches!(state, JobState::Done(_)) {
                    assert_eq!(
                        self.finished_events.get(job.id()),
                        Some(&1),
                        "{context}: {} done without its event",
                        job.id()
                    );
                }
                self.closed.insert(job.id().clone(), state);
            }
        }
        let counts = s.counts();
        assert_eq!(counts.total as usize, planned.len());
        assert_eq!(s.finished(), counts.closed() == counts.total, "{context}");
    }
}

fn run_sequence(seed: u64, steps: usize) {
    let mut rng = Rng::new(seed);
    let jobs = 6 + rng.below(20);
    let config = SchedulerConfig::default();
    let (timeout, grace) = (config.progress_timeout_ms, config.grace_ms);
    let mut s = Scheduler::new(config, plan(&mut rng, jobs)).unwrap();
    let mut workers: Vec<SimWorker> = (0..3)
        .map(|i| SimWorker {
            name: WorkerId::new(format!("w{i}")).unwrap(),
            incarnation: 100 * (i + 1),
            held: Vec::new(),
        })
        .collect();
    // Reports already sent, to send again.
    let mut sent: Vec<(JobId, Attempt, Outcome)> = Vec::new();
    let mut now = 0u64;
    let mut inv = Invariants {
        closed: BTreeMap::new(),
        finished_events: BTreeMap::new(),
    };
    for step in 0..steps {
        let w = rng.below(workers.len());
        let context = format!("seed {seed}, step {step}");
        match rng.below(10) {
            // Ask for work, saying truthfully what it holds.
            0..=2 => {
                let slots = u32::from(workers[w].held.len() < 2);
                let reply = s.handle(Millis(now), SchedulerEvent::Hello(&workers[w].hello(slots)));
                if let Some(LeaseReply::Job(lease)) = reply {
                    workers[w].held.push((lease.job.clone(), lease.attempt));
                }
            }
            // The lease reply was lost: the worker never knew it held the job.
            3 => {
                let reply = s.handle(Millis(now), SchedulerEvent::Hello(&workers[w].hello(1)));
                assert!(reply.is_some(), "{context}: a hello without a reply");
            }
            // Progress on what it holds.
            4 => {
                if let Some((job, attempt)) = workers[w].held.first().cloned() {
                    s.handle(
                        Millis(now),
                        SchedulerEvent::Progress {
                            worker: &workers[w].name,
                            incarnation: Incarnation(workers[w].incarnation),
                            job: &job,
                            attempt,
                        },
                    );
                }
            }
            // Report one job it holds, as the server does: classify, and
            // apply only what is to be recorded.
            5 | 6 => {
                if !workers[w].held.is_empty() {
                    let pick = rng.below(workers[w].held.len());
                    let (job, attempt) = workers[w].held.remove(pick);
                    let result = outcome(&mut rng, &job);
                    sent.push((job.clone(), attempt, result.clone()));
                    s.handle(
                        Millis(now),
                        SchedulerEvent::Adopt {
                            worker: &workers[w].name,
                            incarnation: Incarnation(workers[w].incarnation),
                            job: &job,
                            attempt,
                        },
                    );
                    if s.classify_report(&job, attempt) == ReportDecision::Record {
                        s.handle(
                            Millis(now),
                            SchedulerEvent::Reported {
                                job: &job,
                                attempt,
                                outcome: result,
                            },
                        );
                    }
                }
            }
            // A report applied again (a retried delivery): changes nothing
            // unless its attempt still holds the lease.
            7 => {
                if !sent.is_empty() {
                    let (job, attempt, result) = sent[rng.below(sent.len())].clone();
                    let before = s.state(&job).cloned();
                    let record = s.classify_report(&job, attempt) == ReportDecision::Record;
                    s.handle(
                        Millis(now),
                        SchedulerEvent::Reported {
                            job: &job,
                            attempt,
                            outcome: result,
                        },
                    );
                    if !record {
                        assert_eq!(
                            s.state(&job).cloned(),
                            before,
                            "{context}: a stale report counted"
                        );
                    }
                }
            }
            // The process vanishes; half the time it comes back as a new one.
            8 => {
                s.handle(
                    Millis(now),
                    SchedulerEvent::WorkerLost {
                        worker: &workers[w].name,
                        incarnation: Incarnation(workers[w].incarnation),
                    },
                );
                if rng.below(2) == 0 {
                    workers[w].incarnation += 1;
                    workers[w].held.clear();
                }
            }
            // The clock moves, sometimes past every timeout.
            _ => {
                now += rng.below(2 * timeout.max(grace) as usize) as u64;
                s.handle(Millis(now), SchedulerEvent::Tick);
            }
        }
        inv.check(&mut s, &context);
    }
    // Every worker process dies; one honest worker runs what is left.
    for w in &workers {
        s.handle(
            Millis(now),
            SchedulerEvent::WorkerLost {
                worker: &w.name,
                incarnation: Incarnation(w.incarnation),
            },
        );
    }
    now += 2 * timeout.max(grace) + 1;
    s.handle(Millis(now), SchedulerEvent::Tick);
    inv.check(&mut s, "after the crash");
    let closer = SimWorker {
        name: WorkerId::new("closer").unwrap(),
        incarnation: 1,
        held: Vec::new(),
    };
    for round in 0..4 * jobs + 4 {
        match s.handle(Millis(now), SchedulerEvent::Hello(&closer.hello(1))) {
            Some(LeaseReply::Job(lease)) => {
                let result = Outcome::Finished(JobOutput::Sleep {
                    artifact: Some(ArtifactHash::of(lease.job.as_str().as_bytes())),
                });
                assert_eq!(
                    s.classify_report(&lease.job, lease.attempt),
                    ReportDecision::Record
                );
                s.handle(
                    Millis(now),
                    SchedulerEvent::Reported {
                        job: &lease.job,
                        attempt: lease.attempt,
                        outcome: result,
                    },
                );
            }
            Some(LeaseReply::Done) => break,
            other => panic!(
                "seed {seed}, closing round {round}: {other:?} to a worker that holds nothing"
            ),
        }
        inv.check(&mut s, &format!("seed {seed}, closing round {round}"));
    }
    assert!(
        s.finished(),
        "seed {seed}: the honest worker did not finish the run"
    );
    // A job failed for good only by its own failures, and a skipped job
    // names a dependency that did not finish.
    for (id, state) in &inv.closed {
        if let JobState::Skipped { because } = state {
            assert!(
                !matches!(s.state(because), Some(JobState::Done(_))),
                "seed {seed}: {id} skipped because of {because}, which finished"
            );
        }
    }
}

#[test]
fn random_event_sequences_keep_the_invariants() {
    for seed in 0..200 {
        run_sequence(seed, 300);
    }
}
