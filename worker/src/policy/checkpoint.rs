//! Checkpoints: weights, the config that built them and a format version,
//! as bytes that travel as artifacts.
//!
//! burn's own records carry random parameter ids, so two identical trainings
//! would give different bytes; this format stores only what determines the
//! model (config, parameter paths and shapes, f32 weights in traversal
//! order), so the same training gives the same bytes.
//!
//! Layout: `ATACKPT\0`, u32 LE format version, u32 LE header length, the
//! JSON header, then every parameter's f32 values, little-endian.

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::ModelConfig;
use super::model::BcTransformer;

const MAGIC: &[u8; 8] = b"ATACKPT\0";
/// Bumped when the layout or the model's parameter set changes.
pub const FORMAT_VERSION: u32 = 1;

/// Why a checkpoint could not be read or applied.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("not an ata checkpoint (bad magic bytes)")]
    Magic,
    #[error("checkpoint format {found}, this build reads {expected}")]
    Version { found: u32, expected: u32 },
    #[error("checkpoint is truncated: {0}")]
    Truncated(&'static str),
    #[error("checkpoint header is not valid JSON")]
    Header(#[source] serde_json::Error),
    #[error("checkpoint was made for model {found}, asked to load into model {expected}")]
    ConfigMismatch { found: String, expected: String },
    #[error("checkpoint parameter {index} is {found}, the model has {expected}")]
    ParamMismatch {
        index: usize,
        found: String,
        expected: String,
    },
    #[error("cannot read a parameter's values: {0}")]
    Data(String),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    model: ModelConfig,
    params: Vec<ParamEntry>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ParamEntry {
    path: String,
    shape: Vec<usize>,
}

/// A checkpoint in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    pub model: ModelConfig,
    params: Vec<ParamEntry>,
    values: Vec<Vec<f32>>,
}

#[derive(Default)]
struct Collect {
    path: Vec<String>,
    params: Vec<ParamEntry>,
    values: Vec<Vec<f32>>,
    error: Option<String>,
}

impl ModuleVisitor for Collect {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let tensor = param.val();
        let shape = tensor.dims().to_vec();
        match tensor.into_data().convert::<f32>().try_into_vec::<f32>() {
            Ok(v) => self.values.push(v),
            Err(e) => {
                self.error.get_or_insert(format!("{e:?}"));
                self.values.push(Vec::new());
            }
        }
        self.params.push(ParamEntry {
            path: self.path.join("."),
            shape,
        });
    }
}

struct Apply<'a> {
    path: Vec<String>,
    checkpoint: &'a Checkpoint,
    next: usize,
    error: Option<CheckpointError>,
}

impl ModuleMapper for Apply<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let index = self.next;
        self.next += 1;
        let path = self.path.join(".");
        let Some(entry) = self.checkpoint.params.get(index) else {
            self.error.get_or_insert(CheckpointError::ParamMismatch {
                index,
                found: "missing".to_owned(),
                expected: path,
            });
            return param;
        };
        param.map(|old| {
            let shape = old.dims().to_vec();
            if entry.path != path || entry.shape != shape {
                self.error.get_or_insert(CheckpointError::ParamMismatch {
                    index,
                    found: format!("{} {:?}", entry.path, entry.shape),
                    expected: format!("{path} {shape:?}"),
                });
                return old;
            }
            let values = self.checkpoint.values[index].clone();
            let new = Tensor::<D>::from_data(TensorData::new(values, shape), &old.device());
            if old.is_require_grad() {
                new.require_grad()
            } else {
                new
            }
        })
    }
}

impl Checkpoint {
    /// Snapshot of a model's weights.
    pub fn from_model(
        model: &BcTransformer,
        config: &ModelConfig,
    ) -> Result<Self, CheckpointError> {
        let mut c = Collect::default();
        model.visit(&mut c);
        if let Some(e) = c.error {
            return Err(CheckpointError::Data(e));
        }
        Ok(Self {
            model: config.clone(),
            params: c.params,
            values: c.values,
        })
    }

