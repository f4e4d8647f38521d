//! Replies of the coordinator.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::jobs::{Backend, JobSpec};
use crate::ids::{ArtifactHash, Attempt, JobId, RunId, WorkerId};

/// Answer to a [`super::Hello`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LeaseReply {
    /// Run this job (every input resolved to a hash).
    Job(Box<Lease>),
    /// Nothing for this worker now; ask again after `retry_ms`.
    Wait { retry_ms: u64 },
    /// The run is over: exit.
    Done,
    /// This worker may not take part (its reason says why).
    Refused { reason: String },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lease {
    pub job: JobId,
    pub attempt: Attempt,
    pub spec: JobSpec,
    /// Publish progress at least this often; a lease without progress for
    /// a few of these periods is taken back.
    pub heartbeat_ms: u64,
}

/// Answer to a [`super::Report`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReportAck {
    /// Written to the run log.
    Recorded,
    /// A result of this (job, attempt) was already recorded.
    Duplicate,
    /// The lease was taken back (this attempt is no longer the job's); the
    /// result is ignored.
    Stale,
    /// Not accepted; `reason` says why (e.g. an artifact never uploaded).
    Rejected { reason: String },
}

/// Answer to a [`super::Upload`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UploadAck {
    /// The chunk is held; send the next.
    Chunk,
    /// The artifact is whole, hash-checked and in the store.
    Stored,
    /// The bytes do not hash to the announced address: nothing was stored.
    Mismatch { got: ArtifactHash },
    /// The chunk does not fit the upload (index out of order or sizes).
    Rejected { reason: String },
}

/// Answer to a [`super::Fetch`]; a chunk carries its bytes as tail.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FetchReply {
    Chunk {
        index: u32,
        count: u32,
        total_len: u64,
    },
    Missing,
}

/// Answer to `ata status`: the run as the coordinator sees it now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    pub run: RunId,
    pub experiment: String,
    /// Jobs by state name (`blocked`, `ready`, `leased`, `done`, `failed`).
    pub jobs: BTreeMap<String, u32>,
    /// Finished jobs this coordinator runs again because an artifact they
    /// made was missing from its store or damaged there (0 from a
    /// coordinator that does not say).
    #[serde(default)]
    pub remade: u32,
    pub workers: Vec<WorkerStatus>,
    pub failures: Vec<FailureStatus>,
    pub elapsed_s: f64,
    /// Estimated seconds left, once some jobs have finished.
    pub eta_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerStatus {
    pub worker: WorkerId,
    pub backend: Backend,
    pub jobs: Vec<JobId>,
    pub alive: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureStatus {
    pub job: JobId,
    pub attempt: Attempt,
    pub message: String,
    /// Where the attempt's log is, in the run directory.
    pub log: String,
}
