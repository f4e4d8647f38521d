//! The `ata-worker` command line: suite inspection, demonstrations, the
//! policy's train and eval jobs, benchmarks.

pub mod policy;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::demos::{DatasetParams, episode_seed, run_expert, write_dataset};
use ata_common::dataset::DemoDataset;
use ata_common::ids::SuiteName;

use crate::sim::{Env, ExpertConfig, GraspRule, ImageObs, SuiteConfig, SuiteModel, Switches, Task};

/// The ata worker. Without a command it joins a run: it connects to the
/// coordinator (`--connect`), pulls jobs, runs them (demonstrations,
/// training, evaluation, affinity look-aheads) and returns their results. The commands run the
/// same work by hand on local files.
#[derive(Debug, Parser)]
#[command(name = "ata-worker", version)]
pub struct Args {
    /// Threads for the CPU backend's pool (default: all cores).
    #[arg(long, global = true)]
    pub threads: Option<usize>,
    /// The GPU the wgpu backend opens: `default` (wgpu's choice), `N` (the
    /// N-th discrete GPU, from 0: one worker per GPU) or part of an
    /// adapter's name (`H100`, `llvmpipe`).
    #[arg(long, global = true, default_value = "default", value_name = "N|NAME")]
    pub device: String,
    #[command(flatten)]
    pub serve: crate::serve::ServeArgs,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect the task suite.
    Suite {
        #[command(subcommand)]
        command: SuiteCommand,
    },
    /// Write N successful expert demonstrations of one task to an MCAP file.
    Demos(DemosArgs),
    /// Train the BC-Transformer on demonstration files (from scratch or
    /// from a checkpoint); write a checkpoint.
    Train(policy::TrainArgs),
    /// Roll a checkpoint out in the suite and report its success rate.
    Eval(policy::EvalArgs),
    /// Read a demonstration dataset back, check its structure, and print a
    /// summary.
    Inspect {
        /// Dataset MCAP file written by `ata-worker demos`.
        file: PathBuf,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
}

#[derive(Debug, Subcommand)]
pub enum SuiteCommand {
    /// Print every task and its instruction.
    List,
    /// Run the scripted expert on seeded episodes and print its success rate
    /// and mean demonstration length per task.
    Check(CheckArgs),
}

#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// The suite.
    #[arg(long, value_enum, default_value = "lookalike")]
    pub suite: SuiteName,
    /// Episodes per task. On LIBERO, episode k starts from the task's
    /// initial state k, so at most 50.
    #[arg(long, default_value_t = 100)]
    pub episodes: u64,
    /// Only this task (default: all ten). On LIBERO, its task name or its
    /// object (`milk`).
    #[arg(long)]
    pub task: Option<String>,
    /// Seed of the episode sequence (the same as a dataset's seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// On LIBERO: start from placements drawn from each object's region
    /// (seeded by `--seed`), as demonstrations do, instead of LIBERO's
    /// initial states.
    #[arg(long)]
    pub drawn: bool,
    /// Fail (exit non-zero) if any task's success rate is below this.
    #[arg(long, default_value_t = 0.0)]
    pub min_success: f64,
    /// Height of the gripper's start pose, metres (default: the suite's).
    #[arg(long)]
    pub home_height: Option<f64>,
}

