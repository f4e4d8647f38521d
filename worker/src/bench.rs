//! `ata-worker bench sim`: what the environment costs on top of MuJoCo.
//!
//! The same expert episodes are stepped twice on the same compiled model:
//! through [`Env::step`] (action mapping, 25 physics steps, observation,
//! success check) and by a bare loop that writes the recorded low-level
//! commands and calls `mj_step` through the C API. The ratio of their
//! physics steps per second is the environment's efficiency.
#![allow(unsafe_code)]

use std::time::Instant;

use anyhow::Context;
use ata_common::protocol::jobs::Numerics;

use crate::demos::{episode_seed, run_expert};
use crate::sim::env::{Command, SUBSTEPS};
use crate::sim::{Env, ExpertConfig, SuiteConfig, SuiteModel, Task};

#[derive(Debug, clap::Args)]
pub struct SimBenchArgs {
    /// The suite.
    #[arg(long, value_enum, default_value = "lookalike")]
    pub suite: ata_common::ids::SuiteName,
    /// Expert episodes to generate and replay (spread over the ten tasks;
    /// on LIBERO, from each task's initial states in order).
    #[arg(long, default_value_t = 20)]
    pub episodes: u64,
    /// Alternating measurement rounds of env and raw loop; the best of each
    /// is reported.
    #[arg(long, default_value_t = 3)]
    pub rounds: u32,
}

struct Recorded {
    task: Task,
    seed: u64,
    actions: Vec<[f64; 7]>,
    commands: Vec<Command>,
}

pub fn sim(args: &SimBenchArgs) -> anyhow::Result<()> {
    if args.suite == ata_common::ids::SuiteName::LiberoObject {
        return sim_libero(args, ata_libero::Suite::LiberoObject);
    }
    let suite = SuiteModel::new().context("while building the suite")?;
    let mut env = Env::new(suite.clone(), SuiteConfig::default())?;
    let expert = ExpertConfig::default();
    let tasks: Vec<Task> = Task::all().collect();

    // 1. Demonstration generation: expert, env and recording together.
    let start = Instant::now();
    let mut episodes = Vec::new();
    let mut successes = 0;
    for i in 0..args.episodes {
        let task = tasks[i as usize % tasks.len()];
        let seed = episode_seed(task, 0, i);
        let ep = run_expert(&mut env, task, seed, &expert, |_| {})?;
        successes += usize::from(ep.success);
        episodes.push(Recorded {
            task,
            seed,
            actions: ep.actions.iter().map(|a| a.map(f64::from)).collect(),
            commands: Vec::new(),
        });
    }
    let gen_s = start.elapsed().as_secs_f64();

    // The commands each action becomes, for the raw loop to replay.
    for ep in &mut episodes {
        env.reset(ep.task, ep.seed)?;
        for a in &ep.actions {
            let c = env.command(a)?;
            env.apply(&c);
            ep.commands.push(c);
        }
    }
    let control_steps: usize = episodes.iter().map(|e| e.actions.len()).sum();
    let physics_steps = (control_steps * SUBSTEPS) as f64;

    let (best_env, best_raw) = best_of_rounds(args.rounds, &episodes, |ep, side| {
        env.reset(ep.task, ep.seed)?;
        let t = Instant::now();
        match side {
            Side::Env => {
                for a in &ep.actions {
                    std::hint::black_box(env.step(a)?);
                }
            }
            Side::Raw => raw_replay(&mut env, &ep.commands),
        }
        Ok(t.elapsed().as_secs_f64())
    })?;
    println!(
        "episodes: {} ({} successful), {control_steps} control steps, {physics_steps} physics steps",
        episodes.len(),
        successes
    );
    print_rates(physics_steps, best_env, best_raw);
    println!(
        "demonstrations (expert + env + records): {:.2} episodes/s, {:.0} control steps/s",
        episodes.len() as f64 / gen_s,
        control_steps as f64 / gen_s
    );
    Ok(())
}

/// One LIBERO expert episode and the controls of each of its physics steps.
struct RecordedLibero {
    task: usize,
    state: usize,
    actions: Vec<[f64; 7]>,
    controls: Vec<ata_libero::osc::Command>,
}

