//! From dataset records and live observations to the policy's inputs.
//!
//! Inputs are scaled by fixed constants (no dataset statistics), so a
//! checkpoint needs nothing but itself to act.

use ata_common::dataset::{DemoDataset, ObservationRecord};

use super::language::LanguageError;
use crate::sim::ImageObs;

/// Positions are divided by this (metres): the workspace is about +-0.3 m.
const POS_SCALE: f32 = 0.3;
/// Finger openings are divided by this (their maximum).
const FINGER_SCALE: f32 = 0.045;
/// Proprioception: ee position 3, ee quaternion 4, fingers 2.
pub const PROPRIO_DIM: usize = 9;
/// Per object slot: position 3, quaternion 4, present 1.
pub const OBJECT_DIM: usize = 8;
/// With relative object features, each slot also has its position
/// relative to the end effector (3), as robosuite's `object-state` does.
pub const RELATIVE_OBJECT_DIM: usize = OBJECT_DIM + 3;
/// Action dimensions.
pub const ACTION_DIM: usize = 7;

/// The low-dimensional features of one step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepFeatures {
    pub proprio: [f32; PROPRIO_DIM],
    /// `OBJECT_DIM` per slot, slots in catalogue order.
    pub objects: Vec<f32>,
    /// RGB bytes (row-major, interleaved) per camera; empty without images.
    pub images: Vec<Vec<u8>>,
}

/// Which object features a model reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ObjectFeatures {
    /// Also each object's position minus the end effector's: what is in
    /// the gripper, and what is not, without computing a difference.
    pub relative: bool,
}

impl ObjectFeatures {
    /// Features per object slot.
    pub fn per_slot(self) -> usize {
        if self.relative {
            RELATIVE_OBJECT_DIM
        } else {
            OBJECT_DIM
        }
    }
}

pub fn step_features(obs: &ObservationRecord, features: ObjectFeatures) -> StepFeatures {
    let mut proprio = [0.0; PROPRIO_DIM];
    for (p, x) in proprio.iter_mut().zip(obs.ee_pos) {
        *p = x / POS_SCALE;
    }
    proprio[3..7].copy_from_slice(&obs.ee_quat);
    proprio[7] = obs.fingers[0] / FINGER_SCALE;
    proprio[8] = obs.fingers[1] / FINGER_SCALE;
    let mut objects = Vec::with_capacity(obs.objects.len() * features.per_slot());
    for o in &obs.objects {
        objects.extend(o.pos.iter().map(|p| p / POS_SCALE));
        objects.extend_from_slice(&o.quat);
        objects.push(if o.present { 1.0 } else { 0.0 });
        if features.relative {
            objects.extend((0..3).map(|i| (o.pos[i] - obs.ee_pos[i]) / POS_SCALE));
        }
    }
    StepFeatures {
        proprio,
        objects,
        images: Vec::new(),
    }
}

/// A live observation's features, with its camera images when it has them.
pub fn live_features(obs: &crate::sim::Observation, features: ObjectFeatures) -> StepFeatures {
    let mut f = step_features(&obs.record(), features);
    if let Some(images) = &obs.images {
        f.images = vec![images.agentview.clone(), images.eye_in_hand.clone()];
    }
    f
}

/// RGB bytes of a PNG image.
fn decode_png(png: &[u8]) -> Result<Vec<u8>, png::DecodingError> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(png)).read_info()?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut buf)?;
    buf.truncate(info.buffer_size());
    Ok(buf)
}

/// One demonstration as the trainer sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoFeatures {
    /// Index into the training set's instruction table.
    pub task: usize,
    pub steps: Vec<StepFeatures>,
    pub actions: Vec<[f32; ACTION_DIM]>,
}

/// Demonstrations of several tasks, with one instruction embedding per task.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSet {
    pub instructions: Vec<Vec<f32>>,
    /// Task names, in instruction-table order.
    pub tasks: Vec<String>,
    pub demos: Vec<DemoFeatures>,
    pub object_dim: usize,
    /// Windows that start this many steps before a demo's first step (its
    /// first step repeated in their place, as robomimic's
    /// `pad_frame_stack`), so the first steps weigh as much as any other;
    /// a window's start `s` then begins at step `s - pad_start`. 0: every
    /// window starts inside its demo.
    pub pad_start: usize,
}

/// Why a training set could not be assembled.
#[derive(Debug, thiserror::Error)]
pub enum FeaturesError {
    #[error(transparent)]
    Language(#[from] LanguageError),
    #[error("dataset of {task} has {found} object slots, the others {expected}")]
    Slots {
        task: String,
        found: usize,
        expected: usize,
    },
    #[error("asked for {wanted} demos of {task}, its dataset has {available}")]
    TooFewDemos {
        task: String,
        wanted: usize,
        available: usize,
    },
    #[error("no demonstrations to train on")]
    Empty,
    #[error(
        "the model reads camera images but the dataset of {task} has none (write it with `ata-worker demos --images rgb`)"
    )]
    NoImages { task: String },
    #[error("a camera image of {task} is not a valid PNG")]
    Png {
        task: String,
        #[source]
        source: png::DecodingError,
    },
}

