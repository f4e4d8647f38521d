//! AdamW in one pass over each parameter on flex, with burn's bits.
//!
//! burn's `AdamW` updates a parameter in thirteen element-wise tensor ops
//! (the two moments, their bias corrections, the square root, the
//! quotient, the decay and the step), each a pass over memory into a fresh
//! buffer. [`FusedAdamW`] computes the same terms in the same order with
//! the same f32 roundings in one loop per parameter, so every bit of the
//! parameters and of the moments is burn's (test: `the_fused_step_is_burns`),
//! whatever the numerics: it is a speed change, not an arithmetic one. It
//! keeps burn's state type, so checkpoints and records of the optimiser do
//! not change, and it hands anything else (another backend or float type,
//! AMSGrad, cautious weight decay) to burn's own step.

use std::mem::MaybeUninit;

use burn::backend::{BackendTensor, DispatchTensor, DispatchTensorKind, Flex};
use burn::optim::{
    AdamW, AdamWConfig, AdamWState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer,
};
use burn::prelude::*;
use burn::tensor::DType;
use rayon::prelude::*;
use serde::Deserialize;

use super::fused::{contiguous, from_vec, values};
use super::uninit::written;

/// The fields of an [`AdamWConfig`] (burn keeps them private; its serde
/// form names them).
#[derive(Debug, Clone, Copy, Deserialize)]
struct Params {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    weight_decay: f32,
    cautious_weight_decay: bool,
    amsgrad: bool,
}

/// burn's AdamW, one pass per parameter where it can be (see the module).
#[derive(Clone)]
pub struct FusedAdamW {
    burn: AdamW,
    /// None where burn's step is the only one (AMSGrad, cautious decay).
    params: Option<Params>,
}

impl std::fmt::Debug for FusedAdamW {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedAdamW")
            .field("params", &self.params)
            .finish_non_exhaustive()
    }
}

impl FusedAdamW {
    pub fn new(config: &AdamWConfig) -> Self {
        let params = serde_json::to_value(config)
            .ok()
            .and_then(|v| Params::deserialize(v).ok())
            .filter(|p| !p.amsgrad && !p.cautious_weight_decay);
        Self {
            burn: config.build(),
            params,
        }
    }

    /// The whole-module optimiser, as `AdamWConfig::init` makes burn's;
    /// with a gradient clipping configured, burn's own (which applies it).
    pub fn init(config: &AdamWConfig) -> ModuleOptimizer {
        let clipped = serde_json::to_value(config)
            .map(|v| !v["grad_clipping"].is_null())
            .unwrap_or(true);
        if clipped {
            config.init()
        } else {
            ModuleOptimizer::from(Self::new(config))
        }
    }
}

type FloatTensor = burn::backend::tensor::FloatTensor<Flex>;

/// Whether `x` is a float tensor of flex's, f32.
fn on_flex<const D: usize>(x: &Tensor<D>) -> bool {
    x.dtype() == DType::F32
        && matches!(
            x.clone().into_dispatch().kind,
            DispatchTensorKind::Flex(BackendTensor::Float(_))
        )
}

/// The primitive of a tensor [`on_flex`], in row-major order.
fn primitive<const D: usize>(x: Tensor<D>) -> FloatTensor {
    match x.into_dispatch().kind {
        DispatchTensorKind::Flex(BackendTensor::Float(t)) => contiguous(t),
        _ => unreachable!("checked by on_flex"),
    }
}

fn flex_tensor<const D: usize>(values: Vec<f32>, shape: Shape) -> Tensor<D> {
    Tensor::from_dispatch(DispatchTensor {
        kind: DispatchTensorKind::Flex(BackendTensor::Float(from_vec(values, shape))),
        autodiff: Default::default(),
    })
}

/// One step's scalars, as burn's ops round them.
#[derive(Debug, Clone, Copy)]
struct Step {
    beta_1: f32,
    beta_2: f32,
    factor_1: f32,
    factor_2: f32,
    correction_1: f32,
    correction_2: f32,
    epsilon: f32,
    keep: f32,
    decays: bool,
    lr: f32,
}

impl Step {
    /// The parameters after the step from their new moments: burn's
    /// `decayed - (m1 / c1) / (sqrt(m2 / c2) + eps) * lr`, element by
    /// element (IEEE operations, so vectorised the same bits).
    fn apply(&self, xs: &[f32], m1: &[f32], m2: &[f32], out: &mut [MaybeUninit<f32>]) {
        let n = out.len();
        let (xs, m1, m2) = (&xs[..n], &m1[..n], &m2[..n]);
        for i in 0..n {
            let delta =
                (m1[i] / self.correction_1) / ((m2[i] / self.correction_2).sqrt() + self.epsilon);
            let decayed = if self.decays {
                xs[i] * self.keep
            } else {
                xs[i]
            };
            out[i].write(decayed - delta * self.lr);
        }
    }
}

/// Elements per task on the thread pool: each element's update is its
/// own, so any split gives the same bits.
const CHUNK: usize = 1 << 14;

