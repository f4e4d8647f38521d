//! Experiments expanded into job graphs. Shared work is planned once: one
//! dataset per task, one pre-training per source, read by every fine-tune.

use ata_common::ids::{JobId, TaskId};
use ata_common::protocol::jobs::{
    AffinitySpec, DemosSpec, EpochEvalSpec, EvaluateSpec, LookaheadData, ModelSize, SleepSpec,
    TrainData, TrainSpec,
};
use ata_common::protocol::{ArtifactRef, JobSpec};
use ata_common::seed::derive_seed;

use crate::experiment::{
    AffinityConfig, ComplementConfig, Experiment, ExperimentKind, LfsDemosConfig, SyntheticConfig,
    TransferConfig,
};
use crate::scheduler::{Needs, PlannedJob};

/// The job graph of an experiment, in a fixed order.
pub fn plan(experiment: &Experiment) -> Vec<PlannedJob> {
    let seed = experiment.config.seed;
    match &experiment.kind {
        ExperimentKind::Synthetic(s) => synthetic(s, seed),
        ExperimentKind::Transfer(t) => transfer(t, seed),
        ExperimentKind::Affinity(a) => affinity(a, seed),
        ExperimentKind::LfsDemos(l) => lfs_demos(l, seed),
        ExperimentKind::MultitaskComplement(c) => complement(c, seed),
    }
}

/// Train from scratch on each task's first N demos, for every N, then
/// evaluate: `train.lfs-N.TASK`, `eval.lfs-N.TASK`.
fn lfs_demos(l: &LfsDemosConfig, seed: u64) -> Vec<PlannedJob> {
    let training = Training {
        model: l.model,
        batch_size: l.batch_size,
        lr: l.lr,
        needs: Needs {
            backend: l.backend,
            slots: 1,
        },
    };
    let most = l.demos.iter().copied().max().unwrap_or(1);
    let mut jobs = demos_jobs(&l.tasks, most, seed);
    for task in &l.tasks {
        let demos = job_id(&["demos", task]);
        for &n in &l.demos {
            let label = format!("lfs-{n}");
            let train = job_id(&["train", &label, task]);
            jobs.push(training.job(
                &train,
                None,
                &[(&demos, n)],
                l.epochs,
                Some((task, l.epoch_eval_trials)),
                seed,
            ));
            jobs.push(evaluate_job(&label, task, &train, l.eval_trials, seed));
        }
    }
    jobs
}

/// What every training job of an experiment shares.
struct Training {
    model: ModelSize,
    batch_size: u32,
    lr: f64,
    needs: Needs,
}

impl Training {
    /// Training job `id` on `data` (dataset job, demos used) from `init`'s
    /// checkpoint or from scratch; with `select = (task, trials)` and
    /// trials > 0, rollouts after every epoch keep the best one. Its seed
    /// derives from the id's parts; the selection rollouts' from `select`
    /// and the parts after the first, so they are never the final ones.
    fn job(
        &self,
        id: &JobId,
        init: Option<&JobId>,
        data: &[(&JobId, u32)],
        epochs: u32,
        select: Option<(&str, u32)>,
        seed: u64,
    ) -> PlannedJob {
        let parts: Vec<&str> = id.as_str().split('.').collect();
        let mut select_labels = vec!["select"];
        select_labels.extend(&parts[1..]);
        PlannedJob {
            id: id.clone(),
            spec: JobSpec::Train(TrainSpec {
                init: init.map(|i| ArtifactRef::Output(i.clone())),
                data: data
                    .iter()
                    .map(|(dataset, demos)| TrainData {
                        dataset: ArtifactRef::Output((*dataset).clone()),
                        demos: *demos,
                    })
                    .collect(),
                model: self.model,
                epochs,
                batch_size: self.batch_size,
                lr: self.lr,
                seed: derive_seed(seed, &parts),
                epoch_eval: select
                    .filter(|(_, trials)| *trials > 0)
                    .map(|(task, trials)| EpochEvalSpec {
                        task: TaskId::new(task),
                        trials,
                        seed: derive_seed(seed, &select_labels),
                    }),
            }),
            deps: init
                .into_iter()
                .chain(data.iter().map(|(d, _)| *d))
                .cloned()
                .collect(),
            needs: self.needs,
        }
    }
}

