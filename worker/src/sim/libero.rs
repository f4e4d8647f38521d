//! LIBERO-Object in the worker: [`ata_libero`]'s environment behind the
//! observations, outcomes and task ids the policy, the datasets and the
//! evaluations already use, so they change only where the suite is named.
//!
//! A task id is LIBERO-Object's object (`milk` is
//! `pick_up_the_milk_and_place_it_in_the_basket`); the ten object slots of
//! an observation are the same ten objects, by name, each present when the
//! task's scene holds it. The basket is not a slot, as in the look-alike.
//! Evaluation trial k starts from LIBERO's initial state k; demonstrations
//! start from placements drawn from each object's region.

use std::sync::{Arc, OnceLock};

use ata_libero::env::{Env as LiberoEnv, EnvError, TaskScene};
use ata_libero::expert::{Expert as LiberoExpert, ExpertConfig as LiberoExpertConfig, ExpertError};
use ata_libero::{LiberoRoot, Suite};

use super::env::{ObjectState, Observation, StepOutcome};
use super::math::quat_from_mat;
use super::objects::OBJECTS;
use super::render::{Cameras, RenderError};
use super::suite::{ImageObs, Task};

/// Why LIBERO could not be loaded or stepped.
#[derive(Debug, thiserror::Error)]
pub enum LiberoError {
    #[error("LIBERO task {task}")]
    Env {
        task: String,
        #[source]
        source: EnvError,
    },
    #[error(transparent)]
    Expert(#[from] ExpertError),
    #[error("LIBERO task {task}'s cameras")]
    Render {
        task: String,
        #[source]
        source: RenderError,
    },
    #[error("{0}")]
    Load(String),
}

/// The ten LIBERO-Object tasks, each loaded on first use and shared.
#[derive(Debug)]
pub struct LiberoSuite {
    root: LiberoRoot,
    suite: Suite,
    scenes: [OnceLock<Result<Arc<TaskScene>, String>>; OBJECTS.len()],
}

impl LiberoSuite {
    /// LIBERO-Object from `$ATA_LIBERO_DIR`, else the clone's
    /// `.deps/libero-0.1.1`.
    pub fn object() -> Result<Arc<Self>, LiberoError> {
        let root = LiberoRoot::located();
        root.check().map_err(|e| LiberoError::Load(e.to_string()))?;
        Ok(Arc::new(Self {
            root,
            suite: Suite::LiberoObject,
            scenes: std::array::from_fn(|_| OnceLock::new()),
        }))
    }

    /// LIBERO-Object, loaded once per process and shared by its jobs.
    pub fn shared() -> Result<Arc<Self>, LiberoError> {
        static SHARED: OnceLock<Result<Arc<LiberoSuite>, String>> = OnceLock::new();
        SHARED
            .get_or_init(|| Self::object().map_err(|e| e.to_string()))
            .clone()
            .map_err(LiberoError::Load)
    }

    /// LIBERO's name of `task`.
    pub fn task_name(task: Task) -> String {
        format!(
            "pick_up_the_{}_and_place_it_in_the_basket",
            task.object().name
        )
    }

    /// The compiled scene of `task`.
    pub fn scene(&self, task: Task) -> Result<Arc<TaskScene>, LiberoError> {
        self.scenes[task.target]
            .get_or_init(|| {
                TaskScene::load(&self.root, self.suite, &Self::task_name(task))
                    .map(Arc::new)
                    .map_err(|e| format!("{:#}", anyhow::Error::from(e)))
            })
            .clone()
            .map_err(LiberoError::Load)
    }

    /// Actions an episode may take.
    pub fn horizon(&self) -> u32 {
        self.suite.horizon()
    }
}

/// Where an episode starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// LIBERO's initial state k (evaluation trial k).
    State(usize),
    /// A placement drawn from the objects' regions with this seed.
    Drawn(u64),
}

/// One environment of the suite: the current task's [`LiberoEnv`] and the
/// slot of each of its scene objects.
#[derive(Debug)]
pub struct LiberoWorld {
    suite: Arc<LiberoSuite>,
    task: Task,
    env: Option<LiberoEnv>,
    /// Per slot of [`OBJECTS`]: the scene object holding it, if any.
    slots: [Option<usize>; OBJECTS.len()],
    /// Whether observations carry the agentview and eye-in-hand images.
    images: ImageObs,
    /// Their renderer, for the current task's model.
    cameras: Option<Cameras>,
}

/// A LIBERO environment that renders nothing, so that it may move between
/// threads: an evaluation steps many of these side by side.
#[derive(Debug)]
pub struct LiberoState(LiberoWorld);

// SAFETY: `cameras` (an EGL context, tied to threads) is the only field of
// `LiberoWorld` that is not `Send`; a `LiberoState` is made only from a
// world made with `ImageObs::Off`, which never makes cameras. The rest
// (LIBERO's environment, an `Arc` of the shared suite, plain values) is
// `Send`.
#[allow(unsafe_code)]
unsafe impl Send for LiberoState {}

impl LiberoState {
    pub fn world_mut(&mut self) -> &mut LiberoWorld {
        &mut self.0
    }
}

