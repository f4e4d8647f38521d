//! An experiment once checked: its parts with every default filled in and
//! the affinity methods as the workers run them. The planner and the
//! report read these, never the file's types directly.

use ata_common::protocol::jobs::AffinityMethod;

use super::file::{Primary, Scale, Score, SyntheticConfig, TransferMatrix};

#[derive(Debug, Clone, PartialEq)]
pub struct Paper {
    pub scale: Scale,
    pub transfer_matrix: Option<TransferMatrix>,
    pub affinity: Option<Affinity>,
    pub ata: Option<Ata>,
    pub lfs: Option<Lfs>,
    pub complement: Option<Complement>,
    /// `[analysis] primary`, checked against the sections it reads.
    pub primary: Option<Primary>,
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
