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
//! top = [1, 2]              # Top-k arms, at most the other tasks (default [1, 3, 5])
//! random = 1                # sources of the Random arm (default 3)
//! [lfs_demos]               # learning from scratch with several demo counts
//! demos = [5, 10, 25, 50]
//! [multitask_complement]    # every other task, then the target's full data
//! [analysis]                # named before the run: the report's headline
//! primary = "ata_minus_same_spot"
//! ```
//!
//! Three files below this one, each one step of that path: [`file`] is the
//! TOML as written (serde types and their defaults), `check` refuses what
//! cannot run, naming the field, section by section, and [`checked`] is
//! what the planner reads, every default filled in.

mod check;
pub mod checked;
pub mod file;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use ata_common::ids::RunId;
use ata_common::protocol::jobs::Numerics;

pub use checked::{Affinity, Ata, Complement, ExperimentKind, Lfs, Paper};
pub use file::{
    AffinityMatrix, AnalysisSection, AtaConfig, ExperimentConfig, LfsDemos, LossName, MethodConfig,
    MethodKind, MultitaskComplement, Primary, Scale, SchedulerSection, Score, Seeds,
    SyntheticConfig, TransferMatrix,
};

use crate::scheduler::SchedulerConfig;

/// Why an experiment was refused: the one error of reading, parsing and
/// checking it.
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
    /// The text alone, without a file (it names the field).
    #[error(transparent)]
    Toml(toml::de::Error),
    #[error("{field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
}

#[derive(Debug, Clone)]
pub struct Experiment {
    pub config: ExperimentConfig,
    pub kind: ExperimentKind,
    /// `seed`, or `seeds`: never empty.
    pub seeds: Vec<u64>,
    pub text: String,
    /// The arithmetic its training and affinity jobs are planned with: this
    /// build's newest for a new run; a resume plans its log's, `ata run
    /// --numerics` an older one.
    pub numerics: Numerics,
}

impl Experiment {
    pub fn read(path: &Path) -> Result<Self, ExperimentError> {
        let text = std::fs::read_to_string(path).map_err(|source| ExperimentError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text).map_err(|err| match err {
            ExperimentError::Toml(source) => ExperimentError::Parse {
                path: path.to_owned(),
                source,
            },
            other => other,
        })
    }

    /// Parses and checks an experiment's text.
    pub fn parse(text: &str) -> Result<Self, ExperimentError> {
        let config: ExperimentConfig = toml::from_str(text).map_err(ExperimentError::Toml)?;
        let (kind, seeds) = config.check()?;
        Ok(Self {
            config,
            kind,
            seeds,
            text: text.to_owned(),
            numerics: Numerics::CURRENT,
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
