//! The scripted expert on LIBERO-Object, per task: success and mean length,
//! from LIBERO's initial states 0..STATES or, with `SAMPLED=1`, from as many
//! drawn placements; `VERBOSE=1` traces every action.
//!
//! `cargo run -p ata-libero --example expert -- [STATES] [TASK-SUBSTRING]`
//! (the worker's `suite check --suite libero-object` is the same loop).

use std::sync::Arc;
use std::time::Instant;

use ata_libero::env::{Env, TaskScene, uniform_from};
use ata_libero::expert::{Expert, ExpertConfig};
use ata_libero::{LiberoRoot, Suite};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let states: usize = args.get(1).map_or(Ok(5), |s| s.parse())?;
    let filter = args.get(2);
    let verbose = std::env::var("VERBOSE").is_ok();
    let sampled = std::env::var("SAMPLED").is_ok();
    let root = LiberoRoot::in_clone();
    let suite = Suite::LiberoObject;
    for name in root.tasks(suite)? {
        if filter.is_some_and(|f| !name.contains(f.as_str())) {
            continue;
        }
        let scene = Arc::new(TaskScene::load(&root, suite, &name)?);
        let target = scene.target;
        let mut env = Env::new(scene)?;
        let (mut wins, mut steps) = (0, 0);
        let started = Instant::now();
        for k in 0..states {
            if sampled {
                env.reset_sampled(uniform_from(k as u64))?;
            } else {
                env.reset(k)?;
            }
            let mut expert = Expert::new(&env, ExpertConfig::default())?;
            let mut success = false;
            for t in 0..suite.horizon() {
                let a = expert.act(&env);
                if verbose {
                    println!(
                        "  {t} {:?} ee {:.3?} fingers {:.3?} object {:.3?} touching {} action {a:.2?}",
                        expert.phase(),
                        env.ee_pos(),
                        env.fingers(),
                        env.object_pose(target).0,
                        env.touching_gripper(target),
                    );
                    let m = &env.task().model;
                    let name = |g: i32| {
                        let b = m.geom_bodyid()[g as usize] as usize;
                        m.id_to_name(mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, b)
                            .unwrap_or("?")
                            .to_string()
                    };
                    for c in env.data().contact() {
                        let [a, b] = c.geom.map(name);
                        if a.starts_with("robot")
                            || a.starts_with("gripper")
                            || b.starts_with("robot")
                            || b.starts_with("gripper")
                        {
                            println!("    contact {a} {b} {:.4}", c.dist);
                        }
                    }
                }
                if env.step(&a)?.success {
                    success = true;
                    break;
                }
            }
            if success {
                wins += 1;
                steps += env.steps();
            } else {
                println!("  {k} failed in phase {:?}", expert.phase());
            }
        }
        println!(
            "{name}: {wins}/{states}, mean length {:.0}, {:.1} s",
            f64::from(steps) / f64::from(wins.max(1)),
            started.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
