//! Closed-loop evaluation: many environments stepped side by side, their
//! policy forwards batched (a few environments per forward, the forwards
//! concurrently) and their physics concurrently on the thread pool.

use std::collections::VecDeque;
use std::sync::Arc;

use ata_common::rng::Rng;
use ata_common::seed::{derive_index, derive_seed};
use ata_common::stats::wilson95;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::ModelConfig;
use super::features::{StepFeatures, live_features};
use super::gmm::{ActionMixture, Sampling};
use super::model::{BcTransformer, PolicyInput};
use super::{PolicyError, to_vec};
use crate::sim::libero::{LiberoState, LiberoSuite, LiberoWorld, Start};
use crate::sim::{Env, StateEnv, StepOutcome, SuiteConfig, SuiteModel, Task};
use crate::viz::SceneRecorder;
use ata_common::foxglove::SceneUpdate;

/// What to evaluate and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSpec {
    pub trials: u32,
    pub seed: u64,
    pub sampling: Sampling,
    /// Environments stepped side by side (batched forwards of up to
    /// [`ENVS_PER_FORWARD`] of them).
    pub batch: u32,
    /// Record the first this many rollouts as Foxglove scenes.
    #[serde(default)]
    pub record: u32,
}

impl Default for EvalSpec {
    fn default() -> Self {
        Self {
            trials: 50,
            seed: 0,
            // Measured: LFS-50 on alphabet soup succeeds 49/50 acting the
            // most likely mode, 30/50 sampling the mode (docs/fewshot-gap.md).
            sampling: Sampling::Mode,
            batch: 50,
            record: 0,
        }
    }
}

/// Result of one evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub task: String,
    pub trials: u32,
    pub successes: u32,
    /// Steps of each episode, in trial order (the horizon when it failed).
    pub lengths: Vec<u32>,
    pub success_rate: f64,
    /// Wilson 95% interval of the success rate.
    pub interval: (f64, f64),
}

/// Seed of evaluation episode `trial`: disjoint from demonstration seeds by
/// its label.
pub fn eval_episode_seed(task: Task, seed: u64, trial: u64) -> u64 {
    derive_index(derive_seed(seed, &["eval", task.object().name]), trial)
}

/// One recorded rollout: its scene, one update per control step.
#[derive(Debug)]
pub struct RecordedRollout {
    pub trial: u32,
    pub success: bool,
    pub scene: Vec<SceneUpdate>,
}

struct Running {
    trial: usize,
    scene: SceneRecorder,
    history: Vec<StepFeatures>,
    rng: Rng,
    steps: u32,
    /// Temporal ensembling: the chunks predicted at the last `chunk`
    /// steps, oldest first; entry `i` of the chunk predicted `j` steps ago
    /// is for step `steps - j + i`.
    plans: VecDeque<Vec<[f64; 7]>>,
}

/// The environments of the running episodes, in the same order: without
/// rendering they step concurrently on the thread pool (each episode's
/// physics is its own, so the outcomes are those of stepping them one
/// after another); rendering ones, whose EGL contexts stay on their
/// thread, one after another.
enum Envs {
    State(Vec<StateEnv>),
    Rendering(Vec<Env>),
    Libero(Vec<LiberoState>),
    LiberoRendering(Vec<LiberoWorld>),
}

impl Envs {
    fn new() -> Self {
        Self::State(Vec::new())
    }

    fn push(&mut self, env: Env) {
        match self {
            Self::State(envs) => match env.into_state() {
                Ok(env) => envs.push(env),
                Err(env) => {
                    // The first rendering environment: all of them render.
                    assert!(envs.is_empty(), "one evaluation renders all or none");
                    *self = Self::Rendering(vec![*env]);
                }
            },
            Self::Rendering(envs) => envs.push(env),
            Self::Libero(_) | Self::LiberoRendering(_) => {
                unreachable!("one evaluation is of one suite")
            }
        }
    }

