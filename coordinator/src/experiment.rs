//! Experiment files: TOML under `experiments/`. A file is either a synthetic
//! benchmark (`[synthetic]`) or a selection of the paper's parts, all on the
//! tasks and scales of one `[scale]` section:
//!
//! ```toml
//! name = "quick"
//! seeds = [1, 2]            # or `seed = 1`; several seeds replicate every cell
//!
//! [scale]
//! tasks = ["alphabet_soup", "milk", "cream_cheese"]
//! source_demos = 50
//! target_demos = 10
//! pretrain_epochs = 50
//! finetune_epochs = 5
//! epoch_eval_trials = 20
//! eval_trials = 50
//!
//! [transfer_matrix]         # pre-train on i, fine-tune on j, evaluate
//! [affinity_matrix]         # the TAG look-ahead
//! step_size = 1e-6
//! [ata]                     # ATA and its baselines (needs [affinity_matrix])
//! [lfs_demos]               # learning from scratch with several demo counts
//! demos = [5, 10, 25, 50]
//! [multitask_complement]    # every other task, then the target's full data
//! ```

use std::path::{Path, PathBuf};

use ata_common::ids::{RunId, TASK_NAMES, is_key_chunk};
use ata_common::protocol::Backend;
use ata_common::protocol::jobs::{
    AffinityEntry, AffinityKind, AffinityLoss, AffinityMethod, Budget, GraspRule, Instructions,
    LookaheadData, LookaheadOptimizer, ModelSize, ParamSubset, Sampling, Switches,
};
use serde::{Deserialize, Serialize};

use crate::scheduler::SchedulerConfig;

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("cannot read experiment file {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a valid experiment")]
    Parse {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    #[error("{field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
}

/// A whole experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Names the run directory and the bus keys: letters, digits, `_`, `-`.
    pub name: String,
    /// Every job's seed derives from this and the job's id.
    pub seed: Option<u64>,
    /// Replicates: the whole experiment once per seed, every cell reported
    /// as a mean and interval over them. Exclusive with `seed`.
    pub seeds: Option<Vec<u64>>,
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
}

/// What every part of a paper experiment shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scale {
    /// Task names (see `ata-worker suite list`); each is a source and a
    /// target. Their order is the order of every table.
    pub tasks: Vec<String>,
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
    #[serde(default = "default_selection_trials")]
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
    #[serde(default = "default_record")]
    pub record_rollouts: u32,
    #[serde(default = "default_model")]
    pub model: ModelSize,
    /// Actions the policy predicts per step, acted with temporal
    /// ensembling (docs/learner.md); 1: the next action only.
    #[serde(default = "default_chunk")]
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
    #[serde(default = "default_batch")]
    pub batch_size: u32,
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Run training and look-aheads only on workers of this backend.
    pub backend: Option<Backend>,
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
        self.lr / COSINE_TO
    }

    /// The fine-tune's final learning rate: `finetune_lr_min`, or a tenth
    /// of `finetune_lr`.
    pub fn finetune_lr_min(&self) -> f64 {
        self.finetune_lr_min.unwrap_or(self.finetune_lr / COSINE_TO)
    }
}

/// Every cosine schedule ends at its peak rate divided by this, unless the
/// experiment says otherwise.
const COSINE_TO: f64 = 10.0;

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
            optimizer: LookaheadOptimizer::Sgd,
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
    #[serde(default = "default_trajectories")]
    pub trajectories: u32,
    /// Look-ahead steps (`lookahead` only).
    #[serde(default = "default_steps")]
    pub steps: u32,
    /// The step (`lookahead`, `tag`).
    pub step_size: Option<f64>,
    /// `lookahead` only.
    #[serde(default = "default_optimizer")]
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

fn default_record() -> u32 {
    2
}
fn default_chunk() -> u32 {
    1
}

fn default_model() -> ModelSize {
    ModelSize::Small
}
fn default_batch() -> u32 {
    32
}
fn default_lr() -> f64 {
    1e-3
}
fn default_finetune_lr() -> f64 {
    1e-4
}
fn default_selection_trials() -> u32 {
    10
}
/// The paper's look-ahead: k = 2 trajectories, n = 5 steps.
const PAPER_TRAJECTORIES: u32 = 2;
const PAPER_STEPS: u32 = 5;