#[derive(Debug, clap::Args)]
pub struct DemosArgs {
    /// The suite: on LIBERO-Object the Panda expert from placements drawn
    /// from each object's region (the seed draws them).
    #[arg(long, value_enum, default_value = "lookalike")]
    pub suite: SuiteName,
    /// Task name (see `ata-worker suite list`).
    #[arg(long)]
    pub task: String,
    /// Number of successful demonstrations to keep.
    #[arg(long, default_value_t = 50)]
    pub count: u32,
    /// Dataset seed: (task, count, seed) fixes every byte of the file.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output MCAP file.
    #[arg(long)]
    pub out: PathBuf,
    /// Also record the first N demonstrations as a `foxglove.SceneUpdate`
    /// scene on `/scene`, to watch in Foxglove.
    #[arg(long, default_value_t = 0)]
    pub scene: u32,
    /// Image observations: `rgb` adds 128x128 agentview and eye-in-hand
    /// images (PNG on `/camera/...`), rendered offscreen through EGL.
    #[arg(long, value_enum, default_value = "off")]
    pub images: ImageObs,
    /// When the expert lifts after closing: `wait` (after a fixed 0.4 s,
    /// the suite's expert) or `settle` (as soon as the fingers stop on the
    /// object; measured in docs/learner.md, no better for cloning).
    #[arg(long, value_enum, default_value = "wait")]
    pub grasp: GraspRule,
    /// Height the expert carries objects at, metres (default: 0.25, just
    /// below the gripper's start pose; docs/learner.md).
    #[arg(long)]
    pub carry_height: Option<f64>,
    /// How close the expert comes to the point above the object before it
    /// descends, metres (default 0.01, the suite's: it slows to a near stop
    /// there; 0.03 passes through at speed; docs/learner.md).
    #[arg(long)]
    pub approach_tolerance: Option<f64>,
    /// Where the expert changes phase: `at-rest` (once the gripper has all
    /// but stopped at each waypoint, the suite's) or `in-motion` (while it
    /// still moves towards it, so no lingering state is labelled with the
    /// phase that ends; docs/learner.md).
    #[arg(long, value_enum, default_value = "at-rest")]
    pub switches: Switches,
    /// Perturb what the expert executes in free motion by a slowly varying
    /// offset of this standard deviation (action units, 1.0 = 5 cm a step),
    /// recording the action it chose: states off its path, labelled with
    /// the way back (DART). Default 0 (none); docs/learner.md.
    #[arg(long, default_value_t = 0.0)]
    pub perturb: f64,
    /// Height of the gripper's start pose, metres (the suite's default
    /// when not given); evaluate its policies with the same height.
    #[arg(long)]
    pub home_height: Option<f64>,
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Physics steps per second of the environment against a raw MuJoCo
    /// loop on the same compiled model, and demonstrations per second.
    Sim(crate::bench::SimBenchArgs),
    /// Training samples per second: burn against the same model in PyTorch
    /// (bench/torch_bc.py), same batch, sizes and threads.
    Train(crate::bench::TrainBenchArgs),
    /// Closed-loop evaluation: batched environments against one at a time.
    Eval(crate::bench::EvalBenchArgs),
    /// One layer's attention, forward and backward: the model's
    /// decomposition against the candidate fused kernel.
    Attention(crate::bench::AttentionBenchArgs),
    /// The matrix products of one training step, each on flex against
    /// PyTorch (bench/torch_matmul.py) on the same shapes and layouts.
    Matmul(crate::bench_matmul::MatmulBenchArgs),
}

/// Installs the `RUST_LOG`-filtered tracing subscriber on stderr.
pub fn init_tracing() {
    ata_common::logging::init("info,zenoh=warn");
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        pool = pool.num_threads(n);
    }
    let pool = pool.build().context("while building the thread pool")?;
    crate::policy::device::choose(&args.device);
    if args.command.is_some() && args.serve.is_given() {
        bail!(
            "--connect, --listen, --zenoh-config, --backend, --slots, --run, --id and --cache before a command only apply when joining a run (no command); a command takes its own options after its name"
        );
    }
    match args.command {
        // Each job runs on a pool thread (see below).
        None => crate::serve::serve(&args.serve, std::sync::Arc::new(pool)),
        // The whole command runs on a pool thread: burn's parallel kernels
        // then start where they are instead of handing every operation to
        // another thread and waiting (a context switch per op with one
        // thread).
        Some(command) => pool.install(|| run_command(command)),
    }
}

