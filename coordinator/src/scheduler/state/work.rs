//! How much work a job is, estimated from its spec, and the longest chain
//! of work each job starts: what the scheduler needs to start a long chain
//! before short jobs when leaving it for later would make it the run's tail.
//!
//! The unit is about a millisecond of one core on the small model, from the
//! jobs of the main job (`docs/quick`, numerics 5): 3,000 steps of batch 32
//! trained in 106-110 s (about 1.1 ms a window), 30 demos recorded in about
//! 2.2 s, 20 evaluation trials in 1.6 s (all successes, short episodes) to
//! 10.5 s (all failures, to the horizon). Only ratios matter: the estimate
//! orders chains against each other and against the work left in all, and
//! a rough one still puts a 3,000-step pre-training far above a fine-tune.
//! A sleep job (the orchestrator's tests and benchmark) is its duration.

use super::*;
use ata_common::protocol::jobs::{AffinityKind, Budget, ModelSize, TrainData};

/// One training window through the small model, forward and backward.
const WINDOW: u64 = 1;
/// Windows of a demonstration (the main job's demos average 49.7 steps).
const WINDOWS_PER_DEMO: u64 = 50;
/// One rollout of an evaluation, between a short success and a failure
/// run to the horizon.
const ROLLOUT: u64 = 250;
/// One expert demonstration, recorded.
const DEMO: u64 = 70;
/// The `paper` model's step against the small one's (519 against 76
/// samples/s at one thread, README's measured table).
const PAPER_FACTOR: u64 = 7;

/// The estimated work of a job, in about milliseconds of one core.
pub(super) fn estimate(spec: &JobSpec) -> u64 {
    match spec {
        JobSpec::Demos(d) => u64::from(d.count) * DEMO,
        JobSpec::Train(t) => {
            let windows = match t.budget {
                Budget::Steps(steps) => u64::from(steps) * u64::from(t.batch_size),
                Budget::Epochs(epochs) => u64::from(epochs) * windows(&t.data),
            };
            let factor = match t.model {
                ModelSize::Small => 1,
                ModelSize::Paper => PAPER_FACTOR,
            };
            let selection = t.epoch_eval.as_ref().map_or(0, |e| {
                // Every candidate is rolled out; `points` 0 is every epoch.
                let candidates = match (e.points, t.budget) {
                    (0, Budget::Epochs(epochs)) => epochs,
                    (0, Budget::Steps(_)) => 10,
                    (points, _) => points,
                } + 1;
                u64::from(e.trials) * u64::from(candidates) * ROLLOUT * factor
            });
            windows * WINDOW * factor + selection
        }
        JobSpec::Evaluate(e) => u64::from(e.trials) * ROLLOUT,
        JobSpec::Affinity(a) => {
            // Each method takes the source's and the targets' gradients (or
            // losses) over their windows, from every checkpoint; the
            // look-ahead's steps are batches, small beside that.
            let data = windows(std::slice::from_ref(&a.source)) + windows(&a.targets);
            let steps: u64 = a
                .methods
                .iter()
                .map(|m| match m.kind {
                    AffinityKind::Lookahead { steps, .. } => {
                        data + u64::from(steps) * u64::from(a.batch_size)
                    }
                    AffinityKind::Tag { .. } | AffinityKind::Cosine { .. } => data,
                })
                .sum();
            steps * a.checkpoints.len().max(1) as u64 * WINDOW
        }
        JobSpec::Sleep(s) => s.ms,
    }
}

fn windows(data: &[TrainData]) -> u64 {
    data.iter().map(|d| u64::from(d.demos)).sum::<u64>() * WINDOWS_PER_DEMO
}

impl Job {
    /// Its key in the longest-first ready index.
    pub(super) fn long_key(&self, id: &JobId) -> ReadyLong {
        (
            std::cmp::Reverse(self.chain),
            std::cmp::Reverse(self.depth),
            self.order,
            id.clone(),
        )
    }

    /// What this job adds to the run's work left in its state.
    pub(super) fn work_left(&self) -> u64 {
        match self.state {
            JobState::Blocked | JobState::Ready => self.work,
            JobState::Leased(_) => self.work / 2,
            _ => 0,
        }
    }
}

