//! LIBERO's BC-Transformer, sized by [`ModelConfig`].
//!
//! Per time step, one token per modality (instruction, proprioception,
//! object states) plus a learned action token; a pre-LayerNorm temporal
//! transformer over the window with a block-causal mask (a token sees every
//! token of steps up to its own); a Gaussian-mixture head on each step's
//! action token.

use ata_common::protocol::jobs::Numerics;
use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation;

use super::config::ModelConfig;
use super::dropout::{HostDropout, MaskRng};
use super::features::{PROPRIO_DIM, StepFeatures};
use super::fused;
use super::gmm::{GmmHead, GmmOutput};

/// Tokens per time step without images: instruction, proprioception,
/// objects, action. Each camera adds one, before the action token.
pub const TOKENS_PER_STEP: usize = 4;

/// A small conv encoder: one camera image to one token.
#[derive(Module, Debug)]
pub struct ImageEncoder {
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    project: Linear,
}

impl ImageEncoder {
    fn new(embed: usize, device: &Device) -> Self {
        let conv = |cin: usize, cout: usize, k: usize| {
            Conv2dConfig::new([cin, cout], [k, k])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(k / 2, k / 2, k / 2, k / 2))
                .init(device)
        };
        Self {
            conv1: conv(3, 16, 5),
            conv2: conv(16, 32, 3),
            conv3: conv(32, 32, 3),
            project: LinearConfig::new(32, embed).init(device),
        }
    }

    /// images: [n, 3, height, width] in [0, 1] -> [n, embed]
    fn forward(&self, images: Tensor<4>, numerics: Numerics) -> Tensor<2> {
        let x = activation::relu(self.conv1.forward(images));
        let x = activation::relu(self.conv2.forward(x));
        let x = activation::relu(self.conv3.forward(x));
        let [n, c, h, w] = x.dims();
        // Global average pooling.
        let pooled = x.reshape([n, c, h * w]).mean_dim(2).reshape([n, c]);
        layer(&self.project, pooled, numerics)
    }
}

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
    /// allowed and -1e9 where not: the block-causal mask of steps of
    /// `per_step` tokens. Returns [batch, len, embed].
    fn forward(
        &self,
        x: Tensor<3>,
        bias: Tensor<4>,
        per_step: usize,
        numerics: Numerics,
    ) -> Tensor<3> {
        let [b, l, e] = x.dims();
        let (h, hd) = (self.heads, self.head_dim);
        let (q, k, v) = if numerics.is_first() {
            // [3, batch, heads, len, head_dim]
            let qkv = linear(&self.qkv, x, numerics)
                .reshape([b, l, 3, h, hd])
                .permute([2, 0, 3, 1, 4]);
            let part = |i: usize| {
                qkv.clone()
                    .slice([i..i + 1, 0..b, 0..h, 0..l, 0..hd])
                    .reshape([b, h, l, hd])
            };
            (part(0), part(1), part(2))
        } else {
            // Each of q, k and v its own product with its third of the
            // weight's columns: no slice of the packed output to copy (and
            // to zero-fill and assign into in the backward).
            let x = x.reshape([b * l, e]);
            let weight = self.qkv.weight.val();
            let bias = self.qkv.bias.as_ref().map(Param::val);
            let inner = h * hd;
            let part = |i: usize| {
                let cols = i * inner..(i + 1) * inner;
                let w = weight.clone().slice([0..e, cols.clone()]);
                let y = match &bias {
                    Some(bias) if numerics >= Numerics(4) && fused::takes(&x) => {
                        fused::affine(x.clone(), w, bias.clone().slice([cols]))
                    }
                    Some(bias) => {
                        x.clone().matmul(w) + bias.clone().slice([cols]).unsqueeze_dim::<2>(0)
                    }
                    None => x.clone().matmul(w),
                };
                // [batch, len, heads, head_dim]: the fused kernel reads
                // the heads where the product wrote them.
                y.reshape([b, l, h, hd])
            };
            (part(0), part(1), part(2))
        };
        let scale = 1.0 / (hd as f64).sqrt();
        let context = if numerics >= Numerics(3) && fused::takes(&q) {
            // The same multipliers the decomposition's dropout would draw.
            let keep = self.dropout.mask(Shape::new([b, h, l, l]), &q.device());
            fused::attention([q, k, v], keep, scale as f32, per_step)
        } else {
            let [q, k, v] = if numerics.is_first() {
                [q, k, v]
            } else {
                [q, k, v].map(|x| x.swap_dims(1, 2))
            };
            attend(q, k, v, bias, scale, |w| self.dropout.forward(w)).swap_dims(1, 2)
        };
        let context = context.reshape([b, l, h * hd]);
        linear(&self.output, context, numerics)
    }
}

