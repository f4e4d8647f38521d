//! The composed LIBERO-Object scenes in real MuJoCo 3.17.0: they compile to
//! LIBERO's state layout under robosuite's names, every one of the 500
//! initial states loads as it is, its objects lie in their regions and
//! apart, and they come to rest where they were put.

use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow, ensure};
use ata_libero::bddl::{self, PredicateKind, Problem, Rect};
use ata_libero::scene::{
    self, ARM_ACTUATORS, ARM_JOINTS, CAMERAS, FINGER_ACTUATORS, FINGER_INIT_QPOS, FINGER_JOINTS,
    IMAGE_SIZE, Scene,
};
use ata_libero::{LiberoRoot, StateLayout, Suite, init_states};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

/// How far outside its BDDL rectangle an object may lie, metres: LIBERO's
/// sampler keeps objects inside, except the basket, whose 2 cm `bin_region`
/// is narrower than the basket and is sampled up to 0.5 cm outside
/// (docs/libero.md, "The crate").
const REGION_TOLERANCE: f64 = 0.01;
/// Deepest contact allowed between two bodies that are not the floor, metres.
/// Objects never touch each other or the robot in LIBERO's states (measured:
/// no such contact at all); 5 mm leaves room for the margin of a contact
/// that just touches.
const PENETRATION: f64 = 0.005;
/// Deepest object-floor contact in an initial state, metres. LIBERO's
/// sampler puts each body at `z = 0.01 - 0.035 - bottom_site.z` whatever the
/// object's rotation, so objects start up to 3.8 cm into the floor (measured
/// 0.0377) and pop out on the first steps, in LIBERO as here.
const FLOOR_PENETRATION: f64 = 0.04;
/// Physics steps to rest: 10 control steps of 25 (0.5 s). LIBERO's
/// evaluation steps 5 zero actions (`lifelong/metric.py`), 125 steps, during
/// which objects are still falling back from that pop; all are still by
/// about 200 (measured).
const SETTLE_STEPS: usize = 250;
/// At rest: slower than 1 cm/s, and within 1 cm (xy) of where they started.
const REST_SPEED: f64 = 0.01;
const REST_DRIFT: f64 = 0.01;
/// Every how many-th initial state is stepped to rest (0, 5, 10, ...).
const SETTLE_EVERY: usize = 5;

fn root() -> Result<LiberoRoot> {
    let root = LiberoRoot::in_clone();
    root.check()?;
    Ok(root)
}

struct Task {
    name: String,
    problem: Problem,
    scene: Scene,
    model: MjModel,
}

fn task(root: &LiberoRoot, name: &str) -> Result<Task> {
    let problem = bddl::parse_file(&root.bddl_file(Suite::LiberoObject, name))
        .with_context(|| format!("while parsing {name}"))?;
    let scene =
        scene::compose(root, &problem).with_context(|| format!("while composing {name}"))?;
    let model = MjModel::from_xml_string(&scene.mjcf)
        .with_context(|| format!("while compiling the scene of {name}"))?;
    Ok(Task {
        name: name.to_string(),
        problem,
        scene,
        model,
    })
}

/// The ten tasks, composed and compiled once for all tests (about 0.5 s of
/// compiling each).
fn tasks() -> Result<&'static [Task]> {
    static TASKS: OnceLock<Result<Vec<Task>, String>> = OnceLock::new();
    let compile = || -> Result<Vec<Task>> {
        let root = root()?;
        let names = root.tasks(Suite::LiberoObject)?;
        ensure!(
            names.len() == 10,
            "LIBERO-Object has 10 tasks, found {}",
            names.len()
        );
        names.iter().map(|n| task(&root, n)).collect()
    };
    TASKS
        .get_or_init(|| compile().map_err(|e| format!("{e:#}")))
        .as_deref()
        .map_err(|e| anyhow!("{e}"))
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize> {
    model
        .name_to_id(kind, name)
        .with_context(|| format!("the model has no {kind:?} {name}"))
}