impl Optimizer for FusedAdamW {
    type State<const D: usize> = AdamWState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let fused = on_flex(&tensor)
            && on_flex(&grad)
            && state
                .as_ref()
                .is_none_or(|s| on_flex(&s.momentum.moment_1) && on_flex(&s.momentum.moment_2));
        let (Some(p), true) = (self.params, fused) else {
            return self.burn.step(lr, tensor, grad, state);
        };
        let shape = tensor.shape();
        let (moments, time) = match state {
            Some(s) => {
                let m = s.momentum;
                let moments = (primitive(m.moment_1), primitive(m.moment_2));
                (Some(moments), m.time)
            }
            None => (None, 0),
        };
        let (x, g) = (primitive(tensor), primitive(grad));
        let time = time + 1;
        // burn's scalars, rounded to f32 where its ops round them.
        let decay_rate = lr * f64::from(p.weight_decay);
        let step = Step {
            beta_1: p.beta_1,
            beta_2: p.beta_2,
            factor_1: 1.0 - p.beta_1,
            factor_2: 1.0 - p.beta_2,
            correction_1: 1f32 - p.beta_1.powi(time as i32),
            correction_2: 1f32 - p.beta_2.powi(time as i32),
            epsilon: p.epsilon,
            keep: (1.0 - decay_rate) as f32,
            decays: decay_rate != 0.0,
            lr: lr as f32,
        };
        let n = shape.num_elements();
        let xs = values(&x);
        let gs = values(&g);
        let (m1s, m2s) = match &moments {
            Some((m1, m2)) => (Some(values(m1)), Some(values(m2))),
            None => (None, None),
        };
        let fill = |[out, m1_out, m2_out]: [&mut [MaybeUninit<f32>]; 3]| {
            out.par_chunks_mut(CHUNK)
                .zip(m1_out.par_chunks_mut(CHUNK))
                .zip(m2_out.par_chunks_mut(CHUNK))
                .enumerate()
                .for_each(|(c, ((out, m1_out), m2_out))| {
                    let range = c * CHUNK..c * CHUNK + out.len();
                    let (xs, gs) = (&xs[range.clone()], &gs[range.clone()]);
                    match (m1s, m2s) {
                        (Some(m1), Some(m2)) => {
                            let (m1, m2) = (&m1[range.clone()], &m2[range]);
                            for i in 0..out.len() {
                                // burn: moment * beta + grad * (1 - beta).
                                m1_out[i].write(m1[i] * step.beta_1 + gs[i] * step.factor_1);
                                m2_out[i]
                                    .write(m2[i] * step.beta_2 + (gs[i] * gs[i]) * step.factor_2);
                            }
                        }
                        _ => {
                            // burn's first step: the second terms alone.
                            for i in 0..out.len() {
                                m1_out[i].write(gs[i] * step.factor_1);
                                m2_out[i].write((gs[i] * gs[i]) * step.factor_2);
                            }
                        }
                    }
                    // SAFETY: the loops above wrote every value of both.
                    #[allow(unsafe_code)]
                    let (m1_out, m2_out) =
                        unsafe { (m1_out.assume_init_ref(), m2_out.assume_init_ref()) };
                    step.apply(xs, m1_out, m2_out, out);
                });
        };
        // SAFETY: the chunks cover the three outputs, and `fill` writes
        // every value of each chunk.
        #[allow(unsafe_code)]
        let [out, m1_out, m2_out] = unsafe { written([n; 3], fill) };
        let from = |v: Vec<f32>| flex_tensor::<D>(v, shape.clone());
        let state = AdamWState {
            momentum: AdaptiveMomentumState::new(time, from(m1_out), from(m2_out)),
        };
        (from(out), Some(state))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        AdamW::to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Several steps of the fused optimiser against burn's on the same
    /// parameters and gradients: every bit of the parameters and of both
    /// moments the same, on the first step (no state) and after, with and
    /// without weight decay, over a tensor that spans several chunks.
    #[test]
    fn the_fused_step_is_burns() {
        let device = Device::flex();
        for decay in [1e-4, 0.0] {
            let config = AdamWConfig::new().with_weight_decay(decay);
            let fused = FusedAdamW::new(&config);
            assert!(fused.params.is_some(), "reads burn's config");
            let burn = config.build();
            let n = 37 * 900; // three chunks, the last one short
            let values = |seed: u64| {
                let mut rng = ata_common::rng::Rng::new(seed);
                let v: Vec<f32> = (0..n).map(|_| rng.normal() as f32 * 0.1).collect();
                Tensor::<2>::from_data(TensorData::new(v, [n / 37, 37]), &device)
            };
            assert!(on_flex(&values(1)), "the fused path is the one taken");
            let mut ours = (values(1), None::<AdamWState<2>>);
            let mut theirs = (values(1), None::<AdamWState<2>>);
            for step in 0..4u64 {
                let grad = values(100 + step);
                let lr = 1e-3 / (1.0 + step as f64);
                ours = fused.step(lr, ours.0, grad.clone(), ours.1);
                theirs = burn.step(lr, theirs.0, grad, theirs.1);
                let bits = |t: &Tensor<2>| -> Vec<u32> {
                    crate::policy::to_vec(t.clone())
                        .unwrap()
                        .iter()
                        .map(|x| x.to_bits())
                        .collect()
                };
                let (a, b) = (ours.1.as_ref().unwrap(), theirs.1.as_ref().unwrap());
                assert_eq!(a.momentum.time, b.momentum.time);
                assert!(bits(&ours.0) == bits(&theirs.0), "step {step}: parameters");
                assert!(
                    bits(&a.momentum.moment_1) == bits(&b.momentum.moment_1),
                    "step {step}: first moment"
                );
                assert!(
                    bits(&a.momentum.moment_2) == bits(&b.momentum.moment_2),
                    "step {step}: second moment"
                );
            }
        }
    }

    /// AMSGrad is burn's step alone.
    #[test]
    fn amsgrad_is_left_to_burn() {
        let fused = FusedAdamW::new(&AdamWConfig::new().with_amsgrad(true));
        assert!(fused.params.is_none());
    }
}