fn default_trajectories() -> u32 {
    PAPER_TRAJECTORIES
}
fn default_steps() -> u32 {
    PAPER_STEPS
}
fn default_optimizer() -> LookaheadOptimizer {
    LookaheadOptimizer::Sgd
}

/// Scheduler knobs (defaults in [`SchedulerConfig`]).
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
    #[serde(default = "default_artifact_bytes")]
    pub artifact_bytes: u64,
    /// Pre-training jobs fail (retryably) on their first this-many attempts.
    #[serde(default)]
    pub flaky_attempts: u32,
}

fn default_artifact_bytes() -> u64 {
    1024
}

/// The paper's parts of an experiment, checked and with defaults filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct Paper {
    pub scale: Scale,
    pub transfer_matrix: Option<TransferMatrix>,
    pub affinity: Option<Affinity>,
    pub ata: Option<Ata>,
    pub lfs: Option<Lfs>,
    pub complement: Option<Complement>,
}

/// `[affinity_matrix]` checked: its methods as the workers run them.
#[derive(Debug, Clone, PartialEq)]
pub struct Affinity {
    pub methods: Vec<AffinityMethod>,
    /// Fractions of theta's pre-training, ascending; 1.0 is theta itself.
    pub checkpoints: Vec<f64>,
    pub few_shot_target: bool,
}

impl Affinity {
    /// The fractions below 1: snapshots theta's pre-training keeps.
    pub fn snapshots(&self) -> Vec<f64> {
        self.checkpoints
            .iter()
            .copied()
            .filter(|&f| f < 1.0)
            .collect()
    }
}

/// `[ata]` checked: the ranking method by name.
#[derive(Debug, Clone, PartialEq)]
pub struct Ata {
    pub k: u32,
    pub top: Vec<u32>,
    pub random: u32,
    pub score: Score,
    pub method: String,
    pub multi_equal_epochs: bool,
}

/// `[lfs_demos]` with defaults filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct Lfs {
    pub demos: Vec<u32>,
    pub epochs: u32,
    pub epoch_eval_trials: u32,
}

/// `[multitask_complement]` with defaults filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct Complement {
    pub target_demos: u32,
}

impl Paper {
    /// Demonstrations each task's dataset job generates: the most any part
    /// reads (training takes a prefix).
    pub fn dataset_demos(&self) -> u32 {
        let s = &self.scale;
        let mut most = s.source_demos.max(s.target_demos);
        if let Some(l) = &self.lfs {
            most = most.max(l.demos.iter().copied().max().unwrap_or(0));
        }
        if let Some(c) = &self.complement {
            most = most.max(c.target_demos);
        }
        most
    }
}

/// What an experiment is, once checked.
#[derive(Debug, Clone, PartialEq)]
pub enum ExperimentKind {
    Synthetic(SyntheticConfig),
    Paper(Box<Paper>),
}

/// A checked experiment and its file's text (kept verbatim in the run log).
#[derive(Debug, Clone)]
pub struct Experiment {
    pub config: ExperimentConfig,
    pub kind: ExperimentKind,
    /// `seed`, or `seeds`: never empty.
    pub seeds: Vec<u64>,
    pub text: String,
}

impl Experiment {
    pub fn read(path: &Path) -> Result<Self, ExperimentError> {
        let text = std::fs::read_to_string(path).map_err(|source| ExperimentError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text).map_err(|err| match err {
            ParseError::Toml(source) => ExperimentError::Parse {
                path: path.to_owned(),
                source,
            },
            ParseError::Invalid(e) => e,
        })
    }

    /// Parses and checks an experiment's text.
    pub fn parse(text: &str) -> Result<Self, ParseError> {
        let config: ExperimentConfig = toml::from_str(text).map_err(ParseError::Toml)?;
        let (kind, seeds) = config.check().map_err(ParseError::Invalid)?;
        Ok(Self {
            config,
            kind,
            seeds,
            text: text.to_owned(),
        })
    }

