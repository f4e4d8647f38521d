//! Running one leased job: its kind's work on this thread, inputs read
//! from the artifact cache, outputs put into it.
//!
//! One file past 500 lines on purpose: one short function per job kind,
//! sharing the context, the input readers and the failure helpers.

use std::sync::Arc;

use ata_common::dataset::DemoDataset;
use ata_common::ids::TaskId;
use ata_common::ids::{ArtifactHash, Attempt, SuiteName};
use ata_common::protocol::jobs::{
    AffinityEntry, AffinitySpec, CurvePoint, DemosSpec, EvaluateSpec, GraspRule, ModelSize,
    Numerics, RecordedScene, RolloutRecording, SleepSpec, Switches, TrainData, TrainSpec,
};
use ata_common::protocol::{ArtifactRef, Backend, JobFailure, JobOutput, JobSpec};
use ata_common::rng::Rng;
use ata_common::seed::derive_seed;

use super::cache::ArtifactCache;
use crate::demos::{DatasetParams, Demonstrator, write_dataset};
use crate::policy::device;
use crate::policy::features::TrainingSet;
use crate::policy::rollout::{EvalSpec, World, evaluate_in};
use crate::policy::training::{EpochEval, train};
use crate::policy::{Checkpoint, ModelConfig, TrainConfig};
use crate::sim::libero::{LiberoSuite, LiberoWorld};
use crate::sim::{Env, ExpertConfig, SuiteConfig, SuiteModel, Task};

/// What a running job tells the worker loop.
#[derive(Debug, Clone)]
pub enum JobNews {
    Fraction(f64),
    Epoch(CurvePoint),
}

/// A job's result before it is delivered: its output and the artifacts it
/// put into the cache (to upload first).
#[derive(Debug)]
pub struct Produced {
    pub output: JobOutput,
    pub artifacts: Vec<ArtifactHash>,
}

pub struct JobContext<'a> {
    pub cache: &'a ArtifactCache,
    pub attempt: Attempt,
    pub backend: Backend,
    pub news: &'a (dyn Fn(JobNews) + Sync),
}

impl std::fmt::Debug for JobContext<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobContext")
            .field("attempt", &self.attempt)
            .finish()
    }
}

fn job_error(message: impl std::fmt::Display, retryable: bool) -> JobFailure {
    JobFailure::job(message, retryable)
}

fn infra_error(message: impl std::fmt::Display) -> JobFailure {
    JobFailure::infrastructure(message)
}

/// The error chain of `err` on one line, as `{:#}` prints an anyhow error.
fn chain(err: &dyn std::error::Error) -> String {
    let mut text = err.to_string();
    let mut source = err.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}

/// Runs `spec` (its inputs already in the cache).
pub fn execute(spec: &JobSpec, ctx: &JobContext<'_>) -> Result<Produced, JobFailure> {
    if let Some(n) = spec.numerics().filter(|n| !n.is_known()) {
        return Err(job_error(
            format!(
                "the job asks for numerics {n}, and this worker computes {} to {}: run it on a newer build",
                Numerics::FIRST,
                Numerics::CURRENT
            ),
            false,
        ));
    }
    match spec {
        JobSpec::Demos(d) => demos(d, ctx),
        JobSpec::Train(t) => train_job(t, ctx),
        JobSpec::Evaluate(e) => evaluate_job(e, ctx),
        JobSpec::Affinity(a) => affinity_job(a, ctx),
        JobSpec::Sleep(s) => sleep(s, ctx),
    }
}

fn input_bytes(cache: &ArtifactCache, input: &ArtifactRef) -> Result<Vec<u8>, JobFailure> {
    let Some(hash) = input.hash() else {
        return Err(job_error(
            format!("input {input:?} was not resolved by the coordinator"),
            false,
        ));
    };
    match cache.read(hash) {
        Ok(Some(bytes)) => Ok(bytes),
        Ok(None) => Err(infra_error(format!(
            "artifact {} is not in the cache",
            hash.short()
        ))),
        Err(err) => Err(infra_error(chain(&err))),
    }
}

fn task_of(name: &str) -> Result<Task, JobFailure> {
    Task::from_name(name).map_err(|e| job_error(e, false))
}

