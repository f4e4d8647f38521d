//! The policy: LIBERO's BC-Transformer in burn, its training, checkpoints
//! and closed-loop evaluation. One model code path for every backend; the
//! device is chosen at run time ([`device::Backend`]).

pub mod adamw;
pub mod affinity;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod dropout;
pub mod features;
pub mod fused;
pub mod fused_attention;
pub mod fused_norm;
pub mod gemm;
pub mod gmm;
pub mod language;
pub mod model;
pub mod rollout;
pub mod training;
pub mod uninit;

#[cfg(test)]
mod tests;
#[cfg(test)]
#[cfg(feature = "wgpu")]
mod wgpu_tests;

use burn::prelude::*;

pub use checkpoint::{Checkpoint, CheckpointError};
pub use config::{ModelConfig, TrainConfig};
pub use device::Backend;
pub use rollout::{EvalReport, EvalSpec};

/// Failures of the policy's jobs.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Libero(#[from] crate::sim::libero::LiberoError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Features(#[from] features::FeaturesError),
    #[error(transparent)]
    Device(#[from] device::DeviceError),
    #[error(transparent)]
    Language(#[from] language::LanguageError),
    #[error("cannot read a tensor back from the device: {0}")]
    Readback(String),
    #[error("invalid training configuration: {0}")]
    Config(String),
}

/// A float tensor's values on the host.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, PolicyError> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| PolicyError::Readback(format!("{e:?}")))
}
