//! The experiment file as written: the serde types of its TOML sections,
//! each field's default beside it. Nothing here refuses a value but a task
//! name the suite does not have ([`TaskId`] is checked as it is read);
//! `check` refuses the rest, naming the field.

use ata_common::ids::{SuiteName, TaskId};
use ata_common::protocol::Backend;
use ata_common::protocol::jobs::{
    AffinityEntry, Budget, GraspRule, Instructions, LookaheadOptimizer, ModelSize, ParamSubset,
    Sampling, Switches, default_lr_min,
};
use serde::{Deserialize, Serialize};

/// A whole experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Names the run directory and the bus keys: letters, digits, `_`, `-`.
    pub name: String,
    /// `seed = N`, or `seeds = [..]` (replicates: the whole experiment once
    /// per seed, every cell reported as a mean and interval over them).
    /// Every job's seed derives from its replicate's and the job's id.
    #[serde(alias = "seed")]
    pub seeds: Option<Seeds>,
    #[serde(default)]
    pub scheduler: SchedulerSection,
    /// Fixed-duration jobs: the orchestrator's benchmark and tests.
    pub synthetic: Option<SyntheticConfig>,
    /// Tasks and scales shared by every part of the paper below.
    pub scale: Option<Scale>,
    /// Pre-train on each source, fine-tune on each target, evaluate (the
    /// paper's figure 4b).
    pub transfer_matrix: Option<TransferMatrix>,
    /// The TAG look-ahead affinity between every pair of tasks (figure 4a).
    pub affinity_matrix: Option<AffinityMatrix>,
    /// ATA and its baselines for every target (tables 3 and 4).
    pub ata: Option<AtaConfig>,
    /// Learning from scratch with several demo counts (table 2).
    pub lfs_demos: Option<LfsDemos>,
    /// Every other task, then the target's full data (table 1).
    pub multitask_complement: Option<MultitaskComplement>,
    /// The one analysis the run is for, named before it runs.
    pub analysis: Option<AnalysisSection>,
}

/// `[analysis]`: the primary analysis, fixed in the file before the run so
/// that the report cannot choose its headline after seeing the numbers.
/// The report leads with it, tested over seeds (the unit of replication);
/// every other number is labelled secondary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalysisSection {
    pub primary: Primary,
}

/// A primary analysis: one value per seed, tested against zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Primary {
    /// ATA's top-1 source against a source drawn at random from those on
    /// the target's spot: per seed, the mean over targets of the transfer
    /// matrix's cell of the pick minus the mean of the same-spot sources'
    /// cells (the rule to beat is the layout, not a random task).
    AtaMinusSameSpot,
    /// Table 3's paired difference ATA minus LFS at the few-shot budget.
    AtaMinusLfs,
    /// Table 3's paired difference ATA minus Multi.
    AtaMinusMulti,
    /// Table 3's paired difference ATA minus Random-k.
    AtaMinusRandom,
    /// Per seed, the within-target Spearman of the ranking method's
    /// affinity with transfer minus that of the one-bit rule "the source
    /// shares the target's spot".
    AffinityMinusLayout,
    /// Table 2's learning from scratch: per seed, own-task success at the
    /// largest `[lfs_demos]` count minus at the smallest, each pooled over
    /// tasks. For a run that measures the learner, not transfer.
    LfsMostMinusFewest,
    /// Per seed, the mean over targets of the mean off-diagonal transfer
    /// cell into the target minus learning from scratch on the target's
    /// few-shot demos: whether pre-training on another task helps at all.
    TransferMinusLfs,
}

impl Primary {
    pub fn name(self) -> &'static str {
        match self {
            Self::AtaMinusSameSpot => "ata_minus_same_spot",
            Self::AtaMinusLfs => "ata_minus_lfs",
            Self::AtaMinusMulti => "ata_minus_multi",
            Self::AtaMinusRandom => "ata_minus_random",
            Self::AffinityMinusLayout => "affinity_minus_layout",
            Self::LfsMostMinusFewest => "lfs_most_minus_fewest",
            Self::TransferMinusLfs => "transfer_minus_lfs",
        }
    }
}

/// The experiment's seeds, as `seed = N` or as `seeds = [..]`: one key
/// (either spelling takes either form; both at once is a duplicate field).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Seeds {
    One(u64),
    Replicates(Vec<u64>),
}