impl TrainingSet {
    /// The first `count` demos of each dataset (all of them when `None`),
    /// instructions embedded by `model`'s encoder.
    pub fn from_datasets(
        datasets: &[(&DemoDataset, Option<usize>)],
        model: &super::config::ModelConfig,
    ) -> Result<Self, FeaturesError> {
        let encoder = super::language::encoder(model)?;
        let images = model.images;
        let features = model.object_features();
        let mut set = TrainingSet {
            instructions: Vec::new(),
            tasks: Vec::new(),
            demos: Vec::new(),
            object_dim: 0,
            pad_start: model.start_padding(),
        };
        for (ds, count) in datasets {
            let name = ds.manifest.task.to_string();
            let slots = ds.manifest.object_slots.len() * features.per_slot();
            if set.object_dim == 0 {
                set.object_dim = slots;
            } else if slots != set.object_dim {
                return Err(FeaturesError::Slots {
                    task: name,
                    found: slots / features.per_slot(),
                    expected: set.object_dim / features.per_slot(),
                });
            }
            let count = count.unwrap_or(ds.demos.len());
            if count > ds.demos.len() {
                return Err(FeaturesError::TooFewDemos {
                    task: name,
                    wanted: count,
                    available: ds.demos.len(),
                });
            }
            let task = match set.tasks.iter().position(|t| *t == name) {
                Some(i) => i,
                None => {
                    set.tasks.push(name.clone());
                    set.instructions
                        .push(encoder.encode(&ds.manifest.instruction)?);
                    set.tasks.len() - 1
                }
            };
            for demo in &ds.demos[..count] {
                let mut steps: Vec<StepFeatures> = demo
                    .observations
                    .iter()
                    .map(|o| step_features(o, features))
                    .collect();
                if images == ImageObs::Rgb {
                    if demo.images.len() != steps.len() {
                        return Err(FeaturesError::NoImages { task: name });
                    }
                    for (step, pngs) in steps.iter_mut().zip(&demo.images) {
                        for png in pngs {
                            let rgb = decode_png(png).map_err(|source| FeaturesError::Png {
                                task: name.clone(),
                                source,
                            })?;
                            step.images.push(rgb);
                        }
                    }
                }
                set.demos.push(DemoFeatures {
                    task,
                    steps,
                    actions: demo.actions.clone(),
                });
            }
        }
        if set.demos.is_empty() {
            return Err(FeaturesError::Empty);
        }
        Ok(set)
    }

    /// Every (demo, start): one training window per time step, and with
    /// `pad_start` one per padded start before it.
    pub fn windows(&self) -> Vec<(u32, u32)> {
        let pad = self.pad_start as u32;
        self.demos
            .iter()
            .enumerate()
            .flat_map(|(d, demo)| (0..demo.steps.len() as u32 + pad).map(move |t| (d as u32, t)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ata_common::dataset::ObjectStateRecord;

    #[test]
    fn features_are_scaled_and_laid_out() {
        let obs = ObservationRecord {
            ee_pos: [0.3, -0.15, 0.0],
            ee_quat: [1.0, 0.0, 0.0, 0.0],
            fingers: [0.045, 0.0],
            objects: vec![
                ObjectStateRecord {
                    pos: [0.03, 0.0, 0.06],
                    quat: [1.0, 0.0, 0.0, 0.0],
                    present: true,
                },
                ObjectStateRecord {
                    pos: [0.0; 3],
                    quat: [1.0, 0.0, 0.0, 0.0],
                    present: false,
                },
            ],
        };
        let f = step_features(&obs, ObjectFeatures::default());
        assert_eq!(f.proprio, [1.0, -0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_eq!(f.objects.len(), 2 * OBJECT_DIM);
        assert!((f.objects[0] - 0.1).abs() < 1e-6 && (f.objects[2] - 0.2).abs() < 1e-6);
        assert_eq!(f.objects[7], 1.0);
        assert_eq!(f.objects[15], 0.0);
        // Relative: the same slots, each followed by its offset from the end
        // effector (at (0.3, -0.15, 0)): (0.03 - 0.3, 0.15, 0.06) / 0.3.
        let r = step_features(&obs, ObjectFeatures { relative: true });
        assert_eq!(r.objects.len(), 2 * RELATIVE_OBJECT_DIM);
        assert_eq!(r.objects[..OBJECT_DIM], f.objects[..OBJECT_DIM]);
        let want = [-0.9, 0.5, 0.2];
        for (got, want) in r.objects[OBJECT_DIM..RELATIVE_OBJECT_DIM].iter().zip(want) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert_eq!(r.objects[RELATIVE_OBJECT_DIM + 7], 0.0);
    }
}
