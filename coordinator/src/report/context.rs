//! What the report computes from the job results before it writes a word:
//! success estimates over seeds, the arms of a table, and each replicate's
//! transfer, competence and affinity matrices, every cell found by the
//! planner's own ids.

use std::collections::BTreeMap;

use ata_common::ids::{JobId, TaskId};
use ata_common::protocol::JobOutput;
use ata_common::stats::wilson95;

use super::analysis::Matrix;
use crate::experiment::{Paper, Score};
use crate::plan::Replicate;

/// A success rate over seeds: pooled counts, and the mean with its 95%
/// interval (Wilson's for one seed, Student's t over per-seed rates for
/// several).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    pub successes: u32,
    pub trials: u32,
    pub seeds: usize,
}

impl Estimate {
    /// From (successes, trials) per seed; `None` without any.
    pub fn of(per_seed: &[(u32, u32)]) -> Option<Self> {
        let per_seed: Vec<(u32, u32)> = per_seed.iter().copied().filter(|(_, n)| *n > 0).collect();
        if per_seed.is_empty() {
            return None;
        }
        let successes = per_seed.iter().map(|(k, _)| k).sum();
        let trials = per_seed.iter().map(|(_, n)| n).sum();
        let n = per_seed.len();
        if n == 1 {
            let (lo, hi) = wilson95(successes, trials);
            return Some(Self {
                mean: f64::from(successes) / f64::from(trials),
                lo,
                hi,
                successes,
                trials,
                seeds: 1,
            });
        }
        let rates: Vec<f64> = per_seed
            .iter()
            .map(|(k, t)| f64::from(*k) / f64::from(*t))
            .collect();
        // With equal trials per seed the mean is the pooled rate, taken as
        // one division so that equal counts give bit-equal means however
        // the seeds are ordered.
        let equal = per_seed.iter().all(|(_, t)| *t == per_seed[0].1);
        let mean = if equal {
            f64::from(successes) / f64::from(trials)
        } else {
            rates.iter().sum::<f64>() / n as f64
        };
        let var = rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let t = ata_common::stats::t_quantile(0.975, (n - 1) as f64);
        let half = t * (var / n as f64).sqrt();
        Some(Self {
            mean,
            lo: (mean - half).max(0.0),
            hi: (mean + half).min(1.0),
            successes,
            trials,
            seeds: n,
        })
    }

    pub(super) fn cells(&self) -> String {
        format!(
            "{:.3} | [{:.2}, {:.2}] | {}/{}",
            self.mean, self.lo, self.hi, self.successes, self.trials
        )
    }
}

/// (successes, trials) of an evaluation job, if it finished.
pub(super) fn counts(outputs: &BTreeMap<JobId, JobOutput>, job: &JobId) -> Option<(u32, u32)> {
    match outputs.get(job) {
        Some(JobOutput::Evaluate {
            successes, trials, ..
        }) => Some((*successes, *trials)),
        _ => None,
    }
}

/// An arm of a table: per replicate and target, the evaluation job that
/// measures it (`None` when it cannot be planned yet, e.g. before the
/// affinity).
pub(super) struct Arm {
    pub(super) name: String,
    pub(super) paper: Option<f64>,
    pub(super) jobs: Vec<Vec<Option<JobId>>>,
}

/// A run's experiment, replicates and results: what every section reads.
pub(super) struct Ctx<'a> {
    pub(super) paper: &'a Paper,
    pub(super) reps: Vec<Replicate>,
    pub(super) outputs: &'a BTreeMap<JobId, JobOutput>,
}

