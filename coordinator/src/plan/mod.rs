//! Experiments expanded into job graphs. Shared work is planned once: one
//! dataset per task, one pre-training per source set, read by every
//! fine-tune of it, whichever part of the paper asked for it (a Top-1 arm
//! is the transfer matrix's cell, Multi is the complement's pre-training).
//!
//! Job ids name what a job is (`pretrain.A-B`, `eval.A-B.T`,
//! `eval.lfs-N.T`, `affinity.S.T`, ...; the table is in
//! docs/experiments.md), so the report finds every cell by the same
//! functions that planned it ([`Replicate`]). With several seeds every id
//! starts with `seed-N.`.
//!
//! The ATA and Top-k arms depend on the affinity matrix: [`follow_up`]
//! plans them once a replicate's look-aheads are all done.
//!
//! Past 500 lines because [`Replicate`] is one idea: the id of every job
//! of a replicate and the job that makes it, side by side, so the names
//! the report looks up and the jobs the planner makes cannot drift apart.
//! The specs' fields are in `specs.rs`, the affinity jobs in
//! `affinity.rs`.

use std::collections::{BTreeMap, BTreeSet};

use ata_common::ids::{JobId, TaskId, join_tasks};
use ata_common::protocol::jobs::{
    AffinityEntry, AffinitySpec, Budget, DemosSpec, EpochEvalSpec, EvaluateSpec, Numerics,
    SleepSpec, TrainData, TrainSpec,
};
use ata_common::protocol::{ArtifactRef, JobOutput, JobSpec};
use ata_common::rng::Rng;
use ata_common::seed::derive_seed;

use crate::experiment::{Experiment, ExperimentKind, Paper, Score, SyntheticConfig};
use crate::scheduler::{Needs, PlannedJob};

mod affinity;
mod specs;
use specs::{Schedule, Select, Training};

/// The job graph of an experiment that needs no results, in a fixed order.
pub fn plan(experiment: &Experiment) -> Vec<PlannedJob> {
    match &experiment.kind {
        ExperimentKind::Synthetic(s) => synthetic(s, experiment.seeds[0]),
        ExperimentKind::Paper(paper) => {
            let mut jobs = Jobs::default();
            for rep in Replicate::all(experiment) {
                rep.plan(paper, &mut jobs);
            }
            jobs.list
        }
    }
}

/// Jobs that the results so far make possible and [`plan`] could not: the
/// ATA and Top-k arms of every replicate whose affinity matrix is complete.
/// Pure and idempotent: the caller adds the ids it does not have yet.
pub fn follow_up(experiment: &Experiment, outputs: &BTreeMap<JobId, JobOutput>) -> Vec<PlannedJob> {
    let Some(paper) = experiment.paper() else {
        return Vec::new();
    };
    let Some(ata) = &paper.ata else {
        return Vec::new();
    };
    let mut jobs = Jobs::default();
    for rep in Replicate::all(experiment) {
        let Some(ranked) = rep.ranked_sources(paper, &ata.method, ata.score, outputs) else {
            continue;
        };
        for (&target, sources) in paper.scale.tasks.iter().zip(&ranked) {
            let mut ks = vec![ata.k];
            ks.extend(&ata.top);
            for k in ks {
                let chosen = &sources[..(k as usize).min(sources.len())];
                rep.few_shot_arm(paper, chosen, target, &mut jobs);
            }
        }
    }
    jobs.list
}

/// Planned jobs in order, each id once.
#[derive(Default)]
struct Jobs {
    list: Vec<PlannedJob>,
    ids: BTreeSet<JobId>,
}

impl Jobs {
    fn push(&mut self, job: PlannedJob) {
        if self.ids.insert(job.id().clone()) {
            self.list.push(job);
        } else {
            debug_assert!(
                self.list.contains(&job),
                "{} planned twice with different specs",
                job.id()
            );
        }
    }
}

/// One replicate of a paper experiment: every job of one seed.
#[derive(Debug, Clone)]
pub struct Replicate {
    pub seed: u64,
    numerics: Numerics,
    /// `seed-N` when the experiment has several seeds.
    prefix: Option<String>,
}

impl Replicate {
    pub fn all(experiment: &Experiment) -> Vec<Self> {
        let several = experiment.seeds.len() > 1;
        experiment
            .seeds
            .iter()
            .map(|&seed| Self {
                seed,
                numerics: experiment.numerics,
                prefix: several.then(|| format!("seed-{seed}")),
            })
            .collect()
    }

