//! Queries and publications of a worker.

use serde::{Deserialize, Serialize};

use super::jobs::{Backend, CurvePoint, Outcome};
use crate::ids::{ArtifactHash, Attempt, Incarnation, JobId, WorkerId};

/// A lease request: who the worker is and what it can take.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    pub worker: WorkerId,
    /// This process of the worker: a coordinator that knows `worker` alive
    /// as another process refuses this one.
    pub incarnation: Incarnation,
    pub host: String,
    /// Cores of the worker's machine (0 from a worker that does not say).
    #[serde(default)]
    pub cores: u32,
    pub pid: u32,
    pub backend: Backend,
    /// The device the backend opened, as the worker names it (for wgpu the
    /// adapter and what its kernels compile for); absent from a worker that
    /// does not say.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// The class of arithmetic its CPU kernels compute in (`x86-64-v3`:
    /// AVX2 with FMA, or AVX-512, which give the same bits; `x86-64-v2`:
    /// SSE4.2 without FMA). Two classes do not give the same bytes, so a
    /// run keeps to the class of its first worker. Absent for a GPU
    /// backend and from a worker that does not say.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arithmetic: Option<String>,
    /// Slots free now; a request with 0 only re-announces `holding`.
    pub free_slots: u32,
    /// Artifacts in the worker's cache, so jobs go where their inputs are.
    pub cached: Vec<ArtifactHash>,
    /// Leases the worker holds until their reports are acknowledged: after
    /// a coordinator or router restart, they tell the coordinator that the
    /// jobs live on.
    pub holding: Vec<Held>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Held {
    pub job: JobId,
    pub attempt: Attempt,
    /// The job has run and its slot is free; its upload and report are on
    /// their way. The coordinator holds such a hello until the report is
    /// in when the report would make ready a job that should go first (the
    /// next job of the same chain). Absent from a worker that does not say.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub ran: bool,
}

/// Progress of a running job; also its heartbeat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub worker: WorkerId,
    pub incarnation: Incarnation,
    pub job: JobId,
    pub attempt: Attempt,
    /// Fraction done in [0, 1], when the job knows.
    pub fraction: Option<f64>,
    /// A finished training epoch, streamed as it happens.
    pub curve: Option<CurvePoint>,
}

/// The end of an attempt, delivered until acknowledged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub worker: WorkerId,
    pub incarnation: Incarnation,
    pub job: JobId,
    pub attempt: Attempt,
    pub outcome: Outcome,
    pub elapsed_ms: u64,
    /// The job's own log lines (the coordinator keeps them per job).
    pub log: String,
    /// CPU time the worker's process has used since its first lease began,
    /// when its platform tells: the run's core utilisation sums these.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub process_cpu_ms: Option<u64>,
}

/// One chunk of an artifact upload; the bytes are the message's tail.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Upload {
    pub worker: WorkerId,
    pub hash: ArtifactHash,
    pub index: u32,
    pub count: u32,
    pub total_len: u64,
}

/// Request for one chunk of an artifact.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fetch {
    pub hash: ArtifactHash,
    pub index: u32,
}

/// `ata status` asking a coordinator.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct StatusQuery {}
