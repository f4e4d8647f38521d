use std::collections::{BTreeMap, BTreeSet};

use ata_common::ids::{ArtifactHash, Attempt, Incarnation, JobId, WorkerId};
use ata_common::protocol::coordinator_to_worker::Lease;
use ata_common::protocol::{
    ArtifactRef, Backend, FailureKind, Hello, JobFailure, JobOutput, JobSpec, LeaseReply, Outcome,
};
use ata_common::runlog::{JobEventKind, WorkerEventKind};

/// Milliseconds on the coordinator's monotonic clock (a fake one in tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub struct Millis(pub u64);

impl Millis {
    fn since(self, earlier: Millis) -> u64 {
        self.0.saturating_sub(earlier.0)
    }
}

/// What a job needs of the worker that runs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Needs {
    /// A backend, or any.
    pub backend: Option<Backend>,
    /// Slots it occupies (a worker announces its free slots).
    pub slots: u32,
}

impl Default for Needs {
    fn default() -> Self {
        Self {
            backend: None,
            slots: 1,
        }
    }
}

/// A job as the plan makes it: inputs name the jobs that produce them.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedJob {
    pub id: JobId,
    pub spec: JobSpec,
    pub deps: Vec<JobId>,
    pub needs: Needs,
}

impl PlannedJob {
    /// The job as the run log records its plan.
    pub fn logged(&self) -> ata_common::runlog::JobPlanned {
        ata_common::runlog::JobPlanned {
            job: self.id.clone(),
            kind: self.spec.kind().to_owned(),
            deps: self.deps.clone(),
            spec: self.spec.clone(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct SchedulerConfig {
    /// Attempts a job may fail by its own fault before it fails for good.
    pub max_attempts: u32,
    /// Infrastructure failures (lost workers, expired leases) after which a
    /// job is given up anyway: a job that kills every worker it touches.
    pub max_infra_requeues: u32,
    /// How long a vanished worker keeps its leases. A router restart makes
    /// every token vanish at once; workers that come back within this time
    /// and say they hold their jobs keep them, so no job runs twice.
    pub grace_ms: u64,
    /// Workers publish progress at least this often.
    pub heartbeat_ms: u64,
    /// A lease without progress for this long is taken back.
    pub progress_timeout_ms: u64,
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        Self {
            max_attempts: 3,
            max_infra_requeues: 10,
            grace_ms: 3000,
            heartbeat_ms: 1000,
            progress_timeout_ms: 30_000,
        }
    }
}

/// A job's state; each state holds only its own fields.
#[derive(Debug, Clone, PartialEq)]
pub enum JobState {
    /// Waiting for dependencies.
    Blocked,
    Ready,
    Leased(Leased),
    Done(Done),
    /// Failed for good.
    Failed {
        reason: String,
    },
    /// Never run because `because` failed.
    Skipped {
        because: JobId,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Leased {
    pub worker: WorkerId,
    /// The process of `worker` that holds the lease.
    pub incarnation: Incarnation,
    pub attempt: Attempt,
    pub since: Millis,
    pub last_heard: Millis,
    pub started: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Done {
    pub worker: WorkerId,
    pub attempt: Attempt,
    pub output: JobOutput,
}

impl JobState {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Blocked => "blocked",
            Self::Ready => "ready",
            Self::Leased(_) => "leased",
            Self::Done(_) => "done",
            Self::Failed { .. } => "failed",
            Self::Skipped { .. } => "skipped",
        }
    }

    fn is_open(&self) -> bool {
        matches!(self, Self::Blocked | Self::Ready | Self::Leased(_))
    }
}

#[derive(Debug)]
struct Job {
    planned: PlannedJob,
    /// Position in the plan: ties are broken by it, so leasing order is
    /// deterministic.
    order: usize,
    state: JobState,
    /// Leases given so far (the next lease is attempt `leases + 1`).
    leases: u32,
    /// Failures by the job's own fault, with their messages.
    failures: Vec<(Attempt, String)>,
    infra_requeues: u32,
    dependents: Vec<JobId>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Liveness {
    Alive,
    Lost { since: Millis },
}

#[derive(Debug)]
struct Worker {
    /// The one process that holds this id; another is refused while it lives.
    incarnation: Incarnation,
    backend: Backend,
    device: Option<String>,
    host: String,
    pid: u32,
    liveness: Liveness,
}

/// What the run log should record, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    Job {
        job: JobId,
        attempt: Attempt,
        event: JobEventKind,
        worker: Option<WorkerId>,
        reason: Option<String>,
    },
    Worker {
        worker: WorkerId,
        event: WorkerEventKind,
        host: Option<String>,
        backend: Option<Backend>,
        device: Option<String>,
        reason: Option<String>,
    },
}

/// How to treat a report, decided before anything is written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReportDecision {
    /// The attempt holds the lease: write it, then [`Scheduler::apply_report`].
    Record,
    /// The job already has its result.
    Duplicate,
    /// The attempt lost its lease.
    Stale,
    Unknown,
}

/// Jobs per state, for status lines.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StateCounts {
    pub blocked: u32,
    pub ready: u32,
    pub leased: u32,
    pub done: u32,
    pub failed: u32,
    pub skipped: u32,
    pub total: u32,
}

impl StateCounts {
    fn add(&mut self, state: &JobState) {
        *match state {
            JobState::Blocked => &mut self.blocked,
            JobState::Ready => &mut self.ready,
            JobState::Leased(_) => &mut self.leased,
            JobState::Done(_) => &mut self.done,
            JobState::Failed { .. } => &mut self.failed,
            JobState::Skipped { .. } => &mut self.skipped,
        } += 1;
        self.total += 1;
    }

