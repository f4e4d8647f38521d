//! One simulated episode at a time: reset to a task and seed, step with
//! 7-D delta end-effector actions, observe, detect success.
//!
//! One file past 500 lines on purpose: the model's ids, the task variants,
//! observation and step all index the same MuJoCo model and data, and a
//! reader checks a step against the observation it produces here.

use std::sync::Arc;

use ata_common::dataset::{ObjectStateRecord, ObservationRecord};
use ata_common::rng::Rng;
use mujoco_rs::prelude::*;

use super::math::{Quat, Vec3, quat_from_rotvec, quat_from_yaw, quat_mul, quat_normalize};
use super::objects::OBJECTS;
use super::render::{Cameras, Images, RenderError};
use super::scene::{self, BASKET_FLOOR, BASKET_INNER, CONTROL_DT, FINGER_OPEN, TIMESTEP};
use super::suite::{BASKET_XY, ImageObs, SuiteConfig, Task};

/// Metres moved by a translation action of 1.0 in one control step.
pub const POS_SCALE: f64 = 0.05;
/// Radians turned by a rotation action of 1.0 in one control step.
pub const ROT_SCALE: f64 = 0.5;
/// Physics steps per control step.
pub const SUBSTEPS: usize = (CONTROL_DT / TIMESTEP + 0.5) as usize;
/// Where the end effector starts, above the middle of the table.
pub const HOME: Vec3 = [0.0, -0.05, super::suite::LOW_HOME];
/// Workspace the end-effector target is clamped to.
const WORKSPACE: [[f64; 2]; 3] = [[-0.35, 0.35], [-0.4, 0.45], [-0.005, 0.4]];
/// Containment region above the basket floor, metres: an object's origin
/// below this height and inside the walls is in the basket.
pub const CONTAINMENT_HEIGHT: f64 = 0.10;
/// Physics steps run at reset so that objects settle onto the table.
const SETTLE_STEPS: usize = 50;