    pub fn scheduler_config(&self) -> SchedulerConfig {
        let d = SchedulerConfig::default();
        let s = &self.config.scheduler;
        SchedulerConfig {
            max_attempts: s.max_attempts.unwrap_or(d.max_attempts),
            grace_ms: s.grace_ms.unwrap_or(d.grace_ms),
            progress_timeout_ms: s.progress_timeout_ms.unwrap_or(d.progress_timeout_ms),
            ..d
        }
    }

    /// The paper's parts, unless this is a synthetic experiment.
    pub fn paper(&self) -> Option<&Paper> {
        match &self.kind {
            ExperimentKind::Paper(p) => Some(p),
            ExperimentKind::Synthetic(_) => None,
        }
    }

    /// A fresh run id: the experiment's name and the start time.
    pub fn new_run_id(&self, unix_ms: u64) -> Option<RunId> {
        RunId::new(format!("{}-{}", self.config.name, unix_ms))
    }
}

/// Why an experiment text was refused.
#[derive(Debug, thiserror::Error)]
pub enum ParseError {
    #[error(transparent)]
    Toml(toml::de::Error),
    #[error(transparent)]
    Invalid(ExperimentError),
}

fn invalid(field: &'static str, message: impl Into<String>) -> ExperimentError {
    ExperimentError::Invalid {
        field,
        message: message.into(),
    }
}

