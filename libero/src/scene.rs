//! The scene composer: one BDDL problem and LIBERO's asset tree in, one MJCF
//! text out, the model LIBERO builds for that problem (robosuite's
//! `ManipulationTask` of the problem's arena, the Panda with its gripper, and
//! each object from its own XML), so a LIBERO state loads into it by index
//! and by name.
//!
//! The text is written here, not through MuJoCo's model-editing API: it is
//! the merge robosuite's `MujocoXML` does on its ElementTrees, done on a small
//! tree of our own ([`mjcf`]). It names every file by absolute path, so it
//! loads from a string (`MjModel::from_xml_string`) or from any folder.
//!
//! ```no_run
//! use ata_libero::{LiberoRoot, Suite, bddl, scene};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let root = LiberoRoot::in_clone();
//! let task = "pick_up_the_milk_and_place_it_in_the_basket";
//! let problem = bddl::parse_file(&root.bddl_file(Suite::LiberoObject, task))?;
//! let scene = scene::compose(&root, &problem)?;
//! assert!(scene.objects.iter().any(|o| o.joint == "basket_1_joint0"));
//! // scene.mjcf is ready for MjModel::from_xml_string.
//! # Ok(()) }
//! ```

mod arena;
mod mjcf;
mod object;
mod robot;

use crate::LiberoRoot;
use crate::assets::{self, AssetError};
use crate::bddl::{Category, ObjectName, Problem};
use mjcf::Element;

/// The Panda's arm joints, in qpos order (`robot0_` + robot.xml's names).
pub const ARM_JOINTS: [&str; 7] = [
    "robot0_joint1",
    "robot0_joint2",
    "robot0_joint3",
    "robot0_joint4",
    "robot0_joint5",
    "robot0_joint6",
    "robot0_joint7",
];
/// The gripper's slide joints, after the arm's.
pub const FINGER_JOINTS: [&str; 2] = ["gripper0_finger_joint1", "gripper0_finger_joint2"];
/// Torque motors on the arm joints, actuators 0..7: robosuite's OSC writes
/// its joint torques here, clipped to their ctrlrange.
pub const ARM_ACTUATORS: [&str; 7] = [
    "robot0_torq_j1",
    "robot0_torq_j2",
    "robot0_torq_j3",
    "robot0_torq_j4",
    "robot0_torq_j5",
    "robot0_torq_j6",
    "robot0_torq_j7",
];
/// Position servos on the fingers, actuators 7 and 8 (panda_gripper.xml).
pub const FINGER_ACTUATORS: [&str; 2] = [
    "gripper0_gripper_finger_joint1",
    "gripper0_gripper_finger_joint2",
];
/// The site robosuite's controller tracks as the end effector
/// (`gripper0_` + panda_gripper.xml's `grip_site`).
pub const EEF_SITE: &str = "gripper0_grip_site";
/// LIBERO's observation cameras (`env_wrapper.ControlEnv`, `camera_names`).
pub const CAMERAS: [&str; 2] = ["agentview", "robot0_eye_in_hand"];
/// LIBERO renders its cameras at 128 x 128 (`ControlEnv`).
pub const IMAGE_SIZE: usize = 128;
/// Offscreen buffer side, pixels: LIBERO's 128 and room for a larger
/// picture of the scene (docs).
pub const OFFSCREEN_SIZE: usize = 512;
/// robosuite's `SIMULATION_TIMESTEP` (`macros.py`), seconds.
pub const TIMESTEP: f64 = 0.002;
/// The arm's `init_qpos` (`OnTheGroundPanda`, `MountedPanda`), radians.
/// Not in the MJCF: a keyframe would need every object's pose too.
pub const ARM_INIT_QPOS: [f64; 7] = [
    0.0,
    -1.61037389e-01,
    0.00,
    -2.44459747e00,
    0.00,
    2.22675220e00,
    std::f64::consts::FRAC_PI_4,
];
/// The gripper's `init_qpos` (`PandaGripperBase`), metres.
pub const FINGER_INIT_QPOS: [f64; 2] = [0.020833, -0.020833];

/// The composed model.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// One MJCF document for MuJoCo 3.17.0.
    pub mjcf: String,
    /// The movable objects in qpos order (the BDDL's `:objects` order).
    pub objects: Vec<SceneObject>,
}

/// Where one BDDL object lives in the model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneObject {
    pub name: ObjectName,
    pub category: Category,
    /// `{name}_main`, the body its free joint moves.
    pub body: String,
    /// `{name}_joint0`, its free joint: 7 qpos (x y z, quaternion w x y z).
    pub joint: String,
}

/// Why a problem could not be composed.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("reading {path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("parsing {path}")]
    Xml {
        path: String,
        source: roxmltree::Error,
    },
    #[error(transparent)]
    Asset(#[from] AssetError),
    #[error("problem class {problem} is not composed yet (only libero_floor_manipulation)")]
    UnsupportedArena { problem: String },
    #[error("fixture {name} ({category}) is not composed yet: only arena fixtures are")]
    UnsupportedFixture { name: String, category: String },
    #[error("{path} uses {what}, which the composer does not merge yet")]
    Unsupported { path: String, what: String },
    #[error("{path} has no body named object under its root body")]
    NoObjectBody { path: String },
    #[error("{path}: {what}")]
    Robot { path: String, what: String },
    #[error("{path} has no {what}")]
    Arena { path: String, what: String },
}