impl Ctx<'_> {
    pub(super) fn tasks(&self) -> &[TaskId] {
        &self.paper.scale.tasks
    }

    /// An arm whose job per (replicate, target) is `job`.
    pub(super) fn arm(
        &self,
        name: impl Into<String>,
        paper: Option<f64>,
        job: impl Fn(&Replicate, TaskId) -> Option<JobId>,
    ) -> Arm {
        Arm {
            name: name.into(),
            paper,
            jobs: self
                .reps
                .iter()
                .map(|rep| self.tasks().iter().map(|&t| job(rep, t)).collect())
                .collect(),
        }
    }

    /// Pooled over targets per replicate; a replicate missing a target is
    /// left out (and the row says how many targets it has).
    pub(super) fn pooled(&self, arm: &Arm) -> (Option<Estimate>, usize) {
        let mut per_seed = Vec::new();
        let mut complete_targets = usize::MAX;
        for jobs in &arm.jobs {
            let cells: Vec<(u32, u32)> = jobs
                .iter()
                .filter_map(|j| j.as_ref().and_then(|j| counts(self.outputs, j)))
                .collect();
            complete_targets = complete_targets.min(cells.len());
            if cells.len() == jobs.len() {
                per_seed.push((
                    cells.iter().map(|c| c.0).sum(),
                    cells.iter().map(|c| c.1).sum(),
                ));
            }
        }
        (
            Estimate::of(&per_seed),
            complete_targets.min(self.tasks().len()),
        )
    }

    /// One target's estimate over replicates.
    pub(super) fn cell(&self, arm: &Arm, target: usize) -> Option<Estimate> {
        let per_seed: Vec<(u32, u32)> = arm
            .jobs
            .iter()
            .filter_map(|jobs| jobs[target].as_ref().and_then(|j| counts(self.outputs, j)))
            .collect();
        Estimate::of(&per_seed)
    }

    /// `cell(source, target)` for every cell of a source-by-target matrix.
    fn each_pair(&self, cell: impl Fn(TaskId, TaskId) -> Option<f64>) -> Matrix {
        let tasks = self.tasks();
        tasks
            .iter()
            .map(|&source| tasks.iter().map(|&target| cell(source, target)).collect())
            .collect()
    }

    /// `rate[source][target]` of the transfer matrix, mean over replicates.
    pub(super) fn transfer_rates(&self) -> Vec<Vec<Option<f64>>> {
        self.each_pair(|source, target| {
            let per_seed: Vec<(u32, u32)> = self
                .reps
                .iter()
                .filter_map(|rep| {
                    let job = rep.few_shot_eval(self.paper, &[source], target);
                    counts(self.outputs, &job)
                })
                .collect();
            Estimate::of(&per_seed).map(|e| e.mean)
        })
    }

    /// One replicate's transfer matrix: success rates.
    pub(super) fn transfer_of(&self, rep: &Replicate) -> Matrix {
        self.each_pair(|source, target| {
            let job = rep.few_shot_eval(self.paper, &[source], target);
            counts(self.outputs, &job).map(|(k, n)| f64::from(k) / f64::from(n.max(1)))
        })
    }

    /// One replicate's affinity matrix by `method` and `score`.
    pub(super) fn affinity_of(&self, rep: &Replicate, method: &str, score: Score) -> Matrix {
        rep.affinity_matrix(self.paper, method, self.outputs)
            .iter()
            .map(|row| {
                row.iter()
                    .map(|e| e.as_ref().map(|e| score.of(e)))
                    .collect()
            })
            .collect()
    }

    /// Each source's own-task success before fine-tuning, per replicate:
    /// `[replicate][task]`.
    pub(super) fn competence(&self) -> Vec<Vec<Option<f64>>> {
        self.reps
            .iter()
            .map(|rep| {
                self.tasks()
                    .iter()
                    .map(|&t| {
                        counts(self.outputs, &rep.competence_eval(t))
                            .map(|(k, n)| f64::from(k) / f64::from(n.max(1)))
                    })
                    .collect()
            })
            .collect()
    }

    /// An arm's success pooled over targets, per replicate (`None` for a
    /// replicate missing a target).
    pub(super) fn per_seed(&self, arm: &Arm) -> Vec<Option<f64>> {
        arm.jobs
            .iter()
            .map(|jobs| {
                let cells: Option<Vec<(u32, u32)>> = jobs
                    .iter()
                    .map(|j| j.as_ref().and_then(|j| counts(self.outputs, j)))
                    .collect();
                let cells = cells?;
                let (k, n): (u32, u32) = cells.iter().fold((0, 0), |(k, n), c| (k + c.0, n + c.1));
                Some(f64::from(k) / f64::from(n.max(1)))
            })
            .collect()
    }

    /// `score[source][target]` of the affinity, mean over replicates.
    pub(super) fn affinity_scores(&self, method: &str, score: Score) -> Vec<Vec<Option<f64>>> {
        let n = self.tasks().len();
        let matrices: Vec<_> = self
            .reps
            .iter()
            .map(|rep| rep.affinity_matrix(self.paper, method, self.outputs))
            .collect();
        (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| {
                        let values: Vec<f64> = matrices
                            .iter()
                            .filter_map(|m| m[i][j].as_ref().map(|e| score.of(e)))
                            .collect();
                        (!values.is_empty())
                            .then(|| values.iter().sum::<f64>() / values.len() as f64)
                    })
                    .collect()
            })
            .collect()
    }
}