/// Why the simulator could not be built or stepped.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the suite's MJCF does not compile")]
    Model(#[from] MjModelError),
    #[error("the suite's model lacks {kind} {name:?}")]
    MissingElement { kind: &'static str, name: String },
    #[error("action {action:?} is not finite")]
    NonFiniteAction { action: [f64; 7] },
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// Indices into the compiled model, looked up once by name.
#[derive(Debug, Clone)]
struct ModelIds {
    gripper_body: usize,
    gripper_qpos: usize,
    gripper_dof: usize,
    gripper_mocap: usize,
    basket_mocap: usize,
    finger_qpos: [usize; 2],
    finger_dof: [usize; 2],
    /// Per object slot: body id, free-joint qpos address, dof address.
    object_body: Vec<usize>,
    object_qpos: Vec<usize>,
    object_dof: Vec<usize>,
    /// Geoms of the gripper (palm and fingers): contact with them means held.
    gripper_geoms: Vec<usize>,
}

/// The compiled suite: one per process, shared by every environment. Each
/// task steps a variant of it in which the four objects it does not use
/// take no part in the physics (no contacts; gravity compensated, so they
/// rest where they are parked): the same elements and indices, only the
/// task's own six objects collide.
#[derive(Debug)]
pub struct SuiteModel {
    model: Arc<MjModel>,
    /// Per task, in [`OBJECTS`] order.
    per_task: Vec<Arc<MjModel>>,
    ids: ModelIds,
}

fn lookup(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    model
        .name_to_id(kind, name)
        .ok_or_else(|| SimError::MissingElement {
            kind: match kind {
                MjtObjBase::mjOBJ_BODY => "body",
                MjtObjBase::mjOBJ_JOINT => "joint",
                _ => "element",
            },
            name: name.to_owned(),
        })
}

impl SuiteModel {
    pub fn new() -> Result<Arc<Self>, SimError> {
        let model = MjModel::from_xml_string(&scene::mjcf())?;
        let body = |name: &str| lookup(&model, MjtObjBase::mjOBJ_BODY, name);
        let joint = |name: &str| lookup(&model, MjtObjBase::mjOBJ_JOINT, name);
        let qpos = |j: usize| model.jnt_qposadr()[j] as usize;
        let dof = |j: usize| model.jnt_dofadr()[j] as usize;
        let mocap = |b: usize| model.body_mocapid()[b] as usize;

        let gripper_body = body("gripper")?;
        let gripper_joint = joint("gripper_joint")?;
        let fingers = [joint("finger_left")?, joint("finger_right")?];
        let finger_bodies = [body("finger_left")?, body("finger_right")?];
        let mut object_body = Vec::new();
        let mut object_qpos = Vec::new();
        let mut object_dof = Vec::new();
        for o in &OBJECTS {
            let name = scene::body_name(o);
            object_body.push(body(&name)?);
            let j = joint(&format!("{name}_joint"))?;
            object_qpos.push(qpos(j));
            object_dof.push(dof(j));
        }
        let gripper_geoms = model
            .geom_bodyid()
            .iter()
            .enumerate()
            .filter(|(_, b)| {
                let b = **b as usize;
                b == gripper_body || finger_bodies.contains(&b)
            })
            .map(|(g, _)| g)
            .collect();
        let ids = ModelIds {
            gripper_body,
            gripper_qpos: qpos(gripper_joint),
            gripper_dof: dof(gripper_joint),
            gripper_mocap: mocap(body("gripper_target")?),
            basket_mocap: mocap(body("basket")?),
            finger_qpos: fingers.map(qpos),
            finger_dof: fingers.map(dof),
            object_body,
            object_qpos,
            object_dof,
            gripper_geoms,
        };
        let per_task = Task::all()
            .map(|task| Arc::new(task_variant(&model, &ids, task)))
            .collect();
        Ok(Arc::new(Self {
            model: Arc::new(model),
            per_task,
            ids,
        }))
    }

    /// The whole suite, every object colliding (what is drawn).
    pub fn model(&self) -> &Arc<MjModel> {
        &self.model
    }

    /// The model `task`'s episodes step.
    pub fn task_model(&self, task: Task) -> &Arc<MjModel> {
        &self.per_task[task.target]
    }
}

/// `model` with the objects absent from `task` out of the physics: their
/// geoms collide with nothing and gravity is compensated on their bodies.
fn task_variant(model: &MjModel, ids: &ModelIds, task: Task) -> MjModel {
    let mut variant = model.clone();
    let present = task.present_slots();
    for (slot, &body) in ids.object_body.iter().enumerate() {
        if present.contains(&slot) {
            continue;
        }
        variant.body_gravcomp_mut()[body] = 1.0;
        variant.body_contype_mut()[body] = 0;
        variant.body_conaffinity_mut()[body] = 0;
        let geoms: Vec<usize> = (0..model.geom_bodyid().len())
            .filter(|&g| model.geom_bodyid()[g] as usize == body)
            .collect();
        for g in geoms {
            variant.geom_contype_mut()[g] = 0;
            variant.geom_conaffinity_mut()[g] = 0;
        }
    }
    variant
}

/// Full-precision observation; [`Observation::record`] gives the stored form.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub ee_pos: Vec3,
    pub ee_quat: Quat,
    pub fingers: [f64; 2],
    pub objects: Vec<ObjectState>,
    /// Camera images, when the suite is configured for them.
    pub images: Option<Images>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectState {
    pub pos: Vec3,
    pub quat: Quat,
    pub present: bool,
}

impl Observation {
    pub fn record(&self) -> ObservationRecord {
        let f3 = |v: Vec3| v.map(|x| x as f32);
        let f4 = |v: Quat| v.map(|x| x as f32);
        ObservationRecord {
            ee_pos: f3(self.ee_pos),
            ee_quat: f4(self.ee_quat),
            fingers: self.fingers.map(|x| x as f32),
            objects: self
                .objects
                .iter()
                .map(|o| ObjectStateRecord {
                    pos: f3(o.pos),
                    quat: f4(o.quat),
                    present: o.present,
                })
                .collect(),
        }
    }
}

/// What one control step produced.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutcome {
    pub obs: Observation,
    /// The target is in the basket and no longer held.
    pub success: bool,
    /// Success, or the horizon reached.
    pub done: bool,
}

/// The low-level command an action becomes: what the physics is driven with.
/// The benchmark replays these on a bare MuJoCo loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub mocap_pos: Vec3,
    pub mocap_quat: Quat,
    pub finger_ctrl: f64,
}

/// One environment: owns its `MjData`, shares the model.
pub struct Env {
    suite: Arc<SuiteModel>,
    data: MjData<Arc<MjModel>>,
    config: SuiteConfig,
    task: Task,
    /// Slots on the table this episode.
    present: [bool; OBJECTS.len()],
    basket_xy: [f64; 2],
    step: u32,
    cameras: Option<Cameras>,
}