fn run_command(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Train(args) => policy::run_train(&args),
        Command::Eval(args) => policy::run_eval(&args),
        Command::Suite {
            command: SuiteCommand::List,
        } => {
            for task in Task::all() {
                println!("{:<18} {}", task.object().name, task.instruction());
            }
            Ok(())
        }
        Command::Suite {
            command: SuiteCommand::Check(args),
        } => check(&args),
        Command::Demos(args) => demos(&args),
        Command::Inspect { file } => inspect(&file),
        Command::Bench {
            command: BenchCommand::Sim(args),
        } => crate::bench::sim(&args),
        Command::Bench {
            command: BenchCommand::Train(args),
        } => crate::bench::train(&args),
        Command::Bench {
            command: BenchCommand::Eval(args),
        } => crate::bench::eval(&args),
        Command::Bench {
            command: BenchCommand::Attention(args),
        } => crate::bench::attention(&args),
        Command::Bench {
            command: BenchCommand::Matmul(args),
        } => crate::bench_matmul::matmul(&args),
    }
}

fn tasks(name: Option<&str>) -> anyhow::Result<Vec<Task>> {
    Ok(match name {
        Some(name) => vec![Task::from_name(name)?],
        None => Task::all().collect(),
    })
}

fn check(args: &CheckArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let rows = match args.suite {
        SuiteName::Lookalike => check_lookalike(args)?,
        SuiteName::LiberoObject => check_libero(args, ata_libero::Suite::LiberoObject)?,
    };
    let w = rows.iter().map(|r| r.task.len()).max().unwrap_or(0).max(18);
    println!(
        "{:<w$} {:>8} {:>10} {:>8}",
        "task", "success", "mean len", "retries"
    );
    let mut worst = 1.0f64;
    for row in &rows {
        let rate = row.successes as f64 / args.episodes as f64;
        worst = worst.min(rate);
        let mean = if row.successes > 0 {
            row.steps as f64 / row.successes as f64
        } else {
            0.0
        };
        let retries = row.retries.map_or("-".to_string(), |r| r.to_string());
        println!("{:<w$} {rate:>8.2} {mean:>10.1} {retries:>8}", row.task);
    }
    println!(
        "{} episodes in {:.1} s",
        rows.len() as u64 * args.episodes,
        start.elapsed().as_secs_f64()
    );
    if worst < args.min_success {
        bail!(
            "a task's expert success rate {worst:.2} is below --min-success {}",
            args.min_success
        );
    }
    Ok(())
}

/// One task's line of `suite check`.
struct CheckRow {
    task: String,
    successes: u64,
    /// Actions of the successful episodes.
    steps: u64,
    /// Grasps the look-alike's expert tried again.
    retries: Option<u64>,
}

fn progress(episodes: u64) -> ProgressBar {
    ProgressBar::new(episodes).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {msg}  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    )
}

