//! LIBERO's BC-Transformer, sized by [`ModelConfig`].
//!
//! Per time step, one token per modality (instruction, proprioception,
//! object states) plus a learned action token; a pre-LayerNorm temporal
//! transformer over the window with a block-causal mask (a token sees every
//! token of steps up to its own); a Gaussian-mixture head on each step's
//! action token.

use burn::module::Param;
use burn::nn::{
    Dropout, DropoutConfig, Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig,
};
use burn::prelude::*;
use burn::tensor::activation;

use super::config::ModelConfig;
use super::gmm::{GmmHead, GmmOutput};

/// Tokens per time step: instruction, proprioception, objects, action.
pub const TOKENS_PER_STEP: usize = 4;

/// Multi-head self-attention with its own head width (burn's splits `d_model`).
#[derive(Module, Debug)]
pub struct Attention {
    query: Linear,
    key: Linear,
    value: Linear,
    output: Linear,
    dropout: Dropout,
    heads: usize,
    head_dim: usize,
}

impl Attention {
    fn new(cfg: &ModelConfig, device: &Device) -> Self {
        let inner = cfg.heads * cfg.head_dim;
        Self {
            query: LinearConfig::new(cfg.embed, inner).init(device),
            key: LinearConfig::new(cfg.embed, inner).init(device),
            value: LinearConfig::new(cfg.embed, inner).init(device),
            output: LinearConfig::new(inner, cfg.embed).init(device),
            dropout: DropoutConfig::new(cfg.dropout).init(),
            heads: cfg.heads,
            head_dim: cfg.head_dim,
        }
    }

    /// x: [batch, len, embed]; blocked: [len, len], true where attention is
    /// not allowed. Returns [batch, len, embed].
    fn forward(&self, x: Tensor<3>, blocked: Tensor<2, Bool>) -> Tensor<3> {
        let [b, l, _] = x.dims();
        let split = |t: Tensor<3>| t.reshape([b, l, self.heads, self.head_dim]).swap_dims(1, 2);
        let q = split(self.query.forward(x.clone()));
        let k = split(self.key.forward(x.clone()));
        let v = split(self.value.forward(x));
        // [batch, heads, len, len]
        let scores = q.matmul(k.swap_dims(2, 3)) / (self.head_dim as f64).sqrt();
        let mask = blocked
            .unsqueeze_dims::<4>(&[0, 1])
            .expand([b, self.heads, l, l]);
        let weights = activation::softmax(scores.mask_fill(mask, -1e9), 3);
        let context = self.dropout.forward(weights).matmul(v);
        let context = context
            .swap_dims(1, 2)
            .reshape([b, l, self.heads * self.head_dim]);
        self.output.forward(context)
    }
}

/// Pre-LayerNorm transformer block.
#[derive(Module, Debug)]
pub struct Block {
    norm_attn: LayerNorm,
    attention: Attention,
    norm_mlp: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    dropout: Dropout,
}

impl Block {
    fn new(cfg: &ModelConfig, device: &Device) -> Self {
        Self {
            norm_attn: LayerNormConfig::new(cfg.embed).init(device),
            attention: Attention::new(cfg, device),
            norm_mlp: LayerNormConfig::new(cfg.embed).init(device),
            fc1: LinearConfig::new(cfg.embed, cfg.mlp).init(device),
            fc2: LinearConfig::new(cfg.mlp, cfg.embed).init(device),
            dropout: DropoutConfig::new(cfg.dropout).init(),
        }
    }

    /// x: [batch, len, embed] -> [batch, len, embed]
    fn forward(&self, x: Tensor<3>, blocked: Tensor<2, Bool>) -> Tensor<3> {
        let a = self
            .attention
            .forward(self.norm_attn.forward(x.clone()), blocked);
        let x = x + self.dropout.forward(a);
        let h = self.fc2.forward(activation::gelu(
            self.fc1.forward(self.norm_mlp.forward(x.clone())),
        ));
        x + self.dropout.forward(h)
    }
}