impl Scheduler {
    /// Recomputes every job's `chain`: its own work and the longest chain
    /// of its dependents'. Deeper jobs first, so a job's dependents are
    /// done before it (each dependent is deeper than what it reads).
    pub(super) fn update_chains(&mut self) {
        let mut by_depth: Vec<(usize, JobId)> = self
            .jobs
            .iter()
            .map(|(id, j)| (j.depth, id.clone()))
            .collect();
        by_depth.sort_by_key(|b| std::cmp::Reverse(b.0));
        for (_, id) in by_depth {
            let Some(job) = self.jobs.get(&id) else {
                continue;
            };
            let after = job
                .dependents
                .iter()
                .filter_map(|d| self.jobs.get(d))
                .map(|d| d.chain)
                .max()
                .unwrap_or(0);
            let chain = job.work + after;
            if let Some(job) = self.jobs.get_mut(&id) {
                job.chain = chain;
            }
        }
        // Chains of ready jobs may have grown: index them again.
        self.ready_long = self
            .ready
            .iter()
            .filter_map(|(_, id)| Some(self.jobs.get(id)?.long_key(id)))
            .collect();
    }

    /// Work not yet done: every blocked and ready job's, and half of each
    /// leased one's (it is under way; how far is not known). Kept as job
    /// states change ([`Job::work_left`]).
    pub(super) fn work_left(&self) -> u64 {
        self.work_left
    }

    /// Slots of the live workers (at least 1).
    pub(super) fn live_slots(&self) -> u64 {
        self.workers
            .values()
            .filter(|w| w.liveness == Liveness::Alive)
            .map(|w| u64::from(w.slots))
            .sum::<u64>()
            .max(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ata_common::ids::TaskId;
    use ata_common::protocol::jobs::{DemosSpec, Numerics};
    use ata_common::protocol::jobs::{EpochEvalSpec, EvaluateSpec, Sampling, TrainSpec};

    fn train(budget: Budget, demos: u32, epoch_eval: bool) -> JobSpec {
        let data = TrainData {
            dataset: ArtifactRef::Hash(ArtifactHash::of(b"d")),
            demos,
        };
        JobSpec::Train(TrainSpec {
            init: None,
            data: vec![data],
            model: ModelSize::Small,
            chunk: 1,
            relative_objects: false,
            pad_start: true,
            gripper_head: false,
            ema: None,
            min_std: None,
            instructions: Default::default(),
            budget,
            batch_size: 32,
            numerics: Numerics::default(),
            lr: 1e-4,
            lr_min: 1e-5,
            seed: 0,
            epoch_eval: epoch_eval.then(|| EpochEvalSpec {
                task: TaskId::parse("milk").unwrap(),
                trials: 10,
                seed: 0,
                points: 1,
                sampling: Sampling::Mode,
                suite: Default::default(),
            }),
            snapshots: Vec::new(),
        })
    }

    /// The main job's kinds of jobs, estimated against what they took
    /// there (docs/quick's log, seconds): within a factor of two each, so
    /// the pre-trainings stand far above everything else.
    #[test]
    fn the_estimates_follow_the_main_jobs_durations() {
        let pretrain = estimate(&train(Budget::Steps(3000), 30, false));
        let finetune = estimate(&train(Budget::Epochs(10), 10, true));
        let lfs = estimate(&train(Budget::Epochs(45), 10, false));
        let eval = estimate(&JobSpec::Evaluate(EvaluateSpec {
            checkpoint: ArtifactRef::Hash(ArtifactHash::of(b"c")),
            task: TaskId::parse("milk").unwrap(),
            trials: 20,
            seed: 0,
            sampling: Sampling::Mode,
            record: 0,
            numerics: Numerics::default(),
            suite: Default::default(),
        }));
        let demos = estimate(&JobSpec::Demos(DemosSpec {
            task: TaskId::parse("milk").unwrap(),
            count: 30,
            seed: 0,
            grasp: Default::default(),
            switches: Default::default(),
            perturb: 0.0,
            suite: Default::default(),
        }));
        for (name, estimate, measured_s) in [
            ("pretrain", pretrain, 107.0),
            ("finetune", finetune, 13.0),
            ("lfs", lfs, 28.0),
            ("eval", eval, 6.0),
            ("demos", demos, 2.3),
        ] {
            let ratio = estimate as f64 / (measured_s * 1000.0);
            assert!(
                (0.5..=2.0).contains(&ratio),
                "{name}: {estimate} against {measured_s} s"
            );
        }
    }
}
