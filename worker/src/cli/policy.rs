//! `ata-worker train` and `ata-worker eval`: the policy's jobs, run locally
//! on demonstration files and checkpoints.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use ata_common::dataset::DemoDataset;
use ata_common::ids::SuiteName;
use ata_common::protocol::jobs::{Instructions, Numerics, default_lr_min};
use indicatif::{ProgressBar, ProgressStyle};

use crate::policy::device::{self, Backend};
use crate::policy::features::TrainingSet;
use crate::policy::gmm::Sampling;
use crate::policy::rollout::{EvalSpec, RecordedRollout, World, evaluate, evaluate_in};
use crate::policy::training::{Budget, EpochEval, EpochReport, train};
use crate::policy::{Checkpoint, ModelConfig, TrainConfig};
use crate::sim::{ImageObs, SuiteConfig, SuiteModel, Task};

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Demonstration datasets, each `FILE.mcap` or `FILE.mcap:N` to use only
    /// its first N demos. Repeat for multi-task training.
    #[arg(long = "demos", required = true, num_args = 1..)]
    pub demos: Vec<String>,
    /// Where to write the checkpoint.
    #[arg(long)]
    pub out: PathBuf,
    /// Start from this checkpoint (fine-tuning) instead of from scratch.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Model size: `small` (default) or `paper` (LIBERO's BC-Transformer).
    #[arg(long, default_value = "small")]
    pub size: String,
    /// `rgb`: the model also reads both camera images (the datasets must
    /// have them: `ata-worker demos --images rgb`).
    #[arg(long, value_enum, default_value = "off")]
    pub images: ImageObs,
    /// Actions predicted per step (action chunks): a rollout acts the
    /// average of every prediction made for its current step (temporal
    /// ensembling). 1: the next action only.
    #[arg(long, default_value_t = 1)]
    pub chunk: usize,
    /// Also give the model each object's position relative to the end
    /// effector (robosuite's object-state features).
    #[arg(long)]
    pub relative_objects: bool,
    /// Train on windows that start before each demo (its first step
    /// repeated) and roll out from a window of the first observation, so
    /// the first steps are learnt as often as the others.
    #[arg(long)]
    pub pad_start: bool,
    /// The gripper as its own binary head (a logistic output whether it
    /// closes) beside a mixture of the motion alone (docs/learner.md).
    #[arg(long)]
    pub gripper_head: bool,
    /// Time steps the transformer sees (default: the size's, 10 for both);
    /// 1 acts on the current observation alone (measured far worse:
    /// docs/learner.md, fifth study).
    #[arg(long)]
    pub window: Option<usize>,
    /// Smallest standard deviation of a mixture mode, in action units
    /// (1.0 = 5 cm a step; LIBERO's 1e-4 by default).
    #[arg(long, default_value_t = crate::policy::config::DEFAULT_MIN_STD)]
    pub min_std: f64,
    /// How the policy embeds its instruction: hashed words, or the shipped
    /// all-MiniLM-L6-v2 sentence embeddings (docs/policy.md).
    #[arg(long, value_enum, default_value_t = Instructions::Hashed)]
    pub instructions: Instructions,
    /// Passes over the data.
    #[arg(long, default_value_t = 50)]
    pub epochs: u32,
    /// Train for this many optimiser steps instead of `--epochs` (the last
    /// pass over the data cut short).
    #[arg(long, conflicts_with = "epochs")]
    pub steps: Option<u32>,
    /// Training windows per optimiser step.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Final learning rate of the cosine (default lr/10; `--lr-min` equal to
    /// `--lr` keeps it constant).
    #[arg(long)]
    pub lr_min: Option<f64>,
    /// Training seed: initial weights and batch order (and the
    /// episodes of `--eval-task`'s evaluations).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Keep an exponential moving average of the weights with this decay
    /// per step (e.g. 0.999) and evaluate and write it instead of the last
    /// weights (docs/learner.md).
    #[arg(long)]
    pub ema: Option<f32>,
    /// The arithmetic of training's passes (`ata run --numerics`): 1 to
    /// this build's newest, the default.
    #[arg(long, value_name = "N", value_parser = Numerics::parse_known, default_value_t = Numerics::CURRENT)]
    pub numerics: Numerics,
    /// Compute backend.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// Evaluate on this task after every epoch (and, with `--init`, before
    /// the first step) and keep the best candidate.
    #[arg(long)]
    pub eval_task: Option<String>,
    /// Rollouts of each per-epoch evaluation.
    #[arg(long, default_value_t = 20)]
    pub eval_trials: u32,
    /// Evaluate at this many evenly spaced epochs only (0: every epoch).
    #[arg(long, default_value_t = 0)]
    pub eval_points: usize,
    /// How the per-epoch evaluations act the mixture.
    #[arg(long, value_enum, default_value = "mode")]
    pub eval_sampling: Sampling,
    /// Also write the loss curve (and per-epoch evaluations) as JSON here.
    #[arg(long)]
    pub curve: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Checkpoint written by `ata-worker train`.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Task to roll out (see `ata-worker suite list`).
    #[arg(long)]
    pub task: String,
    /// The suite: on LIBERO-Object rollout k starts from LIBERO's initial
    /// state k (so at most 50), as an evaluation job of a run does.
    #[arg(long, value_enum, default_value = "lookalike")]
    pub suite: SuiteName,
    /// Rollouts (episodes) to run.
    #[arg(long, default_value_t = 50)]
    pub trials: u32,
    /// Evaluation seed: the same seed meets the same episodes (object
    /// placements) whatever the checkpoint.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Environments stepped side by side, one batched forward for all.
    #[arg(long, default_value_t = 50)]
    pub batch: u32,
    /// How actions are drawn: `mode` (the most likely mode's mean, the
    /// default), `low-noise` (LIBERO's: a mode drawn by weight, its mean) or
    /// `full`.
    #[arg(long, value_enum, default_value = "mode")]
    pub sampling: Sampling,
    /// Compute backend.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Record the first N rollouts as a Foxglove scene (`/scene`) into
    /// `--record-out`.
    #[arg(long, default_value_t = 0, requires = "record_out")]
    pub record: u32,
    /// MCAP file for `--record`.
    #[arg(long)]
    pub record_out: Option<PathBuf>,
    /// Height of the gripper's start pose, metres (the suite's default
    /// when not given): the one the policy's demos were made with.
    #[arg(long)]
    pub home_height: Option<f64>,
    /// The arithmetic of the policy's forward passes (`ata run
    /// --numerics`): 1 to this build's newest, the default. An evaluation
    /// job of `ata run` computes with its run's (numerics 1 before 6).
    #[arg(long, value_name = "N", value_parser = Numerics::parse_known, default_value_t = Numerics::CURRENT)]
    pub numerics: Numerics,
}