    pub fn id(&self, parts: &[&str]) -> JobId {
        let mut all: Vec<&str> = self.prefix.as_deref().into_iter().collect();
        all.extend(parts);
        job_id(&all)
    }

    pub fn demos(&self, task: TaskId) -> JobId {
        self.id(&["demos", task.as_str()])
    }

    pub fn pretrain(&self, paper: &Paper, sources: &[TaskId]) -> JobId {
        self.id(&["pretrain", &set_label(paper, sources)])
    }

    /// The final evaluation of a pre-trained arm fine-tuned on `target`'s
    /// few demos.
    pub fn few_shot_eval(&self, paper: &Paper, sources: &[TaskId], target: TaskId) -> JobId {
        self.id(&["eval", &set_label(paper, sources), target.as_str()])
    }

    /// [`Self::few_shot_eval`] of the arm pre-trained for `pretrain_epochs`
    /// whatever its data size (the paper's equal-epoch Multi).
    pub fn equal_epochs_eval(&self, paper: &Paper, sources: &[TaskId], target: TaskId) -> JobId {
        let label = format!("{EQUAL_EPOCHS}{}", set_label(paper, sources));
        self.id(&["eval", &label, target.as_str()])
    }

    /// A source's own-task success before any fine-tuning: the competence
    /// gate of the transfer matrix.
    pub fn competence_eval(&self, source: TaskId) -> JobId {
        self.gate_eval(source.as_str(), source)
    }

    /// The pre-training named `label` (a source set's, or `fewshot-T` for
    /// Algorithm 1's theta of target T) evaluated on one of its own tasks
    /// before any fine-tuning: `eval.pre-LABEL.TASK`.
    pub fn gate_eval(&self, label: &str, task: TaskId) -> JobId {
        self.id(&["eval", &format!("pre-{label}"), task.as_str()])
    }

    /// The gate's evaluations of a multi-task pre-training `pre` named
    /// `label` on each of `tasks`, where the experiment asks for them.
    fn gate(&self, paper: &Paper, (label, pre): (&str, &JobId), tasks: &[TaskId], jobs: &mut Jobs) {
        if !paper.scale.multitask_gate || tasks.len() < 2 {
            return;
        }
        for &task in tasks {
            jobs.push(self.evaluate(paper, self.gate_eval(label, task), pre, task));
        }
    }

    /// The final evaluation of the complement arm (full target data).
    pub fn complement_eval(&self, paper: &Paper, target: TaskId) -> JobId {
        let label = format!("full-{}", set_label(paper, &others(paper, target)));
        self.id(&["eval", &label, target.as_str()])
    }

    pub fn lfs_eval(&self, demos: u32, target: TaskId) -> JobId {
        self.id(&["eval", &format!("lfs-{demos}"), target.as_str()])
    }

    /// The look-ahead job that measures source -> target.
    pub fn affinity_job(&self, paper: &Paper, source: TaskId, target: TaskId) -> JobId {
        match &paper.affinity {
            Some(a) if a.few_shot_target => {
                self.id(&["affinity", source.as_str(), target.as_str()])
            }
            _ => self.id(&["affinity", source.as_str()]),
        }
    }

    /// `matrix[source][target]` of one affinity method, in task order;
    /// `None` where not measured.
    pub fn affinity_matrix(
        &self,
        paper: &Paper,
        method: &str,
        outputs: &BTreeMap<JobId, JobOutput>,
    ) -> Vec<Vec<Option<AffinityEntry>>> {
        let tasks = &paper.scale.tasks;
        tasks
            .iter()
            .map(|&source| {
                tasks
                    .iter()
                    .map(
                        |&target| match outputs.get(&self.affinity_job(paper, source, target)) {
                            Some(JobOutput::Affinity { row, .. }) => row
                                .iter()
                                .find(|e| e.target == target && e.method == method)
                                .cloned(),
                            _ => None,
                        },
                    )
                    .collect()
            })
            .collect()
    }