/// The rectangle of the floor region an `On` predicate of `:init` puts
/// `object` in.
fn region_of(problem: &Problem, object: &str) -> Result<Rect> {
    let p = problem
        .init
        .iter()
        .find(|p| p.kind == PredicateKind::On && p.args[0].0 == object)
        .with_context(|| format!("no (On {object} ...) in :init"))?;
    let region = problem
        .regions
        .iter()
        .find(|r| r.key() == p.args[1].0)
        .with_context(|| format!("no region {}", p.args[1]))?;
    region
        .ranges
        .first()
        .copied()
        .context("a floor region has a rectangle")
}

fn inside(r: &Rect, p: [f64; 3], tolerance: f64) -> bool {
    p[0] > r.x_min - tolerance
        && p[0] < r.x_max + tolerance
        && p[1] > r.y_min - tolerance
        && p[1] < r.y_max + tolerance
}

#[test]
fn every_task_compiles_to_liberos_layout_under_robosuites_names() -> Result<()> {
    for t in tasks()? {
        let m = &t.model;
        let n = &t.name;
        let layout = StateLayout::free_objects(t.problem.objects.len());
        ensure!(
            m.ffi().nq == 58 && m.ffi().nv == 51,
            "{n}: nq {} nv {}",
            m.ffi().nq,
            m.ffi().nv
        );
        ensure!(layout.qpos().len() == 58 && layout.qvel().len() == 51);
        let joint = |name: &str| id(m, MjtObjBase::mjOBJ_JOINT, name);
        for (i, name) in ARM_JOINTS.iter().chain(&FINGER_JOINTS).enumerate() {
            let j = joint(name)?;
            ensure!(
                m.jnt_qposadr()[j] as usize == i && m.jnt_dofadr()[j] as usize == i,
                "{n}: {name}"
            );
        }
        ensure!(t.scene.objects.len() == t.problem.objects.len());
        for (k, (o, declared)) in t.scene.objects.iter().zip(&t.problem.objects).enumerate() {
            ensure!(o.name == declared.name, "{n}: objects out of BDDL order");
            let j = joint(&o.joint)?;
            let qpos = layout.object_qpos(k);
            ensure!(
                m.jnt_qposadr()[j] as usize == qpos.start - 1,
                "{n}: {} qpos",
                o.joint
            );
            ensure!(
                m.jnt_dofadr()[j] as usize == 9 + 6 * k,
                "{n}: {} dof",
                o.joint
            );
            ensure!(m.jnt_bodyid()[j] as usize == id(m, MjtObjBase::mjOBJ_BODY, &o.body)?);
        }
        // Actuators: the seven torque motors, then the two finger servos.
        ensure!(m.ffi().nu == 9, "{n}: nu {}", m.ffi().nu);
        for (a, (name, target)) in ARM_ACTUATORS
            .iter()
            .zip(&ARM_JOINTS)
            .chain(FINGER_ACTUATORS.iter().zip(&FINGER_JOINTS))
            .enumerate()
        {
            ensure!(id(m, MjtObjBase::mjOBJ_ACTUATOR, name)? == a, "{n}: {name}");
            ensure!(
                m.actuator_trnid()[a][0] as usize == joint(target)?,
                "{n}: {name} drives {target}"
            );
        }
        // robosuite's joint settings: LIBERO's damping, RobotModel's
        // frictionloss 0.1 and armature 5 / (i + 1), the gripper's own.
        let damping = [0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01, 100.0, 100.0];
        for (d, damping) in damping.iter().enumerate() {
            let armature = if d < 7 { 5.0 / (d as f64 + 1.0) } else { 1.0 };
            let friction = if d < 7 { 0.1 } else { 1.0 };
            ensure!(
                (m.dof_damping()[d] - damping).abs() < 1e-12
                    && (m.dof_armature()[d] - armature).abs() < 1e-12
                    && (m.dof_frictionloss()[d] - friction).abs() < 1e-12,
                "{n}: dof {d}"
            );
        }
        // base.xml's options and robosuite's timestep.
        let opt = m.opt();
        ensure!(
            opt.timestep == 0.002 && opt.impratio == 20.0 && opt.density == 1.2,
            "{n}: options"
        );
        ensure!(opt.cone == MjtCone::mjCONE_ELLIPTIC as i32, "{n}: cone");
        ensure!(
            opt.integrator == MjtIntegrator::mjINT_EULER as i32,
            "{n}: integrator"
        );
        ensure!(opt.gravity == [0.0, 0.0, -9.81], "{n}: gravity");
        // LIBERO's cameras: agentview moved by the floor problem, the eye in
        // the hand from robot.xml.
        for c in CAMERAS {
            id(m, MjtObjBase::mjOBJ_CAMERA, c)?;
        }
        let agentview = id(m, MjtObjBase::mjOBJ_CAMERA, "agentview")?;
        ensure!(m.cam_pos()[agentview] == [0.8965773716836134, 5.216182733499864e-07, 0.65]);
        let base = id(m, MjtObjBase::mjOBJ_BODY, "robot0_base")?;
        ensure!(m.body_pos()[base] == [-0.6, 0.0, 0.0], "{n}: robot base");
        let hand = id(m, MjtObjBase::mjOBJ_BODY, "robot0_right_hand")?;
        let gripper = id(m, MjtObjBase::mjOBJ_BODY, "gripper0_right_gripper")?;
        ensure!(
            m.body_parentid()[gripper] as usize == hand,
            "{n}: gripper on the hand"
        );
        // The region sites on the floor and the basket's contain region.
        // bin_region is (-0.01 0.25 0.01 0.27): a TargetZone box of those
        // half extents, 0.007 high, centred 2 cm above the floor.
        let bin = id(m, MjtObjBase::mjOBJ_SITE, "floor_bin_region")?;
        let close = |a: [f64; 3], b: [f64; 3]| (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12);
        ensure!(
            close(m.site_pos()[bin], [0.0, 0.26, 0.02]),
            "{n}: bin_region at {:?}",
            m.site_pos()[bin]
        );
        ensure!(
            close(m.site_size()[bin], [0.01, 0.01, 0.007]),
            "{n}: bin_region size"
        );
        id(m, MjtObjBase::mjOBJ_SITE, "basket_1_contain_region")?;
    }
    Ok(())
}

