//! Demonstrations: expert episodes, and datasets of the successful ones.
//!
//! One file past 500 lines on purpose: the expert's episodes and the
//! dataset writer that keeps the successful ones share the episode seeds
//! and statistics; about half of it is its tests.

use std::path::Path;

use ata_common::dataset::{
    DatasetError, DatasetManifest, DatasetWriter, DemoStep, DemoSummary, FORMAT_VERSION,
    ObservationRecord,
};
use ata_common::foxglove::{CAMERA_NAMES, CAMERAS, CompressedImage, SCENE, Time};
use ata_common::seed::{derive_index, derive_seed};
use base64::Engine as _;
use base64::prelude::BASE64_STANDARD;

use crate::sim::libero::{LiberoError, LiberoWorld, Start};
use crate::sim::scene::IMAGE_SIZE;
use crate::sim::{Env, Expert, ExpertConfig, ImageObs, Images, OBJECTS, SimError, Task};
use crate::viz::{SceneRecorder, encode_png};

/// One expert episode, successful or not.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub seed: u64,
    pub observations: Vec<ObservationRecord>,
    pub actions: Vec<[f32; 7]>,
    /// Camera images of each step's observation (empty without images).
    pub images: Vec<Images>,
    pub success: bool,
    /// Times the expert lost its grasp and started over.
    pub retries: u32,
}

/// Seed of attempt `attempt` of the dataset (task, seed): demonstrations are
/// drawn from this sequence, skipping failures, so (task, count, seed) fixes
/// the whole dataset.
pub fn episode_seed(task: Task, dataset_seed: u64, attempt: u64) -> u64 {
    derive_index(
        derive_seed(dataset_seed, &["demos", task.object().name]),
        attempt,
    )
}

/// Runs the expert for one episode. Every step's observation is the one the
/// action was chosen from; `on_step` sees the environment after each step
/// (the Foxglove recorder uses it).
pub fn run_expert(
    env: &mut Env,
    task: Task,
    seed: u64,
    expert: &ExpertConfig,
    mut on_step: impl FnMut(&Env),
) -> Result<Episode, SimError> {
    let mut obs = env.reset(task, seed)?;
    on_step(env);
    // The expert's noise stream is separate from the scene's randomisation.
    let mut policy = Expert::new(expert.clone(), derive_seed(seed, &["expert"]));
    let mut observations = Vec::new();
    let mut actions = Vec::new();
    let mut images = Vec::new();
    let success = loop {
        let action = policy.act(env, &obs);
        observations.push(obs.record());
        images.extend(obs.images.take());
        actions.push(action.map(|a| a as f32));
        let outcome = env.step(&policy.execute(&action))?;
        on_step(env);
        obs = outcome.obs;
        if outcome.done {
            break outcome.success;
        }
    };
    Ok(Episode {
        seed,
        observations,
        actions,
        images,
        success,
        retries: policy.retries(),
    })
}

/// The scripted Panda expert for one LIBERO episode from the placement
/// drawn with `seed`.
pub fn run_libero_expert(
    world: &mut LiberoWorld,
    task: Task,
    seed: u64,
) -> Result<Episode, LiberoError> {
    let mut obs = world.reset(task, Start::Drawn(seed))?;
    let mut expert = world.expert()?;
    let mut observations = Vec::new();
    let mut actions = Vec::new();
    let mut images = Vec::new();
    let success = loop {
        let env = world
            .env()
            .ok_or_else(|| LiberoError::Load("no environment after a reset".to_owned()))?;
        let action = expert.act(env);
        observations.push(obs.record());
        images.extend(obs.images.take());
        actions.push(action.map(|a| a as f32));
        let outcome = world.step(&action)?;
        obs = outcome.obs;
        if outcome.done {
            break outcome.success;
        }
    };
    Ok(Episode {
        seed,
        observations,
        actions,
        images,
        success,
        retries: expert.replans(),
    })
}