/// An environment that renders nothing, so that it may move between
/// threads: a rollout steps many of these side by side.
#[derive(Debug)]
pub struct StateEnv(Env);

// SAFETY: `cameras` (an EGL context, tied to threads) is the only field of
// `Env` that is not `Send`; a `StateEnv` is made only from an `Env` whose
// `cameras` is `None`, and an `Env` never gains cameras after `Env::new`.
// The rest (`MjData` of an `Arc<MjModel>`, plain values) is `Send`.
#[allow(unsafe_code)]
unsafe impl Send for StateEnv {}

impl StateEnv {
    pub fn env(&self) -> &Env {
        &self.0
    }

    pub fn env_mut(&mut self) -> &mut Env {
        &mut self.0
    }
}

impl Env {
    /// This environment as a [`StateEnv`], or itself back when it renders.
    pub fn into_state(self) -> Result<StateEnv, Box<Self>> {
        if self.cameras.is_some() {
            Err(Box::new(self))
        } else {
            Ok(StateEnv(self))
        }
    }
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("task", &self.task)
            .field("step", &self.step)
            .finish_non_exhaustive()
    }
}

impl Env {
    /// An environment; with image observations configured, this opens its
    /// offscreen renderer and fails if no OpenGL context can be had.
    pub fn new(suite: Arc<SuiteModel>, config: SuiteConfig) -> Result<Self, SimError> {
        let data = MjData::new(suite.model.clone());
        let cameras = match config.images {
            ImageObs::Off => None,
            ImageObs::Rgb => Some(Cameras::new(&suite.model)?),
        };
        Ok(Self {
            suite,
            data,
            config,
            task: Task { target: 0 },
            present: [false; OBJECTS.len()],
            basket_xy: BASKET_XY,
            step: 0,
            cameras,
        })
    }

    pub fn config(&self) -> &SuiteConfig {
        &self.config
    }

    pub fn task(&self) -> Task {
        self.task
    }

    pub fn basket_xy(&self) -> [f64; 2] {
        self.basket_xy
    }

    pub fn step_index(&self) -> u32 {
        self.step
    }

    /// Read access for the Foxglove recorder and the benchmark.
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// Write access for the benchmark's bare MuJoCo loop.
    pub(crate) fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// Mocap index of the gripper target, for the benchmark's bare loop.
    pub(crate) fn gripper_mocap(&self) -> usize {
        self.suite.ids.gripper_mocap
    }

    pub fn suite(&self) -> &Arc<SuiteModel> {
        &self.suite
    }

    /// Starts an episode of `task`; everything random comes from `seed`.
    pub fn reset(&mut self, task: Task, seed: u64) -> Result<Observation, SimError> {
        let ids = self.suite.ids.clone();
        let cfg = self.config.clone();
        let mut rng = Rng::new(seed);
        let model = self.suite.task_model(task);
        if !std::ptr::eq(self.data.model(), &**model) {
            self.data = MjData::new(model.clone());
        }
        self.data.reset();
        self.task = task;
        self.step = 0;
        self.present = [false; OBJECTS.len()];

        self.basket_xy = [
            BASKET_XY[0] + rng.symmetric(cfg.basket_jitter),
            BASKET_XY[1] + rng.symmetric(cfg.basket_jitter),
        ];
        self.data.mocap_pos_mut()[ids.basket_mocap] = [self.basket_xy[0], self.basket_xy[1], 0.0];

        let mut placements = vec![(task.target, task.target_spot(), cfg.target_jitter)];
        placements.extend(
            task.distractors()
                .iter()
                .map(|&(slot, spot)| (slot, spot, cfg.distractor_jitter)),
        );
        for (slot, object) in OBJECTS.iter().enumerate() {
            let pose = match placements.iter().find(|p| p.0 == slot) {
                Some(&(_, [x, y], jitter)) => {
                    self.present[slot] = true;
                    let p = [
                        x + rng.symmetric(jitter),
                        y + rng.symmetric(jitter),
                        object.rest_height(),
                    ];
                    (p, quat_from_yaw(rng.symmetric(cfg.yaw_jitter)))
                }
                None => (scene::parking_spot(slot), [1.0, 0.0, 0.0, 0.0]),
            };
            self.set_free_pose(ids.object_qpos[slot], pose.0, pose.1);
        }

        let home = [HOME[0], HOME[1], cfg.home_height];
        self.set_free_pose(ids.gripper_qpos, home, [1.0, 0.0, 0.0, 0.0]);
        self.data.mocap_pos_mut()[ids.gripper_mocap] = home;
        self.data.mocap_quat_mut()[ids.gripper_mocap] = [1.0, 0.0, 0.0, 0.0];
        for f in ids.finger_qpos {
            self.data.qpos_mut()[f] = FINGER_OPEN;
        }
        self.data.ctrl_mut().fill(FINGER_OPEN);
        self.data.forward();
        for _ in 0..SETTLE_STEPS {
            self.data.step();
        }
        self.observe()
    }

