//! Experiment files: TOML under `experiments/`, one section per kind.
//!
//! ```toml
//! name = "smoke"
//! seed = 7
//!
//! [synthetic]        # or [transfer]
//! sources = 2
//! targets = 2
//! pretrain_ms = 200
//! finetune_ms = 100
//! ```

use std::path::{Path, PathBuf};

use ata_common::ids::{RunId, TASK_NAMES, is_key_chunk};
use ata_common::protocol::Backend;
use ata_common::protocol::jobs::{LookaheadOptimizer, ModelSize};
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
    pub seed: u64,
    #[serde(default)]
    pub scheduler: SchedulerSection,
    /// Fixed-duration jobs: the orchestrator's benchmark and tests.
    pub synthetic: Option<SyntheticConfig>,
    /// Pre-train on each source, fine-tune on each target, evaluate.
    pub transfer: Option<TransferConfig>,
    /// The TAG look-ahead affinity between every pair of tasks.
    pub affinity: Option<AffinityConfig>,
    /// Learning from scratch with several demo counts (the paper's table 1).
    pub lfs_demos: Option<LfsDemosConfig>,
    /// Pre-training on every other task, then fine-tuning (table 2).
    pub multitask_complement: Option<ComplementConfig>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LfsDemosConfig {
    pub tasks: Vec<String>,
    /// Demo counts to train on (the paper: 5, 10, 25, 50).
    pub demos: Vec<u32>,
    pub epochs: u32,
    /// Rollouts after every epoch (best epoch kept); 0 keeps the last.
    pub epoch_eval_trials: u32,
    pub eval_trials: u32,
    #[serde(default = "default_model")]
    pub model: ModelSize,
    #[serde(default = "default_batch")]
    pub batch_size: u32,
    #[serde(default = "default_lr")]
    pub lr: f64,
    pub backend: Option<Backend>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComplementConfig {
    /// Each task is a target once; its complement is every other one.
    pub tasks: Vec<String>,
    pub source_demos: u32,
    pub target_demos: u32,
    pub pretrain_epochs: u32,
    pub finetune_epochs: u32,
    pub epoch_eval_trials: u32,
    pub eval_trials: u32,
    #[serde(default = "default_model")]
    pub model: ModelSize,
    #[serde(default = "default_batch")]
    pub batch_size: u32,
    #[serde(default = "default_lr")]
    pub lr: f64,
    pub backend: Option<Backend>,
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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferConfig {
    /// Task names (see `ata-worker suite list`); each is a source and a target.
    pub tasks: Vec<String>,
    /// Demonstrations of a source for its pre-training.
    pub source_demos: u32,
    /// Demonstrations of a target for fine-tuning.
    pub target_demos: u32,
    pub pretrain_epochs: u32,
    pub finetune_epochs: u32,
    /// Rollouts after every fine-tuning epoch (the best epoch is kept); 0
    /// keeps the last epoch.
    pub epoch_eval_trials: u32,
    /// Rollouts of the final evaluation.
    pub eval_trials: u32,
    #[serde(default = "default_model")]
    pub model: ModelSize,
    #[serde(default = "default_batch")]
    pub batch_size: u32,
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Run training only on workers of this backend (default: any).
    pub backend: Option<Backend>,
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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AffinityConfig {
    /// Task names; each is a source row and a target column.
    pub tasks: Vec<String>,
    /// Demonstrations per task for the multitask pre-training, and the
    /// pool the look-ahead draws source trajectories from.
    pub source_demos: u32,
    /// Demonstrations of each target whose loss is measured.
    pub target_demos: u32,
    pub pretrain_epochs: u32,
    /// Trajectories per look-ahead (the paper: k = 2); 0 steps on every
    /// source demonstration.
    #[serde(default = "default_trajectories")]
    pub trajectories: u32,
    /// Look-ahead steps (the paper: n = 5).
    #[serde(default = "default_steps")]
    pub steps: u32,
    /// Look-ahead step size alpha (no default: it sets the scale of every
    /// score).
    pub step_size: f64,
    #[serde(default = "default_optimizer")]
    pub optimizer: LookaheadOptimizer,
    #[serde(default = "default_model")]
    pub model: ModelSize,
    #[serde(default = "default_batch")]
    pub batch_size: u32,
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Run training and look-aheads only on workers of this backend.
    pub backend: Option<Backend>,
}

fn default_trajectories() -> u32 {
    2
}
fn default_steps() -> u32 {
    5
}
fn default_optimizer() -> LookaheadOptimizer {
    LookaheadOptimizer::Sgd
}

/// What an experiment is, once checked.
#[derive(Debug, Clone, PartialEq)]
pub enum ExperimentKind {
    Synthetic(SyntheticConfig),
    Transfer(TransferConfig),
    Affinity(AffinityConfig),
    LfsDemos(LfsDemosConfig),
    MultitaskComplement(ComplementConfig),
}

/// A checked experiment and its file's text (kept verbatim in the run log).
#[derive(Debug, Clone)]
pub struct Experiment {
    pub config: ExperimentConfig,
    pub kind: ExperimentKind,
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
        let kind = config.check().map_err(ParseError::Invalid)?;
        Ok(Self {
            config,
            kind,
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
    fn check(&self) -> Result<ExperimentKind, ExperimentError> {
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
        let given: Vec<&'static str> = [
            self.synthetic.as_ref().map(|_| "synthetic"),
            self.transfer.as_ref().map(|_| "transfer"),
            self.affinity.as_ref().map(|_| "affinity"),
            self.lfs_demos.as_ref().map(|_| "lfs_demos"),
            self.multitask_complement
                .as_ref()
                .map(|_| "multitask_complement"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if given.len() > 1 {
            return Err(invalid(
                given[1],
                format!(
                    "one experiment kind per file: [{}] are given",
                    given.join("] and [")
                ),
            ));
        }
        if let Some(s) = &self.synthetic {
            if s.sources == 0 {
                return Err(invalid("synthetic.sources", "must be at least 1"));
            }
            return Ok(ExperimentKind::Synthetic(s.clone()));
        }
        if let Some(t) = &self.transfer {
            check_transfer(t)?;
            return Ok(ExperimentKind::Transfer(t.clone()));
        }
        if let Some(a) = &self.affinity {
            check_tasks("affinity.tasks", &a.tasks)?;
            at_least_one(&[
                ("affinity.source_demos", a.source_demos),
                ("affinity.target_demos", a.target_demos),
                ("affinity.pretrain_epochs", a.pretrain_epochs),
                ("affinity.steps", a.steps),
                ("affinity.batch_size", a.batch_size),
            ])?;
            if a.trajectories > a.source_demos {
                return Err(invalid(
                    "affinity.trajectories",
                    format!(
                        "{} is more than source_demos = {}",
                        a.trajectories, a.source_demos
                    ),
                ));
            }
            check_rate("affinity.step_size", a.step_size)?;
            check_rate("affinity.lr", a.lr)?;
            return Ok(ExperimentKind::Affinity(a.clone()));
        }
        if let Some(l) = &self.lfs_demos {
            check_tasks("lfs_demos.tasks", &l.tasks)?;
            if l.demos.is_empty() || l.demos.contains(&0) {
                return Err(invalid(
                    "lfs_demos.demos",
                    "needs demo counts of at least 1",
                ));
            }
            at_least_one(&[
                ("lfs_demos.epochs", l.epochs),
                ("lfs_demos.eval_trials", l.eval_trials),
                ("lfs_demos.batch_size", l.batch_size),
            ])?;
            check_rate("lfs_demos.lr", l.lr)?;
            return Ok(ExperimentKind::LfsDemos(l.clone()));
        }
        if let Some(c) = &self.multitask_complement {
            check_tasks("multitask_complement.tasks", &c.tasks)?;
            if c.tasks.len() < 2 {
                return Err(invalid(
                    "multitask_complement.tasks",
                    "needs at least two tasks (a target and its complement)",
                ));
            }
            at_least_one(&[
                ("multitask_complement.source_demos", c.source_demos),
                ("multitask_complement.target_demos", c.target_demos),
                ("multitask_complement.pretrain_epochs", c.pretrain_epochs),
                ("multitask_complement.finetune_epochs", c.finetune_epochs),
                ("multitask_complement.eval_trials", c.eval_trials),
                ("multitask_complement.batch_size", c.batch_size),
            ])?;
            check_rate("multitask_complement.lr", c.lr)?;
            return Ok(ExperimentKind::MultitaskComplement(c.clone()));
        }
        Err(invalid(
            "synthetic",
            "the file names no experiment kind: add a [synthetic], [transfer], [affinity], [lfs_demos] or [multitask_complement] section",
        ))
    }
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

fn check_transfer(t: &TransferConfig) -> Result<(), ExperimentError> {
    check_tasks("transfer.tasks", &t.tasks)?;
    at_least_one(&[
        ("transfer.source_demos", t.source_demos),
        ("transfer.target_demos", t.target_demos),
        ("transfer.pretrain_epochs", t.pretrain_epochs),
        ("transfer.finetune_epochs", t.finetune_epochs),
        ("transfer.eval_trials", t.eval_trials),
        ("transfer.batch_size", t.batch_size),
    ])?;
    check_rate("transfer.lr", t.lr)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRANSFER: &str = r#"
name = "t"
seed = 1
[transfer]
tasks = ["milk", "butter"]
source_demos = 5
target_demos = 2
pretrain_epochs = 1
finetune_epochs = 1
epoch_eval_trials = 0
eval_trials = 2
"#;

    #[test]
    fn parses_every_kind() {
        let e = Experiment::parse(TRANSFER).unwrap();
        assert!(matches!(e.kind, ExperimentKind::Transfer(_)));
        let s = Experiment::parse(
            "name = \"s\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 3\npretrain_ms = 1\nfinetune_ms = 1\n",
        )
        .unwrap();
        assert!(matches!(s.kind, ExperimentKind::Synthetic(_)));
        let a = Experiment::parse(AFFINITY).unwrap();
        let ExperimentKind::Affinity(cfg) = &a.kind else {
            panic!("{:?}", a.kind)
        };
        assert_eq!(
            (cfg.trajectories, cfg.steps),
            (2, 5),
            "the paper's k and n by default"
        );
        let both = format!(
            "{TRANSFER}\n[affinity]\ntasks = [\"milk\"]\nsource_demos = 2\ntarget_demos = 1\npretrain_epochs = 1\nstep_size = 0.1\n"
        );
        assert!(error_of(&both).contains("one experiment kind per file"));
        let no_alpha = AFFINITY.replace("step_size = 0.01\n", "");
        assert!(error_of(&no_alpha).contains("step_size"));
        let too_many = AFFINITY.replace("source_demos = 5", "source_demos = 1");
        assert!(error_of(&too_many).starts_with("affinity.trajectories"));
    }

    const AFFINITY: &str = r#"
name = "a"
seed = 1
[affinity]
tasks = ["milk", "butter"]
source_demos = 5
target_demos = 2
pretrain_epochs = 1
step_size = 0.01
"#;

    fn error_of(text: &str) -> String {
        match Experiment::parse(text) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(err) => err.to_string(),
        }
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
        assert!(checked >= 5, "{checked} experiment files");
    }

    #[test]
    fn bad_input_names_the_field() {
        let unknown_field = TRANSFER.replace("eval_trials = 2", "eval_trials = 2\nrollouts = 3");
        assert!(error_of(&unknown_field).contains("rollouts"));
        let unknown_task = TRANSFER.replace("\"butter\"", "\"buter\"");
        let msg = error_of(&unknown_task);
        assert!(
            msg.contains("transfer.tasks") && msg.contains("buter") && msg.contains("ketchup"),
            "{msg}"
        );
        let zero = TRANSFER.replace("eval_trials = 2", "eval_trials = 0");
        assert!(error_of(&zero).contains("transfer.eval_trials"));
        let bad_name = TRANSFER.replace("name = \"t\"", "name = \"a/b\"");
        assert!(error_of(&bad_name).starts_with("name:"));
        assert!(
            error_of("name = \"x\"\nseed = 1\n")
                .contains("[affinity], [lfs_demos] or [multitask_complement]")
        );
        let wrong_type = TRANSFER.replace("seed = 1", "seed = \"one\"");
        assert!(error_of(&wrong_type).contains("seed"));
    }
}
