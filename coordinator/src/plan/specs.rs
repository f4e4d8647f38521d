//! The training jobs' specs: what every training job of a replicate shares
//! (model, recipe, backend), the pre-training and fine-tuning schedules,
//! and the selection of a fine-tune's best candidate.

use super::*;

/// What every training job of a replicate shares.
pub(super) struct Training {
    pub(super) model: ata_common::protocol::jobs::ModelSize,
    pub(super) chunk: u32,
    pub(super) relative_objects: bool,
    pub(super) pad_start: bool,
    pub(super) gripper_head: bool,
    pub(super) ema: Option<f32>,
    pub(super) min_std: Option<f64>,
    pub(super) instructions: ata_common::protocol::jobs::Instructions,
    pub(super) batch_size: u32,
    pub(super) numerics: Numerics,
    pub(super) needs: Needs,
    pub(super) seed: u64,
}

/// How long and at what learning rates a training job trains.
#[derive(Debug, Clone, Copy)]
pub(super) struct Schedule {
    pub(super) budget: Budget,
    pub(super) lr: f64,
    pub(super) lr_min: f64,
}

impl Schedule {
    /// From scratch: `scale.lr`, cosine to a tenth.
    pub(super) fn pretraining(paper: &Paper, budget: Budget) -> Self {
        Self {
            budget,
            lr: paper.scale.lr,
            lr_min: paper.scale.pretrain_lr_min(),
        }
    }

    /// From a checkpoint: `finetune_epochs` at the fine-tune's own rates.
    pub(super) fn finetuning(paper: &Paper) -> Self {
        let s = &paper.scale;
        Self {
            budget: Budget::Epochs(s.finetune_epochs),
            lr: s.finetune_lr,
            lr_min: s.finetune_lr_min(),
        }
    }
}

/// Selection of a training job's best candidate by rollouts on `task`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Select {
    pub(super) task: TaskId,
    pub(super) trials: u32,
    pub(super) points: u32,
    pub(super) sampling: ata_common::protocol::jobs::Sampling,
    pub(super) suite: ata_common::ids::SuiteName,
}

impl Select {
    /// `[scale]`'s selection on `task`.
    pub(super) fn of(paper: &Paper, task: TaskId) -> Self {
        let s = &paper.scale;
        Self {
            task,
            trials: s.epoch_eval_trials,
            points: s.selection_points,
            sampling: s.sampling,
            suite: s.suite,
        }
    }
}

impl Training {
    /// Training job `id` on `data` (dataset job, demos used) from `init`'s
    /// checkpoint or from scratch; with `select` of at least one trial,
    /// rollouts at evenly spaced epochs (and of `init` unchanged) keep the
    /// best candidate; `snapshots` are fractions of the budget to keep
    /// checkpoints at. Its seed derives from the id's parts; the selection
    /// rollouts' from the id too, so they are never the final ones.
    pub(super) fn job(
        &self,
        id: &JobId,
        init: Option<&JobId>,
        data: &[(JobId, u32)],
        schedule: Schedule,
        select: Option<Select>,
        snapshots: &[f64],
    ) -> PlannedJob {
        let parts: Vec<&str> = id.as_str().split('.').collect();
        let mut select_labels = vec!["select"];
        select_labels.extend(&parts);
        PlannedJob::new(
            id.clone(),
            JobSpec::Train(TrainSpec {
                init: init.map(|i| ArtifactRef::Output(i.clone())),
                data: data
                    .iter()
                    .map(|(dataset, demos)| TrainData {
                        dataset: ArtifactRef::Output(dataset.clone()),
                        demos: *demos,
                    })
                    .collect(),
                model: self.model,
                chunk: self.chunk,
                relative_objects: self.relative_objects,
                pad_start: self.pad_start,
                gripper_head: self.gripper_head,
                ema: self.ema,
                min_std: self.min_std,
                instructions: self.instructions,
                budget: schedule.budget,
                batch_size: self.batch_size,
                numerics: self.numerics,
                lr: schedule.lr,
                lr_min: schedule.lr_min,
                seed: derive_seed(self.seed, &parts),
                epoch_eval: select.filter(|s| s.trials > 0).map(|s| EpochEvalSpec {
                    task: s.task,
                    trials: s.trials,
                    seed: derive_seed(self.seed, &select_labels),
                    points: s.points,
                    sampling: s.sampling,
                    suite: s.suite,
                }),
                snapshots: snapshots.to_vec(),
            }),
            self.needs,
        )
    }
}
