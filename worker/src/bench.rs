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

use crate::demos::{episode_seed, run_expert};
use crate::sim::env::{Command, SUBSTEPS};
use crate::sim::{Env, ExpertConfig, SuiteConfig, SuiteModel, Task};

#[derive(Debug, clap::Args)]
pub struct SimBenchArgs {
    /// Expert episodes to generate and replay (spread over the ten tasks).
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

    let (mut best_env, mut best_raw) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..args.rounds {
        let mut t_env = 0.0;
        for ep in &episodes {
            env.reset(ep.task, ep.seed)?;
            let t = Instant::now();
            for a in &ep.actions {
                std::hint::black_box(env.step(a)?);
            }
            t_env += t.elapsed().as_secs_f64();
        }
        best_env = best_env.min(t_env);

        let mut t_raw = 0.0;
        for ep in &episodes {
            env.reset(ep.task, ep.seed)?;
            let t = Instant::now();
            raw_replay(&mut env, &ep.commands);
            t_raw += t.elapsed().as_secs_f64();
        }
        best_raw = best_raw.min(t_raw);
    }
    let env_rate = physics_steps / best_env;
    let raw_rate = physics_steps / best_raw;
    println!(
        "episodes: {} ({} successful), {control_steps} control steps, {physics_steps} physics steps",
        episodes.len(),
        successes
    );
    println!("raw MuJoCo loop (mj_step):  {raw_rate:>12.0} physics steps/s");
    println!("Env::step:                  {env_rate:>12.0} physics steps/s");
    println!("ratio env/raw:              {:>12.3}", env_rate / raw_rate);
    println!(
        "demonstrations (expert + env + records): {:.2} episodes/s, {:.0} control steps/s",
        episodes.len() as f64 / gen_s,
        control_steps as f64 / gen_s
    );
    Ok(())
}

/// The bare loop: write mocap and controls, call `mj_step` 25 times.
fn raw_replay(env: &mut Env, commands: &[Command]) {
    let model = env.suite().model().clone();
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
