//! The run log's topics and records: what the coordinator writes into its
//! MCAP segments and what replay, resume and reports read back.
//!
//! Log times are wall-clock nanoseconds since the Unix epoch, so the
//! segments of a resumed run merge by time.

use serde::{Deserialize, Serialize};

use crate::ids::{Attempt, JobId, WorkerId};
use crate::mcap_io::Topic;
use crate::protocol::jobs::JobOutput;

pub const MANIFEST: Topic = Topic {
    name: "/run/manifest",
    schema_name: "ata.RunManifest",
    schema: include_str!("schemas/RunManifest.json"),
};
pub const PLAN: Topic = Topic {
    name: "/job/plan",
    schema_name: "ata.JobPlanned",
    schema: include_str!("schemas/JobPlanned.json"),
};
pub const JOB_EVENT: Topic = Topic {
    name: "/job/event",
    schema_name: "ata.JobEvent",
    schema: include_str!("schemas/JobEvent.json"),
};
pub const JOB_RESULT: Topic = Topic {
    name: "/job/result",
    schema_name: "ata.JobResult",
    schema: include_str!("schemas/JobResult.json"),
};
pub const CURVE: Topic = Topic {
    name: "/train/curve",
    schema_name: "ata.CurvePoint",
    schema: include_str!("schemas/CurvePoint.json"),
};
/// Recorded evaluation rollouts, for Foxglove's 3D panel.
pub const ROLLOUT_SCENE: Topic = Topic {
    name: "/rollout/scene",
    schema_name: "foxglove.SceneUpdate",
    schema: include_str!("schemas/SceneUpdate.json"),
};
/// A segment's core utilisation, written as it finishes.
pub const CORE_USAGE: Topic = Topic {
    name: "/run/usage",
    schema_name: "ata.CoreUsage",
    schema: include_str!("schemas/CoreUsage.json"),
};
pub const WORKER_EVENT: Topic = Topic {
    name: "/worker/event",
    schema_name: "ata.WorkerEvent",
    schema: include_str!("schemas/WorkerEvent.json"),
};

/// Every topic of the run log, in the order a live view advertises them.
pub const TOPICS: [Topic; 8] = [
    MANIFEST,
    PLAN,
    JOB_EVENT,
    JOB_RESULT,
    CURVE,
    ROLLOUT_SCENE,
    CORE_USAGE,
    WORKER_EVENT,
];

/// The catalogue topic called `name`.
pub fn topic(name: &str) -> Option<&'static Topic> {
    TOPICS.iter().find(|t| t.name == name)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    pub run: String,
    pub segment: u32,
    pub experiment: String,
    pub experiment_toml: String,
    pub seed: u64,
    pub ata_version: String,
    pub protocol: u32,
    pub git_revision: Option<String>,
    pub host: String,
    pub started_unix_ms: u64,
    pub jobs: u32,
    /// Endpoints the coordinator listened on beyond this machine without
    /// TLS and a login (`--insecure`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub insecure_listen: Vec<String>,
    /// Finished jobs taken from an earlier run instead of being run again
    /// (`ata run --reuse`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reused: Option<Reused>,
    /// Finished jobs this segment runs again because an unfinished job
    /// reads artifacts the store no longer holds (a run carried on with
    /// its log alone): their results in this segment re-make what an
    /// earlier segment recorded. Readers keep one result per job.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub remade: Vec<crate::ids::JobId>,
}

/// Where a run's reused results came from (`ata run --reuse`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Reused {
    /// The earlier run's id.
    pub run: String,
    /// How many of its results this run took.
    pub jobs: u32,
}

/// A job as planned (`/job/plan`). Its dependencies are the jobs whose
/// outputs its spec reads and its kind is the spec's: both are derived by
/// [`JobPlanned::new`] and written out for readers of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobPlanned {
    pub job: JobId,
    pub kind: String,
    pub deps: Vec<JobId>,
    pub spec: crate::protocol::JobSpec,
}

impl JobPlanned {
    /// The record of `spec` planned as `job`: its dependencies in the
    /// order the spec names their outputs, each once.
    pub fn new(job: JobId, spec: crate::protocol::JobSpec) -> Self {
        let mut deps: Vec<JobId> = Vec::new();
        for input in spec.inputs() {
            if let Some(producer) = input.producer()
                && !deps.contains(producer)
            {
                deps.push(producer.clone());
            }
        }
        Self {
            job,
            kind: spec.kind().to_owned(),
            deps,
            spec,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobEventKind {
    /// All dependencies done: the job can be leased.
    Ready,
    Leased,
    /// The worker's first progress message arrived.
    Started,
    Finished,
    /// An attempt failed (the job may be retried: see `Requeued`).
    Failed,
    /// Back in the queue after a failure or a lost worker.
    Requeued,
    /// Never run: a dependency failed for good.
    Skipped,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobEvent {
    pub job: JobId,
    pub attempt: Attempt,
    pub event: JobEventKind,
    pub worker: Option<WorkerId>,
    pub reason: Option<String>,
    pub log: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    pub job: JobId,
    pub attempt: Attempt,
    pub worker: WorkerId,
    pub elapsed_ms: u64,
    pub output: JobOutput,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurveRecord {
    pub job: JobId,
    pub attempt: Attempt,
    pub worker: WorkerId,
    pub epoch: u32,
    pub loss: f64,
    pub success: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorkerEventKind {
    Joined,
    /// Its liveliness token vanished.
    Lost,
    /// Back within the grace period, holding its jobs.
    Returned,
    Refused,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerEvent {
    pub worker: WorkerId,
    pub event: WorkerEventKind,
    pub host: Option<String>,
    pub backend: Option<crate::protocol::Backend>,
    /// The device the worker's backend opened (the adapter for wgpu).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// The class of arithmetic its CPU kernels compute in, as its hello
    /// said ([`crate::protocol::Hello::arithmetic`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arithmetic: Option<String>,
    pub reason: Option<String>,
}
