//! One LIBERO task as an environment: its scene composed and compiled once
//! ([`TaskScene`]), episodes stepped on it ([`Env`]) as LIBERO's evaluation
//! steps them. An episode starts from one of LIBERO's initial states
//! (`set_init_state`, then five zero actions, `lifelong/metric.py`), each
//! action is robosuite's OSC_POSE and Panda gripper over 25 physics steps,
//! and success is the problem's goal (`_check_success`).
//!
//! ```no_run
//! use std::sync::Arc;
//! use ata_libero::env::{Env, TaskScene};
//! use ata_libero::{LiberoRoot, Suite};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let root = LiberoRoot::in_clone();
//! let task = "pick_up_the_milk_and_place_it_in_the_basket";
//! let scene = Arc::new(TaskScene::load(&root, Suite::LiberoObject, task)?);
//! let mut env = Env::new(scene)?;
//! env.reset(0)?; // LIBERO's initial state 0
//! let outcome = env.step(&[0.0, 0.0, -0.5, 0.0, 0.0, 0.0, -1.0])?;
//! assert!(!outcome.success);
//! # Ok(()) }
//! ```

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::bddl::{self, BddlError, Problem};
use crate::init_states::{self, InitStates, InitStatesError};
use crate::osc::{ARM_DOFS, Command, Panda};
use crate::predicates::{ContactGeoms, Goal, PredicateError};
use crate::scene::{self, FINGER_JOINTS, Scene, SceneError};
use crate::sim::{self, Arm, Names, Sim, SimError};
use crate::{LiberoError, LiberoRoot, StateLayout, Suite};

/// Zero actions LIBERO's evaluation runs after loading an initial state,
/// "for initial physics simulation" (`lifelong/metric.py`); not counted as
/// episode steps.
pub const SETTLE_ACTIONS: usize = 5;