fn demos(spec: &DemosSpec, ctx: &JobContext<'_>) -> Result<Produced, JobFailure> {
    let task = task_of(spec.task.as_str())?;
    let mut lookalike = None;
    let mut libero = None;
    let demonstrator = match spec.suite {
        SuiteName::Lookalike => {
            let suite = SuiteModel::new().map_err(|e| job_error(chain(&e), true))?;
            let env =
                Env::new(suite, SuiteConfig::default()).map_err(|e| job_error(chain(&e), true))?;
            Demonstrator::Lookalike(lookalike.insert(env))
        }
        SuiteName::LiberoObject => {
            if spec.grasp != GraspRule::default()
                || spec.switches != Switches::default()
                || spec.perturb != 0.0
            {
                return Err(job_error(
                    "grasp, switches and perturb set the look-alike's expert; LIBERO's has none of them",
                    false,
                ));
            }
            let suite = LiberoSuite::shared().map_err(|e| job_error(chain(&e), true))?;
            Demonstrator::Libero(libero.insert(LiberoWorld::new(suite)))
        }
    };
    let params = DatasetParams {
        task,
        count: spec.count,
        seed: spec.seed,
        expert: ExpertConfig {
            grasp: spec.grasp,
            switches: spec.switches,
            perturb: spec.perturb,
            ..ExpertConfig::default()
        },
        scene_episodes: 0,
        max_failures_in_a_row: 50,
    };
    let tmp = tempfile::Builder::new()
        .prefix(".demos-")
        .suffix(".mcap")
        .tempfile_in(ctx.cache.dir())
        .map_err(|e| infra_error(format!("cannot make a temporary file: {e}")))?
        .into_temp_path();
    let count = f64::from(spec.count.max(1));
    let stats = write_dataset(demonstrator, &params, &tmp, |kept| {
        (ctx.news)(JobNews::Fraction(f64::from(kept) / count))
    })
    .map_err(|e| job_error(chain(&e), false))?;
    let bytes = std::fs::read(&tmp)
        .map_err(|e| infra_error(format!("cannot read back the dataset: {e}")))?;
    let hash = ctx
        .cache
        .insert(&bytes)
        .map_err(|e| infra_error(chain(&e)))?;
    tracing::info!(task = %spec.task, demos = stats.kept, attempts = stats.attempts, bytes = bytes.len(), "dataset written");
    Ok(Produced {
        output: JobOutput::Demos {
            dataset: hash.clone(),
            demos: stats.kept,
            episodes: stats.attempts as u32,
            mean_steps: stats.steps as f64 / f64::from(stats.kept.max(1)),
        },
        artifacts: vec![hash],
    })
}

/// The simulated suite an evaluation steps, opened for one job.
enum Suites {
    Lookalike(Arc<SuiteModel>, SuiteConfig),
    Libero(Arc<LiberoSuite>),
}

impl Suites {
    fn open(name: SuiteName) -> Result<Self, JobFailure> {
        Ok(match name {
            SuiteName::Lookalike => Self::Lookalike(
                SuiteModel::new().map_err(|e| job_error(chain(&e), true))?,
                SuiteConfig::default(),
            ),
            SuiteName::LiberoObject => {
                Self::Libero(LiberoSuite::shared().map_err(|e| job_error(chain(&e), true))?)
            }
        })
    }

    fn world(&self) -> World<'_> {
        match self {
            Self::Lookalike(suite, config) => World::Lookalike { suite, config },
            Self::Libero(suite) => World::Libero(suite),
        }
    }
}

/// A dataset input, hash-checked, with at least the demos the job uses.
fn load_dataset(ctx: &JobContext<'_>, data: &TrainData) -> Result<DemoDataset, JobFailure> {
    // Checks the hash, then reads the verified file.
    input_bytes(ctx.cache, &data.dataset)?;
    let path = data
        .dataset
        .hash()
        .map(|h| ctx.cache.path(h))
        .ok_or_else(|| job_error("unresolved dataset input", false))?;
    let ds = DemoDataset::read(&path).map_err(|e| job_error(chain(&e), false))?;
    if ds.demos.len() < data.demos as usize {
        return Err(job_error(
            format!(
                "dataset of {} has {} demos, the job asks for {}",
                ds.manifest.task,
                ds.demos.len(),
                data.demos
            ),
            false,
        ));
    }
    Ok(ds)
}

