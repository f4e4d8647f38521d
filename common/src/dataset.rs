//! Demonstration datasets: one MCAP file per (task, count, seed).
//!
//! Topics (all JSON, documented in `docs/datasets.md`):
//! - [`MANIFEST`] `/dataset/manifest`: once, first: what the file holds.
//! - [`STEP`] `/demo/step`: one per control step: observation and action.
//! - [`SUMMARY`] `/demo/summary`: one per demonstration, after its steps.
//! - `/camera/agentview`, `/camera/eye_in_hand` (`foxglove.CompressedImage`,
//!   PNG): with image observations, one per step, at the step's log time.
//!
//! Log times are simulated time laid end to end (demo after demo), not wall
//! time, so the same dataset is the same bytes wherever it is made.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use base64::Engine as _;
use base64::prelude::BASE64_STANDARD;

use crate::foxglove::{CAMERAS, CompressedImage};
use crate::ids::TaskId;
use crate::mcap_io::{self, JsonWriter, McapIoError, Topic, WriterParams};

/// Bumped whenever a record below changes shape.
pub const FORMAT_VERSION: u32 = 1;

pub const MANIFEST: Topic = Topic {
    name: "/dataset/manifest",
    schema_name: "ata.DatasetManifest",
    schema: include_str!("schemas/DatasetManifest.json"),
};
pub const STEP: Topic = Topic {
    name: "/demo/step",
    schema_name: "ata.DemoStep",
    schema: include_str!("schemas/DemoStep.json"),
};
pub const SUMMARY: Topic = Topic {
    name: "/demo/summary",
    schema_name: "ata.DemoSummary",
    schema: include_str!("schemas/DemoSummary.json"),
};

/// What a dataset file holds, written once before any step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetManifest {
    pub format_version: u32,
    pub task: TaskId,
    pub instruction: String,
    /// Number of (successful) demonstrations in the file.
    pub count: u32,
    pub seed: u64,
    /// Control rate of the steps, in Hz.
    pub control_hz: f64,
    /// Object slot names, in the order of `ObservationRecord::objects`.
    pub object_slots: Vec<String>,
    /// The suite configuration the demonstrations were made with.
    pub suite: serde_json::Value,
    /// The expert configuration the demonstrations were made with.
    pub expert: serde_json::Value,
}

/// Pose and presence of one object slot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectStateRecord {
    /// World position in metres (zeros when absent).
    pub pos: [f32; 3],
    /// World orientation, MuJoCo order w, x, y, z (identity when absent).
    pub quat: [f32; 4],
    pub present: bool,
}

/// One observation, as stored: f32, the precision a policy consumes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationRecord {
    /// End-effector (point between the fingertips) position, metres.
    pub ee_pos: [f32; 3],
    /// End-effector orientation, w, x, y, z.
    pub ee_quat: [f32; 4],
    /// Opening of each finger from the centre line, metres.
    pub fingers: [f32; 2],
    /// One entry per object slot, in `DatasetManifest::object_slots` order.
    pub objects: Vec<ObjectStateRecord>,
}

/// One control step of a demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoStep {
    pub demo: u32,
    pub step: u32,
    /// The observation the action was chosen from.
    pub obs: ObservationRecord,
    /// `[dx, dy, dz, dax, day, daz, grip]`, each in [-1, 1].
    pub action: [f32; 7],
}

/// The end of one demonstration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoSummary {
    pub demo: u32,
    /// The seed the episode was reset with: replaying it reproduces the demo.
    pub episode_seed: u64,
    pub length: u32,
    pub success: bool,
}

/// One demonstration read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    pub summary: DemoSummary,
    pub observations: Vec<ObservationRecord>,
    pub actions: Vec<[f32; 7]>,
    /// Per step, the PNG bytes of each camera in `foxglove::CAMERA_NAMES`
    /// order; empty when the dataset has no images.
    pub images: Vec<[Vec<u8>; 2]>,
}

/// A whole dataset read back.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoDataset {
    pub manifest: DatasetManifest,
    pub demos: Vec<Demo>,
}

/// Why a dataset could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Io(#[from] McapIoError),
    #[error("{path}: no {topic} message: not an ata demonstration dataset")]
    NoManifest { path: PathBuf, topic: &'static str },
    #[error("{path}: dataset format {found}, this build reads {expected}")]
    FormatVersion {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error("{path}: demo {demo} is inconsistent: {problem}")]
    Inconsistent {
        path: PathBuf,
        demo: u32,
        problem: String,
    },
    #[error("{path}: manifest promises {promised} demos, file holds {found}")]
    Count {
        path: PathBuf,
        promised: u32,
        found: usize,
    },
}

/// Streams demonstrations into a dataset file.
#[derive(Debug)]
pub struct DatasetWriter {
    inner: JsonWriter<std::io::BufWriter<std::fs::File>>,
    step_ns: u64,
    /// Log time of the next step.
    clock_ns: u64,
}

impl DatasetWriter {
    /// Creates the file and writes the manifest.
    pub fn create(path: &Path, manifest: &DatasetManifest) -> Result<Self, DatasetError> {
        // Datasets are written whole and never resumed: large chunks compress better.
        let params = WriterParams {
            chunk_size: 1024 * 1024,
        };
        let mut inner = JsonWriter::create(path, params)?;
        inner.write(&MANIFEST, 0, manifest)?;
        Ok(Self {
            inner,
            step_ns: (1e9 / manifest.control_hz).round() as u64,
            clock_ns: 0,
        })
    }