/// The policy network.
#[derive(Module, Debug)]
pub struct BcTransformer {
    instruction: Linear,
    proprio: Linear,
    objects: Linear,
    /// The learned action token, one per step: [embed].
    action_token: Param<Tensor<1>>,
    /// Learned modality embeddings: [TOKENS_PER_STEP, embed].
    modality: Param<Tensor<2>>,
    blocks: Vec<Block>,
    norm_out: LayerNorm,
    head: GmmHead,
    embed: usize,
}

/// One batch of windows.
#[derive(Debug, Clone)]
pub struct PolicyInput {
    /// [batch, window, instruction_dim]
    pub instruction: Tensor<3>,
    /// [batch, window, proprio_dim]
    pub proprio: Tensor<3>,
    /// [batch, window, object_dim]
    pub objects: Tensor<3>,
}

impl BcTransformer {
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        let small = Initializer::Normal {
            mean: 0.0,
            std: 0.02,
        };
        Self {
            instruction: LinearConfig::new(cfg.instruction_dim, cfg.embed).init(device),
            proprio: LinearConfig::new(cfg.proprio_dim(), cfg.embed).init(device),
            objects: LinearConfig::new(cfg.object_dim, cfg.embed).init(device),
            action_token: small.init([cfg.embed], device),
            modality: small.init([TOKENS_PER_STEP, cfg.embed], device),
            blocks: (0..cfg.layers).map(|_| Block::new(cfg, device)).collect(),
            norm_out: LayerNormConfig::new(cfg.embed).init(device),
            head: GmmHead::new(cfg, device),
            embed: cfg.embed,
        }
    }

    /// Mixture parameters of the action at every step of every window:
    /// each tensor of the output is [batch, window, ...].
    pub fn forward(&self, input: PolicyInput) -> GmmOutput {
        let [b, t, _] = input.proprio.dims();
        let device = input.proprio.device();
        let d = self.embed;
        let action = self.action_token.val().reshape([1, 1, d]).expand([b, t, d]);
        // [batch, window, tokens, embed]
        let tokens = Tensor::stack::<4>(
            vec![
                self.instruction.forward(input.instruction),
                self.proprio.forward(input.proprio),
                self.objects.forward(input.objects),
                action,
            ],
            2,
        );
        let modality = self.modality.val().reshape([1, 1, TOKENS_PER_STEP, d]);
        let time = sinusoid(t, d, &device).reshape([1, t, 1, d]);
        let x = (tokens + modality + time).reshape([b, t * TOKENS_PER_STEP, d]);
        let blocked = block_causal_mask(t, TOKENS_PER_STEP, &device);
        let mut x = x;
        for block in &self.blocks {
            x = block.forward(x, blocked.clone());
        }
        let x = self.norm_out.forward(x).reshape([b, t, TOKENS_PER_STEP, d]);
        // The action token of each step: [batch, window, embed].
        let action_out = x
            .slice([0..b, 0..t, TOKENS_PER_STEP - 1..TOKENS_PER_STEP, 0..d])
            .reshape([b, t, d]);
        self.head.forward(action_out)
    }
}

/// Sinusoidal encoding of step indices 0..steps: [steps, dim].
pub fn sinusoid(steps: usize, dim: usize, device: &Device) -> Tensor<2> {
    let mut data = vec![0.0f32; steps * dim];
    for t in 0..steps {
        for i in 0..dim / 2 {
            let freq = (10_000f64).powf(-2.0 * i as f64 / dim as f64);
            let angle = t as f64 * freq;
            data[t * dim + 2 * i] = angle.sin() as f32;
            data[t * dim + 2 * i + 1] = angle.cos() as f32;
        }
    }
    Tensor::from_data(TensorData::new(data, [steps, dim]), device)
}

/// [steps * per_step, steps * per_step], true where token i may NOT attend
/// token j: j belongs to a later step than i.
pub fn block_causal_mask(steps: usize, per_step: usize, device: &Device) -> Tensor<2, Bool> {
    let l = steps * per_step;
    let data: Vec<bool> = (0..l * l)
        .map(|k| (k % l) / per_step > (k / l) / per_step)
        .collect();
    Tensor::from_data(TensorData::new(data, [l, l]), device)
}
