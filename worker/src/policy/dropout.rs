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
            // A select per element, not a branch (which a random tenth of
            // the elements mispredicted).
            let pick = |bits: u64| if (bits as u32) < threshold { 0.0 } else { keep };
            let mut pairs = mask.chunks_exact_mut(2);
            for pair in &mut pairs {
                let r = rng.next_u64();
                pair[0] = pick(r);
                pair[1] = pick(r >> 32);
            }
            if let [last] = pairs.into_remainder() {
                *last = pick(rng.next_u64());
            }
        }
        Some(Tensor::from_data(TensorData::new(mask, shape), device))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The masks are the generator's draws as first written: two
    /// elements per u64, the low half first, a last odd element its own
    /// draw; about `prob` of them dropped.
    #[test]
    fn the_masks_are_the_generators_halves_in_order() {
        let device = Device::flex().autodiff();
        let dropout = HostDropout::new(0.25, MaskRng::new(9));
        let mut rng = Rng::new(9);
        for n in [1, 2, 7, 1000] {
            let mask = dropout.mask::<1>(Shape::new([n]), &device);
            let got = mask.and_then(|m| crate::policy::to_vec(m).ok());
            let threshold = (0.25 * f64::from(u32::MAX)) as u32;
            let mut want = vec![1.0 / 0.75; n];
            for pair in want.chunks_mut(2) {
                let r = rng.next_u64();
                for (k, m) in pair.iter_mut().enumerate() {
                    if ((r >> (32 * k)) as u32) < threshold {
                        *m = 0.0;
                    }
                }
            }
            assert_eq!(got, Some(want), "{n} elements");
        }
        let dropped = dropout
            .mask::<1>(Shape::new([10_000]), &device)
            .map(|m| crate::policy::to_vec(m).unwrap_or_default())
            .unwrap_or_default()
            .iter()
            .filter(|&&x| x == 0.0)
            .count();
        assert!(
            (2_300..2_700).contains(&dropped),
            "{dropped} of 10,000 dropped"
        );
        assert!(
            HostDropout::new(0.25, MaskRng::new(9))
                .mask::<1>(Shape::new([4]), &Device::flex())
                .is_none()
        );
    }
}