    fn push_libero(&mut self, env: LiberoWorld) {
        let env = env.into_state();
        // The first environment decides: all of them render, or none.
        if matches!(self, Self::State(v) if v.is_empty()) {
            *self = match env {
                Ok(env) => Self::Libero(vec![env]),
                Err(env) => Self::LiberoRendering(vec![*env]),
            };
            return;
        }
        match (self, env) {
            (Self::Libero(envs), Ok(env)) => envs.push(env),
            (Self::LiberoRendering(envs), Err(env)) => envs.push(*env),
            _ => unreachable!("one evaluation is of one suite, and renders all or none"),
        }
    }

    /// The look-alike's environment `i`, for the Foxglove recorder.
    fn get(&self, i: usize) -> Option<&Env> {
        match self {
            Self::State(envs) => Some(envs[i].env()),
            Self::Rendering(envs) => Some(&envs[i]),
            Self::Libero(_) | Self::LiberoRendering(_) => None,
        }
    }

    /// One control step of every environment, each with its action.
    fn step(&mut self, actions: &[[f64; 7]]) -> Result<Vec<StepOutcome>, PolicyError> {
        use rayon::prelude::*;
        match self {
            Self::State(envs) => envs
                .par_iter_mut()
                .zip(actions)
                .map(|(env, action)| Ok(env.env_mut().step(action)?))
                .collect(),
            // Rendering holds an EGL context per thread: one at a time.
            Self::Rendering(envs) => envs
                .iter_mut()
                .zip(actions)
                .map(|(env, action)| Ok(env.step(action)?))
                .collect(),
            Self::Libero(envs) => envs
                .par_iter_mut()
                .zip(actions)
                .map(|(env, action)| Ok(env.world_mut().step(action)?))
                .collect(),
            Self::LiberoRendering(envs) => envs
                .iter_mut()
                .zip(actions)
                .map(|(env, action)| Ok(env.step(action)?))
                .collect(),
        }
    }

    /// Keeps the environments whose flag is true.
    fn retain(&mut self, keep: &[bool]) {
        let mut flags = keep.iter();
        match self {
            Self::State(envs) => envs.retain(|_| *flags.next().unwrap_or(&false)),
            Self::Rendering(envs) => envs.retain(|_| *flags.next().unwrap_or(&false)),
            Self::Libero(envs) => envs.retain(|_| *flags.next().unwrap_or(&false)),
            Self::LiberoRendering(envs) => envs.retain(|_| *flags.next().unwrap_or(&false)),
        }
    }
}

/// Temporal ensembling: adds the chunk predicted now to `plans` (the
/// chunks of the last steps, oldest first, at most one chunk's length of
/// them) and returns the action for this step, the average of every kept
/// prediction for it (ACT's ensembling with equal weights): entry `j` of the
/// chunk predicted `j` steps ago. With a chunk of 1, the prediction itself.
pub fn ensemble(plans: &mut VecDeque<Vec<[f64; 7]>>, chunk: Vec<[f64; 7]>) -> [f64; 7] {
    let c = chunk.len();
    plans.push_back(chunk);
    while plans.len() > c {
        plans.pop_front();
    }
    let n = plans.len();
    if n == 1 {
        return plans[0][0];
    }
    let mut sum = [0.0; 7];
    for (age, plan) in plans.iter().rev().enumerate() {
        for (s, a) in sum.iter_mut().zip(&plan[age]) {
            *s += a;
        }
    }
    sum.map(|s| s / n as f64)
}

/// Evaluates `model` (an eval-mode model on a non-autodiff device) on `task`.
pub fn evaluate(
    model: &BcTransformer,
    config: &ModelConfig,
    device: &Device,
    suite: &Arc<SuiteModel>,
    suite_config: &SuiteConfig,
    task: Task,
    spec: &EvalSpec,
) -> Result<EvalReport, PolicyError> {
    evaluate_recorded(model, config, device, suite, suite_config, task, spec)
        .map(|(report, _)| report)
}

