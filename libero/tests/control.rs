//! robosuite's OSC_POSE, the Panda gripper and LIBERO's goal predicates on
//! a composed LIBERO-Object scene in real MuJoCo 3.17.0, from LIBERO's first
//! initial state of the alphabet soup task.

use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow, ensure};
use ata_libero::bddl::{self, Formula, ObjectName, Predicate, PredicateKind, Problem};
use ata_libero::osc::{self, Mat3, Osc, SUBSTEPS, TorqueLimits, orientation_error};
use ata_libero::predicates::{Atom, Goal, SimState};
use ata_libero::scene::{self, ARM_INIT_QPOS, FINGER_JOINTS, Scene, TIMESTEP};
use ata_libero::sim::{Arm, Names, Sim, contact_geoms, id};
use ata_libero::{LiberoRoot, StateLayout, Suite, init_states};
use mujoco_rs::prelude::*;

const TASK: &str = "pick_up_the_alphabet_soup_and_place_it_in_the_basket";

struct Task {
    problem: Problem,
    scene: Scene,
    model: MjModel,
    /// LIBERO's initial state 0, `[time, qpos, qvel]`.
    state: Vec<f64>,
}

fn task() -> Result<&'static Task> {
    static TASK_ONCE: OnceLock<Result<Task, String>> = OnceLock::new();
    let load = || -> Result<Task> {
        let root = LiberoRoot::in_clone();
        root.check()?;
        let problem = bddl::parse_file(&root.bddl_file(Suite::LiberoObject, TASK))?;
        let scene = scene::compose(&root, &problem).context("while composing")?;
        let model = MjModel::from_xml_string(&scene.mjcf).context("while compiling")?;
        let states = init_states::load(&root.init_file(Suite::LiberoObject, TASK))?;
        Ok(Task {
            problem,
            scene,
            model,
            state: states.row(0).to_vec(),
        })
    };
    TASK_ONCE
        .get_or_init(|| load().map_err(|e| format!("{e:#}")))
        .as_ref()
        .map_err(|e| anyhow!("{e}"))
}