    /// Jobs that will not run again: done, failed for good or skipped.
    pub fn closed(&self) -> u32 {
        self.done + self.failed + self.skipped
    }

    /// The states that have jobs, by [`JobState::name`] (the status
    /// reply's wire form).
    pub fn by_name(&self) -> BTreeMap<String, u32> {
        [
            ("blocked", self.blocked),
            ("ready", self.ready),
            ("leased", self.leased),
            ("done", self.done),
            ("failed", self.failed),
            ("skipped", self.skipped),
        ]
        .into_iter()
        .filter(|(_, n)| *n > 0)
        .map(|(k, n)| (k.to_owned(), n))
        .collect()
    }
}

/// The scheduler's whole state.
#[derive(Debug)]
pub struct Scheduler {
    config: SchedulerConfig,
    jobs: BTreeMap<JobId, Job>,
    /// Ready jobs by plan order.
    ready: BTreeSet<(usize, JobId)>,
    /// Jobs in the `Leased` state, so that per-worker checks do not walk
    /// every job.
    leased: BTreeSet<JobId>,
    /// Jobs not yet done, failed or skipped.
    open: usize,
    workers: BTreeMap<WorkerId, Worker>,
    effects: Vec<Effect>,
}

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("job {0} is planned twice")]
    Duplicate(JobId),
    #[error("job {job} depends on {dep}, which is not in the plan")]
    MissingDep { job: JobId, dep: JobId },
    #[error("job {job} reads the output of {input}, which is not one of its dependencies")]
    UndeclaredInput { job: JobId, input: JobId },
    #[error("the plan has a dependency cycle through {0}")]
    Cycle(JobId),
}

impl Scheduler {
    /// Takes a plan; jobs without dependencies are ready at once. The
    /// same checks as [`Self::extend`] (it is an extension of nothing).
    pub fn new(config: SchedulerConfig, plan: Vec<PlannedJob>) -> Result<Self, PlanError> {
        let mut scheduler = Self {
            config,
            jobs: BTreeMap::new(),
            ready: BTreeSet::new(),
            leased: BTreeSet::new(),
            open: 0,
            workers: BTreeMap::new(),
            effects: Vec::new(),
        };
        scheduler.extend(plan)?;
        Ok(scheduler)
    }

