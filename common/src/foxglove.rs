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
}