    fn set_free_pose(&mut self, qpos: usize, pos: Vec3, quat: Quat) {
        let q = self.data.qpos_mut();
        q[qpos..qpos + 3].copy_from_slice(&pos);
        q[qpos + 3..qpos + 7].copy_from_slice(&quat);
    }

    /// Moves an object by hand (tests, scripted setups): zero velocity.
    pub fn place_object(&mut self, slot: usize, pos: Vec3, quat: Quat) {
        let ids = &self.suite.ids;
        let (qpos, dof) = (ids.object_qpos[slot], ids.object_dof[slot]);
        self.set_free_pose(qpos, pos, quat);
        self.data.qvel_mut()[dof..dof + 6].fill(0.0);
        self.data.forward();
    }

    /// The command an action becomes in the current state (LIBERO's OSC_POSE
    /// semantics: a delta from the current end-effector pose).
    pub fn command(&self, action: &[f64; 7]) -> Result<Command, SimError> {
        if action.iter().any(|a| !a.is_finite()) {
            return Err(SimError::NonFiniteAction { action: *action });
        }
        let a = action.map(|x| x.clamp(-1.0, 1.0));
        let ids = &self.suite.ids;
        let ee = self.data.xpos()[ids.gripper_body];
        let q = self.data.xquat()[ids.gripper_body];
        let mut target = [0.0; 3];
        for i in 0..3 {
            target[i] = (ee[i] + POS_SCALE * a[i]).clamp(WORKSPACE[i][0], WORKSPACE[i][1]);
        }
        let turn = quat_from_rotvec([ROT_SCALE * a[3], ROT_SCALE * a[4], ROT_SCALE * a[5]]);
        Ok(Command {
            mocap_pos: target,
            mocap_quat: quat_normalize(quat_mul(turn, q)),
            finger_ctrl: FINGER_OPEN * (1.0 - a[6]) / 2.0,
        })
    }

    /// Drives the physics for one control step with `command`.
    pub fn apply(&mut self, command: &Command) {
        let ids = &self.suite.ids;
        let m = ids.gripper_mocap;
        self.data.mocap_pos_mut()[m] = command.mocap_pos;
        self.data.mocap_quat_mut()[m] = command.mocap_quat;
        self.data.ctrl_mut().fill(command.finger_ctrl);
        for _ in 0..SUBSTEPS {
            self.data.step();
        }
    }

    /// One 20 Hz control step.
    pub fn step(&mut self, action: &[f64; 7]) -> Result<StepOutcome, SimError> {
        let command = self.command(action)?;
        self.apply(&command);
        self.step += 1;
        let success = self.success();
        Ok(StepOutcome {
            obs: self.observe()?,
            success,
            done: success || self.step >= self.config.horizon,
        })
    }

    /// Position of an object's origin relative to the basket's, and whether
    /// that is inside the containment region.
    pub fn in_basket(&self, slot: usize) -> bool {
        let p = self.data.xpos()[self.suite.ids.object_body[slot]];
        let dx = p[0] - self.basket_xy[0];
        let dy = p[1] - self.basket_xy[1];
        dx.abs() < BASKET_INNER[0]
            && dy.abs() < BASKET_INNER[1]
            && p[2] > BASKET_FLOOR
            && p[2] < BASKET_FLOOR + CONTAINMENT_HEIGHT
    }

    /// Whether any gripper geom touches an object slot.
    pub fn touching_gripper(&self, slot: usize) -> bool {
        let ids = &self.suite.ids;
        let body = ids.object_body[slot] as i32;
        let bodies = self.suite.model.geom_bodyid();
        self.data.contact().iter().any(|c| {
            let (g1, g2) = (c.geom[0] as usize, c.geom[1] as usize);
            (bodies[g1] == body && ids.gripper_geoms.contains(&g2))
                || (bodies[g2] == body && ids.gripper_geoms.contains(&g1))
        })
    }