fn affinity_job(spec: &AffinitySpec, ctx: &JobContext<'_>) -> Result<Produced, JobFailure> {
    use crate::policy::affinity::{AffinityCell, affinity_row};
    let device = device::device(ctx.backend).map_err(|e| infra_error(chain(&e)))?;
    let checkpoints = spec
        .checkpoints
        .iter()
        .map(|c| {
            Checkpoint::from_bytes(&input_bytes(ctx.cache, c)?)
                .map_err(|e| job_error(chain(&e), false))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let Some(first) = checkpoints.first() else {
        return Err(job_error("an affinity job needs a checkpoint", false));
    };
    let set_of = |data: &TrainData| -> Result<TrainingSet, JobFailure> {
        let ds = load_dataset(ctx, data)?;
        TrainingSet::from_datasets(&[(&ds, Some(data.demos as usize))], &first.model)
            .map_err(|e| job_error(chain(&e), false))
    };
    let source = set_of(&spec.source)?;
    let targets = spec
        .targets
        .iter()
        .map(set_of)
        .collect::<Result<Vec<_>, _>>()?;
    // A dataset names the task it shows; one that does not is no input
    // for an affinity (its row would be filed under an empty name).
    let task_of = |set: &TrainingSet| {
        let name = set
            .tasks
            .first()
            .ok_or_else(|| job_error("an affinity input's dataset names no task", false))?;
        TaskId::parse(name).map_err(|e| job_error(e, false))
    };
    let source_task = task_of(&source)?;
    let target_tasks = targets.iter().map(task_of).collect::<Result<Vec<_>, _>>()?;
    let mut row: Vec<AffinityEntry> = Vec::new();
    let work = (spec.methods.len() * checkpoints.len()).max(1) as f64;
    for (m, method) in spec.methods.iter().enumerate() {
        // Per target, the cells of every checkpoint.
        let mut cells: Vec<Vec<AffinityCell>> = vec![Vec::new(); targets.len()];
        for (c, ckpt) in checkpoints.iter().enumerate() {
            let seed = derive_seed(spec.seed, &[&method.name, &c.to_string()]);
            let got = affinity_row(
                ckpt,
                &source,
                &targets,
                method,
                spec.batch_size as usize,
                seed,
                spec.numerics,
                &device,
            )
            .map_err(|e| job_error(chain(&e), true))?;
            for (all, cell) in cells.iter_mut().zip(got) {
                all.push(cell);
            }
            (ctx.news)(JobNews::Fraction(
                (m * checkpoints.len() + c + 1) as f64 / work,
            ));
        }
        for (&target, all) in target_tasks.iter().zip(cells) {
            let entry = mean_entry(&method.name, target, &all);
            tracing::info!(source = %source_task, target = %entry.target, method = %entry.method, before = entry.loss_before, after = ?entry.loss_after, sign_safe = entry.sign_safe, linearity = ?entry.linearity, "affinity");
            row.push(entry);
        }
    }
    Ok(Produced {
        output: JobOutput::Affinity {
            source: source_task,
            row,
        },
        artifacts: Vec::new(),
    })
}

/// One method's entry for one target: the mean over checkpoints.
fn mean_entry(
    method: &str,
    target: TaskId,
    cells: &[crate::policy::affinity::AffinityCell],
) -> AffinityEntry {
    let n = cells.len().max(1) as f64;
    let mean = |f: &dyn Fn(&crate::policy::affinity::AffinityCell) -> f64| {
        cells.iter().map(f).sum::<f64>() / n
    };
    let mean_opt = |f: &dyn Fn(&crate::policy::affinity::AffinityCell) -> Option<f64>| {
        cells
            .iter()
            .map(f)
            .collect::<Option<Vec<f64>>>()
            .map(|v| v.iter().sum::<f64>() / n)
    };
    AffinityEntry {
        method: method.to_owned(),
        target,
        loss_before: mean(&|c| c.loss_before),
        loss_after: mean_opt(&|c| c.loss_after),
        paper: mean(&|c| c.paper),
        sign_safe: mean(&|c| c.sign_safe),
        linearity: mean_opt(&|c| c.linearity),
    }
}

fn model_config(size: ModelSize) -> ModelConfig {
    match size {
        ModelSize::Small => ModelConfig::small(),
        ModelSize::Paper => ModelConfig::paper(),
    }
}

fn train_job(spec: &TrainSpec, ctx: &JobContext<'_>) -> Result<Produced, JobFailure> {
    let device = device::device(ctx.backend).map_err(|e| infra_error(chain(&e)))?;
    let mut datasets = Vec::new();
    for data in &spec.data {
        datasets.push((load_dataset(ctx, data)?, Some(data.demos as usize)));
    }
    let base = model_config(spec.model);
    let mut model = ModelConfig {
        chunk: spec.chunk.max(1) as usize,
        pad_start: spec.pad_start,
        gripper_head: spec.gripper_head,
        min_std: spec.min_std.unwrap_or(base.min_std),
        ..base
    }
    .with_instructions(spec.instructions)
    .with_relative_objects(spec.relative_objects);
    let init = match &spec.init {
        Some(input) => {
            let ckpt = Checkpoint::from_bytes(&input_bytes(ctx.cache, input)?)
                .map_err(|e| job_error(chain(&e), false))?;
            // Fine-tuning continues the checkpoint's own architecture.
            model = ckpt.model.clone();
            Some(ckpt)
        }
        None => None,
    };
    let refs: Vec<(&DemoDataset, Option<usize>)> = datasets.iter().map(|(d, c)| (d, *c)).collect();
    let set = TrainingSet::from_datasets(&refs, &model).map_err(|e| job_error(chain(&e), false))?;
    let config = TrainConfig {
        budget: spec.budget,
        batch_size: spec.batch_size as usize,
        lr: spec.lr,
        lr_min: spec.lr_min,
        seed: spec.seed,
        eval_points: spec.epoch_eval.as_ref().map_or(0, |e| e.points as usize),
        snapshots: spec.snapshots.clone(),
        ema: spec.ema,
        numerics: spec.numerics,
        ..TrainConfig::default()
    };
    let eval_task = spec
        .epoch_eval
        .as_ref()
        .map(|e| task_of(e.task.as_str()))
        .transpose()?;
    let eval_spec = spec.epoch_eval.as_ref().map(|e| EvalSpec {
        trials: e.trials,
        seed: e.seed,
        sampling: e.sampling,
        ..EvalSpec::default()
    });
    let eval_suite = spec
        .epoch_eval
        .as_ref()
        .map_or(SuiteName::Lookalike, |e| e.suite);
    let suites = Suites::open(eval_suite)?;
    let world = suites.world();
    let (model_ref, device_ref) = (&model, &device);
    let mut eval_fn = eval_task.zip(eval_spec.as_ref()).map(|(task, es)| {
        move |m: &crate::policy::model::BcTransformer, _epoch: usize| {
            evaluate_in(m, model_ref, device_ref, world, task, es).map(|(report, _)| report)
        }
    });
    let mut epoch_loss = 0.0;
    tracing::info!(device = %device::describe(&device), windows = set.windows().len(), budget = ?config.budget, lr = config.lr, lr_min = config.lr_min, "training");
    let outcome = train(
        &set,
        &model,
        &config,
        init.as_ref(),
        &device,
        eval_fn.as_mut().map(|f| f as &mut EpochEval<'_>),
        |p| {
            epoch_loss += p.loss;
            let done = (p.epoch - 1) as f64 + p.batch as f64 / p.batches as f64;
            (ctx.news)(JobNews::Fraction(done / p.epochs as f64));
            if p.batch == p.batches {
                (ctx.news)(JobNews::Epoch(CurvePoint {
                    epoch: p.epoch as u32,
                    loss: epoch_loss / p.batches as f64,
                    success: None,
                }));
                epoch_loss = 0.0;
            }
        },
    )
    .map_err(|e| job_error(chain(&e), true))?;
    let curve: Vec<CurvePoint> = outcome
        .curve
        .iter()
        .map(|e| CurvePoint {
            epoch: e.epoch as u32,
            loss: e.loss,
            success: e.eval.as_ref().map(|r| r.success_rate),
        })
        .collect();
    for point in &curve {
        tracing::info!(epoch = point.epoch, loss = point.loss, success = ?point.success, "epoch");
    }
    let hash = ctx
        .cache
        .insert(&outcome.checkpoint.to_bytes())
        .map_err(|e| infra_error(chain(&e)))?;
    let snapshots = outcome
        .snapshots
        .iter()
        .map(|c| ctx.cache.insert(&c.to_bytes()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| infra_error(chain(&e)))?;
    tracing::info!(best_epoch = ?outcome.best_epoch, snapshots = snapshots.len(), "trained");
    let mut artifacts = vec![hash.clone()];
    artifacts.extend(snapshots.iter().cloned());
    Ok(Produced {
        output: JobOutput::Train {
            checkpoint: hash,
            curve,
            best_epoch: outcome.best_epoch.map(|e| e as u32),
            snapshots,
        },
        artifacts,
    })
}

fn evaluate_job(spec: &EvaluateSpec, ctx: &JobContext<'_>) -> Result<Produced, JobFailure> {
    let task = task_of(spec.task.as_str())?;
    let device = device::device(ctx.backend).map_err(|e| infra_error(chain(&e)))?;
    let ckpt = Checkpoint::from_bytes(&input_bytes(ctx.cache, &spec.checkpoint)?)
        .map_err(|e| job_error(chain(&e), false))?;
    let model = ckpt
        .build(&device)
        .map_err(|e| job_error(chain(&e), false))?
        .with_numerics(spec.numerics);
    let suites = Suites::open(spec.suite)?;
    let eval_spec = EvalSpec {
        trials: spec.trials,
        seed: spec.seed,
        sampling: spec.sampling,
        record: spec.record,
        ..EvalSpec::default()
    };
    let (report, recorded) = evaluate_in(
        &model,
        &ckpt.model,
        &device,
        suites.world(),
        task,
        &eval_spec,
    )
    .map_err(|e| job_error(chain(&e), true))?;
    tracing::info!(task = %spec.task, successes = report.successes, trials = report.trials, recorded = recorded.len(), "evaluated");
    let mean_steps = report.lengths.iter().map(|&l| f64::from(l)).sum::<f64>()
        / report.lengths.len().max(1) as f64;
    let mut artifacts = Vec::new();
    let recording = if recorded.is_empty() {
        None
    } else {
        let recording = RolloutRecording {
            step_ns: (crate::sim::scene::CONTROL_DT * 1e9).round() as u64,
            rollouts: recorded
                .into_iter()
                .map(|r| {
                    let scene = r
                        .scene
                        .iter()
                        .map(serde_json::to_value)
                        .collect::<Result<Vec<_>, _>>()
                        .map_err(|e| job_error(e, false))?;
                    Ok(RecordedScene {
                        trial: r.trial,
                        success: r.success,
                        scene,
                    })
                })
                .collect::<Result<Vec<_>, JobFailure>>()?,
        };
        let bytes = serde_json::to_vec(&recording).map_err(|e| job_error(e, false))?;
        let hash = ctx
            .cache
            .insert(&bytes)
            .map_err(|e| infra_error(chain(&e)))?;
        artifacts.push(hash.clone());
        Some(hash)
    };
    Ok(Produced {
        output: JobOutput::Evaluate {
            successes: report.successes,
            trials: report.trials,
            mean_steps,
            recording,
        },
        artifacts,
    })
}

fn sleep(spec: &SleepSpec, ctx: &JobContext<'_>) -> Result<Produced, JobFailure> {
    for input in &spec.inputs {
        input_bytes(ctx.cache, input)?;
    }
    if ctx.attempt.0 <= spec.fail_attempts {
        return Err(job_error(
            format!(
                "synthetic failure on attempt {} (fails until attempt {})",
                ctx.attempt, spec.fail_attempts
            ),
            true,
        ));
    }
    if spec.ms > 0 {
        std::thread::sleep(std::time::Duration::from_millis(spec.ms));
    }
    if spec.output_bytes == 0 {
        return Ok(Produced {
            output: JobOutput::Sleep { artifact: None },
            artifacts: Vec::new(),
        });
    }
    let mut rng = Rng::new(spec.seed);
    let bytes: Vec<u8> = (0..spec.output_bytes)
        .map(|_| rng.below(256) as u8)
        .collect();
    let hash = ctx
        .cache
        .insert(&bytes)
        .map_err(|e| infra_error(chain(&e)))?;
    Ok(Produced {
        output: JobOutput::Sleep {
            artifact: Some(hash.clone()),
        },
        artifacts: vec![hash],
    })
}

#[cfg(test)]
mod tests {
    use ata_common::protocol::jobs::{Budget, Instructions};

    use super::*;

    fn run(spec: JobSpec, cache: &ArtifactCache) -> Produced {
        let ctx = JobContext {
            cache,
            attempt: Attempt(1),
            backend: Backend::Cpu,
            news: &|_| {},
        };
        execute(&spec, &ctx).unwrap()
    }

    /// The experiment file's `perturb`, `min_std` and `instructions` reach
    /// the expert and the model: a perturbed dataset differs from the plain
    /// one of the same seed, and a checkpoint trained from scratch carries
    /// the floor and the encoder asked for (the model's defaults without).
    #[test]
    fn perturb_reaches_the_expert_min_std_and_the_instructions_the_model() {
        let dir = tempfile::tempdir().unwrap();
        let cache = ArtifactCache::open(dir.path()).unwrap();
        let dataset = |perturb| {
            let produced = run(
                JobSpec::Demos(DemosSpec {
                    task: TaskId::parse("milk").unwrap(),
                    count: 1,
                    seed: 3,
                    grasp: GraspRule::Wait,
                    switches: Switches::InMotion,
                    perturb,
                    suite: Default::default(),
                }),
                &cache,
            );
            match produced.output {
                JobOutput::Demos { dataset, .. } => dataset,
                other => panic!("{other:?}"),
            }
        };
        let plain = dataset(0.0);
        let perturbed = dataset(0.5);
        assert_ne!(plain, perturbed);
        assert_eq!(plain, dataset(0.0), "demos are deterministic");
        let train_spec = |min_std, instructions, numerics| {
            JobSpec::Train(TrainSpec {
                init: None,
                data: vec![TrainData {
                    dataset: ArtifactRef::Hash(perturbed.clone()),
                    demos: 1,
                }],
                model: ModelSize::Small,
                chunk: 1,
                relative_objects: false,
                pad_start: false,
                gripper_head: false,
                ema: None,
                min_std,
                instructions,
                budget: Budget::Steps(2),
                batch_size: 8,
                numerics,
                lr: 1e-4,
                lr_min: 1e-5,
                seed: 0,
                epoch_eval: None,
                snapshots: Vec::new(),
            })
        };
        let trained_with = |min_std, instructions, numerics| {
            let produced = run(train_spec(min_std, instructions, numerics), &cache);
            let JobOutput::Train { checkpoint, .. } = produced.output else {
                panic!("{:?}", produced.output);
            };
            let bytes = cache.read(&checkpoint).unwrap().unwrap();
            (checkpoint, Checkpoint::from_bytes(&bytes).unwrap().model)
        };
        let trained =
            |min_std, instructions| trained_with(min_std, instructions, Numerics::CURRENT);
        let hashed = Instructions::Hashed;
        assert_eq!(trained(Some(0.05), hashed).1.min_std, 0.05);
        assert_eq!(
            trained(None, hashed).1.min_std,
            ModelConfig::small().min_std
        );
        // The spec's numerics reach the trainer: the same job computed
        // otherwise gives other checkpoint bytes; numerics this worker does
        // not know are refused, naming them, and nothing is trained.
        let first = trained_with(None, hashed, Numerics::FIRST).0;
        assert_ne!(first, trained(None, hashed).0);
        assert_eq!(first, trained_with(None, hashed, Numerics::FIRST).0);
        let ctx = JobContext {
            cache: &cache,
            attempt: Attempt(1),
            backend: Backend::Cpu,
            news: &|_| {},
        };
        let unknown = Numerics(Numerics::CURRENT.0 + 1);
        let err = execute(&train_spec(None, hashed, unknown), &ctx).unwrap_err();
        assert!(
            err.message.contains(&format!("numerics {unknown}")),
            "{err:?}"
        );
        // The MiniLM encoder: written into the checkpoint at its width, and
        // the evaluation of that checkpoint reads its instruction with it.
        let (checkpoint, model) = trained(None, Instructions::Minilm);
        assert_eq!(model.instructions, Instructions::Minilm);
        assert_eq!(model.instruction_dim, crate::policy::language::MINILM_DIM);
        let evaluate = |numerics| {
            JobSpec::Evaluate(EvaluateSpec {
                checkpoint: ArtifactRef::Hash(checkpoint.clone()),
                task: TaskId::parse("milk").unwrap(),
                trials: 1,
                seed: 0,
                sampling: Default::default(),
                record: 1,
                numerics,
                suite: Default::default(),
            })
        };
        let recorded = |numerics| match run(evaluate(numerics), &cache).output {
            JobOutput::Evaluate {
                trials: 1,
                recording: Some(recording),
                ..
            } => recording,
            other => panic!("{other:?}"),
        };
        // An evaluation's numerics reach its policy: the recorded rollout
        // (every pose of every step) differs in its last bits, and is the
        // same again computed the same way; unknown ones are refused.
        let current = recorded(Numerics::CURRENT);
        assert_ne!(current, recorded(Numerics::FIRST));
        assert_eq!(current, recorded(Numerics::CURRENT));
        let err = execute(&evaluate(unknown), &ctx).unwrap_err();
        assert!(
            err.message.contains(&format!("numerics {unknown}")),
            "{err:?}"
        );
    }
}