    /// For every target (task order), the other tasks by `method`'s
    /// `score`, most similar first (ties by task order); `None` until every
    /// off-diagonal entry is measured.
    pub fn ranked_sources(
        &self,
        paper: &Paper,
        method: &str,
        score: Score,
        outputs: &BTreeMap<JobId, JobOutput>,
    ) -> Option<Vec<Vec<TaskId>>> {
        paper.affinity.as_ref()?;
        let matrix = self.affinity_matrix(paper, method, outputs);
        let tasks = &paper.scale.tasks;
        let mut ranked = Vec::new();
        #[allow(clippy::needless_range_loop)] // column j of a matrix of rows
        for j in 0..tasks.len() {
            let column: Option<Vec<(usize, f64)>> = (0..tasks.len())
                .filter(|&i| i != j)
                .map(|i| matrix[i][j].as_ref().map(|e| (i, score.of(e))))
                .collect();
            ranked.push(rank_desc(&column?).into_iter().map(|i| tasks[i]).collect());
        }
        Some(ranked)
    }

    /// The Random arm's sources for `target`: `k` other tasks drawn by the
    /// replicate's seed and the target.
    pub fn random_sources(&self, paper: &Paper, k: u32, target: TaskId) -> Vec<TaskId> {
        let mut pool = others(paper, target);
        let mut rng = Rng::new(derive_seed(self.seed, &["random", target.as_str()]));
        rng.shuffle(&mut pool);
        pool.truncate(k as usize);
        pool
    }

    fn training(&self, paper: &Paper) -> Training {
        let s = &paper.scale;
        Training {
            model: s.model,
            chunk: s.chunk,
            relative_objects: s.relative_objects,
            pad_start: s.pad_start,
            gripper_head: s.gripper_head,
            ema: s.ema,
            min_std: s.min_std,
            instructions: s.instructions,
            batch_size: s.batch_size,
            numerics: self.numerics,
            needs: Needs {
                backend: s.backend,
                slots: 1,
            },
            seed: self.seed,
        }
    }

    /// An evaluation's arithmetic: the run's from numerics 6, numerics 1
    /// in runs of older numerics (as they were planned, so they resume).
    fn evaluation_numerics(&self) -> Numerics {
        if self.numerics >= Numerics(6) {
            self.numerics
        } else {
            Numerics::FIRST
        }
    }

    fn evaluate(&self, paper: &Paper, id: JobId, checkpoint: &JobId, task: TaskId) -> PlannedJob {
        PlannedJob::new(
            id,
            JobSpec::Evaluate(EvaluateSpec {
                checkpoint: ArtifactRef::Output(checkpoint.clone()),
                task,
                trials: paper.scale.eval_trials,
                // By the task alone, so every arm meets the same episodes.
                seed: derive_seed(self.seed, &["eval", task.as_str()]),
                sampling: paper.scale.sampling,
                record: paper.scale.record_rollouts,
                numerics: self.evaluation_numerics(),
                suite: paper.scale.suite,
            }),
            Needs::default(),
        )
    }

    fn plan(&self, paper: &Paper, jobs: &mut Jobs) {
        let s = &paper.scale;
        for &task in &s.tasks {
            jobs.push(PlannedJob::new(
                self.demos(task),
                JobSpec::Demos(DemosSpec {
                    task,
                    count: paper.dataset_demos(),
                    seed: derive_seed(self.seed, &["demos", task.as_str()]),
                    grasp: paper.scale.grasp,
                    switches: paper.scale.switches,
                    perturb: paper.scale.perturb,
                    suite: paper.scale.suite,
                }),
                Needs::default(),
            ));
        }
        // The affinity first: the ATA arms wait for it.
        if paper.affinity.is_some() {
            self.affinity(paper, jobs);
        }
        if paper.transfer_matrix.is_some() {
            for &source in &s.tasks {
                let pre = self.pretrain(paper, std::slice::from_ref(&source));
                self.pretraining(paper, std::slice::from_ref(&source), jobs);
                jobs.push(self.evaluate(paper, self.competence_eval(source), &pre, source));
            }
            for &target in &s.tasks {
                for &source in &s.tasks {
                    self.few_shot_arm(paper, std::slice::from_ref(&source), target, jobs);
                }
            }
        }
        if let Some(ata) = &paper.ata {
            for &target in &s.tasks {
                self.lfs_arm(paper, s.target_demos, target, jobs);
                self.few_shot_arm(paper, &others(paper, target), target, jobs);
                if ata.multi_equal_epochs {
                    self.equal_epochs_arm(paper, &others(paper, target), target, jobs);
                }
                let random = self.random_sources(paper, ata.random, target);
                self.few_shot_arm(paper, &random, target, jobs);
            }
        }
        if let Some(lfs) = &paper.lfs {
            for &target in &s.tasks {
                for &n in &lfs.demos {
                    self.lfs_arm(paper, n, target, jobs);
                }
            }
        }
        if let Some(c) = &paper.complement {
            for &target in &s.tasks {
                self.lfs_arm(paper, c.target_demos, target, jobs);
                self.complement_arm(paper, c.target_demos, target, jobs);
            }
        }
    }

