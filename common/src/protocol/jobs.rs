//! Job kinds as they cross the bus: what a worker is asked to run and what
//! it answers. Workers know job kinds, never experiments.
//!
//! One file past 500 lines on purpose: every job kind's spec and output side
//! by side, so that a change to one kind's wire form is made beside the
//! others it must stay compatible with (one protocol version covers them).

use serde::{Deserialize, Serialize};

use crate::ids::{ArtifactHash, JobId, SuiteName, TaskId};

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
/// coordinator's plan), one of a training job's snapshots, or, once that
/// job is done, its content address (what a worker receives).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArtifactRef {
    Output(JobId),
    /// Snapshot `index` of a training job ([`TrainSpec::snapshots`]).
    Snapshot {
        job: JobId,
        index: u32,
    },
    Hash(ArtifactHash),
}

impl ArtifactRef {
    /// The content address, if resolved.
    pub fn hash(&self) -> Option<&ArtifactHash> {
        match self {
            Self::Hash(h) => Some(h),
            Self::Output(_) | Self::Snapshot { .. } => None,
        }
    }

    /// The job whose output this is, until resolved.
    pub fn producer(&self) -> Option<&JobId> {
        match self {
            Self::Output(job) | Self::Snapshot { job, .. } => Some(job),
            Self::Hash(_) => None,
        }
    }

    /// The content address, given the producer's output.
    pub fn resolve(&self, output: &JobOutput) -> Option<ArtifactHash> {
        match self {
            Self::Hash(h) => Some(h.clone()),
            Self::Output(_) => output.artifact().cloned(),
            Self::Snapshot { index, .. } => match output {
                JobOutput::Train { snapshots, .. } => snapshots.get(*index as usize).cloned(),
                _ => None,
            },
        }
    }
}

/// How a policy embeds its task's instruction.
///
/// `hashed` (the default) hashes words and word pairs into a vector: no
/// model file, deterministic. `minilm` looks the instruction up in a table
/// of all-MiniLM-L6-v2 sentence embeddings shipped with the worker
/// (`scripts/instruction-table.sh` rebuilds it from a PyPI package whose
/// hash it pins), so that instructions about alike objects embed alike.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Instructions {
    #[default]
    Hashed,
    Minilm,
}

impl Instructions {
    pub fn is_hashed(&self) -> bool {
        *self == Instructions::Hashed
    }
}

/// How a policy acts its action mixture in closed loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// Act the mean of the most likely mode: no randomness at all.
    #[default]
    Mode,
    /// Pick a mode by its weight, act its mean (LIBERO's low-noise eval).
    LowNoise,
    /// Pick a mode, then sample its Gaussian.
    Full,
    /// Act the mixture's mean, the weighted average of its modes' means:
    /// no randomness, and a mode of small weight still moves the arm.
    Mean,
}

impl Sampling {
    pub fn name(self) -> &'static str {
        match self {
            Self::Mode => "mode",
            Self::LowNoise => "low_noise",
            Self::Full => "full",
            Self::Mean => "mean",
        }
    }
}

/// How long a training job trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Budget {
    /// Passes over the data: more data, more optimiser steps.
    Epochs(u32),
    /// Optimiser steps, whatever the data size (passes over the data,
    /// the last one cut short), so arms on different data compare at equal
    /// steps.
    Steps(u32),
}

fn one() -> u32 {
    1
}

fn is_one(n: &u32) -> bool {
    *n == 1
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// Model sizes the worker knows (`ModelConfig::named` on the worker side).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelSize {
    #[default]
    Small,
    Paper,
}

/// Which arithmetic a training job's numbers come from: the order of the
/// floating-point operations of its forward and backward passes, which a
/// faster implementation of the same model changes in the last bits (and so
/// every checkpoint byte after the first step). Training and affinity specs
/// carry it, so a run never mixes two: a resume plans what its log planned,
/// `--reuse` takes only jobs of the same numerics, and a worker refuses a
/// version it does not compute. Version 1 (every build before the version
/// existed) is not written, so the specs of old runs stay what they were.
///
/// - 1: the transformer's linear layers as one product per window (burn's
///   batched matmul of `[batch, len, in]` by the shared weight).
/// - 2: those layers as one product over every row of the batch (`[batch *
///   len, in]`), so their weight gradients are one matrix product instead of
///   a sum over the batch of per-window ones, and attention's q, k and v each
///   their own product with their third of the packed weight, not slices of
///   one product's output (docs/policy.md, "Numerics 2").
/// - 3: numerics 2, with fused ops on the CPU (flex) for the blocks'
///   attention (one kernel per batch and head, forward and backward, in
///   place of products, softmax and dropout) and GELU (one vectorised
///   pass each way, a rational erf and a polynomial exp instead of libm's
///   scalar ones): worker/src/policy/fused.rs. Other devices compute
///   numerics 2's ops.
/// - 4: numerics 3, with every linear layer of the model (blocks, token
///   embeddings, image projection, head) one fused op on the CPU (flex):
///   its own blocked product (worker/src/policy/gemm.rs) forward and
///   backward, each value the bias (or 0) then one fused multiply-add per
///   term in order, so the same bits at any SIMD width and thread count.
///   Other devices compute numerics 2's ops.
/// - 5: numerics 4, with the layer norms one fused op on the CPU (flex),
///   forward and backward (worker/src/policy/fused_norm.rs: each row's
///   mean and variance over eight partial sums, a hand-written backward)
///   in place of burn's decomposition under autodiff. Other devices
///   compute burn's layer norm.
/// - 6: numerics 5, and the evaluation jobs of a run compute with its
///   numerics too (their specs carry it); before 6 they computed numerics
///   1 whatever trained the policy, and still do in runs of numerics 5 and
///   older, so those resume as they were planned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Numerics(pub u32);

