//! LIBERO's BC-Transformer, sized by [`ModelConfig`].
//!
//! Per time step, one token per modality (instruction, proprioception,
//! object states) plus a learned action token; a pre-LayerNorm temporal
//! transformer over the window with a block-causal mask (a token sees every
//! token of steps up to its own); a Gaussian-mixture head on each step's
//! action token.

use burn::module::Param;
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation;

use super::config::ModelConfig;
use super::dropout::{HostDropout, MaskRng};
use super::features::{PROPRIO_DIM, StepFeatures};
use super::gmm::{GmmHead, GmmOutput};

/// Tokens per time step: instruction, proprioception, objects, action.
pub const TOKENS_PER_STEP: usize = 4;

/// Multi-head self-attention with its own head width (burn's splits `d_model`).
#[derive(Module, Debug)]
pub struct Attention {
    /// Query, key and value projections in one matrix: one matmul, not three.
    qkv: Linear,
    output: Linear,
    dropout: HostDropout,
    heads: usize,
    head_dim: usize,
}

impl Attention {
    fn new(cfg: &ModelConfig, rng: &MaskRng, device: &Device) -> Self {
        let inner = cfg.heads * cfg.head_dim;
        Self {
            qkv: LinearConfig::new(cfg.embed, 3 * inner).init(device),
            output: LinearConfig::new(inner, cfg.embed).init(device),
            dropout: HostDropout::new(cfg.dropout, rng.clone()),
            heads: cfg.heads,
            head_dim: cfg.head_dim,
        }
    }

    /// x: [batch, len, embed]; bias: [1, 1, len, len], 0 where attention is
    /// allowed and -1e9 where not. Returns [batch, len, embed].
    fn forward(&self, x: Tensor<3>, bias: Tensor<4>) -> Tensor<3> {
        let [b, l, _] = x.dims();
        let (h, hd) = (self.heads, self.head_dim);
        // [3, batch, heads, len, head_dim]
        let qkv = self
            .qkv
            .forward(x)
            .reshape([b, l, 3, h, hd])
            .permute([2, 0, 3, 1, 4]);
        let part = |i: usize| {
            qkv.clone()
                .slice([i..i + 1, 0..b, 0..h, 0..l, 0..hd])
                .reshape([b, h, l, hd])
        };
        let (q, k, v) = (part(0), part(1), part(2));
        // [batch, heads, len, len]
        let scores = q.matmul(k.swap_dims(2, 3)) * (1.0 / (hd as f64).sqrt()) + bias;
        let weights = activation::softmax(scores, 3);
        let context = self.dropout.forward(weights).matmul(v);
        let context = context.swap_dims(1, 2).reshape([b, l, h * hd]);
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
    dropout: HostDropout,
}

impl Block {
    fn new(cfg: &ModelConfig, rng: &MaskRng, device: &Device) -> Self {
        Self {
            norm_attn: LayerNormConfig::new(cfg.embed).init(device),
            attention: Attention::new(cfg, rng, device),
            norm_mlp: LayerNormConfig::new(cfg.embed).init(device),
            fc1: LinearConfig::new(cfg.embed, cfg.mlp).init(device),
            fc2: LinearConfig::new(cfg.mlp, cfg.embed).init(device),
            dropout: HostDropout::new(cfg.dropout, rng.clone()),
        }
    }

    /// x: [batch, len, embed] -> [batch, len, embed]
    fn forward(&self, x: Tensor<3>, bias: Tensor<4>) -> Tensor<3> {
        let a = self
            .attention
            .forward(self.norm_attn.forward(x.clone()), bias);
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
    /// Dropout's generator, shared by every layer.
    #[module(skip)]
    dropout_rng: MaskRng,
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

impl PolicyInput {
    /// A batch of `batch` windows of `window` steps from `rows`, in
    /// batch-major order: each row is one step's instruction embedding and
    /// features. The one place host features become the model's tensors.
    pub fn from_rows<'a>(
        batch: usize,
        window: usize,
        rows: impl Iterator<Item = (&'a [f32], &'a StepFeatures)>,
        device: &Device,
    ) -> Self {
        let (mut ins, mut pro, mut objs) = (Vec::new(), Vec::new(), Vec::new());
        let (mut ins_dim, mut obj_dim) = (0, 0);
        for (instruction, step) in rows {
            ins_dim = instruction.len();
            obj_dim = step.objects.len();
            ins.extend_from_slice(instruction);
            pro.extend_from_slice(&step.proprio);
            objs.extend_from_slice(&step.objects);
        }
        Self {
            instruction: Tensor::from_data(TensorData::new(ins, [batch, window, ins_dim]), device),
            proprio: Tensor::from_data(TensorData::new(pro, [batch, window, PROPRIO_DIM]), device),
            objects: Tensor::from_data(TensorData::new(objs, [batch, window, obj_dim]), device),
        }
    }
}

impl BcTransformer {
    pub fn new(cfg: &ModelConfig, device: &Device) -> Self {
        let small = Initializer::Normal {
            mean: 0.0,
            std: 0.02,
        };
        let rng = MaskRng::new(0);
        Self {
            instruction: LinearConfig::new(cfg.instruction_dim, cfg.embed).init(device),
            proprio: LinearConfig::new(cfg.proprio_dim(), cfg.embed).init(device),
            objects: LinearConfig::new(cfg.object_dim, cfg.embed).init(device),
            action_token: small.init([cfg.embed], device),
            modality: small.init([TOKENS_PER_STEP, cfg.embed], device),
            blocks: (0..cfg.layers)
                .map(|_| Block::new(cfg, &rng, device))
                .collect(),
            norm_out: LayerNormConfig::new(cfg.embed).init(device),
            head: GmmHead::new(cfg, device),
            embed: cfg.embed,
            dropout_rng: rng,
        }
    }

    /// Restarts the dropout masks' generator (training does, from its seed).
    pub fn seed_dropout(&self, seed: u64) {
        self.dropout_rng.reseed(seed);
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
        let l = t * TOKENS_PER_STEP;
        // An additive bias broadcast over batch and heads is cheaper than
        // filling an expanded boolean mask in every layer.
        let bias = Tensor::<2>::zeros([l, l], &device)
            .mask_fill(block_causal_mask(t, TOKENS_PER_STEP, &device), -1e9)
            .reshape([1, 1, l, l]);
        let mut x = x;
        for block in &self.blocks {
            x = block.forward(x, bias.clone());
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