/// The scripted Panda expert from LIBERO's initial states 0..episodes of
/// each task, within the suite's evaluation horizon.
fn check_libero(args: &CheckArgs, suite: ata_libero::Suite) -> anyhow::Result<Vec<CheckRow>> {
    use ata_common::seed::{derive_index, derive_seed};
    use ata_libero::env::{Env as LiberoEnv, TaskScene};
    use ata_libero::expert::{Expert as LiberoExpert, ExpertConfig as LiberoExpertConfig};
    if args.home_height.is_some() {
        bail!("--home-height is the look-alike's; LIBERO's initial states place the arm");
    }
    let root = ata_libero::LiberoRoot::located();
    root.check()?;
    let all = root.tasks(suite)?;
    let names: Vec<String> = match args.task.as_deref() {
        None => all,
        Some(name) => {
            let full = format!("pick_up_the_{name}_and_place_it_in_the_basket");
            match all.iter().find(|t| *t == name || **t == full) {
                Some(t) => vec![t.clone()],
                None => bail!(
                    "{} has no task {name:?}; its tasks: {}",
                    suite.dir(),
                    all.join(", ")
                ),
            }
        }
    };
    let bar = progress(names.len() as u64 * args.episodes);
    let mut rows = Vec::new();
    for name in names {
        bar.set_message(name.clone());
        let scene = std::sync::Arc::new(
            TaskScene::load(&root, suite, &name)
                .with_context(|| format!("while loading {name}"))?,
        );
        let states = scene.init_states.rows() as u64;
        if !args.drawn && args.episodes > states {
            bail!(
                "{name} has {states} initial states, and --episodes {} asks for more; episodes from sampled states are not built yet",
                args.episodes
            );
        }
        let mut env = LiberoEnv::new(scene)?;
        let (mut successes, mut steps) = (0, 0);
        for k in 0..args.episodes {
            if args.drawn {
                let seed = derive_index(derive_seed(args.seed, &["drawn", &name]), k);
                let mut rng = ata_common::rng::Rng::new(seed);
                env.reset_sampled(|| rng.unit())?;
            } else {
                env.reset(k as usize)?;
            }
            let mut expert = LiberoExpert::new(&env, LiberoExpertConfig::default())?;
            for _ in 0..suite.horizon() {
                if env.step(&expert.act(&env))?.success {
                    successes += 1;
                    steps += u64::from(env.steps());
                    break;
                }
            }
            bar.inc(1);
        }
        rows.push(CheckRow {
            task: name,
            successes,
            steps,
            retries: None,
        });
    }
    bar.finish_and_clear();
    Ok(rows)
}

fn check_lookalike(args: &CheckArgs) -> anyhow::Result<Vec<CheckRow>> {
    if args.drawn {
        bail!("--drawn is LIBERO's; the look-alike's episodes are all drawn from --seed");
    }
    let tasks = tasks(args.task.as_deref())?;
    let suite = SuiteModel::new().context("while building the suite")?;
    let config = SuiteConfig::default().with_home_height(args.home_height);
    let mut env = Env::new(suite, config)?;
    let expert = ExpertConfig::default();
    let bar = progress(tasks.len() as u64 * args.episodes);
    let mut rows = Vec::new();
    for task in &tasks {
        bar.set_message(task.object().name);
        let (mut successes, mut steps, mut retries) = (0u64, 0u64, 0u64);
        for attempt in 0..args.episodes {
            let seed = episode_seed(*task, args.seed, attempt);
            let ep = run_expert(&mut env, *task, seed, &expert, |_| {})?;
            if ep.success {
                successes += 1;
                steps += ep.actions.len() as u64;
            }
            retries += u64::from(ep.retries);
            bar.inc(1);
        }
        rows.push(CheckRow {
            task: task.object().name.to_string(),
            successes,
            steps,
            retries: Some(retries),
        });
    }
    bar.finish_and_clear();
    Ok(rows)
}