    /// Every weight, parameter after parameter in traversal order.
    pub fn weights(&self) -> Vec<f32> {
        self.values.iter().flatten().copied().collect()
    }

    /// Moves these weights towards `other`'s: `self = decay * self +
    /// (1 - decay) * other`, parameter by parameter (an exponential moving
    /// average of a training run's weights).
    pub fn blend_towards(&mut self, other: &Checkpoint, decay: f32) -> Result<(), CheckpointError> {
        if self.params != other.params {
            return Err(CheckpointError::Data(
                "cannot average checkpoints of different parameters".to_owned(),
            ));
        }
        for (mine, theirs) in self.values.iter_mut().zip(&other.values) {
            for (a, b) in mine.iter_mut().zip(theirs) {
                *a = decay * *a + (1.0 - decay) * b;
            }
        }
        Ok(())
    }

    /// Builds the model this checkpoint describes on `device`.
    pub fn build(&self, device: &Device) -> Result<BcTransformer, CheckpointError> {
        self.load_into(BcTransformer::new(&self.model, device), &self.model)
    }

    /// Replaces `model`'s weights (built from `config`) with this checkpoint's.
    pub fn load_into(
        &self,
        model: BcTransformer,
        config: &ModelConfig,
    ) -> Result<BcTransformer, CheckpointError> {
        if *config != self.model {
            return Err(CheckpointError::ConfigMismatch {
                found: serde_json::to_string(&self.model).unwrap_or_default(),
                expected: serde_json::to_string(config).unwrap_or_default(),
            });
        }
        let mut apply = Apply {
            path: Vec::new(),
            checkpoint: self,
            next: 0,
            error: None,
        };
        let model = model.map(&mut apply);
        if let Some(e) = apply.error {
            return Err(e);
        }
        if apply.next != self.params.len() {
            return Err(CheckpointError::ParamMismatch {
                index: apply.next,
                found: format!("{} parameters", self.params.len()),
                expected: format!("{} parameters", apply.next),
            });
        }
        Ok(model)
    }

    pub fn num_params(&self) -> usize {
        self.values.iter().map(Vec::len).sum()
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let header = Header {
            model: self.model.clone(),
            params: self.params.clone(),
        };
        // The header is plain data with string keys, which serde_json
        // cannot fail to write; a failure is a bug in its types, not a
        // reason to write a checkpoint without a header.
        #[expect(
            clippy::expect_used,
            reason = "serde_json fails only on non-string map keys, which the header has not"
        )]
        let json = serde_json::to_vec(&header).expect("a checkpoint header serialises to JSON");
        let mut out = Vec::with_capacity(16 + json.len() + 4 * self.num_params());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(&json);
        for v in &self.values {
            for x in v {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(CheckpointError::Magic);
        }
        let word = |at: usize| {
            u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
        };
        let version = word(8);
        if version != FORMAT_VERSION {
            return Err(CheckpointError::Version {
                found: version,
                expected: FORMAT_VERSION,
            });
        }
        let len = word(12) as usize;
        let json = bytes
            .get(16..16 + len)
            .ok_or(CheckpointError::Truncated("header"))?;
        let header: Header = serde_json::from_slice(json).map_err(CheckpointError::Header)?;
        let mut at = 16 + len;
        let mut values = Vec::with_capacity(header.params.len());
        for p in &header.params {
            let n: usize = p.shape.iter().product();
            let raw = bytes
                .get(at..at + 4 * n)
                .ok_or(CheckpointError::Truncated("weights"))?;
            values.push(
                raw.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            );
            at += 4 * n;
        }
        if at != bytes.len() {
            return Err(CheckpointError::Truncated(
                "trailing bytes after the weights",
            ));
        }
        Ok(Self {
            model: header.model,
            params: header.params,
            values,
        })
    }
}
