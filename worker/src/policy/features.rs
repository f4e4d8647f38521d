//! From dataset records and live observations to the policy's inputs.
//!
//! Inputs are scaled by fixed constants (no dataset statistics), so a
//! checkpoint needs nothing but itself to act.

use ata_common::dataset::{DemoDataset, ObservationRecord};

use super::language::{HashedWords, InstructionEncoder};
use crate::sim::ImageObs;

/// Positions are divided by this (metres): the workspace is about +-0.3 m.
const POS_SCALE: f32 = 0.3;
/// Finger openings are divided by this (their maximum).
const FINGER_SCALE: f32 = 0.045;
/// Proprioception: ee position 3, ee quaternion 4, fingers 2.
pub const PROPRIO_DIM: usize = 9;
/// Per object slot: position 3, quaternion 4, present 1.
pub const OBJECT_DIM: usize = 8;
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

pub fn step_features(obs: &ObservationRecord) -> StepFeatures {
    let mut proprio = [0.0; PROPRIO_DIM];
    for (p, x) in proprio.iter_mut().zip(obs.ee_pos) {
        *p = x / POS_SCALE;
    }
    proprio[3..7].copy_from_slice(&obs.ee_quat);
    proprio[7] = obs.fingers[0] / FINGER_SCALE;
    proprio[8] = obs.fingers[1] / FINGER_SCALE;
    let mut objects = Vec::with_capacity(obs.objects.len() * OBJECT_DIM);
    for o in &obs.objects {
        objects.extend(o.pos.iter().map(|p| p / POS_SCALE));
        objects.extend_from_slice(&o.quat);
        objects.push(if o.present { 1.0 } else { 0.0 });
    }
    StepFeatures {
        proprio,
        objects,
        images: Vec::new(),
    }
}

/// A live observation's features, with its camera images when it has them.
pub fn live_features(obs: &crate::sim::Observation) -> StepFeatures {
    let mut f = step_features(&obs.record());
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
}

/// Why a training set could not be assembled.
#[derive(Debug, thiserror::Error)]
pub enum FeaturesError {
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
    /// The first `count` demos of each dataset (all of them when `None`).
    pub fn from_datasets(
        datasets: &[(&DemoDataset, Option<usize>)],
        encoder: &HashedWords,
        images: ImageObs,
    ) -> Result<Self, FeaturesError> {
        let mut set = TrainingSet {
            instructions: Vec::new(),
            tasks: Vec::new(),
            demos: Vec::new(),
            object_dim: 0,
        };
        for (ds, count) in datasets {
            let name = ds.manifest.task.to_string();
            let slots = ds.manifest.object_slots.len() * OBJECT_DIM;
            if set.object_dim == 0 {
                set.object_dim = slots;
            } else if slots != set.object_dim {
                return Err(FeaturesError::Slots {
                    task: name,
                    found: slots / OBJECT_DIM,
                    expected: set.object_dim / OBJECT_DIM,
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
                        .push(encoder.encode(&ds.manifest.instruction));
                    set.tasks.len() - 1
                }
            };
            for demo in &ds.demos[..count] {
                let mut steps: Vec<StepFeatures> =
                    demo.observations.iter().map(step_features).collect();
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

    /// Every (demo, start step): one training window per time step.
    pub fn windows(&self) -> Vec<(u32, u32)> {
        self.demos
            .iter()
            .enumerate()
            .flat_map(|(d, demo)| (0..demo.steps.len() as u32).map(move |t| (d as u32, t)))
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
        let f = step_features(&obs);
        assert_eq!(f.proprio, [1.0, -0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_eq!(f.objects.len(), 2 * OBJECT_DIM);
        assert!((f.objects[0] - 0.1).abs() < 1e-6 && (f.objects[2] - 0.2).abs() < 1e-6);
        assert_eq!(f.objects[7], 1.0);
        assert_eq!(f.objects[15], 0.0);
    }
}