/// q, k, v: [batch, heads, len, head_dim] -> [batch, heads, len, head_dim]:
/// softmax(q k^T * scale + bias) over the keys, the weights through
/// `drop`, times v. The model's attention, op for op (`ata-worker bench
/// attention` times it).
pub fn attend(
    q: Tensor<4>,
    k: Tensor<4>,
    v: Tensor<4>,
    bias: Tensor<4>,
    scale: f64,
    drop: impl FnOnce(Tensor<4>) -> Tensor<4>,
) -> Tensor<4> {
    // [batch, heads, len, len]
    let scores = q.matmul(k.swap_dims(2, 3)) * scale + bias;
    drop(activation::softmax(scores, 3)).matmul(v)
}

/// `layer` on each of x's [batch, len, in] rows: with numerics 1 as burn's
/// batched product per window ([`Numerics`]), from 2 as one product over
/// every row, whose weight gradient is one matrix product, not a sum of
/// per-window ones, from 4 as the fused op's product on flex.
fn linear(layer: &Linear, x: Tensor<3>, numerics: Numerics) -> Tensor<3> {
    if numerics.is_first() {
        return layer.forward(x);
    }
    if numerics >= Numerics(4) && fused::takes(&x) {
        return fused::linear(layer, x);
    }
    let [b, l, i] = x.dims();
    let y = layer.forward(x.reshape([b * l, i]));
    let o = y.dims()[1];
    y.reshape([b, l, o])
}

/// A layer outside the blocks (the tokens' embeddings, the image
/// encoder's projection, the head's): burn's forward on x as it comes
/// before numerics 4, the fused op's product on flex from 4.
pub fn layer<const D: usize>(layer: &Linear, x: Tensor<D>, numerics: Numerics) -> Tensor<D> {
    if numerics >= Numerics(4) {
        fused::linear(layer, x)
    } else {
        layer.forward(x)
    }
}

