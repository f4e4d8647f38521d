//! Experiments expanded into job graphs. Shared work is planned once: one
//! dataset per task, one pre-training per source, read by every fine-tune.

use ata_common::ids::{JobId, TaskId};
use ata_common::protocol::jobs::{
    DemosSpec, EpochEvalSpec, EvaluateSpec, SleepSpec, TrainData, TrainSpec,
};
use ata_common::protocol::{ArtifactRef, JobSpec};
use ata_common::seed::derive_seed;

use crate::experiment::{Experiment, ExperimentKind, SyntheticConfig, TransferConfig};
use crate::scheduler::{Needs, PlannedJob};

/// The job graph of an experiment, in a fixed order.
pub fn plan(experiment: &Experiment) -> Vec<PlannedJob> {
    let seed = experiment.config.seed;
    match &experiment.kind {
        ExperimentKind::Synthetic(s) => synthetic(s, seed),
        ExperimentKind::Transfer(t) => transfer(t, seed),
    }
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
    let needs = Needs {
        backend: t.backend,
        slots: 1,
    };
    let demos_per_task = t.source_demos.max(t.target_demos);
    let mut jobs = Vec::new();
    for task in &t.tasks {
        jobs.push(PlannedJob {
            id: job_id(&["demos", task]),
            spec: JobSpec::Demos(DemosSpec {
                task: TaskId::new(task.as_str()),
                count: demos_per_task,
                seed: derive_seed(seed, &["demos", task]),
            }),
            deps: Vec::new(),
            needs: Needs::default(),
        });
    }
    for source in &t.tasks {
        let demos = job_id(&["demos", source]);
        jobs.push(PlannedJob {
            id: job_id(&["pretrain", source]),
            spec: JobSpec::Train(TrainSpec {
                init: None,
                data: vec![TrainData {
                    dataset: ArtifactRef::Output(demos.clone()),
                    demos: t.source_demos,
                }],
                model: t.model,
                epochs: t.pretrain_epochs,
                batch_size: t.batch_size,
                lr: t.lr,
                seed: derive_seed(seed, &["pretrain", source]),
                epoch_eval: None,
            }),
            deps: vec![demos],
            needs,
        });
    }
    for source in &t.tasks {
        let pre = job_id(&["pretrain", source]);
        for target in &t.tasks {
            let demos = job_id(&["demos", target]);
            let finetune = job_id(&["finetune", source, target]);
            jobs.push(PlannedJob {
                id: finetune.clone(),
                spec: JobSpec::Train(TrainSpec {
                    init: Some(ArtifactRef::Output(pre.clone())),
                    data: vec![TrainData {
                        dataset: ArtifactRef::Output(demos.clone()),
                        demos: t.target_demos,
                    }],
                    model: t.model,
                    epochs: t.finetune_epochs,
                    batch_size: t.batch_size,
                    lr: t.lr,
                    seed: derive_seed(seed, &["finetune", source, target]),
                    epoch_eval: (t.epoch_eval_trials > 0).then(|| EpochEvalSpec {
                        task: TaskId::new(target.as_str()),
                        trials: t.epoch_eval_trials,
                        // Selection rollouts must not be the final ones.
                        seed: derive_seed(seed, &["select", source, target]),
                    }),
                }),
                deps: vec![pre.clone(), demos],
                needs,
            });
            jobs.push(PlannedJob {
                id: job_id(&["eval", source, target]),
                spec: JobSpec::Evaluate(EvaluateSpec {
                    checkpoint: ArtifactRef::Output(finetune.clone()),
                    task: TaskId::new(target.as_str()),
                    trials: t.eval_trials,
                    seed: derive_seed(seed, &["eval", target]),
                }),
                deps: vec![finetune],
                needs: Needs::default(),
            });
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