    /// Adds jobs to a running plan (those the results so far made possible)
    /// and returns the ids it added: a job whose id is already planned is
    /// left alone. A new job may depend on any job, old or new; it is ready
    /// at once when its dependencies are done, skipped when one failed.
    pub fn extend(&mut self, plan: Vec<PlannedJob>) -> Result<Vec<JobId>, PlanError> {
        let fresh: Vec<PlannedJob> = plan
            .into_iter()
            .filter(|p| !self.jobs.contains_key(&p.id))
            .collect();
        let mut seen = BTreeSet::new();
        for planned in &fresh {
            if !seen.insert(planned.id.clone()) {
                return Err(PlanError::Duplicate(planned.id.clone()));
            }
        }
        for planned in &fresh {
            for dep in &planned.deps {
                if !self.jobs.contains_key(dep) && !seen.contains(dep) {
                    return Err(PlanError::MissingDep {
                        job: planned.id.clone(),
                        dep: dep.clone(),
                    });
                }
            }
            for input in planned.spec.inputs() {
                if let Some(input) = input.producer()
                    && !planned.deps.contains(input)
                {
                    return Err(PlanError::UndeclaredInput {
                        job: planned.id.clone(),
                        input: input.clone(),
                    });
                }
            }
        }
        // Queue order is plan order, whatever order they are added in.
        let base = self.jobs.len();
        let position: BTreeMap<JobId, usize> = fresh
            .iter()
            .enumerate()
            .map(|(i, p)| (p.id.clone(), base + i))
            .collect();
        // New jobs only depend on earlier ones or each other: add them so
        // that every dependency comes first (what is left over when nothing
        // more can be placed is on a cycle).
        let mut ordered: Vec<PlannedJob> = Vec::with_capacity(fresh.len());
        let mut pending = fresh;
        while !pending.is_empty() {
            let placed: BTreeSet<JobId> = ordered.iter().map(|p| p.id.clone()).collect();
            let (now, later): (Vec<_>, Vec<_>) = pending.into_iter().partition(|p| {
                p.deps
                    .iter()
                    .all(|d| self.jobs.contains_key(d) || placed.contains(d))
            });
            if now.is_empty() {
                return Err(PlanError::Cycle(later[0].id.clone()));
            }
            ordered.extend(now);
            pending = later;
        }
        let mut added = Vec::new();
        for planned in ordered {
            let id = planned.id.clone();
            for dep in &planned.deps {
                if let Some(d) = self.jobs.get_mut(dep) {
                    d.dependents.push(id.clone());
                }
            }
            let failed_dep = planned
                .deps
                .iter()
                .find(|d| {
                    matches!(
                        self.jobs.get(*d).map(|j| &j.state),
                        Some(JobState::Failed { .. } | JobState::Skipped { .. })
                    )
                })
                .cloned();
            self.jobs.insert(
                id.clone(),
                Job {
                    planned,
                    order: position[&id],
                    state: JobState::Blocked,
                    leases: 0,
                    failures: Vec::new(),
                    infra_requeues: 0,
                    dependents: Vec::new(),
                },
            );
            // The one place a job enters the open count; every change after
            // this goes through `set_state`.
            self.open += 1;
            if let Some(dep) = failed_dep {
                self.set_state(&id, JobState::Skipped { because: dep });
                self.effects.push(Effect::Job {
                    job: id.clone(),
                    attempt: Attempt(0),
                    event: JobEventKind::Skipped,
                    worker: None,
                    reason: Some("a dependency failed".into()),
                });
            } else if self.unblocked(&id) {
                self.make_ready(&id);
            }
            added.push(id);
        }
        Ok(added)
    }

    /// Rebuilds a run's state from its log (`ata resume`): every job with a
    /// recorded result is done again (its dependents ready), and attempt
    /// numbers go on after the last lease of the old coordinator, so a
    /// worker still running one can deliver it ([`Self::adopt`]). Call it
    /// before the first lease; returns how many jobs it marked done.
    pub fn restore(
        &mut self,
        results: &[(JobId, Attempt, WorkerId, JobOutput)],
        last_leases: &BTreeMap<JobId, u32>,
    ) -> usize {
        let mut restored = 0;
        for (id, attempt, worker, output) in results {
            let Some(job) = self.jobs.get_mut(id) else {
                continue;
            };
            if matches!(job.state, JobState::Done(_)) {
                continue;
            }
            job.leases = job.leases.max(attempt.0);
            self.set_state(
                id,
                JobState::Done(Done {
                    worker: worker.clone(),
                    attempt: *attempt,
                    output: output.clone(),
                }),
            );
            restored += 1;
        }
        for (id, leases) in last_leases {
            if let Some(job) = self.jobs.get_mut(id) {
                job.leases = job.leases.max(*leases);
            }
        }
        let unblocked: Vec<JobId> = self
            .jobs
            .keys()
            .filter(|id| self.unblocked(id))
            .cloned()
            .collect();
        for id in unblocked {
            self.make_ready(&id);
        }
        restored
    }