impl ExperimentConfig {
    fn check(&self) -> Result<(ExperimentKind, Vec<u64>), ExperimentError> {
        if !is_key_chunk(&self.name) || self.name.contains('.') {
            return Err(invalid(
                "name",
                format!(
                    "{:?} must be letters, digits, `_` or `-` (it names the run directory and bus keys)",
                    self.name
                ),
            ));
        }
        if self.scheduler.max_attempts == Some(0) {
            return Err(invalid("scheduler.max_attempts", "must be at least 1"));
        }
        let seeds = match (self.seed, &self.seeds) {
            (Some(seed), None) => vec![seed],
            (None, Some(seeds)) => {
                if seeds.is_empty() {
                    return Err(invalid("seeds", "needs at least one seed"));
                }
                if let Some(i) = (1..seeds.len()).find(|&i| seeds[..i].contains(&seeds[i])) {
                    return Err(invalid("seeds", format!("{} is listed twice", seeds[i])));
                }
                seeds.clone()
            }
            (Some(_), Some(_)) => return Err(invalid("seeds", "give `seed` or `seeds`, not both")),
            (None, None) => {
                return Err(invalid(
                    "seed",
                    "missing: give `seed = N` or `seeds = [..]`",
                ));
            }
        };
        let parts: Vec<&'static str> = [
            self.transfer_matrix.as_ref().map(|_| "transfer_matrix"),
            self.affinity_matrix.as_ref().map(|_| "affinity_matrix"),
            self.ata.as_ref().map(|_| "ata"),
            self.lfs_demos.as_ref().map(|_| "lfs_demos"),
            self.multitask_complement
                .as_ref()
                .map(|_| "multitask_complement"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if let Some(s) = &self.synthetic {
            if let Some(other) = parts
                .first()
                .copied()
                .or(self.scale.as_ref().map(|_| "scale"))
            {
                return Err(invalid(
                    other,
                    "a [synthetic] experiment has no other sections",
                ));
            }
            if s.sources == 0 {
                return Err(invalid("synthetic.sources", "must be at least 1"));
            }
            return Ok((ExperimentKind::Synthetic(s.clone()), seeds));
        }
        let Some(scale) = &self.scale else {
            return Err(match parts.first() {
                Some(part) => invalid(
                    "scale",
                    format!("[{part}] needs a [scale] section (tasks and scales)"),
                ),
                None => invalid(
                    "scale",
                    "the file names no experiment: add [synthetic], or [scale] and at least one of [transfer_matrix], [affinity_matrix], [ata], [lfs_demos], [multitask_complement]",
                ),
            });
        };
        if parts.is_empty() {
            return Err(invalid(
                "scale",
                "[scale] alone runs nothing: add at least one of [transfer_matrix], [affinity_matrix], [ata], [lfs_demos], [multitask_complement]",
            ));
        }
        check_scale(scale)?;
        let n = scale.tasks.len() as u32;
        let affinity = match &self.affinity_matrix {
            Some(a) => Some(check_affinity(a, scale)?),
            None => None,
        };
        let ata = match &self.ata {
            Some(ata) => {
                let Some(affinity) = &affinity else {
                    return Err(invalid(
                        "ata",
                        "needs [affinity_matrix]: its arms pick sources by affinity",
                    ));
                };
                Some(check_ata(ata, affinity, scale)?)
            }
            None => None,
        };
        if let Some(t) = &self.transfer_matrix
            && !(0.0..=1.0).contains(&t.competence_floor)
        {
            return Err(invalid(
                "transfer_matrix.competence_floor",
                format!("{} is not a success rate in [0, 1]", t.competence_floor),
            ));
        }
        if let Some(ata) = &self.ata {
            if n < 2 {
                return Err(invalid("scale.tasks", "[ata] needs at least two tasks"));
            }
            let sources = |field: &'static str, k: u32| {
                if (1..n).contains(&k) {
                    Ok(())
                } else {
                    Err(invalid(
                        field,
                        format!("{k} sources: a target has 1 to {} other tasks", n - 1),
                    ))
                }
            };
            sources("ata.k", ata.k)?;
            sources("ata.random", ata.random)?;
            for &k in &ata.top {
                sources("ata.top", k)?;
            }
        }
        let lfs = match &self.lfs_demos {
            Some(l) => {
                if l.demos.is_empty() || l.demos.contains(&0) {
                    return Err(invalid(
                        "lfs_demos.demos",
                        "needs demo counts of at least 1",
                    ));
                }
                let epochs = l.epochs.unwrap_or(scale.pretrain_epochs);
                at_least_one(&[("lfs_demos.epochs", epochs)])?;
                Some(Lfs {
                    demos: l.demos.clone(),
                    epochs,
                    epoch_eval_trials: l.epoch_eval_trials,
                })
            }
            None => None,
        };
        let complement = match &self.multitask_complement {
            Some(c) => {
                if n < 2 {
                    return Err(invalid(
                        "scale.tasks",
                        "[multitask_complement] needs at least two tasks (a target and its complement)",
                    ));
                }
                let target_demos = c.target_demos.unwrap_or(scale.source_demos);
                at_least_one(&[("multitask_complement.target_demos", target_demos)])?;
                Some(Complement { target_demos })
            }
            None => None,
        };
        let paper = Paper {
            scale: scale.clone(),
            transfer_matrix: self.transfer_matrix.clone(),
            affinity,
            ata,
            lfs,
            complement,
        };
        Ok((ExperimentKind::Paper(Box::new(paper)), seeds))
    }
}