/// `eval.LABEL.TASK`: the final rollouts of `checkpoint` on `task`, seeded
/// by the task alone so every arm of an experiment meets the same episodes.
fn evaluate_job(label: &str, task: &str, checkpoint: &JobId, trials: u32, seed: u64) -> PlannedJob {
    PlannedJob {
        id: job_id(&["eval", label, task]),
        spec: JobSpec::Evaluate(EvaluateSpec {
            checkpoint: ArtifactRef::Output(checkpoint.clone()),
            task: TaskId::new(task),
            trials,
            seed: derive_seed(seed, &["eval", task]),
        }),
        deps: vec![checkpoint.clone()],
        needs: Needs::default(),
    }
}

/// For each target: pre-train on every other task, fine-tune on the
/// target, evaluate: `pretrain.not-T`, `finetune.not-T.T`, `eval.not-T.T`.
fn complement(c: &ComplementConfig, seed: u64) -> Vec<PlannedJob> {
    let training = Training {
        model: c.model,
        batch_size: c.batch_size,
        lr: c.lr,
        needs: Needs {
            backend: c.backend,
            slots: 1,
        },
    };
    let mut jobs = demos_jobs(&c.tasks, c.source_demos.max(c.target_demos), seed);
    for target in &c.tasks {
        let label = format!("not-{target}");
        let others: Vec<JobId> = c
            .tasks
            .iter()
            .filter(|t| *t != target)
            .map(|t| job_id(&["demos", t]))
            .collect();
        let data: Vec<(&JobId, u32)> = others.iter().map(|d| (d, c.source_demos)).collect();
        let pre = job_id(&["pretrain", &label]);
        jobs.push(training.job(&pre, None, &data, c.pretrain_epochs, None, seed));
        let finetune = job_id(&["finetune", &label, target]);
        jobs.push(training.job(
            &finetune,
            Some(&pre),
            &[(&job_id(&["demos", target]), c.target_demos)],
            c.finetune_epochs,
            Some((target, c.epoch_eval_trials)),
            seed,
        ));
        jobs.push(evaluate_job(&label, target, &finetune, c.eval_trials, seed));
    }
    jobs
}

fn demos_jobs(tasks: &[String], count: u32, seed: u64) -> Vec<PlannedJob> {
    tasks
        .iter()
        .map(|task| PlannedJob {
            id: job_id(&["demos", task]),
            spec: JobSpec::Demos(DemosSpec {
                task: TaskId::new(task.as_str()),
                count,
                seed: derive_seed(seed, &["demos", task]),
            }),
            deps: Vec::new(),
            needs: Needs::default(),
        })
        .collect()
}