    /// A worker says it holds attempt `attempt` of a job that is ready
    /// again: after a coordinator restart (or a lost worker come back before
    /// anyone else took the job) the lease is its again, so its result
    /// counts and nothing runs twice. Only the latest lease can be adopted,
    /// and never an attempt whose failure is already recorded.
    pub fn adopt(
        &mut self,
        now: Millis,
        worker: &WorkerId,
        incarnation: Incarnation,
        id: &JobId,
        attempt: Attempt,
    ) -> bool {
        let Some(job) = self.jobs.get_mut(id) else {
            return false;
        };
        if job.state != JobState::Ready
            || attempt.0 == 0
            || job.leases != attempt.0
            || job.failures.iter().any(|(a, _)| *a == attempt)
        {
            return false;
        }
        self.grant(
            id,
            (worker, incarnation),
            attempt,
            now,
            Some("re-announced by the worker that holds it".into()),
        );
        true
    }

    /// Puts ready job `id` in the `Leased` state and records it.
    fn grant(
        &mut self,
        id: &JobId,
        (worker, incarnation): (&WorkerId, Incarnation),
        attempt: Attempt,
        now: Millis,
        reason: Option<String>,
    ) {
        if !self.jobs.contains_key(id) {
            return;
        }
        self.set_state(
            id,
            JobState::Leased(Leased {
                worker: worker.clone(),
                incarnation,
                attempt,
                since: now,
                last_heard: now,
                // An adopted lease was already running.
                started: reason.is_some(),
            }),
        );
        self.effects.push(Effect::Job {
            job: id.clone(),
            attempt,
            event: JobEventKind::Leased,
            worker: Some(worker.clone()),
            reason,
        });
    }

    /// The plan as it stands, in plan order.
    pub fn planned(&self) -> Vec<&PlannedJob> {
        let mut jobs: Vec<&Job> = self.jobs.values().collect();
        jobs.sort_by_key(|j| j.order);
        jobs.into_iter().map(|j| &j.planned).collect()
    }

    pub fn config(&self) -> &SchedulerConfig {
        &self.config
    }

    /// Takes the effects produced since the last call.
    pub fn drain_effects(&mut self) -> Vec<Effect> {
        std::mem::take(&mut self.effects)
    }

    /// True when no job can run any more.
    pub fn finished(&self) -> bool {
        self.open == 0
    }

    pub fn state(&self, job: &JobId) -> Option<&JobState> {
        self.jobs.get(job).map(|j| &j.state)
    }

    pub fn counts(&self) -> StateCounts {
        let mut counts = StateCounts::default();
        for job in self.jobs.values() {
            counts.add(&job.state);
        }
        counts
    }

    /// Workers known now, whether alive, and the jobs each holds.
    pub fn workers(&self) -> Vec<(WorkerId, Backend, bool, Vec<JobId>)> {
        self.workers
            .iter()
            .map(|(id, w)| {
                let jobs = self
                    .leased
                    .iter()
                    .filter(|job| {
                        matches!(self.jobs.get(*job).map(|j| &j.state), Some(JobState::Leased(l)) if &l.worker == id)
                    })
                    .cloned()
                    .collect();
                (id.clone(), w.backend, w.liveness == Liveness::Alive, jobs)
            })
            .collect()
    }

    /// Every failed attempt so far: (job, attempt, message).
    pub fn failures(&self) -> Vec<(JobId, Attempt, String)> {
        let mut out: Vec<_> = self
            .jobs
            .iter()
            .flat_map(|(id, j)| {
                j.failures
                    .iter()
                    .map(move |(a, m)| (id.clone(), *a, m.clone()))
            })
            .collect();
        out.sort_by(|a, b| (&a.0, a.1).cmp(&(&b.0, b.1)));
        out
    }

    /// The indexes agree with the job states (tests call this after every
    /// step).
    #[cfg(test)]
    pub fn assert_consistent(&self) {
        let open = self.jobs.values().filter(|j| j.state.is_open()).count();
        assert_eq!(open, self.open, "open count");
        let leased: BTreeSet<JobId> = self
            .jobs
            .iter()
            .filter(|(_, j)| matches!(j.state, JobState::Leased(_)))
            .map(|(id, _)| id.clone())
            .collect();
        assert_eq!(leased, self.leased, "leased index");
        let ready: BTreeSet<JobId> = self
            .jobs
            .iter()
            .filter(|(_, j)| j.state == JobState::Ready)
            .map(|(id, _)| id.clone())
            .collect();
        let indexed: BTreeSet<JobId> = self.ready.iter().map(|(_, id)| id.clone()).collect();
        assert_eq!(ready, indexed, "ready index");
    }

