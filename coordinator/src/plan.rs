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

use std::collections::{BTreeMap, BTreeSet};

use ata_common::ids::{JobId, TaskId};
use ata_common::protocol::jobs::{
    AffinityEntry, AffinitySpec, DemosSpec, EpochEvalSpec, EvaluateSpec, LookaheadData, SleepSpec,
    TrainData, TrainSpec,
};
use ata_common::protocol::{ArtifactRef, JobOutput, JobSpec};
use ata_common::rng::Rng;
use ata_common::seed::derive_seed;

use crate::experiment::{Experiment, ExperimentKind, Paper, Score, SyntheticConfig};
use crate::scheduler::{Needs, PlannedJob};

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
        let Some(ranked) = rep.ranked_sources(paper, ata.score, outputs) else {
            continue;
        };
        for (target, sources) in paper.scale.tasks.iter().zip(&ranked) {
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
        if self.ids.insert(job.id.clone()) {
            self.list.push(job);
        } else {
            debug_assert!(
                self.list.contains(&job),
                "{} planned twice with different specs",
                job.id
            );
        }
    }
}

/// One replicate of a paper experiment: every job of one seed.
#[derive(Debug, Clone)]
pub struct Replicate {
    pub seed: u64,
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
                prefix: several.then(|| format!("seed-{seed}")),
            })
            .collect()
    }

    pub fn id(&self, parts: &[&str]) -> JobId {
        let mut all: Vec<&str> = self.prefix.as_deref().into_iter().collect();
        all.extend(parts);
        job_id(&all)
    }

    pub fn demos(&self, task: &str) -> JobId {
        self.id(&["demos", task])
    }

    pub fn pretrain(&self, paper: &Paper, sources: &[String]) -> JobId {
        self.id(&["pretrain", &set_label(paper, sources)])
    }

    /// The final evaluation of a pre-trained arm fine-tuned on `target`'s
    /// few demos.
    pub fn few_shot_eval(&self, paper: &Paper, sources: &[String], target: &str) -> JobId {
        self.id(&["eval", &set_label(paper, sources), target])
    }

    /// The final evaluation of the complement arm (full target data).
    pub fn complement_eval(&self, paper: &Paper, target: &str) -> JobId {
        let label = format!("full-{}", set_label(paper, &others(paper, target)));
        self.id(&["eval", &label, target])
    }

    pub fn lfs_eval(&self, demos: u32, target: &str) -> JobId {
        self.id(&["eval", &format!("lfs-{demos}"), target])
    }

    /// The look-ahead job that measures source -> target.
    pub fn affinity_job(&self, paper: &Paper, source: &str, target: &str) -> JobId {
        match &paper.affinity {
            Some(a) if a.few_shot_target => self.id(&["affinity", source, target]),
            _ => self.id(&["affinity", source]),
        }
    }

    /// `matrix[source][target]`, in task order; `None` where not measured.
    pub fn affinity_matrix(
        &self,
        paper: &Paper,
        outputs: &BTreeMap<JobId, JobOutput>,
    ) -> Vec<Vec<Option<AffinityEntry>>> {
        let tasks = &paper.scale.tasks;
        tasks
            .iter()
            .map(|source| {
                tasks
                    .iter()
                    .map(
                        |target| match outputs.get(&self.affinity_job(paper, source, target)) {
                            Some(JobOutput::Affinity { row, .. }) => {
                                row.iter().find(|e| e.target.as_str() == target).cloned()
                            }
                            _ => None,
                        },
                    )
                    .collect()
            })
            .collect()
    }

    /// For every target (task order), the other tasks by `score`, most
    /// similar first (ties by task order); `None` until every off-diagonal
    /// entry is measured.
    pub fn ranked_sources(
        &self,
        paper: &Paper,
        score: Score,
        outputs: &BTreeMap<JobId, JobOutput>,
    ) -> Option<Vec<Vec<String>>> {
        paper.affinity.as_ref()?;
        let matrix = self.affinity_matrix(paper, outputs);
        let tasks = &paper.scale.tasks;
        let mut ranked = Vec::new();
        for (j, _) in tasks.iter().enumerate() {
            let mut scored = Vec::new();
            for (i, source) in tasks.iter().enumerate() {
                if i != j {
                    let value = score.of(matrix[i][j].as_ref()?);
                    scored.push((value, i, source.clone()));
                }
            }
            // Highest first; NaN (a zero loss before) last.
            scored.sort_by(|a, b| {
                let key = |v: f64| if v.is_nan() { f64::NEG_INFINITY } else { v };
                key(b.0).total_cmp(&key(a.0)).then(a.1.cmp(&b.1))
            });
            ranked.push(scored.into_iter().map(|(_, _, s)| s).collect());
        }
        Some(ranked)
    }

    /// The Random arm's sources for `target`: `k` other tasks drawn by the
    /// replicate's seed and the target.
    pub fn random_sources(&self, paper: &Paper, k: u32, target: &str) -> Vec<String> {
        let mut pool = others(paper, target);
        let mut rng = Rng::new(derive_seed(self.seed, &["random", target]));
        rng.shuffle(&mut pool);
        pool.truncate(k as usize);
        pool
    }

    fn training(&self, paper: &Paper) -> Training {
        let s = &paper.scale;
        Training {
            model: s.model,
            batch_size: s.batch_size,
            lr: s.lr,
            needs: Needs {
                backend: s.backend,
                slots: 1,
            },
            seed: self.seed,
        }
    }

    fn evaluate(&self, paper: &Paper, id: JobId, checkpoint: &JobId, task: &str) -> PlannedJob {
        PlannedJob {
            id,
            spec: JobSpec::Evaluate(EvaluateSpec {
                checkpoint: ArtifactRef::Output(checkpoint.clone()),
                task: TaskId::new(task),
                trials: paper.scale.eval_trials,
                // By the task alone, so every arm meets the same episodes.
                seed: derive_seed(self.seed, &["eval", task]),
                record: paper.scale.record_rollouts,
            }),
            deps: vec![checkpoint.clone()],
            needs: Needs::default(),
        }
    }

    fn plan(&self, paper: &Paper, jobs: &mut Jobs) {
        let s = &paper.scale;
        for task in &s.tasks {
            jobs.push(PlannedJob {
                id: self.demos(task),
                spec: JobSpec::Demos(DemosSpec {
                    task: TaskId::new(task.as_str()),
                    count: paper.dataset_demos(),
                    seed: derive_seed(self.seed, &["demos", task]),
                }),
                deps: Vec::new(),
                needs: Needs::default(),
            });
        }
        // The affinity first: the ATA arms wait for it.
        if paper.affinity.is_some() {
            self.affinity(paper, jobs);
        }
        if paper.transfer_matrix {
            for target in &s.tasks {
                for source in &s.tasks {
                    self.few_shot_arm(paper, std::slice::from_ref(source), target, jobs);
                }
            }
        }
        if let Some(ata) = &paper.ata {
            for target in &s.tasks {
                self.lfs_arm(paper, s.target_demos, target, jobs);
                self.few_shot_arm(paper, &others(paper, target), target, jobs);
                let random = self.random_sources(paper, ata.random, target);
                self.few_shot_arm(paper, &random, target, jobs);
            }
        }
        if let Some(lfs) = &paper.lfs {
            for target in &s.tasks {
                for &n in &lfs.demos {
                    self.lfs_arm(paper, n, target, jobs);
                }
            }
        }
        if let Some(c) = &paper.complement {
            for target in &s.tasks {
                self.lfs_arm(paper, c.target_demos, target, jobs);
                self.complement_arm(paper, c.target_demos, target, jobs);
            }
        }
    }

    /// Pre-train on `sources`, fine-tune on `target`'s few demos, evaluate.
    fn few_shot_arm(&self, paper: &Paper, sources: &[String], target: &str, jobs: &mut Jobs) {
        let s = &paper.scale;
        // One set, one job: its data in task order, whoever chose it.
        let sources = &in_order(paper, sources);
        let training = self.training(paper);
        let label = set_label(paper, sources);
        let pre = self.pretrain(paper, sources);
        let data: Vec<(JobId, u32)> = sources
            .iter()
            .map(|t| (self.demos(t), s.source_demos))
            .collect();
        jobs.push(training.job(&pre, None, &data, s.pretrain_epochs, None));
        let finetune = self.id(&["finetune", &label, target]);
        jobs.push(training.job(
            &finetune,
            Some(&pre),
            &[(self.demos(target), s.target_demos)],
            s.finetune_epochs,
            Some((target, s.epoch_eval_trials)),
        ));
        jobs.push(self.evaluate(
            paper,
            self.few_shot_eval(paper, sources, target),
            &finetune,
            target,
        ));
    }

    /// Pre-train on every other task, fine-tune on `demos` of the target.
    fn complement_arm(&self, paper: &Paper, demos: u32, target: &str, jobs: &mut Jobs) {
        let s = &paper.scale;
        let training = self.training(paper);
        let sources = others(paper, target);
        let pre = self.pretrain(paper, &sources);
        let data: Vec<(JobId, u32)> = sources
            .iter()
            .map(|t| (self.demos(t), s.source_demos))
            .collect();
        jobs.push(training.job(&pre, None, &data, s.pretrain_epochs, None));
        let label = format!("full-{}", set_label(paper, &sources));
        let finetune = self.id(&["finetune", &label, target]);
        jobs.push(training.job(
            &finetune,
            Some(&pre),
            &[(self.demos(target), demos)],
            s.finetune_epochs,
            Some((target, s.epoch_eval_trials)),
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
    fn lfs_arm(&self, paper: &Paper, demos: u32, target: &str, jobs: &mut Jobs) {
        let (epochs, select) = match &paper.lfs {
            Some(l) => (l.epochs, l.epoch_eval_trials),
            None => (paper.scale.pretrain_epochs, 0),
        };
        let train = self.id(&["train", &format!("lfs-{demos}"), target]);
        jobs.push(self.training(paper).job(
            &train,
            None,
            &[(self.demos(target), demos)],
            epochs,
            Some((target, select)),
        ));
        jobs.push(self.evaluate(paper, self.lfs_eval(demos, target), &train, target));
    }

    /// Algorithm 1's thetas (or one shared theta) and the look-aheads.
    fn affinity(&self, paper: &Paper, jobs: &mut Jobs) {
        let Some(a) = &paper.affinity else {
            return;
        };
        let s = &paper.scale;
        let training = self.training(paper);
        let lookahead = |id: JobId, theta: &JobId, source: &str, targets: &[&String]| {
            let mut deps = vec![theta.clone(), self.demos(source)];
            for t in targets {
                let d = self.demos(t);
                if !deps.contains(&d) {
                    deps.push(d);
                }
            }
            PlannedJob {
                spec: JobSpec::Affinity(AffinitySpec {
                    checkpoint: ArtifactRef::Output(theta.clone()),
                    source: TrainData {
                        dataset: ArtifactRef::Output(self.demos(source)),
                        demos: s.source_demos,
                    },
                    targets: targets
                        .iter()
                        .map(|t| TrainData {
                            dataset: ArtifactRef::Output(self.demos(t)),
                            demos: s.target_demos,
                        })
                        .collect(),
                    data: if a.trajectories == 0 {
                        LookaheadData::Full
                    } else {
                        LookaheadData::Sampled {
                            trajectories: a.trajectories,
                        }
                    },
                    steps: a.steps,
                    step_size: a.step_size,
                    optimizer: a.optimizer,
                    batch_size: s.batch_size,
                    seed: derive_seed(self.seed, &id.as_str().split('.').collect::<Vec<_>>()),
                }),
                id,
                deps,
                needs: training.needs,
            }
        };
        if a.few_shot_target {
            for target in &s.tasks {
                let theta = self.id(&["pretrain", &format!("fewshot-{target}")]);
                let data: Vec<(JobId, u32)> = s
                    .tasks
                    .iter()
                    .map(|t| {
                        let n = if t == target {
                            s.target_demos
                        } else {
                            s.source_demos
                        };
                        (self.demos(t), n)
                    })
                    .collect();
                jobs.push(training.job(&theta, None, &data, s.pretrain_epochs, None));
                for source in &s.tasks {
                    jobs.push(lookahead(
                        self.affinity_job(paper, source, target),
                        &theta,
                        source,
                        &[target],
                    ));
                }
            }
        } else {
            let theta = self.pretrain(paper, &s.tasks);
            let data: Vec<(JobId, u32)> = s
                .tasks
                .iter()
                .map(|t| (self.demos(t), s.source_demos))
                .collect();
            jobs.push(training.job(&theta, None, &data, s.pretrain_epochs, None));
            let targets: Vec<&String> = s.tasks.iter().collect();
            for source in &s.tasks {
                jobs.push(lookahead(
                    self.affinity_job(paper, source, source),
                    &theta,
                    source,
                    &targets,
                ));
            }
        }
    }
}

/// Every task but `target`, in task order.
pub fn others(paper: &Paper, target: &str) -> Vec<String> {
    paper
        .scale
        .tasks
        .iter()
        .filter(|t| *t != target)
        .cloned()
        .collect()
}

/// `sources` in the experiment's task order.
pub fn in_order(paper: &Paper, sources: &[String]) -> Vec<String> {
    paper
        .scale
        .tasks
        .iter()
        .filter(|t| sources.contains(t))
        .cloned()
        .collect()
}

/// A source set's name: its tasks in the experiment's task order, joined
/// by `-` (task names have none).
pub fn set_label(paper: &Paper, sources: &[String]) -> String {
    in_order(paper, sources).join("-")
}

/// What every training job of a replicate shares.
struct Training {
    model: ata_common::protocol::jobs::ModelSize,
    batch_size: u32,
    lr: f64,
    needs: Needs,
    seed: u64,
}

impl Training {
    /// Training job `id` on `data` (dataset job, demos used) from `init`'s
    /// checkpoint or from scratch; with `select = (task, trials)` and
    /// trials > 0, rollouts after every epoch keep the best one. Its seed
    /// derives from the id's parts; the selection rollouts' from `select`
    /// and the id, so they are never the final ones.
    fn job(
        &self,
        id: &JobId,
        init: Option<&JobId>,
        data: &[(JobId, u32)],
        epochs: u32,
        select: Option<(&str, u32)>,
    ) -> PlannedJob {
        let parts: Vec<&str> = id.as_str().split('.').collect();
        let mut select_labels = vec!["select"];
        select_labels.extend(&parts);
        PlannedJob {
            id: id.clone(),
            spec: JobSpec::Train(TrainSpec {
                init: init.map(|i| ArtifactRef::Output(i.clone())),
                data: data
                    .iter()
                    .map(|(dataset, demos)| TrainData {
                        dataset: ArtifactRef::Output(dataset.clone()),
                        demos: *demos,
                    })
                    .collect(),
                model: self.model,
                epochs,
                batch_size: self.batch_size,
                lr: self.lr,
                seed: derive_seed(self.seed, &parts),
                epoch_eval: select
                    .filter(|(_, trials)| *trials > 0)
                    .map(|(task, trials)| EpochEvalSpec {
                        task: TaskId::new(task),
                        trials,
                        seed: derive_seed(self.seed, &select_labels),
                    }),
            }),
            deps: init
                .into_iter()
                .chain(data.iter().map(|(d, _)| d))
                .cloned()
                .collect(),
            needs: self.needs,
        }
    }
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
        jobs.push(PlannedJob {
            id: job_id(&["pretrain", &name]),
            spec: JobSpec::Sleep(SleepSpec {
                ms: s.pretrain_ms,
                inputs: Vec::new(),
                output_bytes: if s.targets > 0 { s.artifact_bytes } else { 0 },
                fail_attempts: s.flaky_attempts,
                seed: derive_seed(seed, &["pretrain", &name]),
            }),
            deps: Vec::new(),
            needs: Needs::default(),
        });
    }
    for i in 0..s.sources {
        let source = format!("s{i}");
        let pre = job_id(&["pretrain", &source]);
        for j in 0..s.targets {
            let target = format!("t{j}");
            jobs.push(PlannedJob {
                id: job_id(&["finetune", &source, &target]),
                spec: JobSpec::Sleep(SleepSpec {
                    ms: s.finetune_ms,
                    inputs: vec![ArtifactRef::Output(pre.clone())],
                    output_bytes: 0,
                    fail_attempts: 0,
                    seed: derive_seed(seed, &["finetune", &source, &target]),
                }),
                deps: vec![pre.clone()],
                needs: Needs::default(),
            });
        }
    }
    jobs
}

#[cfg(test)]
mod tests;