    /// The pre-training on `sources` (in task order), at the step or epoch
    /// budget of `[scale]`.
    fn pretraining(&self, paper: &Paper, sources: &[TaskId], jobs: &mut Jobs) -> JobId {
        let s = &paper.scale;
        let sources = &in_order(paper, sources);
        let pre = self.pretrain(paper, sources);
        let data: Vec<(JobId, u32)> = sources
            .iter()
            .map(|&t| (self.demos(t), s.source_demos))
            .collect();
        jobs.push(self.training(paper).job(
            &pre,
            None,
            &data,
            Schedule::pretraining(paper, s.pretrain_budget()),
            None,
            &[],
        ));
        self.gate(paper, (&set_label(paper, sources), &pre), sources, jobs);
        pre
    }

    /// Fine-tune `pre` on `target`'s few demos (`label` names the arm),
    /// keeping the best candidate, and evaluate.
    fn fine_tune(
        &self,
        paper: &Paper,
        (label, pre): (&str, &JobId),
        target: TaskId,
        eval: JobId,
        jobs: &mut Jobs,
    ) {
        let s = &paper.scale;
        let finetune = self.id(&["finetune", label, target.as_str()]);
        jobs.push(self.training(paper).job(
            &finetune,
            Some(pre),
            &[(self.demos(target), s.target_demos)],
            Schedule::finetuning(paper),
            Some(Select::of(paper, target)),
            &[],
        ));
        jobs.push(self.evaluate(paper, eval, &finetune, target));
    }

    /// Pre-train on `sources`, fine-tune on `target`'s few demos, evaluate.
    fn few_shot_arm(&self, paper: &Paper, sources: &[TaskId], target: TaskId, jobs: &mut Jobs) {
        // One set, one job: its data in task order, whoever chose it.
        let sources = &in_order(paper, sources);
        let pre = self.pretraining(paper, sources, jobs);
        let eval = self.few_shot_eval(paper, sources, target);
        self.fine_tune(
            paper,
            (&set_label(paper, sources), &pre),
            target,
            eval,
            jobs,
        );
    }

    /// [`Self::few_shot_arm`] pre-trained for `pretrain_epochs` whatever
    /// the data size: more steps for more sources (the paper's Multi).
    fn equal_epochs_arm(&self, paper: &Paper, sources: &[TaskId], target: TaskId, jobs: &mut Jobs) {
        let s = &paper.scale;
        let sources = &in_order(paper, sources);
        let label = format!("{EQUAL_EPOCHS}{}", set_label(paper, sources));
        let pre = self.id(&["pretrain", &label]);
        let data: Vec<(JobId, u32)> = sources
            .iter()
            .map(|&t| (self.demos(t), s.source_demos))
            .collect();
        jobs.push(self.training(paper).job(
            &pre,
            None,
            &data,
            Schedule::pretraining(paper, Budget::Epochs(s.pretrain_epochs)),
            None,
            &[],
        ));
        let eval = self.equal_epochs_eval(paper, sources, target);
        self.fine_tune(paper, (&label, &pre), target, eval, jobs);
    }

    /// Pre-train on every other task, fine-tune on `demos` of the target.
    fn complement_arm(&self, paper: &Paper, demos: u32, target: TaskId, jobs: &mut Jobs) {
        let sources = others(paper, target);
        let pre = self.pretraining(paper, &sources, jobs);
        let label = format!("full-{}", set_label(paper, &sources));
        let finetune = self.id(&["finetune", &label, target.as_str()]);
        jobs.push(self.training(paper).job(
            &finetune,
            Some(&pre),
            &[(self.demos(target), demos)],
            Schedule::finetuning(paper),
            Some(Select::of(paper, target)),
            &[],
        ));
        jobs.push(self.evaluate(
            paper,
            self.complement_eval(paper, target),
            &finetune,
            target,
        ));
    }