#[test]
fn all_500_initial_states_load_as_written_in_their_regions_apart_and_come_to_rest() -> Result<()> {
    let root = root()?;
    let mut loaded = 0;
    let mut settled = 0;
    for t in tasks()? {
        let m = &t.model;
        let n = &t.name;
        let states = init_states::load(&root.init_file(Suite::LiberoObject, n))?;
        let layout = StateLayout::free_objects(t.problem.objects.len());
        ensure!(
            states.cols() == layout.cols(),
            "{n}: {} columns",
            states.cols()
        );
        let floor = id(m, MjtObjBase::mjOBJ_GEOM, "floor")?;
        let bodies = t
            .scene
            .objects
            .iter()
            .map(|o| id(m, MjtObjBase::mjOBJ_BODY, &o.body))
            .collect::<Result<Vec<_>>>()?;
        let regions = t
            .scene
            .objects
            .iter()
            .map(|o| region_of(&t.problem, &o.name.0))
            .collect::<Result<Vec<_>>>()?;
        let mut data = MjData::new(m);
        for (s, row) in states.iter().enumerate() {
            let (qpos, qvel) = (&row[layout.qpos()], &row[layout.qvel()]);
            data.qpos_mut().copy_from_slice(qpos);
            data.qvel_mut().copy_from_slice(qvel);
            data.forward();
            ensure!(
                data.qpos() == qpos && data.qvel() == qvel,
                "{n} state {s}: read back differs"
            );
            for (k, (&b, r)) in bodies.iter().zip(&regions).enumerate() {
                let p = data.xpos()[b];
                let q = &row[layout.object_qpos(k)];
                // The free joint moves its body's origin: the body is where
                // the state says, by name.
                ensure!(
                    (0..3).all(|i| (p[i] - q[i]).abs() < 1e-12),
                    "{n} state {s}: {} at {p:?}, qpos {q:?}",
                    t.scene.objects[k].body
                );
                ensure!(
                    inside(r, p, REGION_TOLERANCE),
                    "{n} state {s}: {} at {p:?} outside {r:?}",
                    t.scene.objects[k].name
                );
            }
            for c in data.contact() {
                let on_floor = c.geom.contains(&(floor as i32));
                let limit = if on_floor {
                    FLOOR_PENETRATION
                } else {
                    PENETRATION
                };
                ensure!(
                    c.dist >= -limit,
                    "{n} state {s}: geoms {:?} {:?} overlap by {:.4} m",
                    m.id_to_name(MjtObjBase::mjOBJ_GEOM, c.geom[0] as usize),
                    m.id_to_name(MjtObjBase::mjOBJ_GEOM, c.geom[1] as usize),
                    -c.dist
                );
            }
            loaded += 1;
            if s % SETTLE_EVERY != 0 {
                continue;
            }
            let start: Vec<[f64; 3]> = bodies.iter().map(|&b| data.xpos()[b]).collect();
            for _ in 0..SETTLE_STEPS {
                // Hold the arm as OSC does with a zero action (gravity and
                // Coriolis compensation) and the fingers where they are.
                let bias: Vec<f64> = data.qfrc_bias()[..7].to_vec();
                data.ctrl_mut()[..7].copy_from_slice(&bias);
                data.ctrl_mut()[7..9].copy_from_slice(&FINGER_INIT_QPOS);
                data.step();
            }
            for (k, &b) in bodies.iter().enumerate() {
                let name = &t.scene.objects[k].name;
                let p = data.xpos()[b];
                let v = &data.qvel()[9 + 6 * k..9 + 6 * k + 3];
                let speed = v.iter().map(|x| x * x).sum::<f64>().sqrt();
                let drift = ((p[0] - start[k][0]).powi(2) + (p[1] - start[k][1]).powi(2)).sqrt();
                ensure!(
                    speed < REST_SPEED,
                    "{n} state {s}: {name} still moving at {speed:.4} m/s"
                );
                ensure!(
                    drift < REST_DRIFT,
                    "{n} state {s}: {name} slid {drift:.4} m"
                );
                ensure!(
                    inside(&regions[k], p, REGION_TOLERANCE),
                    "{n} state {s}: {name} left its region"
                );
            }
            for c in data.contact() {
                ensure!(
                    c.dist >= -PENETRATION,
                    "{n} state {s}: at rest, a contact {:.4} m deep",
                    -c.dist
                );
            }
            let arm = &data.qpos()[..7];
            ensure!(
                arm.iter()
                    .zip(&qpos[..7])
                    .all(|(a, b)| (a - b).abs() < 0.01),
                "{n} state {s}: the held arm moved: {arm:?}"
            );
            settled += 1;
        }
    }
    ensure!(
        loaded == 500 && settled == 100,
        "loaded {loaded}, settled {settled}"
    );
    Ok(())
}