    /// Log time of the next step: lets a caller put other topics (a Foxglove
    /// scene) on the same timeline.
    pub fn clock_ns(&self) -> u64 {
        self.clock_ns
    }

    pub fn step(&mut self, step: &DemoStep) -> Result<(), DatasetError> {
        self.inner.write(&STEP, self.clock_ns, step)?;
        self.clock_ns += self.step_ns;
        Ok(())
    }

    /// Writes the summary on the writer's own timeline and leaves a
    /// one-second gap before the next demonstration.
    pub fn end_demo(&mut self, summary: &DemoSummary) -> Result<(), DatasetError> {
        self.inner.write(&SUMMARY, self.clock_ns, summary)?;
        self.clock_ns += 1_000_000_000;
        Ok(())
    }

    /// Writes a message of another catalogue topic at `log_time_ns`.
    pub fn write_other<T: Serialize>(
        &mut self,
        topic: &Topic,
        log_time_ns: u64,
        message: &T,
    ) -> Result<(), DatasetError> {
        self.inner.write(topic, log_time_ns, message)?;
        Ok(())
    }

    pub fn finish(self) -> Result<(), DatasetError> {
        self.inner.finish()?;
        Ok(())
    }
}

impl DemoDataset {
    /// Reads and checks a dataset file: manifest first, every demo's steps
    /// numbered 0.. with a summary whose length matches.
    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        let messages = mcap_io::read_all(path)?;
        let mut manifest: Option<DatasetManifest> = None;
        let mut open: Vec<(Vec<ObservationRecord>, Vec<[f32; 7]>)> = Vec::new();
        // Camera images of the open demo, per camera, in step order.
        let mut cameras: [Vec<Vec<u8>>; 2] = [Vec::new(), Vec::new()];
        let mut demos = Vec::new();
        let inconsistent = |demo: u32, problem: String| DatasetError::Inconsistent {
            path: path.to_owned(),
            demo,
            problem,
        };
        for message in &messages {
            match message.topic.as_str() {
                t if t == MANIFEST.name => {
                    let m: DatasetManifest = message.decode(&MANIFEST)?;
                    if m.format_version != FORMAT_VERSION {
                        return Err(DatasetError::FormatVersion {
                            path: path.to_owned(),
                            found: m.format_version,
                            expected: FORMAT_VERSION,
                        });
                    }
                    manifest = Some(m);
                }
                t if t == STEP.name => {
                    let s: DemoStep = message.decode(&STEP)?;
                    if s.demo as usize != demos.len() {
                        return Err(inconsistent(
                            s.demo,
                            format!("step found while demo {} was open", demos.len()),
                        ));
                    }
                    if open.is_empty() {
                        open.push((Vec::new(), Vec::new()));
                    }
                    let (obs, actions) = &mut open[0];
                    if s.step as usize != obs.len() {
                        return Err(inconsistent(
                            s.demo,
                            format!("step {} follows step {}", s.step, obs.len() as i64 - 1),
                        ));
                    }
                    obs.push(s.obs);
                    actions.push(s.action);
                }
                t if CAMERAS.iter().any(|c| c.name == t) => {
                    let k = CAMERAS.iter().position(|c| c.name == t).unwrap_or(0);
                    let image: CompressedImage = message.decode(&CAMERAS[k])?;
                    let png = BASE64_STANDARD.decode(image.data.as_bytes()).map_err(|e| {
                        inconsistent(
                            demos.len() as u32,
                            format!("camera image is not base64: {e}"),
                        )
                    })?;
                    cameras[k].push(png);
                }
                t if t == SUMMARY.name => {
                    let summary: DemoSummary = message.decode(&SUMMARY)?;
                    let (observations, actions) = open.pop().unwrap_or_default();
                    let [agentview, eye_in_hand] = std::mem::take(&mut cameras);
                    let with_images = !agentview.is_empty() || !eye_in_hand.is_empty();
                    if with_images
                        && (agentview.len() != observations.len()
                            || eye_in_hand.len() != observations.len())
                    {
                        return Err(inconsistent(
                            summary.demo,
                            format!(
                                "{} steps but {} and {} camera images",
                                observations.len(),
                                agentview.len(),
                                eye_in_hand.len()
                            ),
                        ));
                    }
                    let images = agentview
                        .into_iter()
                        .zip(eye_in_hand)
                        .map(|(a, e)| [a, e])
                        .collect();
                    if summary.demo as usize != demos.len()
                        || summary.length as usize != observations.len()
                    {
                        return Err(inconsistent(
                            summary.demo,
                            format!(
                                "summary says length {}, file holds {} steps",
                                summary.length,
                                observations.len()
                            ),
                        ));
                    }
                    demos.push(Demo {
                        summary,
                        observations,
                        actions,
                        images,
                    });
                }
                // Other topics (a Foxglove scene) are for viewers, not for training.
                _ => {}
            }
        }
        let manifest = manifest.ok_or_else(|| DatasetError::NoManifest {
            path: path.to_owned(),
            topic: MANIFEST.name,
        })?;
        if let Some((obs, _)) = open.first() {
            return Err(inconsistent(
                demos.len() as u32,
                format!("{} steps with no summary", obs.len()),
            ));
        }
        if manifest.count as usize != demos.len() {
            return Err(DatasetError::Count {
                path: path.to_owned(),
                promised: manifest.count,
                found: demos.len(),
            });
        }
        Ok(Self { manifest, demos })
    }
}