impl LiberoWorld {
    pub fn new(suite: Arc<LiberoSuite>) -> Self {
        Self::with_images(suite, ImageObs::Off)
    }

    /// An environment whose observations carry LIBERO's two camera images
    /// (128 x 128 RGB, top row first) when `images` asks for them.
    pub fn with_images(suite: Arc<LiberoSuite>, images: ImageObs) -> Self {
        Self {
            suite,
            task: Task { target: 0 },
            env: None,
            slots: [None; OBJECTS.len()],
            images,
            cameras: None,
        }
    }

    pub fn task(&self) -> Task {
        self.task
    }

    /// Whether its observations carry camera images.
    pub fn images(&self) -> ImageObs {
        self.images
    }

    /// This world as a [`LiberoState`], or itself back when it renders.
    pub fn into_state(self) -> Result<LiberoState, Box<Self>> {
        if self.images == ImageObs::Off {
            Ok(LiberoState(self))
        } else {
            Err(Box::new(self))
        }
    }

    /// Actions an episode may take.
    pub fn horizon(&self) -> u32 {
        self.suite.horizon()
    }

    /// The current episode's environment, once reset.
    pub fn env(&self) -> Option<&LiberoEnv> {
        self.env.as_ref()
    }

    fn error(&self, source: EnvError) -> LiberoError {
        LiberoError::Env {
            task: LiberoSuite::task_name(self.task),
            source,
        }
    }

    /// Starts an episode of `task`.
    pub fn reset(&mut self, task: Task, start: Start) -> Result<Observation, LiberoError> {
        let scene = self.suite.scene(task)?;
        self.task = task;
        let reuse = self
            .env
            .as_ref()
            .is_some_and(|e| Arc::ptr_eq(e.task(), &scene));
        if !reuse {
            self.slots = std::array::from_fn(|slot| {
                scene
                    .scene
                    .objects
                    .iter()
                    .position(|o| o.category.0 == OBJECTS[slot].name)
            });
            self.cameras = match self.images {
                ImageObs::Off => None,
                ImageObs::Rgb => Some(
                    Cameras::named(&scene.model, ata_libero::scene::CAMERAS).map_err(|source| {
                        LiberoError::Render {
                            task: LiberoSuite::task_name(task),
                            source,
                        }
                    })?,
                ),
            };
            self.env = Some(LiberoEnv::new(scene).map_err(|e| self.error(e))?);
        }
        let env = self
            .env
            .as_mut()
            .ok_or_else(|| LiberoError::Load("the environment was just made".to_owned()))?;
        let result = match start {
            Start::State(k) => env.reset(k),
            Start::Drawn(seed) => {
                let mut rng = ata_common::rng::Rng::new(seed);
                env.reset_sampled(|| rng.unit()).map(|_| ())
            }
        };
        result.map_err(|e| self.error(e))?;
        self.observe()
    }

    /// One action; done at success or the suite's horizon.
    pub fn step(&mut self, action: &[f64; 7]) -> Result<StepOutcome, LiberoError> {
        let horizon = self.suite.horizon();
        let env = self
            .env
            .as_mut()
            .ok_or_else(|| LiberoError::Load("step before reset".to_owned()))?;
        let outcome = env.step(action);
        let steps = env.steps();
        let success = outcome.map_err(|e| self.error(e))?.success;
        Ok(StepOutcome {
            obs: self.observe()?,
            success,
            done: success || steps >= horizon,
        })
    }

    /// The scripted expert for the episode just reset.
    pub fn expert(&self) -> Result<LiberoExpert, LiberoError> {
        let env = self
            .env
            .as_ref()
            .ok_or_else(|| LiberoError::Load("expert before reset".to_owned()))?;
        Ok(LiberoExpert::new(env, LiberoExpertConfig::default())?)
    }

    /// The observation: the grip site's pose, the two finger joints, each
    /// slot's object pose, and the cameras' images when configured.
    pub fn observe(&mut self) -> Result<Observation, LiberoError> {
        let images = match (&mut self.cameras, &mut self.env) {
            (Some(cameras), Some(env)) => Some(cameras.render(env.data_mut()).map_err(
                |source| LiberoError::Render {
                    task: LiberoSuite::task_name(self.task),
                    source,
                },
            )?),
            _ => None,
        };
        let Some(env) = &self.env else {
            return Ok(Observation {
                ee_pos: [0.0; 3],
                ee_quat: [1.0, 0.0, 0.0, 0.0],
                fingers: [0.0; 2],
                objects: Vec::new(),
                images: None,
            });
        };
        let m = env.ee_mat();
        let flat = [
            m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
        ];
        Ok(Observation {
            ee_pos: env.ee_pos(),
            ee_quat: quat_from_mat(&flat),
            fingers: env.fingers(),
            objects: self
                .slots
                .iter()
                .map(|slot| match slot {
                    Some(k) => {
                        let (pos, quat) = env.object_pose(*k);
                        ObjectState {
                            pos,
                            quat,
                            present: true,
                        }
                    }
                    None => ObjectState {
                        pos: [0.0; 3],
                        quat: [1.0, 0.0, 0.0, 0.0],
                        present: false,
                    },
                })
                .collect(),
            images,
        })
    }
}