/// `[affinity_matrix]` into the methods the workers run.
fn check_affinity(a: &AffinityMatrix, scale: &Scale) -> Result<Affinity, ExperimentError> {
    let methods = match &a.methods {
        None => {
            let Some(step_size) = a.step_size else {
                return Err(invalid(
                    "affinity_matrix.step_size",
                    "missing: it sets the scale of every score (or list `methods`)",
                ));
            };
            vec![MethodConfig {
                name: "lookahead".into(),
                kind: MethodKind::Lookahead,
                trajectories: a.trajectories,
                steps: a.steps,
                step_size: Some(step_size),
                optimizer: a.optimizer,
                params: ParamSubset::All,
                loss: LossName::Nll,
                min_std: None,
            }]
        }
        Some(methods) => {
            if methods.is_empty() {
                return Err(invalid(
                    "affinity_matrix.methods",
                    "needs at least one method",
                ));
            }
            methods.clone()
        }
    };
    let mut checked = Vec::new();
    for (i, m) in methods.iter().enumerate() {
        if !is_key_chunk(&m.name) || methods[..i].iter().any(|o| o.name == m.name) {
            return Err(invalid(
                "affinity_matrix.methods.name",
                format!(
                    "{:?} must be a unique name of letters, digits, `_` or `-`",
                    m.name
                ),
            ));
        }
        if m.trajectories > scale.source_demos {
            return Err(invalid(
                "affinity_matrix.trajectories",
                format!(
                    "{} is more than scale.source_demos = {}",
                    m.trajectories, scale.source_demos
                ),
            ));
        }
        let data = if m.trajectories == 0 {
            LookaheadData::Full
        } else {
            LookaheadData::Sampled {
                trajectories: m.trajectories,
            }
        };
        let step = |kind: &str| match m.step_size {
            Some(s) => check_rate("affinity_matrix.step_size", s).map(|()| s),
            None => Err(invalid(
                "affinity_matrix.step_size",
                format!("method {:?} ({kind}) needs a step_size", m.name),
            )),
        };
        let kind = match m.kind {
            MethodKind::Lookahead => {
                at_least_one(&[("affinity_matrix.steps", m.steps)])?;
                AffinityKind::Lookahead {
                    data,
                    steps: m.steps,
                    step_size: step("lookahead")?,
                    optimizer: m.optimizer,
                }
            }
            MethodKind::Tag => AffinityKind::Tag {
                data,
                step_size: step("tag")?,
            },
            MethodKind::Cosine => AffinityKind::Cosine { data },
        };
        let loss = match (m.loss, m.min_std) {
            (LossName::Nll, None) => AffinityLoss::Nll,
            (LossName::ModeMse, None) => AffinityLoss::ModeMse,
            (LossName::FlooredNll, Some(min_std)) => {
                check_rate("affinity_matrix.min_std", min_std)?;
                AffinityLoss::FlooredNll { min_std }
            }
            (LossName::FlooredNll, None) => {
                return Err(invalid(
                    "affinity_matrix.min_std",
                    "floored_nll needs min_std",
                ));
            }
            (_, Some(_)) => {
                return Err(invalid(
                    "affinity_matrix.min_std",
                    "only the floored_nll loss takes min_std",
                ));
            }
        };
        checked.push(AffinityMethod {
            name: m.name.clone(),
            kind,
            params: m.params,
            loss,
        });
    }
    let mut checkpoints = a.checkpoints.clone();
    if checkpoints.is_empty()
        || checkpoints.iter().any(|f| !(*f > 0.0 && *f <= 1.0))
        || (1..checkpoints.len()).any(|i| checkpoints[i] <= checkpoints[i - 1])
    {
        return Err(invalid(
            "affinity_matrix.checkpoints",
            "needs ascending fractions of pre-training in (0, 1]",
        ));
    }
    checkpoints.dedup();
    Ok(Affinity {
        methods: checked,
        checkpoints,
        few_shot_target: a.few_shot_target,
    })
}

/// `[ata]` checked against the affinity's methods.
fn check_ata(ata: &AtaConfig, affinity: &Affinity, scale: &Scale) -> Result<Ata, ExperimentError> {
    let method = match &ata.method {
        Some(name) => {
            if !affinity.methods.iter().any(|m| &m.name == name) {
                let known: Vec<&str> = affinity.methods.iter().map(|m| m.name.as_str()).collect();
                return Err(invalid(
                    "ata.method",
                    format!("no affinity method {name:?}; methods: {}", known.join(", ")),
                ));
            }
            name.clone()
        }
        None => affinity.methods[0].name.clone(),
    };
    if ata.multi_equal_epochs && scale.pretrain_steps.is_none() {
        return Err(invalid(
            "ata.multi_equal_epochs",
            "needs scale.pretrain_steps: without a step budget Multi already trains for pretrain_epochs",
        ));
    }
    Ok(Ata {
        k: ata.k,
        top: ata.top.clone(),
        random: ata.random,
        score: ata.score,
        method,
        multi_equal_epochs: ata.multi_equal_epochs,
    })
}