/// One multitask pre-training on every task (Algorithm 1's theta), then one
/// look-ahead job per source row.
fn affinity(a: &AffinityConfig, seed: u64) -> Vec<PlannedJob> {
    let training = Training {
        model: a.model,
        batch_size: a.batch_size,
        lr: a.lr,
        needs: Needs {
            backend: a.backend,
            slots: 1,
        },
    };
    let mut jobs = demos_jobs(&a.tasks, a.source_demos.max(a.target_demos), seed);
    let demos: Vec<JobId> = a.tasks.iter().map(|t| job_id(&["demos", t])).collect();
    let pre = job_id(&["pretrain", "all"]);
    let data: Vec<(&JobId, u32)> = demos.iter().map(|d| (d, a.source_demos)).collect();
    jobs.push(training.job(&pre, None, &data, a.pretrain_epochs, None, seed));
    for (source, source_demos) in a.tasks.iter().zip(&demos) {
        let mut deps = vec![pre.clone()];
        deps.extend(demos.iter().cloned());
        jobs.push(PlannedJob {
            id: job_id(&["affinity", source]),
            spec: JobSpec::Affinity(AffinitySpec {
                checkpoint: ArtifactRef::Output(pre.clone()),
                source: TrainData {
                    dataset: ArtifactRef::Output(source_demos.clone()),
                    demos: a.source_demos,
                },
                targets: demos
                    .iter()
                    .map(|d| TrainData {
                        dataset: ArtifactRef::Output(d.clone()),
                        demos: a.target_demos,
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
                batch_size: a.batch_size,
                seed: derive_seed(seed, &["affinity", source]),
            }),
            deps,
            needs: training.needs,
        });
    }
    jobs
}

fn job_id(parts: &[&str]) -> JobId {
    // Every part is a task name or a fixed word, all key chunks; the
    // fallback only guards against a future caller.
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

fn transfer(t: &TransferConfig, seed: u64) -> Vec<PlannedJob> {
    let training = Training {
        model: t.model,
        batch_size: t.batch_size,
        lr: t.lr,
        needs: Needs {
            backend: t.backend,
            slots: 1,
        },
    };
    let mut jobs = demos_jobs(&t.tasks, t.source_demos.max(t.target_demos), seed);
    for source in &t.tasks {
        let demos = job_id(&["demos", source]);
        let pre = job_id(&["pretrain", source]);
        jobs.push(training.job(
            &pre,
            None,
            &[(&demos, t.source_demos)],
            t.pretrain_epochs,
            None,
            seed,
        ));
    }
    for source in &t.tasks {
        let pre = job_id(&["pretrain", source]);
        for target in &t.tasks {
            let finetune = job_id(&["finetune", source, target]);
            jobs.push(training.job(
                &finetune,
                Some(&pre),
                &[(&job_id(&["demos", target]), t.target_demos)],
                t.finetune_epochs,
                Some((target, t.epoch_eval_trials)),
                seed,
            ));
            jobs.push(evaluate_job(source, target, &finetune, t.eval_trials, seed));
        }
    }
    jobs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scheduler::{Scheduler, SchedulerConfig};

    fn transfer_experiment(tasks: &[&str]) -> Experiment {
        let list: Vec<String> = tasks.iter().map(|t| format!("{t:?}")).collect();
        Experiment::parse(&format!(
            "name = \"t\"\nseed = 3\n[transfer]\ntasks = [{}]\nsource_demos = 5\ntarget_demos = 2\npretrain_epochs = 1\nfinetune_epochs = 1\nepoch_eval_trials = 2\neval_trials = 2\n",
            list.join(", ")
        ))
        .unwrap()
    }

    #[test]
    fn transfer_plan_shares_datasets_and_pretraining() {
        let jobs = plan(&transfer_experiment(&["milk", "butter", "ketchup"]));
        let n = 3;
        let count = |prefix: &str| {
            jobs.iter()
                .filter(|j| j.id.as_str().starts_with(prefix))
                .count()
        };
        assert_eq!(count("demos."), n);
        assert_eq!(count("pretrain."), n);
        assert_eq!(count("finetune."), n * n);
        assert_eq!(count("eval."), n * n);
        let ft = jobs
            .iter()
            .find(|j| j.id.as_str() == "finetune.milk.butter")
            .unwrap();
        let deps: Vec<&str> = ft.deps.iter().map(JobId::as_str).collect();
        assert_eq!(deps, ["pretrain.milk", "demos.butter"]);
        // The plan is a valid graph.
        Scheduler::new(SchedulerConfig::default(), jobs.clone()).unwrap();
        // Same experiment, same plan.
        assert_eq!(
            jobs,
            plan(&transfer_experiment(&["milk", "butter", "ketchup"]))
        );
    }

    #[test]
    fn affinity_plan_is_one_pretraining_and_a_row_per_source() {
        let e = Experiment::parse(
            "name = \"a\"\nseed = 2\n[affinity]\ntasks = [\"milk\", \"butter\", \"ketchup\"]\nsource_demos = 5\ntarget_demos = 2\npretrain_epochs = 1\nstep_size = 0.01\n",
        )
        .unwrap();
        let jobs = plan(&e);
        let ids: Vec<&str> = jobs.iter().map(|j| j.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "demos.milk",
                "demos.butter",
                "demos.ketchup",
                "pretrain.all",
                "affinity.milk",
                "affinity.butter",
                "affinity.ketchup"
            ]
        );
        let JobSpec::Affinity(row) = &jobs[5].spec else {
            panic!("{:?}", jobs[5].spec)
        };
        assert_eq!(row.targets.len(), 3);
        assert_eq!(
            row.source.dataset,
            ArtifactRef::Output(JobId::from_parts(&["demos", "butter"]).unwrap())
        );
        assert_eq!(row.data, LookaheadData::Sampled { trajectories: 2 });
        Scheduler::new(SchedulerConfig::default(), jobs).unwrap();
    }

    #[test]
    fn lfs_and_complement_plans() {
        let lfs = Experiment::parse(
            "name = \"l\"\nseed = 1\n[lfs_demos]\ntasks = [\"milk\", \"butter\"]\ndemos = [5, 10, 25, 50]\nepochs = 2\nepoch_eval_trials = 0\neval_trials = 5\n",
        )
        .unwrap();
        let jobs = plan(&lfs);
        // 2 datasets of 50 demos, then (train, eval) for 2 tasks x 4 counts.
        assert_eq!(jobs.len(), 2 + 2 * 4 * 2);
        let JobSpec::Demos(d) = &jobs[0].spec else {
            panic!()
        };
        assert_eq!(d.count, 50);
        let train = jobs
            .iter()
            .find(|j| j.id.as_str() == "train.lfs-10.butter")
            .unwrap();
        let JobSpec::Train(t) = &train.spec else {
            panic!()
        };
        assert_eq!((t.init.is_none(), t.data[0].demos), (true, 10));
        Scheduler::new(SchedulerConfig::default(), jobs).unwrap();

        let comp = Experiment::parse(
            "name = \"c\"\nseed = 1\n[multitask_complement]\ntasks = [\"milk\", \"butter\", \"ketchup\"]\nsource_demos = 50\ntarget_demos = 50\npretrain_epochs = 2\nfinetune_epochs = 1\nepoch_eval_trials = 0\neval_trials = 5\n",
        )
        .unwrap();
        let jobs = plan(&comp);
        assert_eq!(jobs.len(), 3 + 3 * 3);
        let pre = jobs
            .iter()
            .find(|j| j.id.as_str() == "pretrain.not-milk")
            .unwrap();
        let deps: Vec<&str> = pre.deps.iter().map(JobId::as_str).collect();
        assert_eq!(
            deps,
            ["demos.butter", "demos.ketchup"],
            "the complement, not the target"
        );
        let ft = jobs
            .iter()
            .find(|j| j.id.as_str() == "finetune.not-milk.milk")
            .unwrap();
        let deps: Vec<&str> = ft.deps.iter().map(JobId::as_str).collect();
        assert_eq!(deps, ["pretrain.not-milk", "demos.milk"]);
        Scheduler::new(SchedulerConfig::default(), jobs).unwrap();
        let one = "name = \"c\"\nseed = 1\n[multitask_complement]\ntasks = [\"milk\"]\nsource_demos = 5\ntarget_demos = 5\npretrain_epochs = 1\nfinetune_epochs = 1\nepoch_eval_trials = 0\neval_trials = 5\n";
        assert!(
            Experiment::parse(one)
                .unwrap_err()
                .to_string()
                .contains("at least two tasks")
        );
    }

    #[test]
    fn synthetic_plan_shape() {
        let e = Experiment::parse(
            "name = \"s\"\nseed = 0\n[synthetic]\nsources = 10\ntargets = 10\npretrain_ms = 1\nfinetune_ms = 1\n",
        )
        .unwrap();
        let jobs = plan(&e);
        assert_eq!(jobs.len(), 110);
        assert!(jobs[10..].iter().all(|j| j.deps.len() == 1));
        Scheduler::new(SchedulerConfig::default(), jobs).unwrap();
    }
}