/// The suite an evaluation's episodes run in.
#[derive(Debug, Clone, Copy)]
pub enum World<'a> {
    /// The look-alike: trial k from a layout drawn from the evaluation's
    /// seed.
    Lookalike {
        suite: &'a Arc<SuiteModel>,
        config: &'a SuiteConfig,
    },
    /// LIBERO-Object: trial k from LIBERO's initial state k (so at most 50
    /// trials), no Foxglove recording yet.
    Libero(&'a Arc<LiberoSuite>),
}

/// [`evaluate_recorded`] in either suite.
pub fn evaluate_in(
    model: &BcTransformer,
    config: &ModelConfig,
    device: &Device,
    world: World<'_>,
    task: Task,
    spec: &EvalSpec,
) -> Result<(EvalReport, Vec<RecordedRollout>), PolicyError> {
    match world {
        World::Lookalike { suite, config: c } => {
            evaluate_recorded(model, config, device, suite, c, task, spec)
        }
        World::Libero(_) => evaluate_world(model, config, device, world, task, spec),
    }
}

/// [`evaluate`], also returning the first `spec.record` rollouts' scenes.
pub fn evaluate_recorded(
    model: &BcTransformer,
    config: &ModelConfig,
    device: &Device,
    suite: &Arc<SuiteModel>,
    suite_config: &SuiteConfig,
    task: Task,
    spec: &EvalSpec,
) -> Result<(EvalReport, Vec<RecordedRollout>), PolicyError> {
    // The environments render what the model reads.
    let env_config = SuiteConfig {
        images: config.images,
        ..suite_config.clone()
    };
    let world = World::Lookalike {
        suite,
        config: &env_config,
    };
    evaluate_world(model, config, device, world, task, spec)
}

fn evaluate_world(
    model: &BcTransformer,
    config: &ModelConfig,
    device: &Device,
    world: World<'_>,
    task: Task,
    spec: &EvalSpec,
) -> Result<(EvalReport, Vec<RecordedRollout>), PolicyError> {
    let mut recorded = Vec::new();
    let instruction = super::language::encoder(config)?.encode(&task.instruction())?;
    let mut lengths = vec![0u32; spec.trials as usize];
    let mut successes = 0;
    let batch = spec.batch.max(1) as usize;
    let mut next_trial = 0usize;
    while next_trial < spec.trials as usize {
        let end = (next_trial + batch).min(spec.trials as usize);
        let mut running = Vec::with_capacity(end - next_trial);
        let mut envs = Envs::new();
        for trial in next_trial..end {
            let seed = eval_episode_seed(task, spec.seed, trial as u64);
            let (obs, scene) = match world {
                World::Lookalike { suite, config } => {
                    let mut env = Env::new(suite.clone(), config.clone())?;
                    let obs = env.reset(task, seed)?;
                    let mut scene = SceneRecorder::new(trial < spec.record as usize);
                    scene.capture(&env);
                    envs.push(env);
                    (obs, scene)
                }
                World::Libero(suite) => {
                    let mut env = LiberoWorld::with_images(suite.clone(), config.images);
                    let obs = env.reset(task, Start::State(trial))?;
                    envs.push_libero(env);
                    (obs, SceneRecorder::new(false))
                }
            };
            running.push(Running {
                trial,
                scene,
                // With start padding, a full window of the first observation.
                history: vec![
                    live_features(&obs, config.object_features());
                    1 + config.start_padding()
                ],
                rng: Rng::new(derive_seed(seed, &["policy"])),
                steps: 0,
                plans: Default::default(),
            });
        }
        next_trial = end;
        while !running.is_empty() {
            let mixtures = act(model, device, &instruction, &running)?;
            let actions: Vec<[f64; 7]> = running
                .iter_mut()
                .zip(mixtures)
                .map(|(r, chunk)| {
                    let plan = chunk
                        .iter()
                        .map(|mixture| mixture.sample(&mut r.rng, spec.sampling))
                        .collect();
                    ensemble(&mut r.plans, plan)
                })
                .collect();
            let outcomes = envs.step(&actions)?;
            let mut still = Vec::with_capacity(running.len());
            let mut keep = Vec::with_capacity(running.len());
            for (i, ((mut r, outcome), action)) in
                running.into_iter().zip(outcomes).zip(&actions).enumerate()
            {
                tracing::trace!(trial = r.trial, step = r.steps, ?action, ee = ?outcome.obs.ee_pos, "rollout");
                r.steps += 1;
                if let Some(env) = envs.get(i) {
                    r.scene.capture(env);
                }
                keep.push(!outcome.done);
                if outcome.done {
                    lengths[r.trial] = r.steps;
                    successes += u32::from(outcome.success);
                    if r.scene.is_enabled() {
                        recorded.push(RecordedRollout {
                            trial: r.trial as u32,
                            success: outcome.success,
                            scene: r.scene.into_updates(0),
                        });
                    }
                } else {
                    r.history
                        .push(live_features(&outcome.obs, config.object_features()));
                    if r.history.len() > config.window {
                        r.history.remove(0);
                    }
                    still.push(r);
                }
            }
            envs.retain(&keep);
            running = still;
        }
    }
    recorded.sort_by_key(|r| r.trial);
    let report = EvalReport {
        task: task.object().name.to_owned(),
        trials: spec.trials,
        successes,
        lengths,
        success_rate: f64::from(successes) / f64::from(spec.trials.max(1)),
        interval: wilson95(successes, spec.trials),
    };
    Ok((report, recorded))
}