/// Where a dataset's demonstrations come from.
#[derive(Debug)]
pub enum Demonstrator<'a> {
    /// The look-alike's expert.
    Lookalike(&'a mut Env),
    /// The Panda expert on LIBERO-Object, from drawn placements.
    Libero(&'a mut LiberoWorld),
}

impl Demonstrator<'_> {
    /// The suite's settings as the manifest records them.
    fn suite_json(&self) -> Result<serde_json::Value, serde_json::Error> {
        match self {
            Self::Lookalike(env) => serde_json::to_value(env.config()),
            // The images field only when on: a dataset without them keeps
            // the bytes it had before LIBERO rendered.
            Self::Libero(world) => Ok(match world.images() {
                ImageObs::Off => serde_json::json!({
                    "suite": "libero_object",
                    "horizon": world.horizon(),
                }),
                images => serde_json::json!({
                    "suite": "libero_object",
                    "horizon": world.horizon(),
                    "images": images,
                }),
            }),
        }
    }
}

/// Parameters of one dataset.
#[derive(Debug, Clone)]
pub struct DatasetParams {
    pub task: Task,
    pub count: u32,
    pub seed: u64,
    pub expert: ExpertConfig,
    /// Record the first this many demonstrations as a Foxglove scene too.
    pub scene_episodes: u32,
    /// Give up after this many failed attempts in a row (a broken config
    /// must not loop forever).
    pub max_failures_in_a_row: u32,
}

/// What making a dataset took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DatasetStats {
    pub attempts: u64,
    pub kept: u32,
    pub steps: u64,
}