    /// Outputs of the finished jobs, by job.
    pub fn outputs(&self) -> BTreeMap<JobId, JobOutput> {
        self.jobs
            .iter()
            .filter_map(|(id, j)| match &j.state {
                JobState::Done(d) => Some((id.clone(), d.output.clone())),
                _ => None,
            })
            .collect()
    }

    /// Jobs failed for good, with their reasons, sorted.
    pub fn failed_jobs(&self) -> Vec<(JobId, String)> {
        self.jobs
            .iter()
            .filter_map(|(id, j)| match &j.state {
                JobState::Failed { reason } => Some((id.clone(), reason.clone())),
                _ => None,
            })
            .collect()
    }

    /// A worker asks for work (or re-announces what it holds). An id held
    /// by another live process is refused; one whose process was lost is
    /// taken over, and the lost process's leases are re-queued.
    pub fn hello(&mut self, now: Millis, hello: &Hello) -> LeaseReply {
        let mut event = None;
        match self.workers.get(&hello.worker) {
            None => event = Some(WorkerEventKind::Joined),
            Some(w) if w.incarnation == hello.incarnation => {
                if matches!(w.liveness, Liveness::Lost { .. }) {
                    event = Some(WorkerEventKind::Returned);
                }
            }
            Some(w) if w.liveness == Liveness::Alive => {
                let reason = format!(
                    "worker id {} is taken by a live process (host {}, pid {}, incarnation {}); this one (host {}, pid {}, incarnation {}) needs its own --id",
                    hello.worker,
                    w.host,
                    w.pid,
                    w.incarnation,
                    hello.host,
                    hello.pid,
                    hello.incarnation
                );
                self.effects.push(Effect::Worker {
                    worker: hello.worker.clone(),
                    event: WorkerEventKind::Refused,
                    host: Some(hello.host.clone()),
                    backend: Some(hello.backend),
                    device: hello.device.clone(),
                    reason: Some(reason.clone()),
                });
                return LeaseReply::Refused { reason };
            }
            Some(w) => {
                // The id's old process is lost: this one replaces it, and
                // what the old one held will never be reported by this one.
                let reason = format!(
                    "worker {} came back as another process (pid {} -> {})",
                    hello.worker, w.pid, hello.pid
                );
                let old = w.incarnation;
                for id in self.leases_of(&hello.worker, old) {
                    self.requeue_infra(&id, reason.clone());
                }
                event = Some(WorkerEventKind::Joined);
            }
        }
        if let Some(event) = event {
            self.effects.push(Effect::Worker {
                worker: hello.worker.clone(),
                event,
                host: Some(hello.host.clone()),
                backend: Some(hello.backend),
                device: hello.device.clone(),
                reason: None,
            });
        }
        self.workers.insert(
            hello.worker.clone(),
            Worker {
                incarnation: hello.incarnation,
                backend: hello.backend,
                device: hello.device.clone(),
                host: hello.host.clone(),
                pid: hello.pid,
                liveness: Liveness::Alive,
            },
        );
        // Reconcile: a lease this worker does not say it holds was lost on
        // the way (a reply that never arrived); a held one it still has is
        // alive again.
        let held: BTreeSet<(&JobId, Attempt)> =
            hello.holding.iter().map(|h| (&h.job, h.attempt)).collect();
        let mut lost = Vec::new();
        for id in &self.leased {
            let Some(job) = self.jobs.get_mut(id) else {
                continue;
            };
            if let JobState::Leased(lease) = &mut job.state
                && lease.worker == hello.worker
                && lease.incarnation == hello.incarnation
            {
                if held.contains(&(id, lease.attempt)) {
                    lease.last_heard = now;
                } else {
                    lost.push(id.clone());
                }
            }
        }
        for id in lost {
            self.requeue_infra(&id, "the worker no longer holds the lease".into());
        }
        for h in &hello.holding {
            self.adopt(now, &hello.worker, hello.incarnation, &h.job, h.attempt);
        }

        if self.finished() {
            return LeaseReply::Done;
        }
        if hello.free_slots == 0 {
            return LeaseReply::Wait {
                retry_ms: self.config.heartbeat_ms,
            };
        }
        match self.pick(hello) {
            Some(id) => self.lease(now, &id, (&hello.worker, hello.incarnation)),
            None => LeaseReply::Wait {
                retry_ms: self.config.heartbeat_ms,
            },
        }
    }