impl Seeds {
    pub fn as_slice(&self) -> &[u64] {
        match self {
            Self::One(seed) => std::slice::from_ref(seed),
            Self::Replicates(seeds) => seeds,
        }
    }
}

impl Serialize for Seeds {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::One(seed) => serializer.serialize_u64(*seed),
            Self::Replicates(seeds) => seeds.serialize(serializer),
        }
    }
}

impl<'de> Deserialize<'de> for Seeds {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Seeds;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a seed (a non-negative integer) or a list of seeds")
            }
            fn visit_u64<E: serde::de::Error>(self, seed: u64) -> Result<Seeds, E> {
                Ok(Seeds::One(seed))
            }
            fn visit_i64<E: serde::de::Error>(self, seed: i64) -> Result<Seeds, E> {
                match u64::try_from(seed) {
                    Ok(seed) => Ok(Seeds::One(seed)),
                    Err(_) => Err(E::invalid_value(serde::de::Unexpected::Signed(seed), &self)),
                }
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, seq: A) -> Result<Seeds, A::Error> {
                Vec::deserialize(serde::de::value::SeqAccessDeserializer::new(seq))
                    .map(Seeds::Replicates)
            }
        }
        deserializer.deserialize_any(Visit)
    }
}

/// What every part of a paper experiment shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scale {
    /// Task names (see `ata-worker suite list`); each is a source and a
    /// target. Their order is the order of every table.
    pub tasks: Vec<TaskId>,
    /// Demonstrations of a task when it is pre-trained on.
    pub source_demos: u32,
    /// Demonstrations of a few-shot target.
    pub target_demos: u32,
    pub pretrain_epochs: u32,
    /// Pre-train every source set for this many optimiser steps instead of
    /// `pretrain_epochs`, whatever its data size: arms on one task and on
    /// many then compare at equal steps.
    pub pretrain_steps: Option<u32>,
    pub finetune_epochs: u32,
    /// Peak learning rate of fine-tuning (cosine to `finetune_lr_min`), apart
    /// from pre-training's `lr`: LIBERO fine-tunes at 1e-4.
    #[serde(default = "default_finetune_lr")]
    pub finetune_lr: f64,
    /// Default: `finetune_lr / 10`; equal to `finetune_lr`: constant.
    pub finetune_lr_min: Option<f64>,
    /// Selection rollouts per fine-tuning candidate (the unchanged
    /// pre-trained checkpoint and the evaluated epochs); the best is kept.
    /// 0 keeps the last epoch.
    #[serde(default = "int::<10>")]
    pub epoch_eval_trials: u32,
    /// Candidate epochs of fine-tuning besides the unchanged checkpoint:
    /// this many evenly spaced epochs (0: every epoch).
    #[serde(default)]
    pub selection_points: u32,
    /// How every evaluation acts the policy's action mixture.
    #[serde(default)]
    pub sampling: Sampling,
    /// Rollouts of every final evaluation.
    pub eval_trials: u32,
    /// Rollouts of each evaluation recorded into the run log as
    /// `foxglove.SceneUpdate`.
    #[serde(default = "int::<2>")]
    pub record_rollouts: u32,
    #[serde(default)]
    pub model: ModelSize,
    /// Actions the policy predicts per step, acted with temporal
    /// ensembling (docs/learner.md); 1: the next action only.
    #[serde(default = "int::<1>")]
    pub chunk: u32,
    /// The policy also reads each object's position relative to the end
    /// effector (docs/learner.md).
    #[serde(default)]
    pub relative_objects: bool,
    /// Training windows padded before each demo's start, rollouts from a
    /// window of the first observation (docs/learner.md).
    #[serde(default)]
    pub pad_start: bool,
    /// The gripper as its own binary head (a logistic output whether it
    /// closes) beside a mixture of the motion (docs/learner.md).
    #[serde(default)]
    pub gripper_head: bool,
    /// Every training job keeps a moving average of its weights with
    /// this decay per step (0.999: about the last thousand steps) and
    /// evaluates and keeps it (docs/learner.md); none: the last weights.
    pub ema: Option<f32>,
    /// Floor under the standard deviation of every mode of the action
    /// mixture, in (0, 1) (docs/learner.md, seventh study); none: the
    /// model's default, 1e-4 (LIBERO's).
    pub min_std: Option<f64>,
    /// How every policy embeds its instruction: `"hashed"` (default,
    /// hashed words) or `"minilm"` (all-MiniLM-L6-v2 sentence embeddings;
    /// docs/policy.md).
    #[serde(default)]
    pub instructions: Instructions,
    /// When the expert of the demonstrations lifts after closing:
    /// `"wait"` (default) or `"settle"` (docs/learner.md).
    #[serde(default)]
    pub grasp: GraspRule,
    /// Where the expert of the demonstrations changes phase: `"at_rest"`
    /// (default) or `"in_motion"` (docs/learner.md).
    #[serde(default)]
    pub switches: Switches,
    /// SD in [0, 1] (action units) of a slowly varying offset added to what
    /// the expert of the demonstrations executes, its recorded actions
    /// correcting it: states off its path with the way back (DART;
    /// docs/learner.md, sixth study, where 0.5 is `dart5`); 0: none.
    #[serde(default)]
    pub perturb: f64,
    #[serde(default = "int::<32>")]
    pub batch_size: u32,
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Run training and look-aheads only on workers of this backend.
    pub backend: Option<Backend>,
    /// Evaluate every pre-training on two or more tasks (Multi, Top-k and
    /// Random-k sets, Algorithm 1's thetas) on each of its own tasks
    /// before any fine-tuning: the sources' competence gate for the
    /// policies the other arms and the affinity rest on. `false` by
    /// default only so that runs logged before it plan as they ran; every
    /// shipped experiment sets it.
    #[serde(default)]
    pub multitask_gate: bool,
    /// The suite every episode is simulated in: `lookalike` (the default,
    /// the authored look-alike) or `libero_object` (LIBERO-Object itself:
    /// demonstrations from drawn placements, evaluation trial k from
    /// LIBERO's initial state k).
    #[serde(default, skip_serializing_if = "SuiteName::is_lookalike")]
    pub suite: SuiteName,
}