/// Failures of dataset generation.
#[derive(Debug, thiserror::Error)]
pub enum DemosError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Libero(#[from] LiberoError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("the suite's catalogue has a task the protocol does not")]
    Task(#[from] ata_common::ids::UnknownTask),
    #[error("cannot encode a camera image as PNG")]
    Png(#[from] png::EncodingError),
    #[error("cannot write the dataset manifest's configuration as JSON")]
    Manifest(#[from] serde_json::Error),
    #[error("cannot move the finished dataset {from} to {to}")]
    Rename {
        from: std::path::PathBuf,
        to: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the expert failed {failures} episodes in a row on {task}; kept {kept} demos")]
    ExpertStuck {
        task: String,
        failures: u32,
        kept: u32,
    },
}

/// Writes `params.count` successful demonstrations to `out`. The file is
/// written beside `out` and renamed into place once complete, so `out` is
/// either a whole dataset or untouched.
pub fn write_dataset(
    env: Demonstrator<'_>,
    params: &DatasetParams,
    out: &Path,
    progress: impl FnMut(u32),
) -> Result<DatasetStats, DemosError> {
    let mut partial = out.as_os_str().to_owned();
    partial.push(".partial");
    let partial = std::path::PathBuf::from(partial);
    let result = write_dataset_to(env, params, &partial, progress);
    match result {
        Ok(stats) => {
            std::fs::rename(&partial, out).map_err(|source| DemosError::Rename {
                from: partial.clone(),
                to: out.to_owned(),
                source,
            })?;
            Ok(stats)
        }
        Err(err) => {
            // Best effort: the error being returned is the one that matters.
            let _ = std::fs::remove_file(&partial);
            Err(err)
        }
    }
}

fn write_dataset_to(
    mut env: Demonstrator<'_>,
    params: &DatasetParams,
    out: &Path,
    mut progress: impl FnMut(u32),
) -> Result<DatasetStats, DemosError> {
    let task = params.task;
    let manifest = DatasetManifest {
        format_version: FORMAT_VERSION,
        task: task.id()?,
        instruction: task.instruction(),
        count: params.count,
        seed: params.seed,
        control_hz: 1.0 / crate::sim::scene::CONTROL_DT,
        object_slots: OBJECTS.iter().map(|o| o.name.to_owned()).collect(),
        suite: env.suite_json()?,
        expert: serde_json::to_value(&params.expert)?,
    };
    let mut writer = DatasetWriter::create(out, &manifest)?;
    let mut stats = DatasetStats {
        attempts: 0,
        kept: 0,
        steps: 0,
    };
    let mut failures = 0;
    while stats.kept < params.count {
        let seed = episode_seed(task, params.seed, stats.attempts);
        stats.attempts += 1;
        let record_scene = stats.kept < params.scene_episodes;
        let mut scene = SceneRecorder::new(record_scene);
        let start_ns = writer.clock_ns();
        let episode = match &mut env {
            Demonstrator::Lookalike(env) => {
                run_expert(env, task, seed, &params.expert, |env| scene.capture(env))?
            }
            Demonstrator::Libero(world) => run_libero_expert(world, task, seed)?,
        };
        if !episode.success {
            failures += 1;
            if failures >= params.max_failures_in_a_row {
                return Err(DemosError::ExpertStuck {
                    task: task.object().name.to_owned(),
                    failures,
                    kept: stats.kept,
                });
            }
            continue;
        }
        failures = 0;
        let demo = stats.kept;
        for (step, (obs, action)) in episode
            .observations
            .into_iter()
            .zip(&episode.actions)
            .enumerate()
        {
            if let Some(images) = episode.images.get(step) {
                write_images(&mut writer, images)?;
            }
            writer.step(&DemoStep {
                demo,
                step: step as u32,
                obs,
                action: *action,
            })?;
        }
        writer.end_demo(&DemoSummary {
            demo,
            episode_seed: seed,
            length: episode.actions.len() as u32,
            success: true,
        })?;
        for (k, update) in scene.into_updates(start_ns).iter().enumerate() {
            writer.write_other(&SCENE, start_ns + k as u64 * step_ns(), update)?;
        }
        stats.kept += 1;
        stats.steps += episode.actions.len() as u64;
        progress(stats.kept);
    }
    writer.finish()?;
    Ok(stats)
}

/// Both cameras of one step, as PNG `foxglove.CompressedImage`s at the
/// step's log time.
fn write_images(writer: &mut DatasetWriter, images: &Images) -> Result<(), DemosError> {
    let now = writer.clock_ns();
    for (k, rgb) in [&images.agentview, &images.eye_in_hand]
        .into_iter()
        .enumerate()
    {
        let message = CompressedImage {
            timestamp: Time::from_ns(now),
            frame_id: CAMERA_NAMES[k].to_owned(),
            data: BASE64_STANDARD.encode(encode_png(rgb, IMAGE_SIZE)?),
            format: "png".to_owned(),
        };
        writer.write_other(&CAMERAS[k], now, &message)?;
    }
    Ok(())
}

fn step_ns() -> u64 {
    (crate::sim::scene::CONTROL_DT * 1e9).round() as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{SuiteConfig, SuiteModel};
    use ata_common::dataset::DemoDataset;

    #[test]
    fn expert_solves_every_task_at_a_few_seeds() {
        let mut env = Env::new(SuiteModel::new().unwrap(), SuiteConfig::default()).unwrap();
        let expert = ExpertConfig::default();
        for task in Task::all() {
            for attempt in 0..3 {
                let seed = episode_seed(task, 0, attempt);
                let ep = run_expert(&mut env, task, seed, &expert, |_| {}).unwrap();
                assert!(ep.success, "{task:?} seed {seed}");
                assert_eq!(ep.observations.len(), ep.actions.len());
                assert!(
                    ep.actions
                        .iter()
                        .flatten()
                        .all(|a| (-1.0..=1.0).contains(a))
                );
            }
        }
    }

    /// Steps the expert holds still with its fingers closed before it
    /// first moves up: closed and still, the state a cloned policy can
    /// stall in.
    fn still_closed_steps(ep: &Episode) -> usize {
        ep.actions
            .iter()
            .skip_while(|a| a[6] < 0.0)
            .take_while(|a| a[2] < 0.1)
            .filter(|a| a[..3].iter().all(|x| x.abs() < 0.05))
            .count()
    }

    #[test]
    fn the_settling_expert_lifts_once_its_fingers_stop_and_the_waiting_one_holds_still() {
        let mut env = Env::new(SuiteModel::new().unwrap(), SuiteConfig::default()).unwrap();
        for task in ["milk", "tomato_sauce", "butter"] {
            let task = Task::from_name(task).unwrap();
            let seed = episode_seed(task, 0, 0);
            let run = |env: &mut Env, grasp| {
                let expert = ExpertConfig {
                    grasp,
                    ..ExpertConfig::default()
                };
                let ep = run_expert(env, task, seed, &expert, |_| {}).unwrap();
                assert!(ep.success, "{task:?} {grasp:?}");
                still_closed_steps(&ep)
            };
            let settle = run(&mut env, crate::sim::GraspRule::Settle);
            let wait = run(&mut env, crate::sim::GraspRule::Wait);
            // Settle: the step that closes and the few the fingers take to
            // stop (2 to 4 here); wait: the whole 0.4 s, 8 steps.
            assert!(settle <= 4, "{task:?}: {settle} still steps when settling");
            assert_eq!(wait, 8, "{task:?}: the waiting expert holds 0.4 s");
        }
    }

    /// Steps before the first close in which the open gripper moves less
    /// than 7.5 mm: the expert slowing down, which a cloned policy can
    /// take for the stop at the grasp.
    fn slow_open_steps(ep: &Episode) -> usize {
        ep.actions
            .iter()
            .take_while(|a| a[6] < 0.0)
            .filter(|a| a[..3].iter().map(|x| x * x).sum::<f32>().sqrt() < 0.15)
            .count()
    }

    #[test]
    fn a_wider_approach_tolerance_passes_the_point_above_the_object_without_slowing() {
        let mut env = Env::new(SuiteModel::new().unwrap(), SuiteConfig::default()).unwrap();
        for task in ["milk", "tomato_sauce", "butter"] {
            let task = Task::from_name(task).unwrap();
            let seed = episode_seed(task, 0, 0);
            // Without noise, so that only the rule differs.
            let mut run = |approach_tolerance| {
                let expert = ExpertConfig {
                    noise: 0.0,
                    rot_noise: 0.0,
                    approach_tolerance,
                    ..ExpertConfig::default()
                };
                let ep = run_expert(&mut env, task, seed, &expert, |_| {}).unwrap();
                assert!(ep.success, "{task:?} {approach_tolerance}");
                slow_open_steps(&ep)
            };
            let suite = run(crate::sim::expert::APPROACH_TOLERANCE);
            let through = run(0.03);
            assert!(
                through < suite,
                "{task:?}: {through} slow steps passing through, {suite} stopping above"
            );
        }
    }

    /// How far the gripper moved in the step before each change of the
    /// gripper command (metres), in order: the close at the grasp and the
    /// open in the basket.
    fn motion_at_gripper_changes(ep: &Episode) -> Vec<f32> {
        let mut moved = Vec::new();
        for t in 1..ep.actions.len() {
            if (ep.actions[t][6] > 0.0) != (ep.actions[t - 1][6] > 0.0) {
                let (a, b) = (ep.observations[t - 1].ee_pos, ep.observations[t].ee_pos);
                moved.push((0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f32>().sqrt());
            }
        }
        moved
    }

    /// The farthest any state of `ep` lies from every state of `path`
    /// (metres, end effector): how far it left that path, whatever the
    /// timing.
    fn farthest_from(ep: &Episode, path: &Episode) -> f32 {
        let d2 = |a: [f32; 3], b: [f32; 3]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f32>();
        ep.observations
            .iter()
            .map(|o| {
                path.observations
                    .iter()
                    .map(|p| d2(o.ee_pos, p.ee_pos))
                    .fold(f32::INFINITY, f32::min)
                    .sqrt()
            })
            .fold(0.0, f32::max)
    }

    #[test]
    fn a_perturbed_expert_leaves_its_path_and_records_the_way_back() {
        let mut env = Env::new(SuiteModel::new().unwrap(), SuiteConfig::default()).unwrap();
        for task in ["milk", "tomato_sauce", "butter"] {
            let task = Task::from_name(task).unwrap();
            for attempt in 0..2 {
                let seed = episode_seed(task, 0, attempt);
                let mut run = |perturb| {
                    let expert = ExpertConfig {
                        perturb,
                        switches: crate::sim::Switches::InMotion,
                        ..ExpertConfig::default()
                    };
                    run_expert(&mut env, task, seed, &expert, |_| {}).unwrap()
                };
                let plain = run(0.0);
                let perturbed = run(0.3);
                assert!(plain.success && perturbed.success, "{task:?} seed {seed}");
                // Off the unperturbed path by 2 cm or more, and back on it:
                // every recorded action is still the expert's own choice,
                // within the action range.
                let off = farthest_from(&perturbed, &plain);
                assert!(off > 0.02, "{task:?} seed {seed}: {off}");
                assert!(perturbed.actions.iter().flatten().all(|a| a.abs() <= 1.0));
                // Unperturbed, the perturbation's stream is never drawn:
                // the same seed gives the same episode.
                assert_eq!(run(0.0), plain);
            }
        }
    }

    #[test]
    fn the_in_motion_expert_changes_its_grip_while_moving_and_the_suites_at_rest() {
        let mut env = Env::new(SuiteModel::new().unwrap(), SuiteConfig::default()).unwrap();
        for task in Task::all() {
            for attempt in 0..2 {
                let seed = episode_seed(task, 0, attempt);
                let mut run = |switches| {
                    let expert = ExpertConfig {
                        switches,
                        ..ExpertConfig::default()
                    };
                    let ep = run_expert(&mut env, task, seed, &expert, |_| {}).unwrap();
                    assert!(ep.success, "{task:?} seed {seed} {switches:?}");
                    let moved = motion_at_gripper_changes(&ep);
                    assert!(moved.len() >= 2, "{task:?}: {moved:?}");
                    moved
                };
                let at_rest = run(crate::sim::Switches::AtRest);
                let in_motion = run(crate::sim::Switches::InMotion);
                // At rest the gripper has all but stopped (under 2 mm a
                // step) where it closes; in motion it still travels (3 mm
                // a step or more) wherever its command changes.
                assert!(at_rest[0] < 0.002, "{task:?} at rest: {at_rest:?}");
                assert!(
                    in_motion.iter().all(|&m| m > 0.003),
                    "{task:?} in motion: {in_motion:?}"
                );
            }
        }
    }

    #[test]
    fn a_dataset_written_before_the_grasp_rule_reads_as_waiting() {
        let old = r#"{"approach_height":0.08,"carry_height":0.25,"max_speed":0.6,"noise":0.1,"rot_noise":0.05}"#;
        let config: ExpertConfig = serde_json::from_str(old).unwrap();
        assert_eq!(config.grasp, crate::sim::GraspRule::Wait);
        assert_eq!(ExpertConfig::default(), config);
    }

    #[test]
    fn dataset_round_trips_through_mcap() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("butter.mcap");
        let mut env = Env::new(SuiteModel::new().unwrap(), SuiteConfig::default()).unwrap();
        let task = Task::from_name("butter").unwrap();
        let params = DatasetParams {
            task,
            count: 3,
            seed: 9,
            expert: ExpertConfig::default(),
            scene_episodes: 1,
            max_failures_in_a_row: 10,
        };
        let mut seen = Vec::new();
        let stats = write_dataset(
            crate::demos::Demonstrator::Lookalike(&mut env),
            &params,
            &path,
            |k| seen.push(k),
        )
        .unwrap();
        assert_eq!(stats.kept, 3);
        assert_eq!(seen, vec![1, 2, 3]);

        let ds = DemoDataset::read(&path).unwrap();
        assert_eq!(ds.manifest.task.as_str(), "butter");
        assert_eq!(
            ds.manifest.instruction,
            "pick up the butter and place it in the basket"
        );
        assert_eq!(ds.manifest.count, 3);
        assert_eq!(ds.manifest.object_slots.len(), OBJECTS.len());
        assert_eq!(ds.demos.len(), 3);
        // Every demo replays from its recorded seed to the same records.
        for demo in &ds.demos {
            let ep = run_expert(
                &mut env,
                task,
                demo.summary.episode_seed,
                &params.expert,
                |_| {},
            )
            .unwrap();
            assert!(ep.success && demo.summary.success);
            assert_eq!(ep.observations, demo.observations);
            assert_eq!(ep.actions, demo.actions);
            assert_eq!(demo.summary.length as usize, demo.actions.len());
        }
        // The scene of the first demo is in the file too, one update per
        // observation plus the final state.
        let messages = ata_common::mcap_io::read_all(&path).unwrap();
        let scenes = messages.iter().filter(|m| m.topic == SCENE.name).count();
        assert_eq!(scenes, ds.demos[0].actions.len() + 1);
    }

    #[test]
    fn a_stuck_expert_is_an_error_not_a_hang() {
        let dir = tempfile::tempdir().unwrap();
        let mut env = Env::new(
            SuiteModel::new().unwrap(),
            SuiteConfig {
                horizon: 5,
                ..SuiteConfig::default()
            },
        )
        .unwrap();
        let params = DatasetParams {
            task: Task::from_name("milk").unwrap(),
            count: 1,
            seed: 0,
            expert: ExpertConfig::default(),
            scene_episodes: 0,
            max_failures_in_a_row: 3,
        };
        let err = write_dataset(
            crate::demos::Demonstrator::Lookalike(&mut env),
            &params,
            &dir.path().join("x.mcap"),
            |_| {},
        )
        .unwrap_err();
        assert!(
            matches!(
                err,
                DemosError::ExpertStuck {
                    failures: 3,
                    kept: 0,
                    ..
                }
            ),
            "{err}"
        );
    }
}
