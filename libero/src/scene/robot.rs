//! robosuite 1.4.0's Panda with its gripper, as LIBERO's `OnTheGroundPanda`
//! and `MountedPanda` build it: `robots/panda/robot.xml` under the prefix
//! `robot0_`, `grippers/panda_gripper.xml` under `gripper0_` merged into
//! `robot0_right_hand`, robosuite's joint defaults and LIBERO's damping.

use std::path::Path;

use super::mjcf::{Element, resolve_asset_files};
use super::{Parts, SceneError};

/// Arm joint damping, N m s/rad: `OnTheGroundPanda`/`MountedPanda` force it
/// (`set_joint_attribute("damping", ...)`), equal to robot.xml's own values.
const ARM_DAMPING: [f64; 7] = [0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01];
/// `RobotModel.__init__` (`models/robots/robot_model.py`) gives every arm
/// joint without one frictionloss 0.1 and armature `5 / (i + 1)`; robot.xml
/// sets neither, so all seven get them.
const ARM_FRICTIONLOSS: f64 = 0.1;
/// `ROBOT_COLLISION_COLOR` and `GRIPPER_COLLISION_COLOR` (`utils/mjcf_utils.py`).
const ROBOT_COLLISION_RGBA: &str = "0 0.5 0 1";
const GRIPPER_COLLISION_RGBA: &str = "0 0 0.5 1";
/// robosuite's prefixes for robot and gripper 0 (`RobotModel.naming_prefix`,
/// `GripperModel.naming_prefix`).
pub(crate) const ROBOT_PREFIX: &str = "robot0_";
pub(crate) const GRIPPER_PREFIX: &str = "gripper0_";

/// The arm and gripper, the arm's root body placed at `base_pos` (robot.xml's
/// root `base` is at the origin, so robosuite's `set_base_xpos(pos -
/// bottom_offset)` is `pos` itself for the unmounted Panda).
pub(crate) fn panda(robosuite_assets: &Path, base_pos: [f64; 3]) -> Result<Parts, SceneError> {
    let arm_file = robosuite_assets.join("robots/panda/robot.xml");
    let mut arm = model_file(&arm_file, ROBOT_PREFIX, ROBOT_COLLISION_RGBA)?;
    let mut joints = 0;
    arm.walk_mut(&mut |e| {
        if e.tag == "joint" {
            if let Some(damping) = ARM_DAMPING.get(joints) {
                e.set("damping", fmt(*damping));
                if e.attr("frictionloss").is_none() {
                    e.set("frictionloss", fmt(ARM_FRICTIONLOSS));
                }
                if e.attr("armature").is_none() {
                    e.set("armature", fmt(5.0 / (joints as f64 + 1.0)));
                }
            }
            joints += 1;
        }
    });
    if joints != ARM_DAMPING.len() {
        return Err(SceneError::Robot {
            path: arm_file.display().to_string(),
            what: format!("{joints} joints, expected {}", ARM_DAMPING.len()),
        });
    }
    let gripper_file = robosuite_assets.join("grippers/panda_gripper.xml");
    let gripper = model_file(&gripper_file, GRIPPER_PREFIX, GRIPPER_COLLISION_RGBA)?;

    let mut parts = Parts::default();
    let mut world = super::take(&mut arm, "worldbody");
    let [root] = world.as_mut_slice() else {
        return Err(SceneError::Robot {
            path: arm_file.display().to_string(),
            what: format!("{} root bodies, expected 1", world.len()),
        });
    };
    root.set("pos", super::vec3(base_pos));
    let hand_name = format!("{ROBOT_PREFIX}right_hand");
    let hand = root.find_mut("body", &hand_name).ok_or(SceneError::Robot {
        path: arm_file.display().to_string(),
        what: format!("no body {hand_name}"),
    })?;
    // `ManipulatorModel.add_gripper` -> `merge(gripper, merge_body=eef_name)`.
    hand.children
        .extend(gripper.section("worldbody").iter().cloned());
    for body in &mut world {
        body.hide_sites();
    }
    parts.bodies = world;
    for m in [&arm, &gripper] {
        parts.assets.extend(m.section("asset").iter().cloned());
        parts
            .actuators
            .extend(m.section("actuator").iter().cloned());
        parts.sensors.extend(m.section("sensor").iter().cloned());
    }
    Ok(parts)
}

/// A robosuite `MujocoXMLModel`: asset paths made absolute, unnamed geoms
/// named `g{n}_col` / `g{n}_vis` (one counter per kind, in document order),
/// every name prefixed, collision geoms recoloured.
fn model_file(path: &Path, prefix: &str, collision_rgba: &str) -> Result<Element, SceneError> {
    let mut model = Element::read(path)?;
    if model.child("default").is_some() {
        return Err(SceneError::Unsupported {
            path: path.display().to_string(),
            what: "<default> classes".to_string(),
        });
    }
    let folder = path.parent().unwrap_or(Path::new("."));
    if let Some(asset) = model.children.iter_mut().find(|c| c.tag == "asset") {
        resolve_asset_files(&mut asset.children, folder);
    }
    let (mut col, mut vis) = (0, 0);
    model.walk_mut(&mut |e| {
        if e.tag == "geom" && e.attr("name").is_none() {
            let name = if e.attr("group") == Some("1") {
                vis += 1;
                format!("g{}_vis", vis - 1)
            } else {
                col += 1;
                format!("g{}_col", col - 1)
            };
            e.set("name", name);
        }
    });
    model.add_prefix(prefix);
    if let Some(world) = model.children.iter_mut().find(|c| c.tag == "worldbody") {
        world.recolor_collision_geoms(collision_rgba, |_| false);
    }
    Ok(model)
}

fn fmt(x: f64) -> String {
    format!("{x}")
}