/// What one source file contributes to the model.
#[derive(Debug, Default)]
pub(crate) struct Parts {
    pub assets: Vec<Element>,
    pub bodies: Vec<Element>,
    pub actuators: Vec<Element>,
    pub sensors: Vec<Element>,
}

/// Composes the model of `problem` from the asset tree under `root`.
pub fn compose(root: &LiberoRoot, problem: &Problem) -> Result<Scene, SceneError> {
    let spec = arena::spec(&problem.name)?;
    let mut parts = vec![arena::arena(root, problem, spec)?];
    parts.push(robot::panda(&root.robosuite_assets(), spec.robot_base)?);
    let mut objects = Vec::new();
    for o in &problem.objects {
        let xml = root.assets().join(assets::object_xml(&o.category)?);
        parts.push(object::object(&xml, &o.name.0, true)?);
        objects.push(SceneObject {
            name: o.name.clone(),
            category: o.category.clone(),
            body: format!("{}_main", o.name),
            joint: format!("{}_joint0", o.name),
        });
    }
    // Fixtures follow the objects (`mujoco_objects=self.objects +
    // self.fixtures`) and have no joints; their placement (tables, cabinets)
    // comes with the Tabletop and Kitchen arenas.
    if let Some(f) = problem
        .fixtures
        .iter()
        .find(|f| !assets::is_arena_fixture(&f.category))
    {
        return Err(SceneError::UnsupportedFixture {
            name: f.name.0.clone(),
            category: f.category.0.clone(),
        });
    }
    Ok(Scene {
        mjcf: document(&problem.name, parts),
        objects,
    })
}

/// The merged document: robosuite's `base.xml` settings, then the parts in
/// `ManipulationTask` order (arena, robot, objects).
fn document(model: &str, parts: Vec<Parts>) -> String {
    let mut root = Element::new("mujoco", &[("model", model)]);
    // base.xml: `angle="radian"` for every merged file; `inertiagrouprange
    // "0 0"`: only collision geoms (group 0) give bodies their inertia. Its
    // `meshdir` is moot, every path being absolute.
    root.children.push(Element::new(
        "compiler",
        &[("angle", "radian"), ("inertiagrouprange", "0 0")],
    ));
    // base.xml's option, and robosuite's timestep; integrator (Euler) and
    // gravity (0 0 -9.81) are MuJoCo's defaults, which robosuite keeps.
    root.children.push(Element::new(
        "option",
        &[
            ("timestep", &TIMESTEP.to_string()),
            ("impratio", "20"),
            ("cone", "elliptic"),
            ("density", "1.2"),
            ("viscosity", "0.00002"),
        ],
    ));
    root.children.push(Element::new(
        "size",
        &[("nconmax", "5000"), ("njmax", "5000")],
    ));
    let mut visual = Element::new("visual", &[]);
    visual
        .children
        .push(Element::new("map", &[("znear", "0.001")]));
    let side = OFFSCREEN_SIZE.to_string();
    visual.children.push(Element::new(
        "global",
        &[("offwidth", &side), ("offheight", &side)],
    ));
    root.children.push(visual);
    let mut sections = [
        Element::new("asset", &[]),
        Element::new("worldbody", &[]),
        Element::new("actuator", &[]),
        Element::new("sensor", &[]),
    ];
    for p in parts {
        sections[0].children.extend(p.assets);
        sections[1].children.extend(p.bodies);
        sections[2].children.extend(p.actuators);
        sections[3].children.extend(p.sensors);
    }
    root.children
        .extend(sections.into_iter().filter(|s| !s.children.is_empty()));
    let mut out = String::new();
    root.write(&mut out, 0);
    out
}

pub(crate) fn take(model: &mut Element, tag: &str) -> Vec<Element> {
    model
        .children
        .iter_mut()
        .find(|c| c.tag == tag)
        .map(|c| std::mem::take(&mut c.children))
        .unwrap_or_default()
}

pub(crate) fn vec3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

pub(crate) fn vec4(v: [f64; 4]) -> String {
    format!("{} {} {} {}", v[0], v[1], v[2], v[3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bddl;

    const TABLETOP: &str = "(define (problem LIBERO_Tabletop_Manipulation) (:domain robosuite)
      (:language Put it there) (:regions) (:fixtures main_table - table)
      (:objects plate_1 - plate) (:obj_of_interest) (:init) (:goal (And)))";

    #[test]
    fn refuses_problem_classes_it_does_not_compose_yet() -> anyhow::Result<()> {
        let problem = bddl::parse(TABLETOP)?;
        let err = compose(&LiberoRoot::new("/nonexistent"), &problem);
        assert!(
            matches!(&err, Err(SceneError::UnsupportedArena { problem }) if problem == "libero_tabletop_manipulation"),
            "{err:?}"
        );
        Ok(())
    }
}
