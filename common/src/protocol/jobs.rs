//! Job kinds as they cross the bus: what a worker is asked to run and what
//! it answers. Workers know job kinds, never experiments.

use serde::{Deserialize, Serialize};

use crate::ids::{ArtifactHash, JobId, TaskId};

/// Compute backend of a worker, and what a job may require.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[derive(clap::ValueEnum)]
pub enum Backend {
    /// burn's flex backend on the CPU.
    Cpu,
    /// burn's wgpu backend (Vulkan, Metal or DX12; WGSL shaders).
    Wgpu,
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Cpu => "cpu",
            Self::Wgpu => "wgpu",
        })
    }
}

/// An artifact a job reads: the output of another job of the graph (the
/// coordinator's plan) or, once that job is done, its content address (what
/// a worker receives).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArtifactRef {
    Output(JobId),
    Hash(ArtifactHash),
}

impl ArtifactRef {
    /// The content address, if resolved.
    pub fn hash(&self) -> Option<&ArtifactHash> {
        match self {
            Self::Hash(h) => Some(h),
            Self::Output(_) => None,
        }
    }
}

/// Model sizes the worker knows (`ModelConfig::named` on the worker side).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelSize {
    Small,
    Paper,
}

/// A job as a worker runs it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobSpec {
    /// Successful expert demonstrations of one task, as a dataset artifact.
    Demos(DemosSpec),
    /// Train (from scratch or from a checkpoint) on demonstration datasets.
    Train(TrainSpec),
    /// Closed-loop rollouts of a checkpoint on one task.
    Evaluate(EvaluateSpec),
    /// One row of the TAG look-ahead affinity matrix.
    Affinity(AffinitySpec),
    /// A synthetic job of fixed duration: for the dispatch benchmark and
    /// the orchestrator's tests, which must not wait for real training.
    Sleep(SleepSpec),
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DemosSpec {
    pub task: TaskId,
    pub count: u32,
    pub seed: u64,
}

/// One dataset of a training job and how many of its demos to use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrainData {
    pub dataset: ArtifactRef,
    pub demos: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSpec {
    /// Checkpoint to fine-tune; `None` trains from scratch.
    pub init: Option<ArtifactRef>,
    pub data: Vec<TrainData>,
    pub model: ModelSize,
    pub epochs: u32,
    pub batch_size: u32,
    /// Peak learning rate (cosine down to a tenth of it).
    pub lr: f64,
    pub seed: u64,
    /// Roll out after every epoch and keep the best epoch's weights.
    pub epoch_eval: Option<EpochEvalSpec>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpochEvalSpec {
    pub task: TaskId,
    pub trials: u32,
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EvaluateSpec {
    pub checkpoint: ArtifactRef,
    pub task: TaskId,
    pub trials: u32,
    pub seed: u64,
    /// The first this-many rollouts come back as a [`RolloutRecording`]
    /// artifact, for the run log.
    #[serde(default)]
    pub record: u32,
}

/// Recorded rollouts of an evaluation (an artifact: JSON), one
/// `foxglove.SceneUpdate` per control step, timestamps from 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutRecording {
    /// Control period, so a reader can lay the steps on a timeline.
    pub step_ns: u64,
    pub rollouts: Vec<RecordedScene>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedScene {
    pub trial: u32,
    pub success: bool,
    pub scene: Vec<serde_json::Value>,
}

/// Which source data the look-ahead steps on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LookaheadData {
    /// This many trajectories drawn by the job's seed (the paper: 2).
    Sampled { trajectories: u32 },
    /// Every demonstration of the source.
    Full,
}

/// The look-ahead's optimiser (fresh state per job).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LookaheadOptimizer {
    Sgd,
    Adam,
}

/// From `checkpoint`, `steps` steps of size `step_size` on `source`, then
/// every target's loss before and after.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AffinitySpec {
    pub checkpoint: ArtifactRef,
    pub source: TrainData,
    pub targets: Vec<TrainData>,
    pub data: LookaheadData,
    pub steps: u32,
    pub step_size: f64,
    pub optimizer: LookaheadOptimizer,
    /// Windows per look-ahead step.
    pub batch_size: u32,
    pub seed: u64,
}