    /// The best ready job for this worker: one it can run, preferring the
    /// one with most inputs already in its cache, then plan order.
    fn pick(&self, hello: &Hello) -> Option<JobId> {
        let mut best: Option<(usize, usize, &JobId)> = None;
        for (order, id) in &self.ready {
            let Some(job) = self.jobs.get(id) else {
                continue;
            };
            let needs = job.planned.needs;
            if needs.slots > hello.free_slots || needs.backend.is_some_and(|b| b != hello.backend) {
                continue;
            }
            let cached = self
                .resolved_inputs(job)
                .iter()
                .filter(|h| hello.cached.contains(h))
                .count();
            let better = match best {
                None => true,
                Some((best_cached, _, _)) => cached > best_cached,
            };
            if better {
                best = Some((cached, *order, id));
            }
        }
        best.map(|(_, _, id)| id.clone())
    }

    /// An input's content address: its own, or its producer's output once
    /// the producer is done.
    fn resolve(&self, input: &ArtifactRef) -> Option<ArtifactHash> {
        match input.producer() {
            None => input.hash().cloned(),
            Some(dep) => match self.jobs.get(dep).map(|d| &d.state) {
                Some(JobState::Done(done)) => input.resolve(&done.output),
                _ => None,
            },
        }
    }

    fn resolved_inputs(&self, job: &Job) -> Vec<ArtifactHash> {
        job.planned
            .spec
            .inputs()
            .into_iter()
            .filter_map(|input| self.resolve(input))
            .collect()
    }

    fn lease(&mut self, now: Millis, id: &JobId, worker: (&WorkerId, Incarnation)) -> LeaseReply {
        // Each input's content address, from its producer's output.
        let resolved: Vec<Option<ArtifactHash>> = match self.jobs.get(id) {
            Some(job) => job
                .planned
                .spec
                .inputs()
                .into_iter()
                .map(|input| self.resolve(input))
                .collect(),
            None => Vec::new(),
        };
        let Some(job) = self.jobs.get_mut(id) else {
            return LeaseReply::Wait {
                retry_ms: self.config.heartbeat_ms,
            };
        };
        let mut spec = job.planned.spec.clone();
        for (input, hash) in spec.inputs_mut().into_iter().zip(resolved) {
            if let Some(dep) = input.producer().cloned() {
                match hash {
                    Some(hash) => *input = ArtifactRef::Hash(hash),
                    // The dependency is done but made no such artifact: a
                    // plan error that `new` cannot see; fail the job clearly.
                    None => {
                        let reason = format!("input {dep} produced no artifact");
                        let attempt = Attempt(job.leases);
                        self.set_state(
                            id,
                            JobState::Failed {
                                reason: reason.clone(),
                            },
                        );
                        self.effects.push(Effect::Job {
                            job: id.clone(),
                            attempt,
                            event: JobEventKind::Failed,
                            worker: None,
                            reason: Some(reason),
                        });
                        let id = id.clone();
                        self.skip_dependents(&id);
                        return LeaseReply::Wait {
                            retry_ms: self.config.heartbeat_ms,
                        };
                    }
                }
            }
        }
        job.leases += 1;
        let attempt = Attempt(job.leases);
        self.grant(id, worker, attempt, now, None);
        LeaseReply::Job(Box::new(Lease {
            job: id.clone(),
            attempt,
            spec,
            heartbeat_ms: self.config.heartbeat_ms,
        }))
    }

    /// Progress of a job: the lease is alive (if this process holds it).
    pub fn progress(
        &mut self,
        now: Millis,
        (worker, incarnation): (&WorkerId, Incarnation),
        job: &JobId,
        attempt: Attempt,
    ) {
        let Some(entry) = self.jobs.get_mut(job) else {
            return;
        };
        if let JobState::Leased(lease) = &mut entry.state
            && &lease.worker == worker
            && lease.incarnation == incarnation
            && lease.attempt == attempt
        {
            lease.last_heard = now;
            if !lease.started {
                lease.started = true;
                self.effects.push(Effect::Job {
                    job: job.clone(),
                    attempt,
                    event: JobEventKind::Started,
                    worker: Some(worker.clone()),
                    reason: None,
                });
            }
        }
    }

