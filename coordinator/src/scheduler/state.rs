//! The scheduler's state: its types (planned jobs, job states, workers,
//! effects, counts) and what can be read of it. What changes it lives by
//! idea beside it: its inputs as one event type (`events.rs`), the job
//! graph and its one state transition (`graph.rs`), leases and reports
//! (`leases.rs`), worker liveness (`liveness.rs`).

mod events;
mod graph;
mod leases;
mod liveness;
mod work;

pub use events::SchedulerEvent;

use std::collections::{BTreeMap, BTreeSet};

use ata_common::ids::{ArtifactHash, Attempt, Incarnation, JobId, WorkerId};
use ata_common::protocol::coordinator_to_worker::Lease;
use ata_common::protocol::{
    ArtifactRef, Backend, FailureKind, Hello, JobFailure, JobOutput, JobSpec, LeaseReply, Outcome,
};
use ata_common::runlog::{JobEvent, JobEventKind, JobPlanned, WorkerEvent, WorkerEventKind};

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

/// A job as the plan makes it: the run log's record of it (id, kind, spec,
/// and the dependencies read off the spec's inputs, so the two cannot
/// disagree) with what it needs of the worker that runs it, which the log
/// does not keep.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedJob {
    plan: JobPlanned,
    pub needs: Needs,
}

impl PlannedJob {
    pub fn new(id: JobId, spec: JobSpec, needs: Needs) -> Self {
        Self {
            plan: JobPlanned::new(id, spec),
            needs,
        }
    }

    pub fn id(&self) -> &JobId {
        &self.plan.job
    }

    pub fn spec(&self) -> &JobSpec {
        &self.plan.spec
    }

    /// The jobs whose outputs it reads, in the order its spec names them.
    pub fn deps(&self) -> &[JobId] {
        &self.plan.deps
    }

    /// The job as the run log records its plan.
    pub fn logged(&self) -> &JobPlanned {
        &self.plan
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
    /// The tail rule of [`Scheduler`]'s leasing (longest chain first once
    /// the work left is within twice it per slot); off, depth first to
    /// the end: `ata bench schedule`'s reference.
    pub tail_rule: bool,
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        Self {
            max_attempts: 3,
            max_infra_requeues: 10,
            grace_ms: 3000,
            heartbeat_ms: 1000,
            progress_timeout_ms: 30_000,
            tail_rule: true,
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
    /// Its longest path from a job without dependencies (those are 0):
    /// deeper jobs are leased first, so chains under way are finished.
    depth: usize,
    /// Its estimated work (`work.rs`), about milliseconds of one core.
    work: u64,
    /// Its work and the longest chain of work after it in the plan as it
    /// stands: the least time from its start to the end of the run.
    chain: u64,
    state: JobState,
    /// Leases given so far (the next lease is attempt `leases + 1`).
    leases: u32,
    /// Failures by the job's own fault, with their messages.
    failures: Vec<(Attempt, String)>,
    infra_requeues: u32,
    dependents: Vec<JobId>,
    /// While ready: the inputs it reads, as indexed in `ready_readers`.
    ready_inputs: Vec<ArtifactHash>,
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
    arithmetic: Option<String>,
    host: String,
    pid: u32,
    /// The most slots it has said it has (free and running).
    slots: u32,
    liveness: Liveness,
}

/// What the run log should record, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    /// A job's event as the run log records it (its `log` is filled in
    /// when written: the scheduler knows no paths).
    Job(JobEvent),
    /// A worker's event as the run log records it.
    Worker(WorkerEvent),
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

/// A ready job's place in the longest-first index.
type ReadyLong = (
    std::cmp::Reverse<u64>,
    std::cmp::Reverse<usize>,
    usize,
    JobId,
);

/// The scheduler's whole state.
#[derive(Debug)]
pub struct Scheduler {
    config: SchedulerConfig,
    jobs: BTreeMap<JobId, Job>,
    /// Ready jobs by plan order.
    ready: BTreeSet<(usize, JobId)>,
    /// The same, deepest first, then by plan order: what leasing prefers.
    ready_deep: BTreeSet<(std::cmp::Reverse<usize>, usize, JobId)>,
    /// The same, longest chain first, then deepest, then by plan order:
    /// what the tail rule prefers.
    ready_long: BTreeSet<ReadyLong>,
    /// Ready jobs by each input they read, in plan order.
    ready_readers: BTreeMap<ArtifactHash, BTreeSet<(usize, JobId)>>,
    /// Ready jobs that read nothing, in plan order.
    ready_bare: BTreeSet<(usize, JobId)>,
    /// [`Self::work_left`], kept as states change.
    work_left: u64,
    /// Jobs in the `Leased` state, so that per-worker checks do not walk
    /// every job.
    leased: BTreeSet<JobId>,
    /// Jobs not yet done, failed or skipped.
    open: usize,
    workers: BTreeMap<WorkerId, Worker>,
    effects: Vec<Effect>,
    /// Stopping: nothing more is leased; what is leased may still deliver.
    stopping: bool,
    /// The class of CPU arithmetic the run's results are computed in: the
    /// first worker's that says one, or the logged run's on a resume. A
    /// worker of another class is refused, so no run mixes artifacts whose
    /// bytes two classes would make differently.
    arithmetic: Option<String>,
    /// Workers refused for their arithmetic and logged so (at most
    /// [`MAX_REFUSED_LOGGED`]; the rest are answered, not logged).
    refused: BTreeSet<WorkerId>,
}

/// How many workers refused for their arithmetic the run log names.
const MAX_REFUSED_LOGGED: usize = 100;

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("job {0} is planned twice")]
    Duplicate(JobId),
    #[error("job {job} depends on {dep}, which is not in the plan")]
    MissingDep { job: JobId, dep: JobId },
    #[error("the plan has a dependency cycle through {0}")]
    Cycle(JobId),
}