/// One cell of an affinity row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AffinityEntry {
    pub target: TaskId,
    pub loss_before: f64,
    pub loss_after: f64,
    /// The paper's `1 - L_after / L_before`.
    pub paper: f64,
    /// `(L_before - L_after) / |L_before|`.
    pub sign_safe: f64,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SleepSpec {
    /// How long the job takes.
    pub ms: u64,
    /// Artifacts to fetch first (exercises the artifact path).
    pub inputs: Vec<ArtifactRef>,
    /// Size of a deterministic artifact to produce; 0 for none.
    pub output_bytes: u64,
    /// Fail (retryably) on attempts up to this one: tests of retries.
    pub fail_attempts: u32,
    /// Seed of the output bytes.
    pub seed: u64,
}

impl JobSpec {
    /// Every artifact the job reads.
    pub fn inputs(&self) -> Vec<&ArtifactRef> {
        match self {
            Self::Demos(_) => Vec::new(),
            Self::Train(t) => t
                .init
                .iter()
                .chain(t.data.iter().map(|d| &d.dataset))
                .collect(),
            Self::Evaluate(e) => vec![&e.checkpoint],
            Self::Affinity(a) => std::iter::once(&a.checkpoint)
                .chain(std::iter::once(&a.source.dataset))
                .chain(a.targets.iter().map(|t| &t.dataset))
                .collect(),
            Self::Sleep(s) => s.inputs.iter().collect(),
        }
    }

    /// Mutable [`Self::inputs`], for resolving them.
    pub fn inputs_mut(&mut self) -> Vec<&mut ArtifactRef> {
        match self {
            Self::Demos(_) => Vec::new(),
            Self::Train(t) => t
                .init
                .iter_mut()
                .chain(t.data.iter_mut().map(|d| &mut d.dataset))
                .collect(),
            Self::Evaluate(e) => vec![&mut e.checkpoint],
            Self::Affinity(a) => std::iter::once(&mut a.checkpoint)
                .chain(std::iter::once(&mut a.source.dataset))
                .chain(a.targets.iter_mut().map(|t| &mut t.dataset))
                .collect(),
            Self::Sleep(s) => s.inputs.iter_mut().collect(),
        }
    }

    /// Short name of the kind, for logs and tables.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Demos(_) => "demos",
            Self::Train(_) => "train",
            Self::Evaluate(_) => "evaluate",
            Self::Affinity(_) => "affinity",
            Self::Sleep(_) => "sleep",
        }
    }
}

/// One point of a training curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub epoch: u32,
    /// Mean training loss (GMM negative log-likelihood) of the epoch.
    pub loss: f64,
    /// Success rate of the epoch's evaluation, if the job evaluates.
    pub success: Option<f64>,
}

/// What a job produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobOutput {
    Demos {
        dataset: ArtifactHash,
        demos: u32,
        /// Expert episodes run to get them (failed ones are dropped).
        episodes: u32,
        mean_steps: f64,
    },
    Train {
        checkpoint: ArtifactHash,
        curve: Vec<CurvePoint>,
        /// The epoch whose weights were kept (1-based), with `epoch_eval`.
        best_epoch: Option<u32>,
    },
    Evaluate {
        successes: u32,
        trials: u32,
        mean_steps: f64,
        /// The [`RolloutRecording`] of `EvaluateSpec::record` rollouts.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        recording: Option<ArtifactHash>,
    },
    Affinity {
        source: TaskId,
        row: Vec<AffinityEntry>,
    },
    Sleep {
        artifact: Option<ArtifactHash>,
    },
}

impl JobOutput {
    /// The artifact other jobs can read, if the job made one.
    pub fn artifact(&self) -> Option<&ArtifactHash> {
        match self {
            Self::Demos { dataset, .. } => Some(dataset),
            Self::Train { checkpoint, .. } => Some(checkpoint),
            Self::Evaluate { recording, .. } => recording.as_ref(),
            Self::Affinity { .. } => None,
            Self::Sleep { artifact } => artifact.as_ref(),
        }
    }
}

/// Whose fault a failure is: a job's own failures count against its retry
/// budget, the infrastructure's (lost worker, unreachable artifact) do not.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    Job,
    Infrastructure,
}

/// A failure, as data (Ballista's `FailedTask`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JobFailure {
    pub kind: FailureKind,
    /// Whether running it again could succeed.
    pub retryable: bool,
    pub message: String,
}

/// The end of one attempt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Finished(JobOutput),
    Failed(JobFailure),
}
