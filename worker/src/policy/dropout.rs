//! Dropout with masks drawn on the host by ata's xoshiro generator.
//!
//! burn's `Dropout` samples a Bernoulli per element with a ChaCha generator:
//! measured at about 16% of a training step of the small model on flex
//! (`perf record ata-worker bench train`). This draws one u64 per two
//! elements instead, from a generator the policy seeds itself, so
//! training stays deterministic in program order.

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
        let mut mask = Vec::<f32>::with_capacity(n);
        {
            let mut shared = self.rng.0.lock().unwrap_or_else(|e| e.into_inner());
            // Drawn from a copy on the stack, put back after: drawn through
            // the lock's guard, the state went to memory and back at every
            // draw (the mask's stores might have aliased it).
            let mut rng = shared.clone();
            // The draws' halves a block at a time, then the block's
            // multipliers in one vectorised pass: a select per element in
            // the draws' loop compiled to a branch, which a random tenth
            // of the elements mispredicted.
            const BLOCK: usize = 256;
            let mut halves = [0u32; BLOCK];
            // Each value written once (a filled buffer was a pass of its own).
            for block in mask.spare_capacity_mut()[..n].chunks_mut(BLOCK) {
                let halves = &mut halves[..block.len()];
                // Only the last block can be odd: its last element takes the
                // low half of a draw of its own.
                for pair in halves.chunks_mut(2) {
                    let r = rng.next_u64();
                    pair[0] = r as u32;
                    if let Some(high) = pair.get_mut(1) {
                        *high = (r >> 32) as u32;
                    }
                }
                for (slot, &h) in block.iter_mut().zip(halves.iter()) {
                    slot.write(if h < threshold { 0.0 } else { keep });
                }
            }
            *shared = rng;
        }
        // SAFETY: the blocks above wrote each of the first `n` values.
        #[allow(unsafe_code)]
        unsafe {
            mask.set_len(n)
        };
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
        for n in [1, 2, 7, 1000, 513] {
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
