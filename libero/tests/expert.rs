//! The environment and the scripted expert on LIBERO-Object in real MuJoCo
//! 3.17.0: episodes from LIBERO's initial states, determinism, and the
//! expert putting each task's object into the basket. The full table (50
//! states of each task) is `ata-worker suite check --suite libero_object
//! --episodes 50`, in docs/libero.md.

use std::sync::{Arc, OnceLock};

use anyhow::{Result, anyhow, ensure};
use ata_libero::env::{Env, EnvError, TaskScene, uniform_from as uniform};
use ata_libero::expert::{Expert, ExpertConfig};
use ata_libero::{LiberoRoot, Suite};

fn scenes() -> Result<&'static [Arc<TaskScene>]> {
    static SCENES: OnceLock<Result<Vec<Arc<TaskScene>>, String>> = OnceLock::new();
    let load = || -> Result<Vec<Arc<TaskScene>>> {
        let root = LiberoRoot::in_clone();
        root.tasks(Suite::LiberoObject)?
            .iter()
            .map(|t| Ok(Arc::new(TaskScene::load(&root, Suite::LiberoObject, t)?)))
            .collect()
    };
    SCENES
        .get_or_init(|| load().map_err(|e| format!("{e:#}")))
        .as_deref()
        .map_err(|e| anyhow!("{e}"))
}

/// Runs the expert from initial state `k` to success or the horizon; the
/// actions taken and whether it succeeded.
fn episode(env: &mut Env, k: usize) -> Result<(u32, bool)> {
    env.reset(k)?;
    let mut expert = Expert::new(env, ExpertConfig::default())?;
    for _ in 0..Suite::LiberoObject.horizon() {
        if env.step(&expert.act(env))?.success {
            return Ok((env.steps(), true));
        }
    }
    Ok((env.steps(), false))
}

#[test]
fn the_expert_puts_every_tasks_object_in_the_basket_from_liberos_first_states() -> Result<()> {
    let scenes = scenes()?;
    ensure!(scenes.len() == 10, "{} tasks", scenes.len());
    let mut failures = Vec::new();
    for scene in scenes {
        let mut env = Env::new(scene.clone())?;
        for k in 0..3 {
            let (steps, success) = episode(&mut env, k)?;
            if !success {
                failures.push(format!("{} state {k} ({steps} actions)", scene.name));
            }
        }
    }
    ensure!(failures.is_empty(), "the expert failed on {failures:?}");
    Ok(())
}

#[test]
fn an_episode_is_the_same_to_the_bit_each_time_and_in_any_environment() -> Result<()> {
    let scene = &scenes()?[6];
    let mut a = Env::new(scene.clone())?;
    let mut b = Env::new(scene.clone())?;
    // Another episode in between changes nothing.
    episode(&mut b, 4)?;
    let first = episode(&mut a, 1)?;
    let state_a = a.state();
    let second = episode(&mut b, 1)?;
    ensure!(first == second, "{first:?} then {second:?}");
    let same = state_a
        .iter()
        .zip(b.state())
        .all(|(x, y)| x.to_bits() == y.to_bits());
    ensure!(same, "the final states differ");
    Ok(())
}

#[test]
fn an_episode_starts_where_liberos_state_puts_it_after_five_zero_actions_and_unsolved() -> Result<()>
{
    for scene in scenes()? {
        let mut env = Env::new(scene.clone())?;
        for k in [0, 49] {
            env.reset(k)?;
            ensure!(env.steps() == 0);
            ensure!(!env.success(), "{} state {k} starts solved", scene.name);
            let row = scene.init_states.row(k);
            for (i, _) in scene.scene.objects.iter().enumerate() {
                let written = &row[scene.layout.object_qpos(i)][..3];
                let (pos, _) = env.object_pose(i);
                // LIBERO's sampler starts objects up to 3.8 cm into the
                // floor and they pop up (tests/scene.rs), in LIBERO as here;
                // across the floor they stay put.
                let moved = (0..2)
                    .map(|j| (pos[j] - written[j]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                ensure!(
                    moved < 0.01,
                    "{} state {k} object {i} moved {moved} m: {written:?} to {pos:?}",
                    scene.name
                );
            }
        }
        let err = env.reset(50).unwrap_err();
        ensure!(
            matches!(
                err,
                EnvError::NoSuchState {
                    states: 50,
                    asked: 50,
                    ..
                }
            ),
            "{err}"
        );
        let err = env
            .step(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
            .unwrap_err();
        ensure!(matches!(err, EnvError::NonFiniteAction { .. }), "{err}");
    }
    Ok(())
}

#[test]
fn drawn_placements_put_each_object_in_its_region_apart_and_the_expert_solves_them() -> Result<()> {
    let mut solved = 0;
    for scene in scenes()? {
        let regions = scene.init_regions()?;
        let mut env = Env::new(scene.clone())?;
        let mut other = Env::new(scene.clone())?;
        for draw in 0..3 {
            let start = env.reset_sampled(uniform(draw))?;
            // The same numbers draw the same state.
            let again = other.reset_sampled(uniform(draw))?;
            ensure!(
                start == again,
                "{}: draw {draw} differs when made again",
                scene.name
            );
            for (k, r) in regions.iter().enumerate() {
                let q = &start[scene.layout.object_qpos(k)];
                ensure!(
                    (r.x_min..=r.x_max).contains(&q[0]) && (r.y_min..=r.y_max).contains(&q[1]),
                    "{}: object {k} drawn at {q:?} outside {r:?}",
                    scene.name
                );
            }
            let model = &scene.model;
            let roots = model.body_rootid();
            let bodies = model.geom_bodyid();
            let objects: Vec<i32> = scene.ids.object_body.iter().map(|&b| roots[b]).collect();
            for c in env.data().contact() {
                let [a, b] = c.geom.map(|g| roots[bodies[g as usize] as usize]);
                ensure!(
                    a == b || !(objects.contains(&a) && objects.contains(&b)) || c.dist > -0.005,
                    "{}: two objects overlap by {:.4} m",
                    scene.name,
                    -c.dist
                );
            }
            let mut expert = Expert::new(&env, ExpertConfig::default())?;
            for _ in 0..Suite::LiberoObject.horizon() {
                if env.step(&expert.act(&env))?.success {
                    solved += 1;
                    break;
                }
            }
        }
    }
    // 30 drawn placements; the expert's rate on drawn ones is measured at
    // scale in docs/libero.md (0.95 or more on each task but tomato sauce).
    ensure!(
        solved >= 27,
        "the expert solved {solved} of 30 drawn placements"
    );
    Ok(())
}