/// A layer norm of the model (built with `LayerNormConfig`'s default
/// epsilon): burn's before numerics 5, the fused op on flex from 5.
fn norm(layer: &LayerNorm, x: Tensor<3>, numerics: Numerics) -> Tensor<3> {
    if numerics >= Numerics(5) {
        fused::layer_norm(layer, x, LayerNormConfig::new(1).epsilon)
    } else {
        layer.forward(x)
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
    fn forward(
        &self,
        x: Tensor<3>,
        bias: Tensor<4>,
        per_step: usize,
        numerics: Numerics,
    ) -> Tensor<3> {
        let a = self.attention.forward(
            norm(&self.norm_attn, x.clone(), numerics),
            bias,
            per_step,
            numerics,
        );
        let x = x + self.dropout.forward(a);
        let up = linear(
            &self.fc1,
            norm(&self.norm_mlp, x.clone(), numerics),
            numerics,
        );
        let up = if numerics >= Numerics(3) {
            fused::gelu(up)
        } else {
            activation::gelu(up)
        };
        let h = linear(&self.fc2, up, numerics);
        x + self.dropout.forward(h)
    }
}

/// The policy network.
#[derive(Module, Debug)]
pub struct BcTransformer {
    instruction: Linear,
    proprio: Linear,
    objects: Linear,
    /// One encoder per camera; empty without image observations.
    cameras: Vec<ImageEncoder>,
    /// The learned action token, one per step: [embed].
    action_token: Param<Tensor<1>>,
    /// Learned modality embeddings: [tokens per step, embed].
    modality: Param<Tensor<2>>,
    blocks: Vec<Block>,
    norm_out: LayerNorm,
    head: GmmHead,
    embed: usize,
    tokens: usize,
    /// Dropout's generator, shared by every layer.
    #[module(skip)]
    dropout_rng: MaskRng,
    /// The arithmetic of its passes: numerics 1 unless a training or
    /// affinity job asks for another.
    #[module(skip)]
    numerics: Numerics,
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
    /// Per camera: [batch * window, 3, height, width] in [0, 1]; empty
    /// without image observations.
    pub images: Vec<Tensor<4>>,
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
        let mut pixels: Vec<Vec<f32>> = Vec::new();
        let (mut ins_dim, mut obj_dim, mut side) = (0, 0, 0);
        for (instruction, step) in rows {
            ins_dim = instruction.len();
            obj_dim = step.objects.len();
            ins.extend_from_slice(instruction);
            pro.extend_from_slice(&step.proprio);
            objs.extend_from_slice(&step.objects);
            pixels.resize(step.images.len(), Vec::new());
            for (out, rgb) in pixels.iter_mut().zip(&step.images) {
                // Interleaved RGB bytes (HWC) to planar [0, 1] floats (CHW).
                let n = rgb.len() / 3;
                side = (n as f64).sqrt().round() as usize;
                for c in 0..3 {
                    out.extend(
                        rgb[c..]
                            .iter()
                            .step_by(3)
                            .take(n)
                            .map(|&v| f32::from(v) / 255.0),
                    );
                }
            }
        }
        let images = pixels
            .into_iter()
            .map(|p| Tensor::from_data(TensorData::new(p, [batch * window, 3, side, side]), device))
            .collect();
        Self {
            instruction: Tensor::from_data(TensorData::new(ins, [batch, window, ins_dim]), device),
            proprio: Tensor::from_data(TensorData::new(pro, [batch, window, PROPRIO_DIM]), device),
            objects: Tensor::from_data(TensorData::new(objs, [batch, window, obj_dim]), device),
            images,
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
        let tokens = TOKENS_PER_STEP + cfg.cameras();
        Self {
            instruction: LinearConfig::new(cfg.instruction_dim, cfg.embed).init(device),
            proprio: LinearConfig::new(cfg.proprio_dim(), cfg.embed).init(device),
            objects: LinearConfig::new(cfg.object_dim, cfg.embed).init(device),
            cameras: (0..cfg.cameras())
                .map(|_| ImageEncoder::new(cfg.embed, device))
                .collect(),
            action_token: small.init([cfg.embed], device),
            modality: small.init([tokens, cfg.embed], device),
            blocks: (0..cfg.layers)
                .map(|_| Block::new(cfg, &rng, device))
                .collect(),
            norm_out: LayerNormConfig::new(cfg.embed).init(device),
            head: GmmHead::new(cfg, device),
            embed: cfg.embed,
            tokens,
            dropout_rng: rng,
            numerics: Numerics::FIRST,
        }
    }

    /// The model computing with `numerics` (the same weights).
    pub fn with_numerics(self, numerics: Numerics) -> Self {
        Self { numerics, ..self }
    }

    /// Actions the head predicts per step (1 without chunking).
    pub fn chunk(&self) -> usize {
        self.head.chunk()
    }

    /// Restarts the dropout masks' generator (training does, from its seed).
    pub fn seed_dropout(&self, seed: u64) {
        self.dropout_rng.reseed(seed);
    }

    /// Mixture parameters of the next `chunk` actions at every step of every
    /// window: each tensor of the output is [batch, window * chunk, ...].
    pub fn forward(&self, input: PolicyInput) -> GmmOutput {
        self.head.forward(self.action_tokens(input), self.numerics)
    }

    /// [`Self::forward`] at the last step of each window only, what a rollout
    /// acts on: [batch, chunk, ...]. The head, one row per step, runs on one
    /// step instead of the window's.
    pub fn forward_last(&self, input: PolicyInput) -> GmmOutput {
        let [b, t, _] = input.proprio.dims();
        let d = self.embed;
        let actions = self.action_tokens(input);
        self.head
            .forward(actions.slice([0..b, t - 1..t, 0..d]), self.numerics)
    }

    /// The transformer's output at each step's action token: [batch,
    /// window, embed].
    fn action_tokens(&self, input: PolicyInput) -> Tensor<3> {
        let [b, t, _] = input.proprio.dims();
        let device = input.proprio.device();
        let d = self.embed;
        let m = self.tokens;
        let action = self.action_token.val().reshape([1, 1, d]).expand([b, t, d]);
        let numerics = self.numerics;
        let mut per_step = vec![
            layer(&self.instruction, input.instruction, numerics),
            layer(&self.proprio, input.proprio, numerics),
            layer(&self.objects, input.objects, numerics),
        ];
        for (encoder, images) in self.cameras.iter().zip(input.images) {
            per_step.push(encoder.forward(images, numerics).reshape([b, t, d]));
        }
        per_step.push(action);
        // [batch, window, tokens, embed]
        let tokens = Tensor::stack::<4>(per_step, 2);
        let modality = self.modality.val().reshape([1, 1, m, d]);
        let time = sinusoid(t, d, &device).reshape([1, t, 1, d]);
        let x = (tokens + modality + time).reshape([b, t * m, d]);
        let l = t * m;
        // An additive bias broadcast over batch and heads is cheaper than
        // filling an expanded boolean mask in every layer.
        let bias = Tensor::<2>::zeros([l, l], &device)
            .mask_fill(block_causal_mask(t, m, &device), -1e9)
            .reshape([1, 1, l, l]);
        let mut x = x;
        for block in &self.blocks {
            x = block.forward(x, bias.clone(), m, self.numerics);
        }
        let x = norm(&self.norm_out, x, self.numerics).reshape([b, t, m, d]);
        // The action token of each step: [batch, window, embed].
        x.slice([0..b, 0..t, m - 1..m, 0..d]).reshape([b, t, d])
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
