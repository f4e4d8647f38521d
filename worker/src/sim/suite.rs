//! The task suite: ten pick-and-place tasks, their layout and randomisation.

use ata_common::ids::{TaskId, UnknownTask};
use serde::{Deserialize, Serialize};

use super::objects::{OBJECTS, ObjectSpec, Spot};

/// Basket centre on the table (LIBERO-Object's layout).
pub const BASKET_XY: [f64; 2] = [0.0, 0.26];
/// The two target spots.
pub const SPOT_A: [f64; 2] = [-0.12, -0.24];
pub const SPOT_B: [f64; 2] = [0.05, -0.10];
/// Distractor spots besides the unused target spot.
pub const DISTRACTOR_SPOTS: [[f64; 2]; 4] =
    [[-0.15, 0.06], [0.10, -0.20], [0.15, 0.03], [-0.20, -0.08]];
/// Distractors per task: five, as LIBERO-Object's scenes have.
pub const DISTRACTORS: usize = 5;

/// Randomisation and episode settings of the suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuiteConfig {
    /// Episode length limit in 20 Hz control steps.
    pub horizon: u32,
    /// Half-width of the uniform jitter of the basket position, metres.
    pub basket_jitter: f64,
    /// Half-width of the uniform jitter of the target object position, metres.
    pub target_jitter: f64,
    /// Half-width of the uniform jitter of each distractor position, metres.
    pub distractor_jitter: f64,
    /// Half-width of the uniform jitter of every object's yaw, radians.
    pub yaw_jitter: f64,
    /// Whether observations carry camera images.
    pub images: ImageObs,
    /// Height of the gripper's start pose above the table, metres. At the
    /// original 0.28 the start pose lies on the expert's carrying path
    /// (carry height 0.25, straight over the table's middle), so "start"
    /// and "carry" look alike but for the fingers (docs/learner.md). A
    /// manifest without the field was written at 0.28.
    #[serde(default = "low_home", skip_serializing_if = "is_low_home")]
    pub home_height: f64,
}

impl SuiteConfig {
    /// This config with the start pose at `height` when given.
    pub fn with_home_height(self, height: Option<f64>) -> Self {
        Self {
            home_height: height.unwrap_or(self.home_height),
            ..self
        }
    }
}

/// The original start height.
pub const LOW_HOME: f64 = 0.28;

fn low_home() -> f64 {
    LOW_HOME
}

fn is_low_home(h: &f64) -> bool {
    *h == LOW_HOME
}

/// Image observations: off, or RGB from the agentview and eye-in-hand
/// cameras (128 x 128).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ImageObs {
    #[default]
    Off,
    Rgb,
}

impl Default for SuiteConfig {
    fn default() -> Self {
        Self {
            horizon: 300,
            basket_jitter: 0.015,
            target_jitter: 0.01,
            distractor_jitter: 0.01,
            yaw_jitter: 0.15,
            images: ImageObs::Off,
            home_height: LOW_HOME,
        }
    }
}

/// Input errors about tasks.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("unknown task {name:?}; known tasks: {}", known.join(", "))]
    UnknownTask {
        name: String,
        known: Vec<&'static str>,
    },
}

/// One task: pick up the object in slot `target` and place it in the basket.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Task {
    /// Index of the target object in [`OBJECTS`].
    pub target: usize,
}

impl Task {
    pub fn all() -> impl Iterator<Item = Task> {
        (0..OBJECTS.len()).map(|target| Task { target })
    }

    pub fn from_name(name: &str) -> Result<Self, SuiteError> {
        OBJECTS
            .iter()
            .position(|o| o.name == name)
            .map(|target| Task { target })
            .ok_or_else(|| SuiteError::UnknownTask {
                name: name.to_owned(),
                known: OBJECTS.iter().map(|o| o.name).collect(),
            })
    }

    /// Its protocol id (the catalogue is [`TASK_NAMES`]' order, which a
    /// test asserts).
    pub fn id(&self) -> Result<TaskId, UnknownTask> {
        TaskId::parse(self.object().name)
    }

    pub fn object(&self) -> &'static ObjectSpec {
        &OBJECTS[self.target]
    }

    /// The instruction, exactly LIBERO-Object's form.
    pub fn instruction(&self) -> String {
        format!(
            "pick up the {} and place it in the basket",
            self.object().label
        )
    }

    /// Spot of the target object.
    pub fn target_spot(&self) -> [f64; 2] {
        match self.object().spot {
            Spot::A => SPOT_A,
            Spot::B => SPOT_B,
        }
    }

    /// The scene's distractors and their spots: every other object after the
    /// target in catalogue order, so each scene mixes shape families, fixed
    /// per task as LIBERO's scenes are.
    pub fn distractors(&self) -> [(usize, [f64; 2]); DISTRACTORS] {
        let other_target_spot = match self.object().spot {
            Spot::A => SPOT_B,
            Spot::B => SPOT_A,
        };
        let spots = [
            other_target_spot,
            DISTRACTOR_SPOTS[0],
            DISTRACTOR_SPOTS[1],
            DISTRACTOR_SPOTS[2],
            DISTRACTOR_SPOTS[3],
        ];
        std::array::from_fn(|k| ((self.target + 1 + 2 * k) % OBJECTS.len(), spots[k]))
    }

    /// The object slots on the table: the target, then the distractors.
    pub fn present_slots(&self) -> [usize; 1 + DISTRACTORS] {
        let distractors = self.distractors();
        std::array::from_fn(|k| match k {
            0 => self.target,
            k => distractors[k - 1].0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catalogue_matches_the_protocol_task_list() {
        let names: Vec<&str> = Task::all().map(|t| t.object().name).collect();
        assert_eq!(names, ata_common::ids::TASK_NAMES);
        let layout: Vec<_> = Task::all()
            .map(|t| (t.object().family, t.object().spot))
            .collect();
        assert_eq!(layout, ata_common::ids::TASK_LAYOUT);
    }

    #[test]
    fn instructions_and_lookup() {
        let t = Task::from_name("alphabet_soup").unwrap();
        assert_eq!(
            t.instruction(),
            "pick up the alphabet soup and place it in the basket"
        );
        assert_eq!(t.target_spot(), SPOT_A);
        assert_eq!(
            Task::from_name("tomato_sauce").unwrap().target_spot(),
            SPOT_B
        );
        let err = Task::from_name("banana").unwrap_err().to_string();
        assert!(
            err.contains("banana") && err.contains("salad_dressing"),
            "{err}"
        );
    }

    #[test]
    fn distractors_are_distinct_and_never_the_target() {
        for task in Task::all() {
            let d = task.distractors();
            let mut ids: Vec<usize> = d.iter().map(|(i, _)| *i).collect();
            assert!(!ids.contains(&task.target));
            ids.sort_unstable();
            ids.dedup();
            assert_eq!(ids.len(), DISTRACTORS);
        }
    }
}
