//! The Gaussian-mixture action head (LIBERO / robomimic style): K modes,
//! tanh means, softplus scales plus a floor (1e-4 unless configured), mixture logits; trained by negative
//! log-likelihood. Optionally the gripper apart: a logistic output whether
//! it closes, beside a mixture of the six motion dimensions.

use ata_common::protocol::jobs::Numerics;
use ata_common::rng::Rng;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation;

use super::config::ModelConfig;

#[derive(Module, Debug)]
pub struct GmmHead {
    trunk1: Linear,
    trunk2: Linear,
    means: Linear,
    scales: Linear,
    logits: Linear,
    /// Whether the gripper closes, per predicted action (logits): with
    /// [`ModelConfig::gripper_head`].
    gripper: Option<Linear>,
    modes: usize,
    action_dim: usize,
    chunk: usize,
    /// Smallest standard deviation of a mode ([`ModelConfig::min_std`]).
    min_std: f64,
}

/// Mixture parameters: means and stds [batch, window * chunk, modes,
/// action], logits [batch, window * chunk, modes]; with a chunk of c, rows
/// t * c .. (t + 1) * c are the next c actions from window step t. With a
/// gripper head the mixture's action dims are the motion's six, and
/// `gripper` [batch, window * chunk] the logits that the gripper closes.
#[derive(Debug, Clone)]
pub struct GmmOutput {
    pub means: Tensor<4>,
    pub stds: Tensor<4>,
    pub logits: Tensor<3>,
    pub gripper: Option<Tensor<2>>,
}

impl GmmHead {
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        let k = cfg.gmm_modes;
        let a = cfg.mixture_dim();
        let c = cfg.chunk.max(1);
        Self {
            trunk1: LinearConfig::new(cfg.embed, cfg.gmm_trunk).init(device),
            trunk2: LinearConfig::new(cfg.gmm_trunk, cfg.gmm_trunk).init(device),
            means: LinearConfig::new(cfg.gmm_trunk, c * k * a).init(device),
            scales: LinearConfig::new(cfg.gmm_trunk, c * k * a).init(device),
            logits: LinearConfig::new(cfg.gmm_trunk, c * k).init(device),
            gripper: cfg
                .gripper_head
                .then(|| LinearConfig::new(cfg.gmm_trunk, c).init(device)),
            modes: k,
            action_dim: a,
            chunk: c,
            min_std: cfg.min_std,
        }
    }

    /// Actions predicted per window step.
    pub fn chunk(&self) -> usize {
        self.chunk
    }

    /// x: [batch, window, embed], its layers computed with `numerics`.
    pub fn forward(&self, x: Tensor<3>, numerics: Numerics) -> GmmOutput {
        let [b, t, _] = x.dims();
        let linear = |l: &Linear, x: Tensor<3>| super::model::layer(l, x, numerics);
        let h = activation::relu(linear(&self.trunk1, x));
        let h = activation::relu(linear(&self.trunk2, h));
        let rows = t * self.chunk;
        let shape = [b, rows, self.modes, self.action_dim];
        GmmOutput {
            means: linear(&self.means, h.clone()).tanh().reshape(shape),
            stds: activation::softplus(linear(&self.scales, h.clone()), 1.0).reshape(shape)
                + self.min_std,
            logits: linear(&self.logits, h.clone()).reshape([b, rows, self.modes]),
            gripper: self
                .gripper
                .as_ref()
                .map(|g| linear(g, h).reshape([b, rows])),
        }
    }
}

impl GmmOutput {
    /// Log-likelihood of `actions` [batch, window, action]: [batch, window].
    /// With a gripper head, the mixture's of the motion plus the gripper
    /// head's of whether the gripper closes (action > 0).
    pub fn log_prob(&self, actions: Tensor<3>) -> Tensor<2> {
        let (motion, closes) = self.split(actions);
        let mixture = self.mixture_log_prob(motion);
        match (&self.gripper, closes) {
            (Some(logits), Some(closes)) => {
                // log sigmoid(s * l) with s = +1 closing, -1 opening.
                let sign = closes * 2.0 - 1.0;
                mixture + activation::log_sigmoid(logits.clone() * sign)
            }
            _ => mixture,
        }
    }

    /// The motion actions the mixture models and, with a gripper head,
    /// whether the gripper closes (1) or opens (0): [batch, window].
    fn split(&self, actions: Tensor<3>) -> (Tensor<3>, Option<Tensor<2>>) {
        if self.gripper.is_none() {
            return (actions, None);
        }
        let [b, t, a] = actions.dims();
        let motion = actions.clone().slice([0..b, 0..t, 0..a - 1]);
        let closes = actions
            .slice([0..b, 0..t, a - 1..a])
            .reshape([b, t])
            .greater_elem(0.0)
            .float();
        (motion, Some(closes))
    }

    /// Log-likelihood of the mixture alone: [batch, window].
    fn mixture_log_prob(&self, actions: Tensor<3>) -> Tensor<2> {
        let [b, t, k, a] = self.means.dims();
        let x = actions.unsqueeze_dim::<4>(2).expand([b, t, k, a]);
        let z = (x - self.means.clone()) / self.stds.clone();
        let half_log_tau = 0.5 * (std::f64::consts::TAU).ln();
        // Per mode, summed over action dims: [batch, window, modes]
        let log_normal = (z.square() * -0.5 - self.stds.clone().log() - half_log_tau)
            .sum_dim(3)
            .reshape([b, t, k]);
        let log_weights = activation::log_softmax(self.logits.clone(), 2);
        log_sum_exp(log_normal + log_weights)
    }