impl Numerics {
    /// What specs without the field mean.
    pub const FIRST: Self = Self(1);
    /// What this build plans and the newest its worker computes.
    pub const CURRENT: Self = Self(6);

    pub fn is_first(&self) -> bool {
        *self == Self::FIRST
    }

    /// Whether a training job computes otherwise than with the numerics
    /// one below (6 changed only what evaluation jobs compute).
    pub fn changes_training(&self) -> bool {
        self.0 != 6
    }

    /// Whether this build's worker computes these numbers.
    pub fn is_known(&self) -> bool {
        (Self::FIRST..=Self::CURRENT).contains(self)
    }

    /// A `--numerics N` argument: a version this build computes.
    pub fn parse_known(text: &str) -> Result<Self, String> {
        let n = Self(text.parse().map_err(|e| format!("{e}"))?);
        if n.is_known() {
            Ok(n)
        } else {
            Err(format!(
                "this build computes numerics {} to {}",
                Self::FIRST,
                Self::CURRENT
            ))
        }
    }
}

impl Default for Numerics {
    fn default() -> Self {
        Self::FIRST
    }
}

impl std::fmt::Display for Numerics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemosSpec {
    pub task: TaskId,
    pub count: u32,
    pub seed: u64,
    /// When the expert lifts after closing; `wait`, the default, is not
    /// written.
    #[serde(default, skip_serializing_if = "GraspRule::is_wait")]
    pub grasp: GraspRule,
    /// Where the expert changes phase; `at_rest`, the default, is not
    /// written.
    #[serde(default, skip_serializing_if = "Switches::is_at_rest")]
    pub switches: Switches,
    /// SD (action units) of the slowly varying offset added to what the
    /// expert executes, its labels correcting it (DART; docs/learner.md,
    /// sixth study); 0, the default, is not written.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub perturb: f64,
    /// The suite the episodes are simulated in; the look-alike, the
    /// default, is not written.
    #[serde(default, skip_serializing_if = "SuiteName::is_lookalike")]
    pub suite: SuiteName,
}

/// Where the scripted expert changes from one phase to the next.
///
/// `at_rest` (the default, the suite's original expert) switches once the
/// gripper has all but stopped at a waypoint (within 6 mm of the grasp
/// point, 1 cm of the point above the object and of the release point,
/// 1.5 cm of the point above the basket): the last steps before each
/// switch are near-identical, nearly motionless observations labelled with
/// the old phase, and the first after it with the new one, so a cloned
/// policy that lingers there keeps the old label (docs/learner.md traces
/// its stalls and mid-air closes to these spots). `in_motion` switches
/// while the gripper still moves towards the waypoint (3 cm above the
/// object, 1.5 cm of the grasp point, 3 cm of the basket, 2.5 cm of the
/// release point), the new phase's first action taken from that very
/// observation and aiming at the same waypoint, and lifts as soon as the
/// fingers stop on the object (as `GraspRule::Settle`), so no lingering
/// state is ever labelled with the phase that is ending.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Switches {
    #[default]
    AtRest,
    InMotion,
}

impl Switches {
    pub fn is_at_rest(&self) -> bool {
        *self == Switches::AtRest
    }
}

/// When the scripted expert lifts after closing its fingers.
///
/// `wait` (the default, the suite's original expert) holds still for a
/// fixed 0.4 s first: several identical observations are labelled "stay"
/// and the next identical one "lift", which a policy can only tell apart by
/// counting frames. `settle` lifts as soon as the fingers have stopped
/// moving on the object, so a demonstrated state "closed and still" is
/// always followed by a lift (docs/learner.md measures both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum GraspRule {
    Settle,
    #[default]
    Wait,
}

