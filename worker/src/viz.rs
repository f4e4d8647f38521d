//! Foxglove scenes of episodes: every visible geom as a cube or cylinder of
//! a `foxglove.SceneUpdate`, one update per control step.

use ata_common::foxglove::{
    CubePrimitive, CylinderPrimitive, Pose, Quaternion, SceneEntity, SceneUpdate, Time,
};
use mujoco_rs::prelude::*;

use crate::sim::Env;
use crate::sim::math::quat_from_mat;
use crate::sim::scene::FLOOR_Z;

/// PNG bytes of a square RGB image (deterministic: same pixels, same bytes).
pub fn encode_png(rgb: &[u8], size: usize) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, size as u32, size as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(out)
}

/// Collects the scene of one episode, or nothing when disabled.
#[derive(Debug)]
pub struct SceneRecorder {
    enabled: bool,
    frames: Vec<Vec<CubeOrCylinder>>,
}

#[derive(Debug, Clone, Copy)]
enum CubeOrCylinder {
    Cube(CubePrimitive),
    Cylinder(CylinderPrimitive),
}

impl SceneRecorder {
    pub fn new(enabled: bool) -> Self {
        Self {
            enabled,
            frames: Vec::new(),
        }
    }

    pub fn is_enabled(&self) -> bool {
        self.enabled
    }

    /// Records the current state of `env` as one frame.
    pub fn capture(&mut self, env: &Env) {
        if !self.enabled {
            return;
        }
        let model = env.suite().model();
        let data = env.data();
        let types = model.geom_type();
        let sizes = model.geom_size();
        let rgba = model.geom_rgba();
        let mut frame = Vec::new();
        for (g, pos) in data.geom_xpos().iter().enumerate() {
            // Parked objects and the floor under the table are not part of the scene.
            if pos[2] < FLOOR_Z + 0.5 {
                continue;
            }
            let pose = Pose {
                position: (*pos).into(),
                orientation: Quaternion::from_wxyz(quat_from_mat(&data.geom_xmat()[g])),
            };
            let s = sizes[g];
            let color = rgba[g].into();
            match types[g] {
                MjtGeomBase::mjGEOM_BOX => frame.push(CubeOrCylinder::Cube(CubePrimitive {
                    pose,
                    size: [2.0 * s[0], 2.0 * s[1], 2.0 * s[2]].into(),
                    color,
                })),
                MjtGeomBase::mjGEOM_CYLINDER => {
                    frame.push(CubeOrCylinder::Cylinder(CylinderPrimitive {
                        pose,
                        size: [2.0 * s[0], 2.0 * s[0], 2.0 * s[1]].into(),
                        bottom_scale: 1.0,
                        top_scale: 1.0,
                        color,
                    }))
                }
                _ => {}
            }
        }
        self.frames.push(frame);
    }

    /// One update per captured frame, the first at `start_ns`, spaced by
    /// the control period.
    pub fn into_updates(self, start_ns: u64) -> Vec<SceneUpdate> {
        let step_ns = (crate::sim::scene::CONTROL_DT * 1e9).round() as u64;
        self.frames
            .into_iter()
            .enumerate()
            .map(|(k, prims)| {
                let mut entity =
                    SceneEntity::new("suite", Time::from_ns(start_ns + k as u64 * step_ns));
                for p in prims {
                    match p {
                        CubeOrCylinder::Cube(c) => entity.cubes.push(c),
                        CubeOrCylinder::Cylinder(c) => entity.cylinders.push(c),
                    }
                }
                SceneUpdate {
                    deletions: Vec::new(),
                    entities: vec![entity],
                }
            })
            .collect()
    }
}