/// [`sim`] on a LIBERO suite: the environment's steps (OSC_POSE and the
/// gripper on every physics step, the goal check after each action)
/// against a bare loop writing the same motor torques and finger targets
/// and calling `mj_step`.
fn sim_libero(args: &SimBenchArgs, suite: ata_libero::Suite) -> anyhow::Result<()> {
    use ata_libero::env::{Env as LiberoEnv, TaskScene};
    use ata_libero::expert::{Expert as LiberoExpert, ExpertConfig as LiberoExpertConfig};
    let root = ata_libero::LiberoRoot::located();
    root.check()?;
    let mut envs = Vec::new();
    for name in root.tasks(suite)? {
        let scene = TaskScene::load(&root, suite, &name)
            .with_context(|| format!("while loading {name}"))?;
        envs.push(LiberoEnv::new(std::sync::Arc::new(scene))?);
    }
    let start = Instant::now();
    let mut episodes = Vec::new();
    let mut successes = 0;
    for i in 0..args.episodes as usize {
        let (task, state) = (i % envs.len(), i / envs.len());
        let env = &mut envs[task];
        env.reset(state)?;
        let mut expert = LiberoExpert::new(env, LiberoExpertConfig::default())?;
        let mut ep = RecordedLibero {
            task,
            state,
            actions: Vec::new(),
            controls: Vec::new(),
        };
        for _ in 0..suite.horizon() {
            let action = expert.act(env);
            ep.actions.push(action);
            let outcome = env.step_with(&action, |c| ep.controls.push(*c))?;
            if outcome.success {
                successes += 1;
                break;
            }
        }
        episodes.push(ep);
    }
    let gen_s = start.elapsed().as_secs_f64();
    let control_steps: usize = episodes.iter().map(|e| e.actions.len()).sum();
    let physics_steps: usize = episodes.iter().map(|e| e.controls.len()).sum();

    let (best_env, best_raw) = best_of_rounds(args.rounds, &episodes, |ep, side| {
        let env = &mut envs[ep.task];
        env.reset(ep.state)?;
        let model = env.task().model.clone();
        let t = Instant::now();
        match side {
            Side::Env => {
                for a in &ep.actions {
                    std::hint::black_box(env.step(a)?);
                }
            }
            Side::Raw => {
                let data = env.data_mut();
                for c in &ep.controls {
                    data.ctrl_mut()[..7].copy_from_slice(&c.arm_torques);
                    data.ctrl_mut()[7..9].copy_from_slice(&c.finger_targets);
                    // SAFETY: `model` is the model `data` was made from,
                    // both alive for the call; mj_step reads the model and
                    // writes only `data`.
                    unsafe { mujoco_rs::mujoco_c::mj_step(model.ffi(), data.ffi_mut()) };
                }
            }
        }
        Ok(t.elapsed().as_secs_f64())
    })?;
    println!(
        "episodes: {} ({successes} successful), {control_steps} control steps, {physics_steps} physics steps",
        episodes.len()
    );
    print_rates(physics_steps as f64, best_env, best_raw);
    println!(
        "controller and goal check:  {:>12.1} us per physics step",
        (best_env - best_raw) / physics_steps as f64 * 1e6
    );
    println!(
        "demonstrations (expert + env): {:.2} episodes/s, {:.0} control steps/s",
        episodes.len() as f64 / gen_s,
        control_steps as f64 / gen_s
    );
    Ok(())
}

/// Which loop a timed pass runs: the environment's step, or the bare
/// `mj_step` loop replaying the same controls.
#[derive(Debug, Clone, Copy)]
enum Side {
    Env,
    Raw,
}

/// The best total over `rounds` of each side's pass over every episode:
/// `pass` resets the episode, runs one side and returns the seconds it
/// timed. Both sides alternate within a round, so drift hits both.
fn best_of_rounds<E>(
    rounds: u32,
    episodes: &[E],
    mut pass: impl FnMut(&E, Side) -> anyhow::Result<f64>,
) -> anyhow::Result<(f64, f64)> {
    let (mut best_env, mut best_raw) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..rounds {
        for (side, best) in [(Side::Env, &mut best_env), (Side::Raw, &mut best_raw)] {
            let mut total = 0.0;
            for ep in episodes {
                total += pass(ep, side)?;
            }
            *best = best.min(total);
        }
    }
    Ok((best_env, best_raw))
}