    /// Whether a report should be recorded; changes nothing.
    pub fn classify_report(&self, job: &JobId, attempt: Attempt) -> ReportDecision {
        match self.jobs.get(job).map(|j| &j.state) {
            None => ReportDecision::Unknown,
            Some(JobState::Leased(lease)) if lease.attempt == attempt => ReportDecision::Record,
            Some(JobState::Done(_)) => ReportDecision::Duplicate,
            Some(_) => ReportDecision::Stale,
        }
    }

    /// Applies a report that [`Self::classify_report`] said to record and
    /// that is now in the run log.
    pub fn apply_report(&mut self, job: &JobId, attempt: Attempt, outcome: Outcome) {
        if self.classify_report(job, attempt) != ReportDecision::Record {
            return;
        }
        let Some(entry) = self.jobs.get_mut(job) else {
            return;
        };
        let worker = match &entry.state {
            JobState::Leased(l) => l.worker.clone(),
            _ => return,
        };
        match outcome {
            Outcome::Finished(output) => {
                let dependents = entry.dependents.clone();
                self.set_state(
                    job,
                    JobState::Done(Done {
                        worker: worker.clone(),
                        attempt,
                        output,
                    }),
                );
                self.effects.push(Effect::Job {
                    job: job.clone(),
                    attempt,
                    event: JobEventKind::Finished,
                    worker: Some(worker),
                    reason: None,
                });
                for dependent in dependents {
                    if self.unblocked(&dependent) {
                        self.make_ready(&dependent);
                    }
                }
            }
            Outcome::Failed(failure) => self.failed(job, attempt, worker, failure),
        }
    }

    fn failed(&mut self, id: &JobId, attempt: Attempt, worker: WorkerId, failure: JobFailure) {
        self.effects.push(Effect::Job {
            job: id.clone(),
            attempt,
            event: JobEventKind::Failed,
            worker: Some(worker),
            reason: Some(failure.message.clone()),
        });
        if failure.kind == FailureKind::Infrastructure {
            self.requeue_infra(id, failure.message);
            return;
        }
        let max = self.config.max_attempts;
        let Some(job) = self.jobs.get_mut(id) else {
            return;
        };
        job.failures.push((attempt, failure.message.clone()));
        if failure.retryable && (job.failures.len() as u32) < max {
            let reason = format!(
                "failed attempt {} of at most {max}: {}",
                job.failures.len(),
                failure.message
            );
            self.enqueue(id, attempt, JobEventKind::Requeued, Some(reason));
        } else {
            let reasons: Vec<String> = job
                .failures
                .iter()
                .map(|(a, m)| format!("attempt {a}: {m}"))
                .collect();
            self.set_state(
                id,
                JobState::Failed {
                    reason: reasons.join("; "),
                },
            );
            self.skip_dependents(id);
        }
    }

    /// A worker process's liveliness token vanished. Its leases wait out
    /// the grace period (see [`SchedulerConfig::grace_ms`]). The token of a
    /// process that no longer holds the id changes nothing.
    pub fn worker_lost(&mut self, now: Millis, (worker, incarnation): (&WorkerId, Incarnation)) {
        if let Some(w) = self.workers.get_mut(worker)
            && w.incarnation == incarnation
            && w.liveness == Liveness::Alive
        {
            w.liveness = Liveness::Lost { since: now };
            self.effects.push(Effect::Worker {
                worker: worker.clone(),
                event: WorkerEventKind::Lost,
                host: Some(w.host.clone()),
                backend: Some(w.backend),
                device: w.device.clone(),
                reason: None,
            });
        }
    }

    /// The clock moved: expire leases of workers lost for longer than the
    /// grace period, and leases without progress.
    pub fn tick(&mut self, now: Millis) {
        let grace = self.config.grace_ms;
        let expired: Vec<WorkerId> = self
            .workers
            .iter()
            .filter(|(_, w)| matches!(w.liveness, Liveness::Lost { since } if now.since(since) >= grace))
            .map(|(id, _)| id.clone())
            .collect();
        for worker in expired {
            let Some(w) = self.workers.remove(&worker) else {
                continue;
            };
            for job in self.leases_of(&worker, w.incarnation) {
                self.requeue_infra(&job, format!("worker {worker} was lost"));
            }
        }
        let timeout = self.config.progress_timeout_ms;
        let silent: Vec<JobId> = self
            .leased
            .iter()
            .filter(|id| matches!(self.jobs.get(*id).map(|j| &j.state), Some(JobState::Leased(l)) if now.since(l.last_heard) >= timeout))
            .cloned()
            .collect();
        for job in silent {
            self.requeue_infra(&job, format!("no progress for {} s", timeout / 1000));
        }
    }