impl Scheduler {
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
    /// Whether a stop was asked for ([`SchedulerEvent::Stop`]) and no job
    /// is leased any more: nothing would be lost by stopping now.
    pub fn drained(&self) -> bool {
        self.stopping && self.leased.is_empty()
    }

    pub fn finished(&self) -> bool {
        self.open == 0
    }

    pub fn state(&self, job: &JobId) -> Option<&JobState> {
        self.jobs.get(job).map(|j| &j.state)
    }

    /// The job as planned.
    pub fn job(&self, job: &JobId) -> Option<&PlannedJob> {
        self.jobs.get(job).map(|j| &j.planned)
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
        let deep: BTreeSet<JobId> = self
            .ready_deep
            .iter()
            .map(|(_, _, id)| id.clone())
            .collect();
        assert_eq!(ready, deep, "deepest-first ready index");
        let long: BTreeSet<ReadyLong> = ready.iter().map(|id| self.jobs[id].long_key(id)).collect();
        assert_eq!(long, self.ready_long, "longest-first ready index");
        let mut readers: BTreeMap<ArtifactHash, BTreeSet<(usize, JobId)>> = BTreeMap::new();
        for id in &ready {
            let job = &self.jobs[id];
            assert_eq!(
                job.ready_inputs,
                self.resolved_inputs(job),
                "{id}'s indexed inputs"
            );
            for hash in &job.ready_inputs {
                readers
                    .entry(hash.clone())
                    .or_default()
                    .insert((job.order, id.clone()));
            }
        }
        assert_eq!(readers, self.ready_readers, "ready jobs by input");
        let bare: BTreeSet<(usize, JobId)> = ready
            .iter()
            .filter(|id| self.jobs[*id].ready_inputs.is_empty())
            .map(|id| (self.jobs[id].order, id.clone()))
            .collect();
        assert_eq!(bare, self.ready_bare, "ready jobs that read nothing");
        let work: u64 = self.jobs.values().map(|j| j.work_left()).sum();
        assert_eq!(work, self.work_left, "work left");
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
}