impl Scale {
    /// The budget of every pre-training: steps when given, else epochs.
    pub fn pretrain_budget(&self) -> Budget {
        match self.pretrain_steps {
            Some(steps) => Budget::Steps(steps),
            None => Budget::Epochs(self.pretrain_epochs),
        }
    }

    /// Pre-training's final learning rate: a tenth of `lr`.
    pub fn pretrain_lr_min(&self) -> f64 {
        default_lr_min(self.lr)
    }

    /// The fine-tune's final learning rate: `finetune_lr_min`, or a tenth
    /// of `finetune_lr`.
    pub fn finetune_lr_min(&self) -> f64 {
        self.finetune_lr_min
            .unwrap_or_else(|| default_lr_min(self.finetune_lr))
    }
}

/// `[transfer_matrix]`: its scales are in `[scale]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransferMatrix {
    /// A source whose own-task success before fine-tuning is below this is
    /// named in the report and the log as below competence: it cannot show
    /// what transfers.
    pub competence_floor: f64,
}

impl Default for TransferMatrix {
    fn default() -> Self {
        Self {
            competence_floor: 0.8,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AffinityMatrix {
    /// Trajectories per look-ahead (the paper: k = 2); 0 steps on every
    /// source demonstration. For the default method, without `methods`.
    pub trajectories: u32,
    /// Look-ahead steps (the paper: n = 5), for the default method.
    pub steps: u32,
    /// Look-ahead step size alpha of the default method (it sets the scale
    /// of every score).
    pub step_size: Option<f64>,
    pub optimizer: LookaheadOptimizer,
    /// Several methods side by side, each a column family of the results;
    /// without it, one look-ahead named `lookahead` from the fields above.
    pub methods: Option<Vec<MethodConfig>>,
    /// Average every score over checkpoints of theta taken at these
    /// fractions of its pre-training (TAG averages through training);
    /// default: the final theta alone.
    pub checkpoints: Vec<f64>,
    /// Algorithm 1: one theta per target, pre-trained on every task with the
    /// target at only `target_demos`. `false`: one theta on every task at
    /// `source_demos`, shared by all targets (N times less pre-training).
    pub few_shot_target: bool,
}

impl Default for AffinityMatrix {
    fn default() -> Self {
        Self {
            trajectories: PAPER_TRAJECTORIES,
            steps: PAPER_STEPS,
            step_size: None,
            optimizer: LookaheadOptimizer::default(),
            methods: None,
            checkpoints: vec![1.0],
            few_shot_target: true,
        }
    }
}

/// One affinity method of `[[affinity_matrix.methods]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodConfig {
    /// Names the method in the report and in `[ata] method`.
    pub name: String,
    pub kind: MethodKind,
    /// Source trajectories it uses (0: every demonstration).
    #[serde(default = "int::<PAPER_TRAJECTORIES>")]
    pub trajectories: u32,
    /// Look-ahead steps (`lookahead` only).
    #[serde(default = "int::<PAPER_STEPS>")]
    pub steps: u32,
    /// The step (`lookahead`, `tag`).
    pub step_size: Option<f64>,
    /// `lookahead` only.
    #[serde(default)]
    pub optimizer: LookaheadOptimizer,
    #[serde(default)]
    pub params: ParamSubset,
    /// `nll`, `floored_nll` (with `min_std`) or `mode_mse`.
    #[serde(default)]
    pub loss: LossName,
    /// The floor of `floored_nll`.
    pub min_std: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MethodKind {
    Lookahead,
    Tag,
    Cosine,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossName {
    #[default]
    Nll,
    FlooredNll,
    ModeMse,
}

/// Which affinity formula ranks sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Score {
    /// `1 - L_after / L_before`, as the paper writes it.
    Paper,
    /// `(L_before - L_after) / |L_before|`: right for negative losses too.
    SignSafe,
}

impl Score {
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::SignSafe => "sign_safe",
        }
    }

    pub fn of(self, entry: &AffinityEntry) -> f64 {
        match self {
            Self::Paper => entry.paper,
            Self::SignSafe => entry.sign_safe,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AtaConfig {
    /// ATA pre-trains on the target's `k` most similar sources (the paper's
    /// table 3 used 1).
    pub k: u32,
    /// The Top-k arms of table 4 (the paper: 1, 3, 5).
    pub top: Vec<u32>,
    /// Sources of the Random arm, drawn by the seed (the paper: 3).
    pub random: u32,
    /// The formula that ranks sources.
    pub score: Score,
    /// The affinity method that ranks sources (default: the first).
    pub method: Option<String>,
    /// With `scale.pretrain_steps`, also the paper's Multi at equal epochs
    /// (every other task for `pretrain_epochs`: more steps than one source).
    pub multi_equal_epochs: bool,
}

impl Default for AtaConfig {
    fn default() -> Self {
        Self {
            k: 1,
            top: vec![1, 3, 5],
            random: 3,
            score: Score::SignSafe,
            method: None,
            multi_equal_epochs: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LfsDemos {
    /// Demo counts to train on (the paper: 5, 10, 25, 50).
    pub demos: Vec<u32>,
    /// Default: `scale.pretrain_epochs`.
    pub epochs: Option<u32>,
    /// Rollouts after every epoch (best kept); default 0 keeps the last.
    #[serde(default)]
    pub epoch_eval_trials: u32,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MultitaskComplement {
    /// The target's demos in the fine-tuning (and in the LFS arm it is
    /// compared with); default `scale.source_demos` (the paper: 50).
    pub target_demos: Option<u32>,
}

/// An integer field's default, written beside the field: `int::<32>`.
fn int<const N: u32>() -> u32 {
    N
}
fn int64<const N: u64>() -> u64 {
    N
}
/// Pre-training's peak learning rate (LIBERO's).
fn default_lr() -> f64 {
    1e-3
}
/// Fine-tuning's peak learning rate (LIBERO's).
fn default_finetune_lr() -> f64 {
    1e-4
}
/// The paper's look-ahead: k = 2 trajectories, n = 5 steps.
const PAPER_TRAJECTORIES: u32 = 2;
const PAPER_STEPS: u32 = 5;

/// Scheduler knobs (defaults in [`crate::scheduler::SchedulerConfig`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SchedulerSection {
    pub max_attempts: Option<u32>,
    pub grace_ms: Option<u64>,
    pub progress_timeout_ms: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SyntheticConfig {
    /// Pre-training jobs, each `pretrain_ms` long.
    pub sources: u32,
    /// Fine-tune jobs per source, each `finetune_ms` long, each reading its
    /// source's artifact. 0 makes the sources independent jobs.
    pub targets: u32,
    pub pretrain_ms: u64,
    pub finetune_ms: u64,
    /// Size of each pre-training job's artifact.
    #[serde(default = "int64::<1024>")]
    pub artifact_bytes: u64,
    /// Pre-training jobs fail (retryably) on their first this-many attempts.
    #[serde(default)]
    pub flaky_attempts: u32,
}