fn demos(args: &DemosArgs) -> anyhow::Result<()> {
    let task = Task::from_name(&args.task)?;
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    if !(args.perturb >= 0.0 && args.perturb <= 1.0) {
        bail!(
            "--perturb must be between 0 and 1 (action units), not {}",
            args.perturb
        );
    }
    let mut lookalike = None;
    let mut libero = None;
    let demonstrator = match args.suite {
        SuiteName::Lookalike => {
            let suite = SuiteModel::new().context("while building the suite")?;
            let config = SuiteConfig {
                images: args.images,
                ..SuiteConfig::default()
            }
            .with_home_height(args.home_height);
            crate::demos::Demonstrator::Lookalike(lookalike.insert(Env::new(suite, config)?))
        }
        SuiteName::LiberoObject => {
            let lookalike_only = args.scene > 0
                || args.grasp != GraspRule::default()
                || args.carry_height.is_some()
                || args.approach_tolerance.is_some()
                || args.switches != Switches::default()
                || args.perturb != 0.0
                || args.home_height.is_some();
            if lookalike_only {
                bail!(
                    "--scene, --grasp, --carry-height, --approach-tolerance, --switches, --perturb and --home-height are the look-alike's; LIBERO-Object's demonstrations take none of them yet"
                );
            }
            let suite = crate::sim::libero::LiberoSuite::shared()?;
            crate::demos::Demonstrator::Libero(libero.insert(
                crate::sim::libero::LiberoWorld::with_images(suite, args.images),
            ))
        }
    };
    let params = DatasetParams {
        task,
        count: args.count,
        seed: args.seed,
        expert: ExpertConfig {
            grasp: args.grasp,
            carry_height: args
                .carry_height
                .unwrap_or(ExpertConfig::default().carry_height),
            approach_tolerance: args
                .approach_tolerance
                .unwrap_or(ExpertConfig::default().approach_tolerance),
            switches: args.switches,
            perturb: args.perturb,
            ..ExpertConfig::default()
        },
        scene_episodes: args.scene,
        max_failures_in_a_row: 50,
    };
    let bar = ProgressBar::new(u64::from(args.count)).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} demos of {msg}  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(task.object().name);
    let start = Instant::now();
    let stats = write_dataset(demonstrator, &params, &args.out, |kept| {
        bar.set_position(u64::from(kept))
    })
    .with_context(|| format!("while writing {}", args.out.display()))?;
    bar.finish_and_clear();
    println!(
        "wrote {} demos of {} ({} steps, {} attempts) to {} in {:.1} s",
        stats.kept,
        task.object().name,
        stats.steps,
        stats.attempts,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn inspect(file: &std::path::Path) -> anyhow::Result<()> {
    let ds =
        DemoDataset::read(file).with_context(|| format!("while reading {}", file.display()))?;
    let m = &ds.manifest;
    let lengths: Vec<usize> = ds.demos.iter().map(|d| d.actions.len()).collect();
    let steps: usize = lengths.iter().sum();
    let successes = ds.demos.iter().filter(|d| d.summary.success).count();
    println!("file         {}", file.display());
    // LIBERO's manifests name their suite; the look-alike's hold its config.
    let suite = m
        .suite
        .get("suite")
        .and_then(|s| s.as_str())
        .unwrap_or("lookalike");
    println!("suite        {suite}");
    println!("task         {}", m.task);
    println!("instruction  {}", m.instruction);
    println!("seed         {}", m.seed);
    println!("demos        {} ({} successful)", ds.demos.len(), successes);
    println!(
        "steps        {steps} (length min {}, mean {:.1}, max {})",
        lengths.iter().min().unwrap_or(&0),
        steps as f64 / lengths.len().max(1) as f64,
        lengths.iter().max().unwrap_or(&0)
    );
    println!("object slots {}", m.object_slots.join(", "));
    if successes != ds.demos.len() {
        bail!(
            "{}: {} demos are not successful",
            file.display(),
            ds.demos.len() - successes
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_flag_and_command_has_help_text() {
        use clap::CommandFactory;
        let missing = ata_common::cli::undocumented(&Args::command());
        assert!(missing.is_empty(), "no help text: {missing:?}");
    }

    #[test]
    fn serve_options_and_commands_parse_apart() {
        let a = Args::try_parse_from([
            "ata-worker",
            "--threads",
            "1",
            "--connect",
            "tcp/10.0.0.1:7447",
            "--slots",
            "2",
        ])
        .unwrap();
        assert!(a.command.is_none());
        assert_eq!(a.serve.bus.connect, vec!["tcp/10.0.0.1:7447".to_owned()]);
        assert!(a.serve.is_given());
        let a = Args::try_parse_from([
            "ata-worker",
            "--threads",
            "1",
            "eval",
            "--checkpoint",
            "c",
            "--task",
            "milk",
            "--backend",
            "wgpu",
        ])
        .unwrap();
        assert!(matches!(a.command, Some(Command::Eval(_))));
        assert!(!a.serve.is_given());
        assert!(Args::try_parse_from(["ata-worker", "--slots", "0"]).is_err());
    }
}