/// Every `(field, value)` must be at least 1.
fn at_least_one(fields: &[(&'static str, u32)]) -> Result<(), ExperimentError> {
    match fields.iter().find(|(_, value)| *value == 0) {
        Some((field, _)) => Err(invalid(field, "must be at least 1")),
        None => Ok(()),
    }
}

fn check_rate(field: &'static str, value: f64) -> Result<(), ExperimentError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("{value} is not a positive rate")))
    }
}

fn check_tasks(field: &'static str, tasks: &[String]) -> Result<(), ExperimentError> {
    if tasks.is_empty() {
        return Err(invalid(field, "needs at least one task"));
    }
    for (i, task) in tasks.iter().enumerate() {
        if !TASK_NAMES.contains(&task.as_str()) {
            return Err(invalid(
                field,
                format!(
                    "unknown task {task:?}; known tasks: {}",
                    TASK_NAMES.join(", ")
                ),
            ));
        }
        if tasks[..i].contains(task) {
            return Err(invalid(field, format!("{task:?} is listed twice")));
        }
    }
    Ok(())
}

fn check_scale(s: &Scale) -> Result<(), ExperimentError> {
    check_tasks("scale.tasks", &s.tasks)?;
    at_least_one(&[
        ("scale.source_demos", s.source_demos),
        ("scale.target_demos", s.target_demos),
        ("scale.pretrain_epochs", s.pretrain_epochs),
        ("scale.finetune_epochs", s.finetune_epochs),
        ("scale.eval_trials", s.eval_trials),
        ("scale.batch_size", s.batch_size),
        ("scale.chunk", s.chunk),
    ])?;
    if s.record_rollouts > s.eval_trials {
        return Err(invalid(
            "scale.record_rollouts",
            format!(
                "{} is more than eval_trials = {}",
                s.record_rollouts, s.eval_trials
            ),
        ));
    }
    if s.pretrain_steps == Some(0) {
        return Err(invalid("scale.pretrain_steps", "must be at least 1"));
    }
    if let Some(decay) = s.ema
        && !(decay > 0.0 && decay < 1.0)
    {
        return Err(invalid("scale.ema", format!("{decay} is not in (0, 1)")));
    }
    if let Some(min_std) = s.min_std
        && !(min_std > 0.0 && min_std < 1.0)
    {
        return Err(invalid(
            "scale.min_std",
            format!("{min_std} is not in (0, 1)"),
        ));
    }
    if !(0.0..=1.0).contains(&s.perturb) {
        return Err(invalid(
            "scale.perturb",
            format!("{} is not in [0, 1]", s.perturb),
        ));
    }
    check_rate("scale.lr", s.lr)?;
    check_rate("scale.finetune_lr", s.finetune_lr)?;
    if let Some(min) = s.finetune_lr_min {
        check_rate("scale.finetune_lr_min", min)?;
        if min > s.finetune_lr {
            return Err(invalid(
                "scale.finetune_lr_min",
                format!("{min} is above finetune_lr = {}", s.finetune_lr),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small paper experiment with every part.
    pub(crate) const ALL: &str = r#"
name = "t"
seed = 1
[scale]
tasks = ["milk", "butter", "ketchup"]
source_demos = 5
target_demos = 2
pretrain_epochs = 1
finetune_epochs = 1
epoch_eval_trials = 0
eval_trials = 2
[transfer_matrix]
[affinity_matrix]
step_size = 0.01
[ata]
top = [1, 2]
random = 2
[lfs_demos]
demos = [2, 5]
[multitask_complement]
"#;

    fn error_of(text: &str) -> String {
        match Experiment::parse(text) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(err) => err.to_string(),
        }
    }

    #[test]
    fn parses_every_part_with_defaults() {
        let e = Experiment::parse(ALL).unwrap();
        assert_eq!(e.seeds, [1]);
        let p = e.paper().unwrap();
        assert_eq!(p.transfer_matrix.as_ref().unwrap().competence_floor, 0.8);
        let a = p.affinity.as_ref().unwrap();
        assert!(
            matches!(
                a.methods[..],
                [AffinityMethod {
                    kind: AffinityKind::Lookahead {
                        data: LookaheadData::Sampled { trajectories: 2 },
                        steps: 5,
                        ..
                    },
                    ..
                }]
            ),
            "the paper's k and n: {:?}",
            a.methods
        );
        assert!(a.few_shot_target, "Algorithm 1 by default");
        assert_eq!(a.checkpoints, [1.0]);
        let ata = p.ata.as_ref().unwrap();
        assert_eq!((ata.k, ata.score), (1, Score::SignSafe));
        assert_eq!(ata.method, "lookahead");
        // LIBERO's fine-tune rate and at least ten selection rollouts.
        assert_eq!(
            (p.scale.finetune_lr, p.scale.finetune_lr_min()),
            (1e-4, 1e-5)
        );
        assert_eq!(p.scale.epoch_eval_trials, 0, "as the file says");
        assert_eq!(p.scale.pretrain_budget(), Budget::Epochs(1));
        assert_eq!(p.lfs.as_ref().unwrap().epochs, 1, "scale.pretrain_epochs");
        assert_eq!(p.complement.as_ref().unwrap().target_demos, 5);
        assert_eq!(p.dataset_demos(), 5);
        let s = Experiment::parse(
            "name = \"s\"\nseeds = [3, 4]\n[synthetic]\nsources = 2\ntargets = 3\npretrain_ms = 1\nfinetune_ms = 1\n",
        )
        .unwrap();
        assert!(matches!(s.kind, ExperimentKind::Synthetic(_)));
        assert_eq!(s.seeds, [3, 4]);
    }

    #[test]
    fn bad_input_names_the_field() {
        let cases = [
            (ALL.replace("eval_trials = 2", "eval_trials = 2\nrollouts = 3"), "rollouts"),
            (ALL.replace("\"butter\"", "\"buter\""), "scale.tasks"),
            (ALL.replace("eval_trials = 2", "eval_trials = 0"), "scale.eval_trials"),
            (ALL.replace("name = \"t\"", "name = \"a/b\""), "name:"),
            (ALL.replace("seed = 1", "seed = \"one\""), "seed"),
            (ALL.replace("seed = 1", "seed = 1\nseeds = [2]"), "seeds:"),
            (ALL.replace("seed = 1", "seeds = [2, 2]"), "seeds:"),
            (ALL.replace("seed = 1", ""), "seed:"),
            (ALL.replace("step_size = 0.01\n", ""), "step_size"),
            (ALL.replace("top = [1, 2]", "top = [1, 3]"), "ata.top:"),
            (ALL.replace("random = 2", "random = 0"), "ata.random:"),
            (ALL.replace("[affinity_matrix]\nstep_size = 0.01\n", ""), "ata:"),
            (ALL.replace("demos = [2, 5]", "demos = [0]"), "lfs_demos.demos:"),
            (ALL.replace("source_demos = 5", "source_demos = 1"), "affinity_matrix.trajectories:"),
            (ALL.replace("[transfer_matrix]", "[transfer_matrix]\ntasks = []"), "tasks"),
            ("name = \"x\"\nseed = 1\n".to_owned(), "[synthetic], or [scale]"),
            (ALL.replace("[scale]", "[synthetic]\nsources = 1\ntargets = 0\npretrain_ms = 0\nfinetune_ms = 0\n[scale]"), "no other sections"),
        ];
        for (text, expected) in cases {
            let msg = error_of(&text);
            assert!(msg.contains(expected), "{expected:?} not in {msg:?}");
        }
        let unknown = error_of(&ALL.replace("\"butter\"", "\"buter\""));
        assert!(
            unknown.contains("buter") && unknown.contains("ketchup"),
            "{unknown}"
        );
    }

    #[test]
    fn every_shipped_experiment_file_is_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
        let mut checked = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let e = Experiment::read(&path)
                    .unwrap_or_else(|err| panic!("{}: {err}", path.display()));
                assert!(!crate::plan::plan(&e).is_empty());
                checked += 1;
            }
        }
        assert!(checked >= 3, "{checked} experiment files");
    }
}