    /// Mean negative log-likelihood over every step of every window.
    pub fn nll(&self, actions: Tensor<3>) -> Tensor<1> {
        -self.log_prob(actions).mean()
    }

    /// Squared error of the most likely mode's mean, summed over action
    /// dims and averaged over every step of every window (a loss bounded
    /// below by 0, whatever the mixture's scales): [1]. The mode is chosen
    /// without gradient; ties share the weight. A gripper head's part is
    /// the squared error of its expected gripper action, tanh(l / 2).
    pub fn mode_squared_error(&self, actions: Tensor<3>) -> Tensor<1> {
        let gripper = self.gripper.clone().map(|logits| {
            let [b, t, a] = actions.dims();
            let target = actions
                .clone()
                .slice([0..b, 0..t, a - 1..a])
                .reshape([b, t]);
            (logits * 0.5).tanh() - target
        });
        let (actions, _) = self.split(actions);
        let [b, t, k, a] = self.means.dims();
        let logits = self.logits.clone().detach();
        let max = logits.clone().max_dim(2).expand([b, t, k]);
        let mask = logits.greater_equal(max).float();
        let weight = mask.clone() / mask.sum_dim(2).expand([b, t, k]);
        let mean = (self.means.clone() * weight.unsqueeze_dim::<4>(3).expand([b, t, k, a]))
            .sum_dim(2)
            .reshape([b, t, a]);
        let motion = (mean - actions).square().sum_dim(2).reshape([b, t]);
        match gripper {
            Some(g) => (motion + g.square()).mean(),
            None => motion.mean(),
        }
    }
}

/// log(sum(exp(x))) over the last dim of [batch, window, modes].
fn log_sum_exp(x: Tensor<3>) -> Tensor<2> {
    let [b, t, _] = x.dims();
    let max = x.clone().max_dim(2).detach();
    let sum = (x - max.clone()).exp().sum_dim(2);
    (sum.log() + max).reshape([b, t])
}

/// How actions are drawn from the mixture at evaluation (the protocol's,
/// so a job can name it).
pub use ata_common::protocol::jobs::Sampling;

/// Host-side mixture of one action, for sampling.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionMixture {
    pub means: Vec<[f32; 7]>,
    pub stds: Vec<[f32; 7]>,
    pub logits: Vec<f32>,
    /// A gripper head's logit that the gripper closes; the modes' gripper
    /// dimension is then unused.
    pub gripper: Option<f32>,
}

impl ActionMixture {
    /// An action in [-1, 1]^7. A gripper head closes (1) or opens (-1) as
    /// it says more likely, or, sampling the full distribution, with its
    /// probability.
    pub fn sample(&self, rng: &mut Rng, sampling: Sampling) -> [f64; 7] {
        let mut action = self.sample_mixture(rng, sampling);
        if let Some(logit) = self.gripper {
            let closes = match sampling {
                Sampling::Full => rng.unit() < 1.0 / (1.0 + f64::from(-logit).exp()),
                Sampling::Mode | Sampling::LowNoise | Sampling::Mean => logit > 0.0,
            };
            action[6] = if closes { 1.0 } else { -1.0 };
        }
        action
    }

    fn sample_mixture(&self, rng: &mut Rng, sampling: Sampling) -> [f64; 7] {
        let max = self
            .logits
            .iter()
            .copied()
            .fold(f32::NEG_INFINITY, f32::max);
        let weights: Vec<f64> = self
            .logits
            .iter()
            .map(|l| f64::from(l - max).exp())
            .collect();
        let total: f64 = weights.iter().sum();
        if sampling == Sampling::Mean {
            return std::array::from_fn(|d| {
                let mean: f64 = weights
                    .iter()
                    .zip(&self.means)
                    .map(|(w, m)| w * f64::from(m[d]))
                    .sum();
                (mean / total).clamp(-1.0, 1.0)
            });
        }
        let mut k = weights.len() - 1;
        if sampling == Sampling::Mode {
            k = (0..weights.len()).fold(
                0,
                |best, i| if weights[i] > weights[best] { i } else { best },
            );
        } else {
            let mut u = rng.unit() * total;
            for (i, w) in weights.iter().enumerate() {
                if u < *w {
                    k = i;
                    break;
                }
                u -= w;
            }
        }
        std::array::from_fn(|d| {
            let mean = f64::from(self.means[k][d]);
            let a = match sampling {
                Sampling::Mode | Sampling::LowNoise | Sampling::Mean => mean,
                Sampling::Full => mean + f64::from(self.stds[k][d]) * rng.normal(),
            };
            a.clamp(-1.0, 1.0)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_is_the_weighted_average_of_the_modes_and_the_mode_the_heaviest() {
        // Weights 0.75 and 0.25 (logits ln 3 and 0).
        let mix = ActionMixture {
            means: vec![
                [0.0, 0.4, 0.0, 0.0, 0.0, 0.0, -1.0],
                [0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            ],
            stds: vec![[0.1; 7]; 2],
            logits: vec![3f32.ln(), 0.0],
            gripper: None,
        };
        let mut rng = Rng::new(1);
        let mean = mix.sample(&mut rng, Sampling::Mean);
        let want = [0.2, 0.3, 0.0, 0.0, 0.0, 0.0, -0.5];
        for d in 0..7 {
            assert!((mean[d] - want[d]).abs() < 1e-6, "{d}: {mean:?}");
        }
        let mode = mix.sample(&mut rng, Sampling::Mode);
        assert_eq!(
            mode,
            [0.0, 0.4, 0.0, 0.0, 0.0, 0.0, -1.0].map(|x: f32| f64::from(x))
        );
    }
}