    /// The task's success: target in the basket and released.
    pub fn success(&self) -> bool {
        self.in_basket(self.task.target) && !self.touching_gripper(self.task.target)
    }

    /// The observation of the current state (rendering images if configured).
    pub fn observe(&mut self) -> Result<Observation, SimError> {
        let images = match &mut self.cameras {
            Some(cameras) => Some(cameras.render(&mut self.data)?),
            None => None,
        };
        Ok(Observation {
            images,
            ..self.observe_state()
        })
    }

    fn observe_state(&self) -> Observation {
        let ids = &self.suite.ids;
        let xpos = self.data.xpos();
        let xquat = self.data.xquat();
        let qpos = self.data.qpos();
        Observation {
            ee_pos: xpos[ids.gripper_body],
            ee_quat: xquat[ids.gripper_body],
            fingers: ids.finger_qpos.map(|a| qpos[a]),
            objects: (0..OBJECTS.len())
                .map(|slot| {
                    if self.present[slot] {
                        ObjectState {
                            pos: xpos[ids.object_body[slot]],
                            quat: xquat[ids.object_body[slot]],
                            present: true,
                        }
                    } else {
                        ObjectState {
                            pos: [0.0; 3],
                            quat: [1.0, 0.0, 0.0, 0.0],
                            present: false,
                        }
                    }
                })
                .collect(),
            images: None,
        }
    }