/// Why a task could not be loaded or stepped.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(transparent)]
    Root(#[from] LiberoError),
    #[error("reading the task file")]
    Bddl(#[from] BddlError),
    #[error("composing the scene")]
    Scene(#[from] SceneError),
    #[error("compiling the composed scene")]
    Model(#[from] MjModelError),
    #[error("reading the initial states")]
    InitStates(#[from] InitStatesError),
    #[error("resolving the goal")]
    Goal(#[from] PredicateError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("{task}: its initial states have {found} columns, its scene {expected}")]
    Layout {
        task: String,
        found: usize,
        expected: usize,
    },
    #[error("{task} has {states} initial states; state {asked} was asked for")]
    NoSuchState {
        task: String,
        states: usize,
        asked: usize,
    },
    #[error("{task} names no object of interest that its scene holds")]
    NoTarget { task: String },
    #[error("action {action:?} is not finite")]
    NonFiniteAction { action: [f64; 7] },
    #[error("{task}: object {object} has no `On` region in :init to be placed in")]
    NoInitRegion { task: String, object: String },
    #[error("{task}: no placement of its objects without overlap in {tries} draws")]
    NoPlacement { task: String, tries: u32 },
}

/// Numbers in [0, 1) from `seed`, for [`Env::reset_sampled`] where the
/// caller has no generator of its own (the tests, the example): a xorshift
/// whose state SplitMix64 mixes from the seed, so nearby seeds give
/// unrelated streams (unmixed, seeds 0, 1, 2 drew nearly the same
/// placements). The worker draws from its own seeded generator.
pub fn uniform_from(seed: u64) -> impl FnMut() -> f64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    let mut x = (z ^ (z >> 31)) | 1;
    move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Draws a [`Env::reset_sampled`] makes before it gives up.
pub const PLACEMENT_TRIES: u32 = 100;
/// Overlap between two objects that a drawn placement tolerates, metres.
const PLACEMENT_OVERLAP: f64 = 0.002;

/// One task, compiled: shared by every environment of it.
#[derive(Debug)]
pub struct TaskScene {
    pub suite: Suite,
    /// The BDDL file's stem, LIBERO's task name.
    pub name: String,
    pub problem: Problem,
    pub scene: Scene,
    pub model: Arc<MjModel>,
    pub init_states: InitStates,
    pub layout: StateLayout,
    pub goal: Goal,
    /// Index into `scene.objects` of the object the task moves: the first
    /// object of interest that is not where it goes (`basket_1`).
    pub target: usize,
    /// The model's ids, looked up once.
    pub ids: Ids,
    geoms: ContactGeoms,
}

/// Model indices the environment and the expert read.
#[derive(Debug, Clone)]
pub struct Ids {
    pub eef_site: usize,
    /// Per scene object: its `_main` body.
    pub object_body: Vec<usize>,
    /// The two finger joints' qpos addresses.
    pub finger_qpos: [usize; 2],
    /// The two finger bodies (the closing axis runs between them).
    pub finger_body: [usize; 2],
    /// Per body: the geoms of the gripper (hand and fingers) for contact.
    pub gripper_bodies: Vec<usize>,
}

impl TaskScene {
    /// Reads, composes and compiles `task` of `suite` from `root`.
    pub fn load(root: &LiberoRoot, suite: Suite, task: &str) -> Result<Self, EnvError> {
        root.check()?;
        let problem = bddl::parse_file(&root.bddl_file(suite, task))?;
        let scene = scene::compose(root, &problem)?;
        let model = MjModel::from_xml_string(&scene.mjcf)?;
        let init_states = init_states::load(&root.init_file(suite, task))?;
        let layout = StateLayout::free_objects(problem.objects.len());
        let expected = 1 + model.ffi().nq as usize + model.ffi().nv as usize;
        if init_states.cols() != layout.cols() || layout.cols() != expected {
            return Err(EnvError::Layout {
                task: task.to_owned(),
                found: init_states.cols(),
                expected,
            });
        }
        let goal = Goal::resolve(&problem, &Names(&model))?;
        let target = problem
            .obj_of_interest
            .iter()
            .filter(|name| {
                // The container a goal puts things in is itself of interest.
                !goal_region_parents(&problem).contains(name)
            })
            .find_map(|name| scene.objects.iter().position(|o| &o.name == name))
            .ok_or_else(|| EnvError::NoTarget {
                task: task.to_owned(),
            })?;
        let body = |name: &str| sim::id(&model, MjtObjBase::mjOBJ_BODY, name);
        let joint = |name: &str| sim::id(&model, MjtObjBase::mjOBJ_JOINT, name);
        let object_body = scene
            .objects
            .iter()
            .map(|o| body(&o.body))
            .collect::<Result<_, _>>()?;
        let finger_qpos = [
            model.jnt_qposadr()[joint(FINGER_JOINTS[0])?] as usize,
            model.jnt_qposadr()[joint(FINGER_JOINTS[1])?] as usize,
        ];
        let finger_body = [
            model.jnt_bodyid()[joint(FINGER_JOINTS[0])?] as usize,
            model.jnt_bodyid()[joint(FINGER_JOINTS[1])?] as usize,
        ];
        let hand = body("robot0_right_hand")?;
        let gripper_bodies = (0..model.ffi().nbody as usize)
            .filter(|&b| descends_from(&model, b, hand))
            .collect();
        let ids = Ids {
            eef_site: sim::id(&model, MjtObjBase::mjOBJ_SITE, scene::EEF_SITE)?,
            object_body,
            finger_qpos,
            finger_body,
            gripper_bodies,
        };
        let geoms = sim::contact_geoms(&model);
        Ok(Self {
            suite,
            name: task.to_owned(),
            problem,
            scene,
            model: Arc::new(model),
            init_states,
            layout,
            goal,
            target,
            ids,
            geoms,
        })
    }

    /// The instruction, the BDDL's `:language` as LIBERO's task name spells
    /// it (underscores to spaces), which is what LIBERO's policies read.
    pub fn instruction(&self) -> String {
        self.name.replace('_', " ")
    }
}

impl TaskScene {
    /// Each object's rectangle of the floor, from its `(On object region)`
    /// in `:init`, in scene order.
    pub fn init_regions(&self) -> Result<Vec<crate::bddl::Rect>, EnvError> {
        self.scene
            .objects
            .iter()
            .map(|o| {
                let missing = || EnvError::NoInitRegion {
                    task: self.name.clone(),
                    object: o.name.0.clone(),
                };
                let p = self
                    .problem
                    .init
                    .iter()
                    .find(|p| {
                        p.kind == crate::bddl::PredicateKind::On && p.args.first() == Some(&o.name)
                    })
                    .ok_or_else(missing)?;
                let region = self
                    .problem
                    .regions
                    .iter()
                    .find(|r| p.args.get(1).is_some_and(|a| r.key() == a.0))
                    .ok_or_else(missing)?;
                region.ranges.first().copied().ok_or_else(missing)
            })
            .collect()
    }

    /// A start state drawn as LIBERO places its objects (not one of its 50
    /// evaluation states): each object's position uniform in the rectangle
    /// of its `:init` region, its height and orientation, the arm and the
    /// fingers those of initial state 0. `uniform` gives numbers in [0, 1).
    pub fn draw_state(&self, mut uniform: impl FnMut() -> f64) -> Result<Vec<f64>, EnvError> {
        let regions = self.init_regions()?;
        let mut state = self.init_states.row(0).to_vec();
        for (k, r) in regions.iter().enumerate() {
            let q = self.layout.object_qpos(k);
            state[q.start] = r.x_min + (r.x_max - r.x_min) * uniform();
            state[q.start + 1] = r.y_min + (r.y_max - r.y_min) * uniform();
        }
        Ok(state)
    }
}

/// Objects whose regions the goal names (`basket_1` of
/// `basket_1_contain_region`).
fn goal_region_parents(problem: &Problem) -> Vec<&crate::bddl::ObjectName> {
    let atoms = problem.goal.atoms();
    problem
        .objects
        .iter()
        .map(|o| &o.name)
        .filter(|name| {
            atoms.iter().any(|p| {
                p.args
                    .iter()
                    .skip(1)
                    .any(|a| a.0.starts_with(&format!("{}_", name.0)))
            })
        })
        .collect()
}

fn descends_from(model: &MjModel, mut body: usize, ancestor: usize) -> bool {
    loop {
        if body == ancestor {
            return true;
        }
        if body == 0 {
            return false;
        }
        body = model.body_parentid()[body] as usize;
    }
}

/// What one action produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outcome {
    /// The goal holds (LIBERO's `done`).
    pub success: bool,
}

/// One episode at a time of one task: owns its `MjData`, shares the scene.
pub struct Env {
    task: Arc<TaskScene>,
    data: MjData<Arc<MjModel>>,
    arm: Arm,
    panda: Panda,
    steps: u32,
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("task", &self.task.name)
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

impl Env {
    /// An environment of `task`; call [`Env::reset`] to start an episode.
    pub fn new(task: Arc<TaskScene>) -> Result<Self, EnvError> {
        let mut data = MjData::new(task.model.clone());
        let mut arm = Arm::new(&task.model)?;
        data.forward();
        let panda = arm.panda_here(&data)?;
        Ok(Self {
            task,
            data,
            arm,
            panda,
            steps: 0,
        })
    }

    pub fn task(&self) -> &Arc<TaskScene> {
        &self.task
    }

    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// Write access for a benchmark's bare loop; an episode goes on
    /// correctly only from a [`Env::reset`].
    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// Actions taken since the reset.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Starts an episode from LIBERO's initial state `state` of the task.
    pub fn reset(&mut self, state: usize) -> Result<(), EnvError> {
        let states = &self.task.init_states;
        if state >= states.rows() {
            return Err(EnvError::NoSuchState {
                task: self.task.name.clone(),
                states: states.rows(),
                asked: state,
            });
        }
        let row = states.row(state).to_vec();
        self.reset_to(&row)
    }

    /// Starts an episode from a drawn placement ([`TaskScene::draw_state`]),
    /// drawing again while two objects overlap; the state it started from.
    pub fn reset_sampled(
        &mut self,
        mut uniform: impl FnMut() -> f64,
    ) -> Result<Vec<f64>, EnvError> {
        let layout = self.task.layout;
        let roots = self.task.model.body_rootid().to_vec();
        let bodies = self.task.model.geom_bodyid().to_vec();
        let objects: Vec<i32> = self
            .task
            .ids
            .object_body
            .iter()
            .map(|&b| roots[b])
            .collect();
        for _ in 0..PLACEMENT_TRIES {
            let state = self.task.draw_state(&mut uniform)?;
            self.data.qpos_mut().copy_from_slice(&state[layout.qpos()]);
            self.data.qvel_mut().copy_from_slice(&state[layout.qvel()]);
            self.data.forward();
            let clash = self.data.contact().iter().any(|c| {
                let [a, b] = c.geom.map(|g| roots[bodies[g as usize] as usize]);
                a != b
                    && objects.contains(&a)
                    && objects.contains(&b)
                    && c.dist < -PLACEMENT_OVERLAP
            });
            if !clash {
                self.reset_to(&state)?;
                return Ok(state);
            }
        }
        Err(EnvError::NoPlacement {
            task: self.task.name.clone(),
            tries: PLACEMENT_TRIES,
        })
    }

    /// Starts an episode from a flattened `[time, qpos, qvel]` state, as
    /// LIBERO's `set_init_state` does: robosuite resets the controller at
    /// the arm's `init_qpos` first, so that is where it is made.
    pub fn reset_to(&mut self, state: &[f64]) -> Result<(), EnvError> {
        let layout = self.task.layout;
        if state.len() != layout.cols() {
            return Err(EnvError::Layout {
                task: self.task.name.clone(),
                found: state.len(),
                expected: layout.cols(),
            });
        }
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(&state[layout.qpos()]);
        self.data.qvel_mut().copy_from_slice(&state[layout.qvel()]);
        self.data.forward();
        self.panda = self.arm.panda_at_reset(&mut self.data)?;
        for _ in 0..SETTLE_ACTIONS {
            self.arm
                .act(&mut self.data, &mut self.panda, &[0.0; 7], |_| {})?;
        }
        self.data.forward();
        self.steps = 0;
        Ok(())
    }

    /// One 20 Hz action: `[dx dy dz dax day daz grip]` in [-1, 1].
    pub fn step(&mut self, action: &[f64; 7]) -> Result<Outcome, EnvError> {
        self.step_with(action, |_| {})
    }

    /// [`Env::step`], each physics step's controls shown to `on_substep`
    /// (the benchmark replays them on a bare `mj_step` loop).
    pub fn step_with(
        &mut self,
        action: &[f64; 7],
        on_substep: impl FnMut(&Command),
    ) -> Result<Outcome, EnvError> {
        if action.iter().any(|a| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction { action: *action });
        }
        self.arm
            .act(&mut self.data, &mut self.panda, action, on_substep)?;
        // The observation and the predicates read positions of the state
        // the step ended in, as robosuite's `sim.forward()` after stepping.
        self.data.forward();
        self.steps += 1;
        Ok(Outcome {
            success: self.success(),
        })
    }

    /// LIBERO's success: every goal atom holds.
    pub fn success(&self) -> bool {
        self.task.goal.satisfied(&Sim {
            data: &self.data,
            geoms: &self.task.geoms,
        })
    }

    /// The grip site's position.
    pub fn ee_pos(&self) -> [f64; 3] {
        self.data.site_xpos()[self.task.ids.eef_site]
    }

    /// The grip site's rotation matrix, rows first.
    pub fn ee_mat(&self) -> [[f64; 3]; 3] {
        let m = self.data.site_xmat()[self.task.ids.eef_site];
        [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]]
    }

    /// The two finger joints, metres (open: +0.04 and -0.04).
    pub fn fingers(&self) -> [f64; 2] {
        self.task.ids.finger_qpos.map(|a| self.data.qpos()[a])
    }

    /// The seven arm joints.
    pub fn arm_qpos(&self) -> [f64; ARM_DOFS] {
        std::array::from_fn(|i| self.data.qpos()[i])
    }

    /// Scene object `k`'s position and quaternion (w x y z).
    pub fn object_pose(&self, k: usize) -> ([f64; 3], [f64; 4]) {
        let b = self.task.ids.object_body[k];
        (self.data.xpos()[b], self.data.xquat()[b])
    }

    /// Whether a gripper geom touches scene object `k`.
    pub fn touching_gripper(&self, k: usize) -> bool {
        let ids = &self.task.ids;
        let object = self.task.model.body_rootid()[ids.object_body[k]];
        let bodies = self.task.model.geom_bodyid();
        let roots = self.task.model.body_rootid();
        self.data.contact().iter().any(|c| {
            let [a, b] = [c.geom[0] as usize, c.geom[1] as usize].map(|g| bodies[g] as usize);
            (roots[a] == object && ids.gripper_bodies.contains(&b))
                || (roots[b] == object && ids.gripper_bodies.contains(&a))
        })
    }

    /// The flattened `[time, qpos, qvel]` state, LIBERO's layout.
    pub fn state(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.task.layout.cols());
        out.push(self.data.ffi().time);
        out.extend_from_slice(self.data.qpos());
        out.extend_from_slice(self.data.qvel());
        out
    }
}
