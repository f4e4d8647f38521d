//! The simulated suites on MuJoCo 3.17.0 via mujoco-rs: the authored
//! LIBERO-Object look-alike (most of this module) and LIBERO-Object itself
//! ([`libero`], over the `ata-libero` crate).

pub mod env;
pub mod expert;
pub mod libero;
pub mod math;
pub mod objects;
pub mod render;
pub mod scene;
pub mod suite;

pub use env::{Env, Observation, SimError, StateEnv, StepOutcome, SuiteModel};
pub use expert::{Expert, ExpertConfig, GraspRule, Switches};
pub use objects::{OBJECTS, ObjectSpec};
pub use render::{Images, RenderError};
pub use suite::{ImageObs, SuiteConfig, SuiteError, Task};