impl GraspRule {
    pub fn is_wait(&self) -> bool {
        *self == GraspRule::Wait
    }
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
    /// Actions the policy predicts per step (action chunks, acted with
    /// temporal ensembling); 1, the default, is not written.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub chunk: u32,
    /// Object features also relative to the end effector; off, the
    /// default, is not written.
    #[serde(default, skip_serializing_if = "is_false")]
    pub relative_objects: bool,
    /// Windows padded before each demo's start (robomimic's
    /// `pad_frame_stack`); off, the default, is not written.
    #[serde(default, skip_serializing_if = "is_false")]
    pub pad_start: bool,
    /// The gripper as its own binary head beside a mixture of the motion;
    /// off, the default, is not written.
    #[serde(default, skip_serializing_if = "is_false")]
    pub gripper_head: bool,
    /// Keep an exponential moving average of the weights with this decay
    /// per step, and evaluate and keep it; none, the default, is not
    /// written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema: Option<f32>,
    /// Floor under every mode's standard deviation of a model trained from
    /// scratch (a fine-tune keeps its checkpoint's); none, the model's
    /// default, is not written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_std: Option<f64>,
    /// The instruction encoder of a model trained from scratch (a
    /// fine-tune keeps its checkpoint's); `hashed`, the default, is not
    /// written.
    #[serde(default, skip_serializing_if = "Instructions::is_hashed")]
    pub instructions: Instructions,
    pub budget: Budget,
    pub batch_size: u32,
    /// The arithmetic of the job's passes; 1 is not written.
    #[serde(default, skip_serializing_if = "Numerics::is_first")]
    pub numerics: Numerics,
    /// Peak learning rate; a cosine takes it to `lr_min` over the budget
    /// (`lr_min = lr`: constant).
    pub lr: f64,
    pub lr_min: f64,
    pub seed: u64,
    /// Roll out at evenly spaced epochs (and, from a checkpoint, before the
    /// first step) and keep the best candidate's weights.
    pub epoch_eval: Option<EpochEvalSpec>,
    /// Extra checkpoints at these fractions of the budget (in (0, 1]), as
    /// [`JobOutput::Train::snapshots`]: thetas an affinity averages over.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub snapshots: Vec<f64>,
}

/// The final learning rate of a cosine schedule whose peak is `lr` when
/// none is given: a tenth of the peak. The planner's pre-trainings and
/// fine-tunes and the worker's `train` command all take it from here.
pub fn default_lr_min(lr: f64) -> f64 {
    lr / 10.0
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpochEvalSpec {
    pub task: TaskId,
    pub trials: u32,
    pub seed: u64,
    /// Candidates besides the unchanged checkpoint: the epochs nearest to
    /// `points` evenly spaced fractions of training (0: every epoch).
    pub points: u32,
    pub sampling: Sampling,
    /// The suite the episodes are simulated in; the look-alike, the
    /// default, is not written.
    #[serde(default, skip_serializing_if = "SuiteName::is_lookalike")]
    pub suite: SuiteName,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EvaluateSpec {
    pub checkpoint: ArtifactRef,
    pub task: TaskId,
    pub trials: u32,
    pub seed: u64,
    pub sampling: Sampling,
    /// The first this-many rollouts come back as a [`RolloutRecording`]
    /// artifact, for the run log.
    #[serde(default)]
    pub record: u32,
    /// The arithmetic of the policy's forward passes: the run's from
    /// numerics 6, 1 (not written) before.
    #[serde(default, skip_serializing_if = "Numerics::is_first")]
    pub numerics: Numerics,
    /// The suite the episodes are simulated in; the look-alike, the
    /// default, is not written.
    #[serde(default, skip_serializing_if = "SuiteName::is_lookalike")]
    pub suite: SuiteName,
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

/// Which source data an affinity steps on (or takes the gradient of).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LookaheadData {
    /// This many trajectories drawn by the job's seed (the paper: 2).
    Sampled { trajectories: u32 },
    /// Every demonstration of the source.
    Full,
}

/// The look-ahead's optimiser (fresh state per job).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LookaheadOptimizer {
    /// The paper's.
    #[default]
    Sgd,
    Adam,
}

/// The parameters an affinity steps (or compares the gradients of).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamSubset {
    /// Every parameter, the action head's included.
    #[default]
    All,
    /// The weight matrices of the shared trunk (input projections and
    /// transformer blocks): no action head, no biases, norms or embeddings,
    /// as TAG's cosine baseline.
    TrunkWeights,
}