/// `FILE.mcap[:N]` into the path and the optional count.
pub fn parse_demos_arg(arg: &str) -> anyhow::Result<(PathBuf, Option<usize>)> {
    match arg.rsplit_once(':') {
        Some((path, n)) if !n.is_empty() && n.chars().all(|c| c.is_ascii_digit()) => {
            let n: usize = n
                .parse()
                .with_context(|| format!("while reading the count in {arg:?}"))?;
            if n == 0 {
                bail!("{arg:?}: a count of 0 demos trains on nothing");
            }
            Ok((PathBuf::from(path), Some(n)))
        }
        _ => Ok((PathBuf::from(arg), None)),
    }
}

fn write_file(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("while writing {}", path.display()))
}

pub fn run_train(args: &TrainArgs) -> anyhow::Result<()> {
    let Some(mut model_config) = ModelConfig::named(&args.size) else {
        bail!(
            "unknown model size {:?}; known sizes: small, paper",
            args.size
        );
    };
    model_config.images = args.images;
    if args.chunk == 0 {
        bail!("--chunk must be at least 1");
    }
    model_config.chunk = args.chunk;
    model_config.pad_start = args.pad_start;
    model_config.gripper_head = args.gripper_head;
    if let Some(window) = args.window {
        if window == 0 {
            bail!("--window must be at least 1");
        }
        model_config.window = window;
    }
    if !(args.min_std > 0.0 && args.min_std < 1.0) {
        bail!(
            "--min-std must be above 0 and below 1 (action units), not {}",
            args.min_std
        );
    }
    model_config.min_std = args.min_std;
    let model_config = model_config
        .with_instructions(args.instructions)
        .with_relative_objects(args.relative_objects);
    let eval_task = args.eval_task.as_deref().map(Task::from_name).transpose()?;
    let device = device::device(args.backend)?;
    let mut datasets = Vec::new();
    for arg in &args.demos {
        let (path, count) = parse_demos_arg(arg)?;
        let ds = DemoDataset::read(&path)
            .with_context(|| format!("while reading {}", path.display()))?;
        datasets.push((ds, count));
    }
    let refs: Vec<(&DemoDataset, Option<usize>)> = datasets.iter().map(|(d, c)| (d, *c)).collect();
    let set = TrainingSet::from_datasets(&refs, &model_config)?;
    let init = match &args.init {
        Some(path) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("while reading {}", path.display()))?;
            Some(
                Checkpoint::from_bytes(&bytes)
                    .with_context(|| format!("while loading {}", path.display()))?,
            )
        }
        None => None,
    };
    let train_config = TrainConfig {
        budget: match args.steps {
            Some(steps) => Budget::Steps(steps),
            None => Budget::Epochs(args.epochs),
        },
        batch_size: args.batch_size,
        lr: args.lr,
        lr_min: args.lr_min.unwrap_or_else(|| default_lr_min(args.lr)),
        seed: args.seed,
        eval_points: args.eval_points,
        ema: args.ema,
        numerics: args.numerics,
        ..TrainConfig::default()
    };
    tracing::info!(device = %device::describe(&device), demos = set.demos.len(), windows = set.windows().len(), "training");

    let suite = SuiteModel::new()?;
    let suite_config = SuiteConfig::default();
    let spec = EvalSpec {
        trials: args.eval_trials,
        seed: args.seed,
        sampling: args.eval_sampling,
        ..EvalSpec::default()
    };
    let (config_ref, device_ref, suite_ref, suite_config_ref, spec_ref) =
        (&model_config, &device, &suite, &suite_config, &spec);
    let mut eval_fn = eval_task.map(|task| {
        move |model: &crate::policy::model::BcTransformer, _epoch: usize| {
            evaluate(
                model,
                config_ref,
                device_ref,
                suite_ref,
                suite_config_ref,
                task,
                spec_ref,
            )
        }
    });
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("epoch {pos}/{len} {bar:25} loss {msg}  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let start = Instant::now();
    let outcome = train(
        &set,
        &model_config,
        &train_config,
        init.as_ref(),
        &device,
        eval_fn.as_mut().map(|f| f as &mut EpochEval<'_>),
        |p| {
            bar.set_length(p.epochs as u64);
            bar.set_position((p.epoch - 1) as u64);
            bar.set_message(format!("{:.3}", p.loss));
        },
    )?;
    bar.finish_and_clear();
    for e in &outcome.curve {
        print_epoch(e);
    }
    write_file(&args.out, &outcome.checkpoint.to_bytes())?;
    if let Some(path) = &args.curve {
        write_file(path, &serde_json::to_vec_pretty(&outcome.curve)?)?;
    }
    println!(
        "wrote {} ({} parameters{}) in {:.1} s, {:.0} samples/s",
        args.out.display(),
        outcome.checkpoint.num_params(),
        outcome
            .best_epoch
            .map(|e| format!(", best epoch {e}"))
            .unwrap_or_default(),
        start.elapsed().as_secs_f64(),
        outcome.samples_per_second
    );
    Ok(())
}

fn print_epoch(e: &EpochReport) {
    let eval = e
        .eval
        .as_ref()
        .map(|r| {
            format!(
                "  success {}/{} [{:.2}, {:.2}]",
                r.successes, r.trials, r.interval.0, r.interval.1
            )
        })
        .unwrap_or_default();
    println!(
        "epoch {:>3}  loss {:>8.4}  lr {:.2e}  {:>5.1} s{eval}",
        e.epoch, e.loss, e.lr, e.seconds
    );
}

pub fn run_eval(args: &EvalArgs) -> anyhow::Result<()> {
    let task = Task::from_name(&args.task)?;
    // The backend first: a missing one is said before any work is done.
    let device = device::device(args.backend)?;
    let bytes = std::fs::read(&args.checkpoint)
        .with_context(|| format!("while reading {}", args.checkpoint.display()))?;
    let ckpt = Checkpoint::from_bytes(&bytes)
        .with_context(|| format!("while loading {}", args.checkpoint.display()))?;
    tracing::info!(device = %device::describe(&device), numerics = %args.numerics, "evaluating");
    let model = ckpt.build(&device)?.with_numerics(args.numerics);
    let suite = SuiteModel::new()?;
    let spec = EvalSpec {
        trials: args.trials,
        seed: args.seed,
        sampling: args.sampling,
        batch: args.batch,
        record: args.record,
    };
    let suite_config = SuiteConfig::default().with_home_height(args.home_height);
    let libero = match args.suite {
        SuiteName::Lookalike => None,
        SuiteName::LiberoObject => {
            if args.record > 0 || args.home_height.is_some() {
                bail!(
                    "--record and --home-height are the look-alike's; LIBERO-Object's rollouts are not recorded for Foxglove yet"
                );
            }
            let libero = crate::sim::libero::LiberoSuite::shared()?;
            let states = libero.scene(task)?.init_states.rows();
            if args.trials as usize > states {
                bail!(
                    "{} trials on libero_object, whose task {} has {states} initial states (trial k starts from state k)",
                    args.trials,
                    args.task
                );
            }
            Some(libero)
        }
    };
    let world = match &libero {
        None => World::Lookalike {
            suite: &suite,
            config: &suite_config,
        },
        Some(l) => World::Libero(l),
    };
    let start = Instant::now();
    let (report, rollouts) = evaluate_in(&model, &ckpt.model, &device, world, task, &spec)?;
    if let Some(path) = &args.record_out {
        write_rollouts(path, &rollouts)
            .with_context(|| format!("while writing {}", path.display()))?;
    }
    let secs = start.elapsed().as_secs_f64();
    let mean_len = report.lengths.iter().map(|&l| f64::from(l)).sum::<f64>()
        / report.lengths.len().max(1) as f64;
    println!(
        "{}: success {}/{} = {:.2} (Wilson 95% [{:.2}, {:.2}]), mean episode length {:.1}, {:.1} s ({:.2} episodes/s)",
        report.task,
        report.successes,
        report.trials,
        report.success_rate,
        report.interval.0,
        report.interval.1,
        mean_len,
        secs,
        f64::from(report.trials) / secs
    );
    if let Some(path) = &args.json {
        write_file(path, &serde_json::to_vec_pretty(&report)?)?;
    }
    Ok(())
}

/// The recorded rollouts on one timeline (a second apart) on `/scene`.
fn write_rollouts(path: &Path, rollouts: &[RecordedRollout]) -> anyhow::Result<()> {
    use ata_common::foxglove::{SCENE, Time};
    use ata_common::mcap_io::{JsonWriter, WriterParams};
    let step_ns = (crate::sim::scene::CONTROL_DT * 1e9).round() as u64;
    let mut writer = JsonWriter::create(path, WriterParams::default())?;
    let mut clock = 0u64;
    for r in rollouts {
        for update in &r.scene {
            let mut update = update.clone();
            for e in &mut update.entities {
                e.timestamp = Time::from_ns(clock);
                e.metadata.push(ata_common::foxglove::KeyValuePair {
                    key: "rollout".to_owned(),
                    value: format!(
                        "trial {} ({})",
                        r.trial,
                        if r.success { "success" } else { "failure" }
                    ),
                });
            }
            writer.write(&SCENE, clock, &update)?;
            clock += step_ns;
        }
        clock += 1_000_000_000;
    }
    writer.finish()?;
    Ok(())
}