    /// The jobs leased to one process of `worker`.
    fn leases_of(&self, worker: &WorkerId, incarnation: Incarnation) -> Vec<JobId> {
        self.leased
            .iter()
            .filter(|id| {
                matches!(self.jobs.get(*id).map(|j| &j.state),
                    Some(JobState::Leased(l)) if &l.worker == worker && l.incarnation == incarnation)
            })
            .cloned()
            .collect()
    }

    fn requeue_infra(&mut self, id: &JobId, reason: String) {
        let max = self.config.max_infra_requeues;
        let Some(job) = self.jobs.get_mut(id) else {
            return;
        };
        let attempt = match &job.state {
            JobState::Leased(l) => l.attempt,
            _ => return,
        };
        job.infra_requeues += 1;
        if job.infra_requeues > max {
            self.set_state(
                id,
                JobState::Failed {
                    reason: format!("given up after {max} infrastructure failures, last: {reason}"),
                },
            );
            self.effects.push(Effect::Job {
                job: id.clone(),
                attempt,
                event: JobEventKind::Failed,
                worker: None,
                reason: Some(reason),
            });
            self.skip_dependents(id);
            return;
        }
        self.enqueue(id, attempt, JobEventKind::Requeued, Some(reason));
    }

    /// The one way a job changes state once planned: keeps the ready and
    /// leased indexes and the open count true to the states.
    fn set_state(&mut self, id: &JobId, new: JobState) {
        let Some(job) = self.jobs.get_mut(id) else {
            return;
        };
        match &job.state {
            JobState::Ready => {
                self.ready.remove(&(job.order, id.clone()));
            }
            JobState::Leased(_) => {
                self.leased.remove(id);
            }
            _ => {}
        }
        match &new {
            JobState::Ready => {
                self.ready.insert((job.order, id.clone()));
            }
            JobState::Leased(_) => {
                self.leased.insert(id.clone());
            }
            _ => {}
        }
        match (job.state.is_open(), new.is_open()) {
            (true, false) => self.open -= 1,
            (false, true) => self.open += 1,
            _ => {}
        }
        job.state = new;
    }

    /// Blocked, and every dependency done: it can be made ready.
    fn unblocked(&self, id: &JobId) -> bool {
        self.jobs.get(id).is_some_and(|j| {
            j.state == JobState::Blocked
                && j.planned
                    .deps
                    .iter()
                    .all(|d| matches!(self.jobs.get(d).map(|x| &x.state), Some(JobState::Done(_))))
        })
    }

    fn make_ready(&mut self, id: &JobId) {
        self.enqueue(id, Attempt(0), JobEventKind::Ready, None);
    }

    /// Puts a job in the ready queue and records why (`Ready` the first
    /// time, `Requeued` after a failed or lost attempt).
    fn enqueue(
        &mut self,
        id: &JobId,
        attempt: Attempt,
        event: JobEventKind,
        reason: Option<String>,
    ) {
        if self.jobs.contains_key(id) {
            self.set_state(id, JobState::Ready);
            self.effects.push(Effect::Job {
                job: id.clone(),
                attempt,
                event,
                worker: None,
                reason,
            });
        }
    }

    fn skip_dependents(&mut self, failed: &JobId) {
        let mut stack = vec![failed.clone()];
        while let Some(id) = stack.pop() {
            let dependents = self
                .jobs
                .get(&id)
                .map(|j| j.dependents.clone())
                .unwrap_or_default();
            for dependent in dependents {
                if self.jobs.get(&dependent).is_some_and(|j| j.state.is_open()) {
                    self.set_state(
                        &dependent,
                        JobState::Skipped {
                            because: failed.clone(),
                        },
                    );
                    self.effects.push(Effect::Job {
                        job: dependent.clone(),
                        attempt: Attempt(0),
                        event: JobEventKind::Skipped,
                        worker: None,
                        reason: Some(format!("{failed} failed")),
                    });
                    stack.push(dependent);
                }
            }
        }
    }
}