/// The three lines both suites print: each loop's rate and their ratio.
fn print_rates(physics_steps: f64, best_env: f64, best_raw: f64) {
    let env_rate = physics_steps / best_env;
    let raw_rate = physics_steps / best_raw;
    println!("raw MuJoCo loop (mj_step):  {raw_rate:>12.0} physics steps/s");
    println!("Env::step:                  {env_rate:>12.0} physics steps/s");
    println!("ratio env/raw:              {:>12.3}", env_rate / raw_rate);
}

/// The bare loop: write mocap and controls, call `mj_step` 25 times.
fn raw_replay(env: &mut Env, commands: &[Command]) {
    // The model the episode's data was made from: its task's variant.
    let model = env.suite().task_model(env.task()).clone();
    let gripper_mocap = env.gripper_mocap();
    let data = env.data_mut();
    for c in commands {
        data.mocap_pos_mut()[gripper_mocap] = c.mocap_pos;
        data.mocap_quat_mut()[gripper_mocap] = c.mocap_quat;
        data.ctrl_mut().fill(c.finger_ctrl);
        for _ in 0..SUBSTEPS {
            // SAFETY: `model` is the model `data` was made from, both alive
            // for the call; mj_step reads the model and writes only `data`.
            unsafe { mujoco_rs::mujoco_c::mj_step(model.ffi(), data.ffi_mut()) };
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct TrainBenchArgs {
    /// Model size: small or paper.
    #[arg(long, default_value = "small")]
    pub size: String,
    /// Training windows per optimiser step.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Timed training steps (after 10 warm-up steps) on each side.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Python with PyTorch installed (the reference side).
    #[arg(long, default_value = "python3")]
    pub python: std::path::PathBuf,
    /// Backend of the burn side: `cpu` (flex) or `wgpu` (a worker built
    /// with `--features wgpu`).
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: crate::policy::Backend,
    /// Device of the PyTorch side: `cpu` or `cuda` (beside `--backend wgpu`
    /// on a GPU machine: bench/gpu.sh).
    #[arg(long, default_value = "cpu")]
    pub torch_device: String,
}

/// Training samples per second of the burn model and of the same
/// architecture in PyTorch (`bench/torch_bc.py`), same batch and sizes,
/// same thread count, in one run.
pub fn train(args: &TrainBenchArgs) -> anyhow::Result<()> {
    use crate::policy::ModelConfig;
    use crate::policy::adamw::FusedAdamW;
    use crate::policy::features::{ACTION_DIM, PROPRIO_DIM};
    use crate::policy::model::PolicyInput;
    use crate::policy::training::{init_model, train_step};
    use burn::optim::AdamWConfig;
    use burn::prelude::*;

    let Some(cfg) = ModelConfig::named(&args.size) else {
        anyhow::bail!(
            "unknown model size {:?}; known sizes: small, paper",
            args.size
        );
    };
    let threads = rayon::current_num_threads();
    let plain = crate::policy::device::device(args.backend)?;
    let device = plain.clone().autodiff();
    let mut optim = FusedAdamW::init(&AdamWConfig::new().with_weight_decay(1e-4));
    let (b, t) = (args.batch_size, cfg.window);
    let mut rng = ata_common::rng::Rng::new(0);
    let mut random = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal() as f32).collect() };
    let ins = random(b * t * cfg.instruction_dim);
    let pro = random(b * t * PROPRIO_DIM);
    let obj = random(b * t * cfg.object_dim);
    let act: Vec<f32> = random(b * t * ACTION_DIM)
        .into_iter()
        .map(|x| x.tanh())
        .collect();
    let train_config = crate::policy::TrainConfig::default();
    let mut step = |model: BcModel| -> anyhow::Result<BcModel> {
        let input = PolicyInput {
            instruction: Tensor::from_data(
                TensorData::new(ins.clone(), [b, t, cfg.instruction_dim]),
                &device,
            ),
            proprio: Tensor::from_data(TensorData::new(pro.clone(), [b, t, PROPRIO_DIM]), &device),
            objects: Tensor::from_data(
                TensorData::new(obj.clone(), [b, t, cfg.object_dim]),
                &device,
            ),
            images: Vec::new(),
        };
        let actions = Tensor::from_data(TensorData::new(act.clone(), [b, t, ACTION_DIM]), &device);
        // The trainer's own step: forward, NLL, backward, clipping, AdamW.
        // The step reads its loss back, as the trainer does: on a GPU the
        // clock then stops when the work is done, not when it is queued.
        let (model, _loss) = train_step(
            model,
            &mut optim,
            input,
            actions,
            train_config.lr,
            train_config.grad_clip_norm,
        )?;
        Ok(model)
    };
    // Every numerics this build trains with, numerics 1 first: the
    // reference of the newer ones' speed.
    let mut rates = Vec::new();
    let mut model = init_model(&cfg, 0, &device);
    let trained = (Numerics::FIRST.0..=Numerics::CURRENT.0)
        .map(Numerics)
        .filter(Numerics::changes_training);
    for numerics in trained {
        model = model.with_numerics(numerics);
        for _ in 0..10 {
            model = step(model)?;
        }
        let start = Instant::now();
        for _ in 0..args.steps {
            model = step(model)?;
        }
        rates.push((
            numerics,
            (args.steps * b) as f64 / start.elapsed().as_secs_f64(),
        ));
    }
    let burn_rate = rates[rates.len() - 1].1;

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/torch_bc.py");
    let out = std::process::Command::new(&args.python)
        .arg(script)
        .arg("--config")
        .arg(serde_json::to_string(&cfg)?)
        .args([
            "--batch",
            &b.to_string(),
            "--steps",
            &args.steps.to_string(),
            "--threads",
            &threads.to_string(),
            "--device",
            &args.torch_device,
        ])
        .env("OMP_WAIT_POLICY", "PASSIVE")
        .output()
        .with_context(|| format!("while running {} {script}", args.python.display()))?;
    if !out.status.success() {
        anyhow::bail!(
            "the PyTorch side failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let reply: serde_json::Value = serde_json::from_slice(&out.stdout).with_context(|| {
        format!(
            "while reading the PyTorch side's output {:?}",
            String::from_utf8_lossy(&out.stdout)
        )
    })?;
    let torch_rate = reply["samples_per_second"].as_f64().unwrap_or(f64::NAN);
    println!(
        "model {} ({} parameters), batch {b}, window {t}, {} timed steps, {threads} thread(s)",
        args.size,
        crate::policy::Checkpoint::from_model(&model, &cfg)?.num_params(),
        args.steps
    );
    for (numerics, rate) in &rates {
        println!(
            "burn {:<12} {rate:>10.0} samples/s  ({}, numerics {numerics})",
            args.backend.to_string(),
            crate::policy::device::describe(&plain)
        );
    }
    for (numerics, rate) in &rates[1..] {
        println!(
            "ratio numerics {numerics}/{}: {:>6.3}",
            Numerics::FIRST,
            rate / rates[0].1
        );
    }
    println!(
        "PyTorch {:<9} {torch_rate:>10.0} samples/s  ({})",
        reply["torch"].as_str().unwrap_or("?"),
        reply["device"].as_str().unwrap_or("cpu")
    );
    println!("ratio burn/torch: {:>10.3}", burn_rate / torch_rate);
    Ok(())
}

type BcModel = crate::policy::model::BcTransformer;

#[derive(Debug, clap::Args)]
pub struct EvalBenchArgs {
    /// Checkpoint to roll out (default: an untrained small model, whose
    /// episodes all run to the horizon).
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// Task to roll out.
    #[arg(long, default_value = "milk")]
    pub task: String,
    /// Episodes on each side.
    #[arg(long, default_value_t = 20)]
    pub trials: u32,
    /// Episode horizon in control steps.
    #[arg(long, default_value_t = 100)]
    pub horizon: u32,
    /// Rounds, each measuring every side once; medians are reported.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
    pub rounds: u32,
    /// The arithmetic of the policy's forward passes: this build's newest
    /// by default (what an evaluation job of a new run computes).
    #[arg(long, value_name = "N", value_parser = Numerics::parse_known, default_value_t = Numerics::CURRENT)]
    pub numerics: Numerics,
}

/// The same episodes evaluated with all environments batched into one
/// forward per step, on one thread and on the pool's (their physics
/// stepped concurrently), and one environment at a time; then, as the
/// reference, as many whole evaluations at once as the pool has threads.
pub fn eval(args: &EvalBenchArgs) -> anyhow::Result<()> {
    use crate::policy::rollout::{EvalSpec, evaluate};
    use crate::policy::{Checkpoint, ModelConfig};

    let task = Task::from_name(&args.task)?;
    let device = burn::prelude::Device::flex();
    let (model, cfg) = match &args.checkpoint {
        Some(path) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("while reading {}", path.display()))?;
            let ckpt = Checkpoint::from_bytes(&bytes)?;
            (ckpt.build(&device)?, ckpt.model)
        }
        None => {
            let cfg = ModelConfig::small();
            (crate::policy::training::init_model(&cfg, 0, &device), cfg)
        }
    };
    let model = model.with_numerics(args.numerics);
    let suite = SuiteModel::new()?;
    let suite_config = SuiteConfig {
        horizon: args.horizon,
        ..SuiteConfig::default()
    };
    let threads = rayon::current_num_threads();
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let evaluate_on = |batch: u32, pool: Option<&rayon::ThreadPool>| {
        let spec = EvalSpec {
            trials: args.trials,
            batch,
            ..EvalSpec::default()
        };
        let run = || evaluate(&model, &cfg, &device, &suite, &suite_config, task, &spec);
        let (start, cpu) = (Instant::now(), ata_common::usage::process_cpu());
        let report = match pool {
            Some(pool) => pool.install(run),
            None => run(),
        }?;
        let secs = start.elapsed().as_secs_f64();
        anyhow::Ok((report, f64::from(args.trials) / secs, busy(cpu, secs)))
    };
    // Each round measures every side once, one after another, so that each
    // ratio compares runs seconds apart: this machine's speed drifts by a
    // third over minutes. The medians over rounds are the result.
    let mut ratios: Vec<[f64; 3]> = Vec::new();
    let mut first: Option<crate::policy::rollout::EvalReport> = None;
    for round in 1..=args.rounds {
        // Batched on one thread, batched on the pool's threads, and one
        // environment at a time on the pool's threads.
        let (one, one_rate, _) = evaluate_on(args.trials, Some(&one_thread))?;
        let (pooled, pooled_rate, pooled_busy) = evaluate_on(args.trials, None)?;
        let (_, single_rate, _) = evaluate_on(1, None)?;
        if one != pooled {
            anyhow::bail!(
                "round {round}: the rollouts on {threads} threads differ from those on one"
            );
        }
        let steps: u32 = one.lengths.iter().sum();
        if let Some(f) = &first {
            anyhow::ensure!(*f == one, "round {round} rolled out otherwise than round 1");
        }
        // The reference: `threads` whole evaluations at once, each on its
        // own thread with nothing shared. What the machine gives this work
        // on that many threads with no synchronisation at all (two vCPUs
        // may share a core's caches or memory bandwidth): the ceiling the
        // batched ratio is read against.
        let (start, cpu) = (Instant::now(), ata_common::usage::process_cpu());
        let independent: Vec<anyhow::Result<u32>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads)
                .map(|_| {
                    let (model, cfg, device) = (model.clone(), cfg.clone(), device.clone());
                    let (suite, suite_config) = (&suite, &suite_config);
                    scope.spawn(move || -> anyhow::Result<u32> {
                        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
                        let spec = EvalSpec {
                            trials: args.trials,
                            batch: args.trials,
                            ..EvalSpec::default()
                        };
                        let report = pool.install(|| {
                            evaluate(&model, &cfg, &device, suite, suite_config, task, &spec)
                        })?;
                        Ok(report.lengths.iter().sum())
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(anyhow::anyhow!("an evaluation thread panicked")))
                })
                .collect()
        });
        let secs = start.elapsed().as_secs_f64();
        let together = f64::from(args.trials) * threads as f64 / secs;
        let together_busy = busy(cpu, secs);
        for n in independent {
            anyhow::ensure!(n? == steps, "an independent evaluation stepped otherwise");
        }
        println!(
            "round {round}: {} episodes, {steps} steps, {} successes; episodes/s batched 1 thread {one_rate:.2}, batched {threads} threads {pooled_rate:.2} ({pooled_busy:.2} cores busy), one at a time {threads} threads {single_rate:.2}, {threads} independent evaluations {together:.2} in all ({together_busy:.2} cores busy)",
            args.trials, one.successes
        );
        ratios.push([
            pooled_rate / one_rate,
            together / one_rate,
            pooled_rate / single_rate,
        ]);
        first.get_or_insert(one);
    }
    let median = |k: usize| {
        let mut v: Vec<f64> = ratios.iter().map(|r| r[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let lengths = first.map(|f| f.lengths).unwrap_or_default();
    println!(
        "medians over {} round(s): batched {threads} threads / 1 thread {:.2} (outcomes identical); {threads} independent evaluations / 1 thread {:.2} (this machine's ceiling for this work); batched / one at a time ({threads} threads) {:.2}",
        ratios.len(),
        median(0),
        median(1),
        median(2)
    );
    println!(
        "lockstep bound on {threads} threads from these episode lengths: {:.2} (each step waits for its largest share of the running episodes)",
        lockstep_bound(&lengths, threads)
    );
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct AttentionBenchArgs {
    /// Training windows per step.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Rounds, each timing both sides; the median ratio is reported.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
    pub rounds: u32,
    /// Forward and backward passes per side and round.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..))]
    pub iters: u32,
}

/// One layer's attention of the small model, forward and backward: the
/// model's decomposition under autodiff on flex against the
/// fused kernel of numerics 3 ([`crate::policy::fused_attention`]) on the same values,
/// after checking that their gradients agree.
pub fn attention(args: &AttentionBenchArgs) -> anyhow::Result<()> {
    use crate::policy::fused_attention::{Head, Heads, forward_backward, sample};
    use crate::policy::model::{TOKENS_PER_STEP, attend};

    let cfg = crate::policy::ModelConfig::small();
    let (b, h, d) = (args.batch_size, cfg.heads, cfg.head_dim);
    let l = cfg.window * TOKENS_PER_STEP;
    let head = Head {
        len: l,
        dim: d,
        stride: d,
        per_step: TOKENS_PER_STEP,
        scale: 1.0 / (d as f32).sqrt(),
    };
    let n = b * h * l * d;
    let drop = cfg.dropout as f32;
    let sampled = sample(7, b * h, head, drop);
    let [q, k, v, dout, keep] = &sampled;

    let device = burn::prelude::Device::flex().autodiff();
    let bias = crate::policy::model::block_causal_mask(cfg.window, TOKENS_PER_STEP, &device);
    let tensor = |x: &[f32], shape: [usize; 4]| {
        burn::prelude::Tensor::<4>::from_data(
            burn::prelude::TensorData::new(x.to_vec(), shape),
            &device,
        )
    };
    let decomposed = || -> anyhow::Result<[Vec<f32>; 3]> {
        let [tq, tk, tv] = [&q, &k, &v].map(|x| tensor(x, [b, h, l, d]).require_grad());
        let bias = burn::prelude::Tensor::<2>::zeros([l, l], &device)
            .mask_fill(bias.clone(), -1e9)
            .reshape([1, 1, l, l]);
        let keep = tensor(keep, [b, h, l, l]);
        let context = attend(
            tq.clone(),
            tk.clone(),
            tv.clone(),
            bias,
            f64::from(head.scale),
            |w| w * keep,
        );
        let loss = (context * tensor(dout, [b, h, l, d])).sum();
        let grads = loss.backward();
        let grad = |x: &burn::prelude::Tensor<4>| -> anyhow::Result<Vec<f32>> {
            let g = x.grad(&grads).context("no gradient")?;
            crate::policy::to_vec(g).map_err(anyhow::Error::from)
        };
        Ok([grad(&tq)?, grad(&tk)?, grad(&tv)?])
    };
    let (mut p, mut out) = (vec![0.0f32; b * h * l * l], vec![0.0f32; n]);
    let mut fused = [vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]];
    let heads = Heads::of(&sampled);
    let mut run_fused =
        |grads: &mut [Vec<f32>; 3]| forward_backward(head, &heads, &mut p, &mut out, grads);

    let reference = decomposed()?;
    run_fused(&mut fused);
    let worst = reference
        .iter()
        .zip(&fused)
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
        .fold(0.0f32, f32::max);
    println!(
        "attention of one layer, small model: batch {b}, {h} heads of {d}, {l} tokens ({} per step), {} thread(s); largest gradient difference {worst:.2e}",
        TOKENS_PER_STEP,
        rayon::current_num_threads()
    );
    anyhow::ensure!(
        worst < 1e-4,
        "the fused kernel's gradients differ by {worst}"
    );
    let mut ratios = Vec::new();
    for round in 1..=args.rounds {
        let start = Instant::now();
        for _ in 0..args.iters {
            std::hint::black_box(decomposed()?);
        }
        let ours = start.elapsed().as_secs_f64() / f64::from(args.iters);
        let start = Instant::now();
        for _ in 0..args.iters {
            run_fused(&mut fused);
            std::hint::black_box(&fused);
        }
        let kernel = start.elapsed().as_secs_f64() / f64::from(args.iters);
        println!(
            "round {round}: forward + backward {:.2} ms decomposed (burn, autodiff), {:.2} ms fused kernel: {:.2}x",
            ours * 1e3,
            kernel * 1e3,
            ours / kernel
        );
        ratios.push(ours / kernel);
    }
    ratios.sort_by(f64::total_cmp);
    println!(
        "median over {} round(s): the fused kernel {:.2}x the decomposition",
        ratios.len(),
        ratios[ratios.len() / 2]
    );
    Ok(())
}

/// Cores the process kept busy since `cpu` (its CPU time then), over
/// `secs` of wall time; NaN where the CPU time cannot be read.
fn busy(cpu: Option<std::time::Duration>, secs: f64) -> f64 {
    match (cpu, ata_common::usage::process_cpu()) {
        (Some(then), Some(now)) => (now - then).as_secs_f64() / secs,
        _ => f64::NAN,
    }
}

/// The most a batched evaluation can gain from `threads` threads over one,
/// in environment steps: at every control step the running episodes are
/// shared among the threads and the step takes as long as the largest
/// share, so the bound is `sum n_t / sum ceil(n_t / threads)` over steps
/// `t`, where `n_t` episodes are still running (longer than `t`).
pub fn lockstep_bound(lengths: &[u32], threads: usize) -> f64 {
    let longest = lengths.iter().copied().max().unwrap_or(0);
    let (mut work, mut span) = (0usize, 0usize);
    for t in 0..longest {
        let running = lengths.iter().filter(|&&l| l > t).count();
        work += running;
        span += running.div_ceil(threads.max(1));
    }
    if span == 0 {
        1.0
    } else {
        work as f64 / span as f64
    }
}

#[cfg(test)]
mod tests {
    use super::lockstep_bound;

    #[test]
    fn lockstep_bound_by_hand() {
        // Equal lengths split evenly: the thread count itself.
        assert!((lockstep_bound(&[5; 20], 2) - 2.0).abs() < 1e-12);
        // 19 episodes of 45 steps and one of 300: 19 x 45 + 300 = 1,155
        // steps; 45 x ceil(20 / 2) + 255 x 1 = 705 step times.
        assert!(
            (lockstep_bound(&[&[45; 19][..], &[300]].concat(), 2) - 1155.0 / 705.0).abs() < 1e-12
        );
        // Odd counts: 3 episodes of 2 steps on 2 threads take 2 x 2.
        assert!((lockstep_bound(&[2, 2, 2], 2) - 1.5).abs() < 1e-12);
        // One thread, or nothing to run.
        assert!((lockstep_bound(&[7, 3, 9], 1) - 1.0).abs() < 1e-12);
        assert!((lockstep_bound(&[], 4) - 1.0).abs() < 1e-12);
    }
}