/// Data at LIBERO's initial state 0, forwarded.
fn initial(t: &'static Task) -> MjData<&'static MjModel> {
    let layout = StateLayout::free_objects(t.problem.objects.len());
    let mut data = MjData::new(&t.model);
    data.qpos_mut().copy_from_slice(&t.state[layout.qpos()]);
    data.qvel_mut().copy_from_slice(&t.state[layout.qvel()]);
    data.forward();
    data
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

fn norm(v: [f64; 3]) -> f64 {
    dist(v, [0.0; 3])
}

/// The angle between two rotations.
fn angle(a: &Mat3, b: &Mat3) -> f64 {
    // trace(a^T b) = 1 + 2 cos(theta)
    let tr: f64 = (0..3)
        .flat_map(|i| (0..3).map(move |j| a[j][i] * b[j][i]))
        .sum();
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

/// Zero action: the arm's delta is zero and the gripper holds.
const HOLD: [f64; 7] = [0.0; 7];

#[test]
fn the_model_gives_robosuites_torque_limits_and_the_rates_give_25_substeps() -> Result<()> {
    let t = task()?;
    let arm = Arm::new(&t.model)?;
    ensure!(arm.limits == TorqueLimits::PANDA, "{:?}", arm.limits);
    ensure!(arm.finger_ctrlrange == [[0.0, 0.04], [-0.04, 0.0]]);
    ensure!(t.model.opt().timestep == TIMESTEP);
    ensure!((1.0 / osc::CONTROL_FREQ / TIMESTEP).round() as usize == SUBSTEPS);
    ensure!(osc::KP == 150.0 && (osc::kd() - 2.0 * 150f64.sqrt()).abs() < 1e-12);
    // LIBERO's states do not start the arm at init_qpos, where robosuite
    // builds the controller (up to 0.03 rad off: they were recorded with
    // robosuite's default 0.02 rad noise), so the controller must be built
    // at init_qpos before the state is loaded (`Arm::panda_at_reset`).
    let layout = StateLayout::free_objects(t.problem.objects.len());
    let q = &t.state[layout.arm_qpos()];
    let off = q
        .iter()
        .zip(ARM_INIT_QPOS)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    ensure!(
        off > 1e-3 && off < 0.1,
        "state 0's arm is {off} rad from init_qpos"
    );
    Ok(())
}

#[test]
fn a_zero_action_holds_the_end_effector_within_a_millimetre_for_a_second() -> Result<()> {
    let t = task()?;
    let mut data = initial(t);
    let mut arm = Arm::new(&t.model)?;
    // The controller made where the arm is, as robosuite makes it on reset
    // (at LIBERO's initial states the arm is not at `init_qpos`, and a zero
    // rotation keeps the goal orientation of the reset pose: see the next
    // test). robosuite 1.4.0's own OSC_POSE on its Lift task, from reset,
    // holds the same way, to about 5e-12 m over these 20 actions
    // (libero/bench/robosuite_osc.py, with the `mujoco` 3.17.0 wheel).
    let start = arm.state(&data)?;
    let mut panda = arm.panda_here(&data)?;
    let mut worst = (0.0_f64, 0.0_f64);
    for _ in 0..20 {
        arm.act(&mut data, &mut panda, &HOLD, |_| {})?;
        data.forward();
        let s = arm.state(&data)?;
        worst.0 = worst.0.max(dist(s.ee_pos, start.ee_pos));
        worst.1 = worst.1.max(angle(&s.ee_ori, &start.ee_ori));
    }
    eprintln!(
        "zero action, 1 s: drift {:.6} m, {:.6} rad",
        worst.0, worst.1
    );
    ensure!(worst.0 < 1e-3, "drifted {} m", worst.0);
    ensure!(worst.1 < 0.01, "turned {} rad", worst.1);
    Ok(())
}

#[test]
fn a_goal_set_once_is_reached_within_two_millimetres_and_a_hundredth_of_a_radian_and_held_within_a_centimetre()
-> Result<()> {
    let t = task()?;
    let mut data = initial(t);
    let mut arm = Arm::new(&t.model)?;
    // Made where the arm is (see the zero-action test).
    let mut panda = arm.panda_here(&data)?;
    // Let the objects settle first (0.5 s of zero actions).
    for _ in 0..10 {
        arm.act(&mut data, &mut panda, &HOLD, |_| {})?;
    }
    for (delta, what) in [
        ([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], "+5 cm in x"),
        ([0.0, -1.0, 1.0, 0.0, 0.0, 0.0], "-5 cm in y, +5 cm in z"),
        ([0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "+0.5 rad about z"),
        ([0.0, 0.0, 0.0, 0.6, 0.0, 0.0], "+0.3 rad about x"),
    ] {
        data.forward();
        let s0 = arm.state(&data)?;
        let before = panda.osc.goal_ori();
        panda.osc.set_goal(&s0, &delta);
        let (goal_pos, goal_ori) = (panda.osc.goal_pos(), panda.osc.goal_ori());
        let scaled = Osc::scale_action(&delta);
        ensure!(dist(goal_pos, s0.ee_pos) - norm([scaled[0], scaled[1], scaled[2]]) < 1e-12);
        if delta[3..].iter().all(|&x| x == 0.0) {
            // robosuite's `set_goal` leaves the goal orientation alone.
            ensure!(
                goal_ori == before,
                "{what}: a zero rotation moved the goal orientation"
            );
        } else {
            let turn = angle(&goal_ori, &s0.ee_ori);
            ensure!(
                (turn - norm([scaled[3], scaled[4], scaled[5]])).abs() < 1e-5,
                "{what}: goal turns {turn}"
            );
        }
        // 1 s with the goal kept (no new set_goal), as within one long
        // action: the critically damped error e0 (1 + wt) exp(-wt),
        // w = sqrt(150), is 1.6 % of 5 cm (0.8 mm) at 0.5 s.
        let mut trace = Vec::new();
        for k in 0..20 * SUBSTEPS {
            arm.substep(&mut data, &mut panda, None)?;
            if k % SUBSTEPS == SUBSTEPS - 1 {
                data.forward();
                let s = arm.state(&data)?;
                trace.push((
                    dist(s.ee_pos, goal_pos),
                    norm(orientation_error(&goal_ori, &s.ee_ori)),
                ));
            }
        }
        eprintln!("{what}: error per 0.05 s {trace:.4?}");
        // Reached, then an overshoot from the coupling of position and
        // orientation that the uncoupled OSC leaves: robosuite 1.4.0's own
        // controller, +5 cm in x on its Lift task, comes within about 1 mm at
        // 0.45 s, overshoots to about 3.7 mm and is back at 1.1 mm at 1 s
        // (libero/bench/robosuite_osc.py).
        let closest = trace.iter().map(|e| e.0).fold(f64::INFINITY, f64::min);
        let widest = trace.iter().skip(10).map(|e| e.0).fold(0.0, f64::max);
        let ori = trace.iter().map(|e| e.1).fold(f64::INFINITY, f64::min);
        ensure!(
            closest < 2e-3,
            "{what}: never within {closest} m of the goal"
        );
        ensure!(
            widest < 1e-2,
            "{what}: {widest} m from the goal after 0.25 s"
        );
        ensure!(ori < 0.01, "{what}: never within {ori} rad of the goal");
    }
    Ok(())
}

#[test]
fn a_constant_action_moves_five_centimetres_a_step_at_most_along_its_axis() -> Result<()> {
    let t = task()?;
    let mut data = initial(t);
    let mut arm = Arm::new(&t.model)?;
    // Made where the arm is (see the zero-action test).
    let mut panda = arm.panda_here(&data)?;
    for _ in 0..10 {
        arm.act(&mut data, &mut panda, &HOLD, |_| {})?;
    }
    data.forward();
    let start = arm.state(&data)?;
    let mut xs = Vec::new();
    for _ in 0..6 {
        arm.act(
            &mut data,
            &mut panda,
            &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            |_| {},
        )?;
        data.forward();
        xs.push(arm.state(&data)?.ee_pos);
    }
    let moved: Vec<f64> = xs.iter().map(|p| p[0] - start.ee_pos[0]).collect();
    // The ideal the OSC aims at: a unit mass under kp (goal - x) - kd v,
    // the goal reset to x + 5 cm on each action, stepped as MuJoCo does.
    let (mut x, mut v, mut ideal) = (0.0_f64, 0.0_f64, Vec::new());
    for _ in 0..6 {
        let goal = x + 0.05;
        for _ in 0..SUBSTEPS {
            v += (osc::KP * (goal - x) - osc::kd() * v) * TIMESTEP;
            x += v * TIMESTEP;
        }
        ideal.push(x);
    }
    eprintln!("x after each +1 action: {moved:.4?}, the ideal {ideal:.4?}");
    let last = xs[xs.len() - 1];
    ensure!(
        moved.windows(2).all(|w| w[1] > w[0]),
        "x not increasing: {moved:?}"
    );
    // Short of the ideal by what the arm adds (joint damping, the
    // nullspace pull, the uncoupled position and orientation): robosuite
    // 1.4.0's own controller on its Lift task moves about 0.059 m in these
    // six actions from reset, 0.83 of the ideal 0.0716
    // (libero/bench/robosuite_osc.py; its reset adds joint noise).
    let ratio = moved[5] / ideal[5];
    ensure!(
        (0.6..=1.0).contains(&ratio),
        "moved {:.4} m, {ratio:.2} of the ideal",
        moved[5]
    );
    let sideways =
        ((last[1] - start.ee_pos[1]).powi(2) + (last[2] - start.ee_pos[2]).powi(2)).sqrt();
    // robosuite's own: about 8 mm off the axis in these six actions on Lift.
    ensure!(sideways < 0.02, "moved {sideways} m off the x axis");
    Ok(())
}

#[test]
fn the_gripper_closes_on_plus_one_and_opens_on_minus_one() -> Result<()> {
    let t = task()?;
    let mut data = initial(t);
    let mut arm = Arm::new(&t.model)?;
    let mut panda = arm.panda_at_reset(&mut data)?;
    let fingers = |d: &MjData<&MjModel>| -> Result<[f64; 2]> {
        let a = id(&t.model, MjtObjBase::mjOBJ_JOINT, FINGER_JOINTS[0])?;
        let b = id(&t.model, MjtObjBase::mjOBJ_JOINT, FINGER_JOINTS[1])?;
        Ok([
            d.qpos()[t.model.jnt_qposadr()[a] as usize],
            d.qpos()[t.model.jnt_qposadr()[b] as usize],
        ])
    };
    // From mid-range, 100 physics steps (4 actions) reach the closed target
    // and 200 (8) the open one; 4 more actions let the fingers follow.
    for (grip, actions, want, what) in [
        (1.0, 8, 0.0, "closed"),
        (-1.0, 12, 0.04, "open"),
        (1.0, 12, 0.0, "closed again"),
    ] {
        for _ in 0..actions {
            arm.act(
                &mut data,
                &mut panda,
                &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, grip],
                |_| {},
            )?;
        }
        let f = fingers(&data)?;
        eprintln!("{what}: fingers {f:?}");
        ensure!(
            (f[0] - want).abs() < 2e-3 && (f[1] + want).abs() < 2e-3,
            "{what}: fingers at {f:?}"
        );
    }
    Ok(())
}

#[test]
fn in_the_basket_is_false_on_the_floor_and_true_once_dropped_into_it() -> Result<()> {
    let t = task()?;
    let goal = Goal::resolve(&t.problem, &Names(&t.model))?;
    let [Atom::InRegion { object, region }] = goal.atoms() else {
        return Err(anyhow!(
            "LIBERO-Object's goal is one In: {:?}",
            goal.atoms()
        ));
    };
    let basket = id(&t.model, MjtObjBase::mjOBJ_BODY, "basket_1_main")?;
    ensure!(region.parent.map(|b| b.0) == Some(basket));
    ensure!(region.site.0 == id(&t.model, MjtObjBase::mjOBJ_SITE, "basket_1_contain_region")?);
    let geoms = contact_geoms(&t.model);
    let mut data = initial(t);
    let mut arm = Arm::new(&t.model)?;
    let mut panda = arm.panda_at_reset(&mut data)?;
    for _ in 0..10 {
        arm.act(&mut data, &mut panda, &HOLD, |_| {})?;
    }
    data.forward();
    ensure!(
        !goal.satisfied(&Sim {
            data: &data,
            geoms: &geoms
        }),
        "the soup starts in the basket"
    );

    // The init's (On soup floor_target_object_region) holds at rest.
    let mut on_floor = t.problem.clone();
    on_floor.goal = Formula::And(vec![Formula::Atom(Predicate {
        kind: PredicateKind::On,
        args: vec![
            ObjectName("alphabet_soup_1".into()),
            ObjectName("floor_target_object_region".into()),
        ],
        line: 0,
    })]);
    let on_floor = Goal::resolve(&on_floor, &Names(&t.model))?;
    let sim = Sim {
        data: &data,
        geoms: &geoms,
    };
    eprintln!("soup at rest {:?}", data.xpos()[object.0]);
    ensure!(
        on_floor.satisfied(&sim),
        "the soup is not On its floor region at rest"
    );

    // Put the soup 5 cm above the contain region's centre, keep its
    // rotation, and let it fall in and settle (0.5 s).
    let site = data.site_xpos()[region.site.0];
    let joint = id(&t.model, MjtObjBase::mjOBJ_JOINT, &t.scene.objects[0].joint)?;
    let (qa, va) = (
        t.model.jnt_qposadr()[joint] as usize,
        t.model.jnt_dofadr()[joint] as usize,
    );
    data.qpos_mut()[qa..qa + 3].copy_from_slice(&[site[0], site[1], site[2] + 0.05]);
    data.qvel_mut()[va..va + 6].fill(0.0);
    for _ in 0..10 {
        arm.act(&mut data, &mut panda, &HOLD, |_| {})?;
    }
    data.forward();
    let sim = Sim {
        data: &data,
        geoms: &geoms,
    };
    eprintln!(
        "soup in basket {:?}, site {:?}",
        data.xpos()[object.0],
        data.site_xpos()[region.site.0]
    );
    ensure!(
        goal.satisfied(&sim),
        "the soup dropped into the basket is not In it"
    );
    ensure!(
        !on_floor.satisfied(&sim),
        "the soup is still On the floor region"
    );
    ensure!(
        sim.touching(*object, region.parent.context("parent")?),
        "the soup does not touch the basket"
    );
    Ok(())
}