    /// From scratch on the target's first `demos` demos. Epochs and
    /// selection from `[lfs_demos]`, else the pre-training's epochs and the
    /// last epoch, so every part that asks for LFS-N gets the same job.
    fn lfs_arm(&self, paper: &Paper, demos: u32, target: TaskId, jobs: &mut Jobs) {
        let (epochs, trials) = match &paper.lfs {
            Some(l) => (l.epochs, l.epoch_eval_trials),
            None => (paper.scale.pretrain_epochs, 0),
        };
        let train = self.id(&["train", &format!("lfs-{demos}"), target.as_str()]);
        jobs.push(self.training(paper).job(
            &train,
            None,
            &[(self.demos(target), demos)],
            Schedule::pretraining(paper, Budget::Epochs(epochs)),
            Some(Select {
                trials,
                ..Select::of(paper, target)
            }),
            &[],
        ));
        jobs.push(self.evaluate(paper, self.lfs_eval(demos, target), &train, target));
    }
}

/// Label prefix of the arms pre-trained at equal epochs rather than steps.
pub const EQUAL_EPOCHS: &str = "ep-";

/// Indices in `scored` (index, value), highest value first, NaN last, ties
/// by index: how every ranking of sources is ordered (planner and report).
pub fn rank_desc(scored: &[(usize, f64)]) -> Vec<usize> {
    let mut sorted = scored.to_vec();
    let key = |v: f64| if v.is_nan() { f64::NEG_INFINITY } else { v };
    sorted.sort_by(|a, b| key(b.1).total_cmp(&key(a.1)).then(a.0.cmp(&b.0)));
    sorted.into_iter().map(|(i, _)| i).collect()
}

/// Every task but `target`, in task order.
pub fn others(paper: &Paper, target: TaskId) -> Vec<TaskId> {
    paper
        .scale
        .tasks
        .iter()
        .filter(|&&t| t != target)
        .copied()
        .collect()
}

/// `sources` in the experiment's task order.
pub fn in_order(paper: &Paper, sources: &[TaskId]) -> Vec<TaskId> {
    paper
        .scale
        .tasks
        .iter()
        .filter(|t| sources.contains(t))
        .copied()
        .collect()
}

/// A source set's name: its tasks in the experiment's task order, joined
/// by `-` (task names have none).
pub fn set_label(paper: &Paper, sources: &[TaskId]) -> String {
    join_tasks(&in_order(paper, sources), "-")
}

fn job_id(parts: &[&str]) -> JobId {
    // Every part is a task name, a seed label or a fixed word, all key
    // chunks; the fallback only guards against a future caller.
    JobId::from_parts(parts).unwrap_or_else(|| {
        JobId::from_parts(&["invalid"]).unwrap_or_else(|| unreachable!("a valid literal"))
    })
}

fn synthetic(s: &SyntheticConfig, seed: u64) -> Vec<PlannedJob> {
    let mut jobs = Vec::new();
    for i in 0..s.sources {
        let name = format!("s{i}");
        jobs.push(PlannedJob::new(
            job_id(&["pretrain", &name]),
            JobSpec::Sleep(SleepSpec {
                ms: s.pretrain_ms,
                inputs: Vec::new(),
                output_bytes: if s.targets > 0 { s.artifact_bytes } else { 0 },
                fail_attempts: s.flaky_attempts,
                seed: derive_seed(seed, &["pretrain", &name]),
            }),
            Needs::default(),
        ));
    }
    for i in 0..s.sources {
        let source = format!("s{i}");
        let pre = job_id(&["pretrain", &source]);
        for j in 0..s.targets {
            let target = format!("t{j}");
            jobs.push(PlannedJob::new(
                job_id(&["finetune", &source, &target]),
                JobSpec::Sleep(SleepSpec {
                    ms: s.finetune_ms,
                    inputs: vec![ArtifactRef::Output(pre.clone())],
                    output_bytes: 0,
                    fail_attempts: 0,
                    seed: derive_seed(seed, &["finetune", &source, &target]),
                }),
                Needs::default(),
            ));
        }
    }
    jobs
}

#[cfg(test)]
mod tests;