fn distinct_colours(rgb: &[u8]) -> usize {
    let mut seen: Vec<&[u8]> = rgb.chunks_exact(3).collect();
    seen.sort_unstable();
    seen.dedup();
    seen.len()
}

#[test]
fn both_cameras_render_the_scene_at_128() -> Result<()> {
    let root = root()?;
    let t = task(
        &root,
        "pick_up_the_alphabet_soup_and_place_it_in_the_basket",
    )?;
    let states = init_states::load(&root.init_file(Suite::LiberoObject, &t.name))?;
    let layout = StateLayout::free_objects(t.problem.objects.len());
    let mut data = MjData::new(&t.model);
    data.qpos_mut()
        .copy_from_slice(&states.row(0)[layout.qpos()]);
    data.forward();
    let mut renderer = MjRenderer::builder()
        .width(IMAGE_SIZE as u32)
        .height(IMAGE_SIZE as u32)
        .build(&t.model)
        .context("while opening an offscreen (EGL) context")?;
    // robosuite hides the collision geoms (group 0) in its cameras.
    renderer.opts_mut().geomgroup[0] = 0;
    let mut images = Vec::new();
    for c in CAMERAS {
        renderer.set_camera(MjvCamera::new_fixed(id(
            &t.model,
            MjtObjBase::mjOBJ_CAMERA,
            c,
        )?));
        renderer.sync_data(&mut data)?;
        renderer.render()?;
        let rgb = renderer.rgb_flat().context("no RGB image")?.to_vec();
        ensure!(rgb.len() == IMAGE_SIZE * IMAGE_SIZE * 3);
        ensure!(
            distinct_colours(&rgb) > 50,
            "{c}: {} colours",
            distinct_colours(&rgb)
        );
        images.push(rgb);
    }
    ensure!(images[0] != images[1], "both cameras see the same picture");
    Ok(())
}
