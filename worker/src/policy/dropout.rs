//! Dropout with masks drawn on the host by ata's xoshiro generator.
//!
//! burn's `Dropout` samples a Bernoulli per element with a ChaCha generator:
//! measured at about 16% of a training step of the small model on flex
//! (`perf record ata-worker bench train`). This draws one u64 per element
//! per two elements instead, from a generator the policy seeds itself, so training stays
//! deterministic in program order.

use std::sync::{Arc, Mutex};

use ata_common::rng::Rng;
use burn::prelude::*;

/// The generator shared by every dropout layer of one model.
#[derive(Debug, Clone)]
pub struct MaskRng(Arc<Mutex<Rng>>);

impl MaskRng {
    pub fn new(seed: u64) -> Self {
        Self(Arc::new(Mutex::new(Rng::new(seed))))
    }

    pub fn reseed(&self, seed: u64) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = Rng::new(seed);
    }
}

/// Inverted dropout, active only on an autodiff (training) device.
#[derive(Module, Debug)]
pub struct HostDropout {
    prob: f64,
    #[module(skip)]
    rng: MaskRng,
}

impl HostDropout {
    pub fn new(prob: f64, rng: MaskRng) -> Self {
        Self { prob, rng }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match self.mask(x.shape(), &x.device()) {
            Some(mask) => x * mask,
            None => x,
        }
    }

    /// The multipliers [`Self::forward`] would apply to a tensor of `shape`
    /// (0 or 1 / (1 - prob)), drawn from the generator as it would draw
    /// them; `None` where it is the identity (no dropout, or not training).
    pub fn mask<const D: usize>(&self, shape: Shape, device: &Device) -> Option<Tensor<D>> {
        if self.prob <= 0.0 || !device.is_autodiff() {
            return None;
        }
        let n = shape.num_elements();
        // P(drop) = prob: compare a uniform 32-bit half of a u64 with
        // prob * 2^32 (two elements per draw).
        let threshold = (self.prob * f64::from(u32::MAX)) as u32;
        let keep = (1.0 / (1.0 - self.prob)) as f32;
        let mut mask = vec![keep; n];
        {
            let mut rng = self.rng.0.lock().unwrap_or_else(|e| e.into_inner());
            for pair in mask.chunks_mut(2) {
                let r = rng.next_u64();
                for (k, m) in pair.iter_mut().enumerate() {
                    if ((r >> (32 * k)) as u32) < threshold {
                        *m = 0.0;
                    }
                }
            }
        }
        Some(Tensor::from_data(TensorData::new(mask, shape), device))
    }
}
