//! The ten grocery objects, in LIBERO-Object's shape families and sizes.

use serde::Serialize;

/// Shape family and target spot: the protocol's, so the coordinator knows
/// them too.
pub use ata_common::ids::{Family, Spot};

/// One object of the catalogue.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObjectSpec {
    /// snake_case name; also the task name.
    pub name: &'static str,
    /// Name in the instruction ("alphabet soup").
    pub label: &'static str,
    pub family: Family,
    /// Bounding box full extents (x, y, z), metres. Cylinders: x = y = diameter.
    pub extents: [f64; 3],
    pub mass: f64,
    pub rgba: [f32; 4],
    pub spot: Spot,
}

impl ObjectSpec {
    /// Height of the body origin (its bounding-box centre) when resting upright.
    pub fn rest_height(&self) -> f64 {
        self.extents[2] / 2.0
    }

    /// End-effector height above the table for a grasp, and symmetry of the
    /// grasp about the vertical axis (the expert may align to yaw mod this).
    pub fn grasp(&self) -> (f64, Option<f64>) {
        use std::f64::consts::{FRAC_PI_2, PI};
        match self.family {
            Family::Can => (self.extents[2] * 0.5, None),
            Family::Carton => (self.extents[2] * 0.5, Some(FRAC_PI_2)),
            // As low as the fingertips allow: they end 1 cm below the
            // end-effector point and must stay clear of the table.
            Family::FlatBox => (0.012, Some(PI)),
            // Half height: still the wide body (the lower 70%), and high
            // enough that the palm clears the neck.
            Family::Bottle => (self.extents[2] * 0.5, None),
        }
    }
}

const CAN: [f64; 3] = [0.06, 0.06, 0.075];
const CARTON: [f64; 3] = [0.053, 0.053, 0.12];
const FLAT: [f64; 3] = [0.08, 0.045, 0.02];

/// The catalogue, in slot order: this order is the order of object states in
/// every observation, so never reorder it.
pub const OBJECTS: [ObjectSpec; 10] = [
    ObjectSpec {
        name: "alphabet_soup",
        label: "alphabet soup",
        family: Family::Can,
        extents: CAN,
        mass: 0.15,
        rgba: [0.92, 0.45, 0.12, 1.0],
        spot: Spot::A,
    },
    ObjectSpec {
        name: "tomato_sauce",
        label: "tomato sauce",
        family: Family::Can,
        extents: CAN,
        mass: 0.15,
        rgba: [0.55, 0.08, 0.25, 1.0],
        spot: Spot::B,
    },
    ObjectSpec {
        name: "milk",
        label: "milk",
        family: Family::Carton,
        extents: CARTON,
        mass: 0.15,
        rgba: [0.95, 0.95, 0.92, 1.0],
        spot: Spot::A,
    },
    ObjectSpec {
        name: "orange_juice",
        label: "orange juice",
        family: Family::Carton,
        extents: CARTON,
        mass: 0.15,
        rgba: [1.0, 0.62, 0.05, 1.0],
        spot: Spot::B,
    },
    ObjectSpec {
        name: "cream_cheese",
        label: "cream cheese",
        family: Family::FlatBox,
        extents: FLAT,
        mass: 0.08,
        rgba: [0.55, 0.75, 0.95, 1.0],
        spot: Spot::B,
    },
    ObjectSpec {
        name: "butter",
        label: "butter",
        family: Family::FlatBox,
        extents: FLAT,
        mass: 0.08,
        rgba: [0.98, 0.9, 0.35, 1.0],
        spot: Spot::A,
    },
    ObjectSpec {
        name: "chocolate_pudding",
        label: "chocolate pudding",
        family: Family::FlatBox,
        extents: FLAT,
        mass: 0.08,
        rgba: [0.4, 0.22, 0.1, 1.0],
        spot: Spot::A,
    },
    ObjectSpec {
        name: "bbq_sauce",
        label: "bbq sauce",
        family: Family::Bottle,
        extents: [0.056, 0.056, 0.13],
        mass: 0.15,
        rgba: [0.3, 0.12, 0.06, 1.0],
        spot: Spot::B,
    },
    ObjectSpec {
        name: "ketchup",
        label: "ketchup",
        family: Family::Bottle,
        extents: [0.056, 0.056, 0.12],
        mass: 0.15,
        rgba: [0.9, 0.08, 0.08, 1.0],
        spot: Spot::A,
    },
    ObjectSpec {
        name: "salad_dressing",
        label: "salad dressing",
        family: Family::Bottle,
        extents: [0.056, 0.056, 0.14],
        mass: 0.15,
        rgba: [0.45, 0.72, 0.25, 1.0],
        spot: Spot::B,
    },
];