/// The loss an affinity steps on and measures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AffinityLoss {
    /// The training loss: the mixture's negative log-likelihood.
    #[default]
    Nll,
    /// The NLL with every mode's standard deviation floored at `min_std`:
    /// bounded below, and its curvature along the means bounded above.
    FlooredNll { min_std: f64 },
    /// The squared error of the most likely mode's mean.
    ModeMse,
}

/// How one affinity method scores a (source, target) pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AffinityKind {
    /// The paper's look-ahead: `steps` optimiser steps of `step_size` on
    /// batches of the source data, the target's loss before and after.
    Lookahead {
        data: LookaheadData,
        steps: u32,
        step_size: f64,
        optimizer: LookaheadOptimizer,
    },
    /// TAG's form: one SGD step of `step_size` along the source data's
    /// full gradient, the target's loss drop divided by the step; the drop
    /// at half the step is measured too (the linearity check).
    Tag { data: LookaheadData, step_size: f64 },
    /// First order: the cosine of the source's and the target's gradients.
    Cosine { data: LookaheadData },
}

/// A named affinity method: a column family of the results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AffinityMethod {
    pub name: String,
    pub kind: AffinityKind,
    pub params: ParamSubset,
    pub loss: AffinityLoss,
}

/// From each of `checkpoints` (theta, or snapshots of its pre-training),
/// every method on `source`, measured on every target; scores are means
/// over the checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AffinitySpec {
    pub checkpoints: Vec<ArtifactRef>,
    pub source: TrainData,
    pub targets: Vec<TrainData>,
    pub methods: Vec<AffinityMethod>,
    /// Windows per look-ahead step.
    pub batch_size: u32,
    /// The arithmetic of the look-aheads' passes; 1 is not written.
    #[serde(default, skip_serializing_if = "Numerics::is_first")]
    pub numerics: Numerics,
    pub seed: u64,
}

/// One cell of an affinity row, for one method: means over the checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AffinityEntry {
    pub method: String,
    pub target: TaskId,
    pub loss_before: f64,
    /// After the step(s); none for the cosine, which takes no step.
    pub loss_after: Option<f64>,
    /// The paper's `1 - L_after / L_before` (TAG: divided by the step;
    /// cosine: the cosine).
    pub paper: f64,
    /// `(L_before - L_after) / |L_before|` (TAG: divided by the step;
    /// cosine: the cosine).
    pub sign_safe: f64,
    /// TAG's linearity check, `dL(a) / (2 dL(a / 2))`: 1 in the linear
    /// regime.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub linearity: Option<f64>,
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
    /// The arithmetic of a training or affinity job, and of an evaluation
    /// planned with numerics 6 or newer; none for the others, whose numbers
    /// it does not touch (an evaluation of numerics 1 is one of a run of
    /// any numerics up to 5).
    pub fn numerics(&self) -> Option<Numerics> {
        match self {
            Self::Train(t) => Some(t.numerics),
            Self::Affinity(a) => Some(a.numerics),
            Self::Evaluate(e) => (!e.numerics.is_first()).then_some(e.numerics),
            Self::Demos(_) | Self::Sleep(_) => None,
        }
    }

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
            Self::Affinity(a) => a
                .checkpoints
                .iter()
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
            Self::Affinity(a) => a
                .checkpoints
                .iter_mut()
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
    /// Mean training loss (GMM negative log-likelihood) of the epoch; for
    /// epoch 0 (the initial checkpoint) its loss on the data before any step.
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
        /// The epoch whose weights were kept, with `epoch_eval`: 1-based,
        /// 0 for the unchanged initial checkpoint.
        best_epoch: Option<u32>,
        /// The checkpoints of [`TrainSpec::snapshots`], in their order.
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        snapshots: Vec<ArtifactHash>,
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
    /// Every artifact the job made: all must be stored before its result
    /// counts.
    pub fn artifacts(&self) -> Vec<&ArtifactHash> {
        let mut all: Vec<&ArtifactHash> = self.artifact().into_iter().collect();
        if let Self::Train { snapshots, .. } = self {
            all.extend(snapshots);
        }
        all
    }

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

impl JobFailure {
    /// The job's own fault; it counts against the job's attempts.
    pub fn job(message: impl std::fmt::Display, retryable: bool) -> Self {
        Self {
            kind: FailureKind::Job,
            retryable,
            message: message.to_string(),
        }
    }

    /// Not the job's fault (a lost artifact, a stopped worker): always
    /// worth running again, and not counted against its attempts.
    pub fn infrastructure(message: impl std::fmt::Display) -> Self {
        Self {
            kind: FailureKind::Infrastructure,
            retryable: true,
            message: message.to_string(),
        }
    }
}

/// The end of one attempt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Finished(JobOutput),
    Failed(JobFailure),
}
