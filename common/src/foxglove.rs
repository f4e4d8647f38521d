//! The part of Foxglove's `foxglove.SceneUpdate` schema that ata emits, so a
//! user can watch demonstrations and rollouts in Foxglove's 3D panel.
//!
//! Foxglove's official schema requires every array field of an entity, so
//! the empty ones are always serialised. Quaternions here are x, y, z, w
//! (Foxglove's order), not MuJoCo's w, x, y, z: use [`Quaternion::from_wxyz`].

use serde::Serialize;

use crate::mcap_io::Topic;

pub const SCENE: Topic = Topic {
    name: "/scene",
    schema_name: "foxglove.SceneUpdate",
    schema: include_str!("schemas/SceneUpdate.json"),
};

/// The two camera topics of an image observation, in `CAMERA_NAMES` order.
pub const CAMERAS: [Topic; 2] = [
    Topic {
        name: "/camera/agentview",
        schema_name: "foxglove.CompressedImage",
        schema: include_str!("schemas/CompressedImage.json"),
    },
    Topic {
        name: "/camera/eye_in_hand",
        schema_name: "foxglove.CompressedImage",
        schema: include_str!("schemas/CompressedImage.json"),
    },
];

/// Camera names (`frame_id` of the images), in `CAMERAS` order.
pub const CAMERA_NAMES: [&str; 2] = ["agentview", "eye_in_hand"];

/// `foxglove.CompressedImage`; in JSON the bytes are base64.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct CompressedImage {
    pub timestamp: Time,
    pub frame_id: String,
    /// Base64 of the encoded image.
    pub data: String,
    /// `png`.
    pub format: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000) as u32,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl From<[f64; 3]> for Vector3 {
    fn from([x, y, z]: [f64; 3]) -> Self {
        Self { x, y, z }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quaternion {
    /// From MuJoCo's order (w, x, y, z).
    pub fn from_wxyz([w, x, y, z]: [f64; 4]) -> Self {
        Self { x, y, z, w }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl From<[f32; 4]> for Color {
    fn from([r, g, b, a]: [f32; 4]) -> Self {
        Self {
            r: f64::from(r),
            g: f64::from(g),
            b: f64::from(b),
            a: f64::from(a),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CubePrimitive {
    pub pose: Pose,
    /// Full edge lengths.
    pub size: Vector3,
    pub color: Color,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CylinderPrimitive {
    pub pose: Pose,
    /// Full diameters in x, y and height in z.
    pub size: Vector3,
    pub bottom_scale: f64,
    pub top_scale: f64,
    pub color: Color,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyValuePair {
    pub key: String,
    pub value: String,
}

/// An entity: every array field present, as the official schema requires.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: String,
    pub id: String,
    pub lifetime: Time,
    pub frame_locked: bool,
    pub metadata: Vec<KeyValuePair>,
    pub arrows: Vec<serde_json::Value>,
    pub cubes: Vec<CubePrimitive>,
    pub spheres: Vec<serde_json::Value>,
    pub cylinders: Vec<CylinderPrimitive>,
    pub lines: Vec<serde_json::Value>,
    pub triangles: Vec<serde_json::Value>,
    pub texts: Vec<serde_json::Value>,
    pub models: Vec<serde_json::Value>,
}

impl SceneEntity {
    /// An empty entity in the `world` frame, shown until replaced.
    pub fn new(id: impl Into<String>, timestamp: Time) -> Self {
        Self {
            timestamp,
            frame_id: "world".to_owned(),
            id: id.into(),
            lifetime: Time { sec: 0, nsec: 0 },
            frame_locked: false,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneUpdate {
    pub deletions: Vec<serde_json::Value>,
    pub entities: Vec<SceneEntity>,
}

/// A job's recorded rollouts as scene updates on the run log's clock from
/// `start_ns`: one update per recorded step, a second between rollouts,
/// every entity stamped with its update's time and tagged (metadata
/// `rollout`) with the job, the trial and its outcome, so recordings of
/// different jobs and trials never share a log time or an entity.
pub fn rollout_scenes(
    job: &str,
    recording: crate::protocol::jobs::RolloutRecording,
    start_ns: u64,
) -> Vec<(u64, serde_json::Value)> {
    let mut clock = start_ns;
    let mut scenes = Vec::new();
    for rollout in recording.rollouts {
        let outcome = if rollout.success {
            "success"
        } else {
            "failure"
        };
        let tag = format!("{job} trial {} ({outcome})", rollout.trial);
        for mut update in rollout.scene {
            if let Some(entities) = update.get_mut("entities").and_then(|e| e.as_array_mut()) {
                for entity in entities {
                    let t = Time::from_ns(clock);
                    entity["timestamp"] = serde_json::json!({"sec": t.sec, "nsec": t.nsec});
                    if let Some(meta) = entity.get_mut("metadata").and_then(|m| m.as_array_mut()) {
                        meta.push(serde_json::json!({"key": "rollout", "value": tag}));
                    }
                }
            }
            scenes.push((clock, update));
            clock += recording.step_ns;
        }
        clock += 1_000_000_000;
    }
    scenes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entity_serialises_every_array_and_xyzw() {
        let mut e = SceneEntity::new("milk", Time::from_ns(1_500_000_000));
        e.cubes.push(CubePrimitive {
            pose: Pose {
                position: [1.0, 2.0, 3.0].into(),
                orientation: Quaternion::from_wxyz([0.5, 0.1, 0.2, 0.3]),
            },
            size: [0.1, 0.1, 0.1].into(),
            color: [1.0, 0.0, 0.0, 1.0].into(),
        });
        let v = serde_json::to_value(&e).unwrap();
        for key in [
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ] {
            assert!(v[key].is_array(), "{key} missing");
        }
        assert_eq!(v["timestamp"]["sec"], 1);
        assert_eq!(v["timestamp"]["nsec"], 500_000_000);
        assert_eq!(v["cubes"][0]["pose"]["orientation"]["w"], 0.5);
        assert_eq!(v["cubes"][0]["pose"]["orientation"]["x"], 0.1);
    }

    /// Two trials of two steps: four updates, strictly later each, the
    /// second trial a second after the first, every entity stamped with
    /// its update's time and tagged with job, trial and outcome.
    #[test]
    fn rollout_scenes_never_overlap_and_tag_every_entity() {
        use crate::protocol::jobs::{RecordedScene, RolloutRecording};
        let update =
            serde_json::json!({"deletions": [], "entities": [{"id": "milk", "metadata": []}]});
        let recording = RolloutRecording {
            step_ns: 50_000_000,
            rollouts: [(0, true), (1, false)]
                .map(|(trial, success)| RecordedScene {
                    trial,
                    success,
                    scene: vec![update.clone(), update.clone()],
                })
                .to_vec(),
        };
        let scenes = rollout_scenes("seed-0.eval.milk", recording, 3_000_000_000);
        let times: Vec<u64> = scenes.iter().map(|(t, _)| *t).collect();
        assert_eq!(
            times,
            [3_000_000_000, 3_050_000_000, 4_100_000_000, 4_150_000_000]
        );
        for (t, update) in &scenes {
            let entity = &update["entities"][0];
            assert_eq!(entity["timestamp"]["sec"], t / 1_000_000_000);
            assert_eq!(entity["timestamp"]["nsec"], t % 1_000_000_000);
            let tag = entity["metadata"][0]["value"].as_str().unwrap();
            let want = if *t < 4_000_000_000 {
                "seed-0.eval.milk trial 0 (success)"
            } else {
                "seed-0.eval.milk trial 1 (failure)"
            };
            assert_eq!(tag, want);
        }
    }
}