/// Environments per policy forward: the running episodes are cut into
/// forwards of at most this many, run concurrently on the thread pool (one
/// forward of the small model keeps to one thread). Fixed rather than the
/// pool's size, so that the actions do not depend on the worker's threads.
pub const ENVS_PER_FORWARD: usize = 10;

/// The mixtures of the next `chunk` actions at the last step of each
/// environment's history, in `running`'s order.
fn act(
    model: &BcTransformer,
    device: &Device,
    instruction: &[f32],
    running: &[Running],
) -> Result<Vec<Vec<ActionMixture>>, PolicyError> {
    use rayon::prelude::*;
    let parts: Vec<_> = running
        .par_chunks(ENVS_PER_FORWARD)
        .map(|part| act_batch(model, device, instruction, part))
        .collect::<Result<_, _>>()?;
    Ok(parts.into_iter().flatten().collect())
}

/// One batched forward of [`act`]. Every history in a batch has the same
/// length (all episodes started together), so the window is uniform.
fn act_batch(
    model: &BcTransformer,
    device: &Device,
    instruction: &[f32],
    running: &[Running],
) -> Result<Vec<Vec<ActionMixture>>, PolicyError> {
    let n = running.len();
    let t = running[0].history.len();
    let rows = running
        .iter()
        .flat_map(|r| r.history.iter().map(|f| (instruction, f)));
    let input = PolicyInput::from_rows(n, t, rows, device);
    let out = model.forward_last(input);
    let c = model.chunk();
    let [_, _, k, a] = out.means.dims();
    let means = to_vec(out.means)?;
    let stds = to_vec(out.stds)?;
    let logits = to_vec(out.logits)?;
    let gripper = match out.gripper {
        Some(g) => Some(to_vec(g)?),
        None => None,
    };
    // Beside a gripper head the modes have no gripper dimension: 0 there.
    let per_mode = |x: &[f32], row: usize, m: usize| -> [f32; 7] {
        std::array::from_fn(|d| if d < a { x[(row * k + m) * a + d] } else { 0.0 })
    };
    Ok((0..n)
        .map(|i| {
            (0..c)
                .map(|j| {
                    let row = i * c + j;
                    ActionMixture {
                        means: (0..k).map(|m| per_mode(&means, row, m)).collect(),
                        stds: (0..k).map(|m| per_mode(&stds, row, m)).collect(),
                        logits: logits[row * k..(row + 1) * k].to_vec(),
                        gripper: gripper.as_ref().map(|g| g[row]),
                    }
                })
                .collect()
        })
        .collect())
}