    /// Linear speed of the gripper plus the speeds of its fingers: near zero
    /// once a grasp has closed.
    pub fn gripper_speed(&self) -> f64 {
        let ids = &self.suite.ids;
        let v = self.data.qvel();
        let g = ids.gripper_dof;
        let lin = (v[g] * v[g] + v[g + 1] * v[g + 1] + v[g + 2] * v[g + 2]).sqrt();
        lin + ids.finger_dof.iter().map(|&d| v[d].abs()).sum::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::objects::Family;

    fn env() -> Env {
        Env::new(SuiteModel::new().unwrap(), SuiteConfig::default()).unwrap()
    }

    #[test]
    fn reset_is_deterministic_and_seed_dependent() {
        let mut a = env();
        let mut b = env();
        let task = Task::from_name("butter").unwrap();
        let oa = a.reset(task, 11).unwrap();
        let ob = b.reset(task, 11).unwrap();
        assert_eq!(oa, ob);
        // A reset in between another episode changes nothing.
        a.reset(Task::from_name("milk").unwrap(), 3).unwrap();
        a.step(&[0.3, 0.0, -0.5, 0.0, 0.0, 0.2, 1.0]).unwrap();
        assert_eq!(a.reset(task, 11).unwrap(), oa);
        assert_ne!(b.reset(task, 12).unwrap(), oa);
    }

    #[test]
    fn scene_layout_follows_the_task() {
        let mut e = env();
        for task in Task::all() {
            let obs = e.reset(task, 5).unwrap();
            let present: Vec<usize> = (0..OBJECTS.len())
                .filter(|&s| obs.objects[s].present)
                .collect();
            assert_eq!(present.len(), 1 + super::super::suite::DISTRACTORS);
            let target = obs.objects[task.target];
            let spot = task.target_spot();
            assert!(target.present);
            assert!(
                (target.pos[0] - spot[0]).abs() < 0.02 && (target.pos[1] - spot[1]).abs() < 0.02
            );
            // Settled on the table, not fallen over.
            assert!(
                (target.pos[2] - task.object().rest_height()).abs() < 0.005,
                "{task:?} {target:?}"
            );
            assert!(!e.success());
        }
    }

    #[test]
    fn success_needs_the_target_inside_the_basket() {
        let mut e = env();
        let task = Task::from_name("milk").unwrap();
        e.reset(task, 0).unwrap();
        let [bx, by] = e.basket_xy();
        let h = task.object().rest_height();
        // On the table beside the basket: no.
        e.place_object(task.target, [bx + 0.15, by, h], [1.0, 0.0, 0.0, 0.0]);
        assert!(!e.in_basket(task.target) && !e.success());
        // High above the basket: no.
        e.place_object(task.target, [bx, by, 0.3], [1.0, 0.0, 0.0, 0.0]);
        assert!(!e.in_basket(task.target));
        // Resting inside: yes, and it stays a success after a step.
        e.place_object(
            task.target,
            [bx + 0.02, by - 0.01, BASKET_FLOOR + h],
            [1.0, 0.0, 0.0, 0.0],
        );
        assert!(e.success());
        let out = e.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
        assert!(out.success && out.done);
        // A distractor in the basket is not the task's success.
        e.reset(task, 0).unwrap();
        let other = task.distractors()[0].0;
        e.place_object(
            other,
            [bx, by, BASKET_FLOOR + OBJECTS[other].rest_height()],
            [1.0, 0.0, 0.0, 0.0],
        );
        assert!(e.in_basket(other) && !e.success());
    }

    #[test]
    fn actions_move_the_end_effector_by_their_scale() {
        let mut e = env();
        let start = e.reset(Task::from_name("ketchup").unwrap(), 1).unwrap();
        let mut obs = start.clone();
        for _ in 0..4 {
            obs = e.step(&[0.5, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap().obs;
        }
        let dx = obs.ee_pos[0] - start.ee_pos[0];
        // Four steps of 2.5 cm, less the tracking lag of the weld.
        assert!(dx > 0.08 && dx < 0.105, "moved {dx}");
        assert!((obs.ee_pos[2] - start.ee_pos[2]).abs() < 0.01);
        // Closing the gripper with nothing in it closes the fingers.
        for _ in 0..10 {
            obs = e.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]).unwrap().obs;
        }
        assert!(obs.fingers.iter().all(|&f| f < 0.003), "{:?}", obs.fingers);
        assert!(e.gripper_speed() < 0.05);
    }

    #[test]
    fn absent_objects_change_no_present_objects_trajectory() {
        use crate::sim::{Expert, ExpertConfig};
        let task = Task::from_name("butter").unwrap();
        let absent: Vec<usize> = (0..OBJECTS.len())
            .filter(|s| !task.present_slots().contains(s))
            .collect();
        assert_eq!(absent.len(), 4);
        // The expert's whole episode, once with the absent objects parked
        // and once with them heaped together in mid-air, overlapping: every
        // observation the same, to the bit, and no contact of theirs.
        let episode = |heap: bool| {
            let mut e = env();
            let mut obs = e.reset(task, 21).unwrap();
            if heap {
                for (k, &slot) in absent.iter().enumerate() {
                    e.place_object(
                        slot,
                        [1.0, 1.0, -0.5 + 0.01 * k as f64],
                        [1.0, 0.0, 0.0, 0.0],
                    );
                }
            }
            let bodies = e.suite.model.geom_bodyid().to_vec();
            let absent_bodies: Vec<i32> = absent
                .iter()
                .map(|&s| e.suite.ids.object_body[s] as i32)
                .collect();
            let mut expert = Expert::new(ExpertConfig::default(), 21);
            let mut trace = vec![obs.clone()];
            for _ in 0..300 {
                let out = e.step(&expert.act(&e, &obs)).unwrap();
                for c in e.data().contact() {
                    let pair = [bodies[c.geom[0] as usize], bodies[c.geom[1] as usize]];
                    assert!(!pair.iter().any(|b| absent_bodies.contains(b)), "{pair:?}");
                }
                obs = out.obs;
                trace.push(obs.clone());
                if out.done {
                    assert!(out.success);
                    break;
                }
            }
            trace
        };
        let parked = episode(false);
        assert!(
            parked.len() > 50,
            "the expert finished in {} steps",
            parked.len()
        );
        assert!(parked == episode(true), "a present object moved otherwise");
    }

    #[test]
    fn non_finite_actions_are_refused() {
        let mut e = env();
        e.reset(Task::from_name("milk").unwrap(), 0).unwrap();
        let err = e
            .step(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .unwrap_err();
        assert!(matches!(err, SimError::NonFiniteAction { .. }));
    }

    #[test]
    fn object_sizes_follow_libero_families() {
        for o in &OBJECTS {
            let [x, y, z] = o.extents;
            match o.family {
                Family::Can => assert!((x - 0.06).abs() < 0.005 && (z - 0.075).abs() < 0.005),
                Family::Carton => assert!((x - 0.053).abs() < 0.003 && (z - 0.12).abs() < 0.005),
                Family::FlatBox => assert!(
                    (z - 0.02).abs() < 0.003
                        && (y - 0.045).abs() < 0.003
                        && (x - 0.08).abs() < 0.005
                ),
                Family::Bottle => assert!((0.11..=0.14).contains(&z)),
            }
        }
    }
}
