//! Fused ops of numerics 3 on the flex backend, through burn's backend
//! extensions: each one pass over memory forward and one backward,
//! vectorised at the CPU's SIMD width, the heads or chunks of a tensor
//! spread over the worker's threads.
//!
//! Attention: [`super::fused_attention`]'s kernel, one (batch, head) at a
//! time, in place of the model's decomposition (two batched products, a
//! scale, a bias, a softmax and the dropout multiply, each a pass over
//! memory with its own backward), skipping the future steps the mask
//! hides.
//!
//! Layer norm (numerics 5): [`super::fused_norm`]'s rows, forward and
//! backward, in place of burn's decomposition under autodiff.
//!
//! GELU: burn's flex GELU is already one pass, but it calls
//! libm's scalar `erff` per element (and `exp` in the backward): 11% of a
//! training step of the small model at one thread (docs/policy.md,
//! "Numerics 2"). Here the normal CDF comes from a Chebyshev fit of erfc
//! and exp from a range reduction with a polynomial, both branch-free, so
//! the loops vectorise; against libm they agree to a few units in the last
//! place ([`tests`]). Other backends (wgpu) and other float types keep
//! burn's own op: numerics name the CPU's arithmetic.

use std::mem::MaybeUninit;

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Dispatch, DispatchDevice, Flex, backend_extension};
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::{DType, activation};
use rayon::prelude::*;

use super::fused_attention::{Head, backward_simd, forward_simd};
use super::gemm::{self, Dims, Operand};
use super::uninit::written;

/// The fused ops. Only flex (and autodiff over it) implements them; callers
/// go through [`gelu`], which picks burn's op on every other device.
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: burn::backend::Backend {
    /// GELU with the exact (erf) form, element-wise.
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// Block-causal attention: q, k, v `[batch, len, heads, dim]` (each
    /// token's heads side by side, as a product's rows give them); `keep`
    /// `[batch, heads, len, len]`, the dropout multipliers of the weights
    /// (1 without dropout); token i sees the tokens of its own and every
    /// earlier step of `per_step` tokens. The context, `[batch, len,
    /// heads, dim]`: per head `(softmax(scale q k^T + mask) * keep) v`.
    fn fused_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        keep: FloatTensor<Self>,
        scale: f32,
        per_step: usize,
    ) -> FloatTensor<Self>;

    /// Layer normalisation of rows: x `[m, dim]`, gamma and beta `[dim]`;
    /// `(x - mean) / sqrt(var + eps) gamma + beta` per row, the variance
    /// biased ([`super::fused_norm`]).
    fn fused_layer_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f32,
    ) -> FloatTensor<Self>;

    /// A linear layer on rows: x `[m, in]`, weight `[in, out]`, bias
    /// `[out]`; `x weight + bias`, `[m, out]`, each value the bias then one
    /// fused multiply-add per input in order ([`super::gemm`]).
    fn fused_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
}

impl FusedOps for Flex {
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        gelu_forward(x)
    }

    fn fused_layer_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f32,
    ) -> FloatTensor<Self> {
        NormState::new(x, gamma, beta, eps).1
    }

    fn fused_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        keep: FloatTensor<Self>,
        scale: f32,
        per_step: usize,
    ) -> FloatTensor<Self> {
        AttentionState::new([q, k, v, keep], scale, per_step).1
    }

    fn fused_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        LinearState::new(x, weight).forward(&contiguous(bias))
    }
}

/// A linear layer's input and weight (contiguous): what its forward
/// multiplies and its backward needs.
#[derive(Debug, Clone)]
struct LinearState {
    x: FloatTensor<Flex>,
    weight: FloatTensor<Flex>,
}

impl LinearState {
    fn new(x: FloatTensor<Flex>, weight: FloatTensor<Flex>) -> Self {
        Self {
            x: contiguous(x),
            weight: contiguous(weight),
        }
    }

    /// `[m, in]`, `[in, out]`.
    fn dims(&self) -> Dims {
        let (x, w) = (self.x.layout().shape(), self.weight.layout().shape());
        assert_eq!(
            x[1], w[0],
            "x is [{}, {}], the weight [{}, {}]",
            x[0], x[1], w[0], w[1]
        );
        Dims {
            m: x[0],
            k: x[1],
            n: w[1],
        }
    }

    fn forward(&self, bias: &FloatTensor<Flex>) -> FloatTensor<Flex> {
        let dims = self.dims();
        let (x, w) = (values(&self.x), values(&self.weight));
        let out = gemm::product(dims, Operand::rows(x), Operand::rows(w), Some(values(bias)));
        from_vec(out, Shape::new([dims.m, dims.n]))
    }

    /// The gradients of x (`dy weight^T`), the weight (`x^T dy`) and the
    /// bias (dy's column sums) from dy's, each where `wanted`.
    fn backward(&self, dy: FloatTensor<Flex>, wanted: [bool; 3]) -> [Option<FloatTensor<Flex>>; 3] {
        let Dims { m, k, n } = self.dims();
        let dy = contiguous(dy);
        let g = values(&dy);
        let (x, w) = (values(&self.x), values(&self.weight));
        let dx = wanted[0].then(|| {
            let dims = Dims { m, k: n, n: k };
            let dx = gemm::product(dims, Operand::rows(g), Operand::transposed(w), None);
            from_vec(dx, Shape::new([m, k]))
        });
        let dw = wanted[1].then(|| {
            let dims = Dims { m: k, k: m, n };
            let dw = gemm::product(dims, Operand::transposed(x), Operand::rows(g), None);
            from_vec(dw, Shape::new([k, n]))
        });
        let db = wanted[2].then(|| from_vec(gemm::column_sums(m, n, g), Shape::new([n])));
        [dx, dw, db]
    }
}

/// What attention's backward needs: its inputs (contiguous) and the
/// softmax weights `p` `[batch * heads, len, len]` before dropout.
#[derive(Debug, Clone)]
struct AttentionState {
    qkv_keep: [FloatTensor<Flex>; 4],
    p: Vec<f32>,
    head: Head,
    heads: usize,
}

impl AttentionState {
    /// The forward pass: the state and the context. q, k, v and the
    /// context are `[batch, len, heads, dim]`: one task per batch element
    /// (its heads interleave in its rows), a head at a time.
    fn new(
        inputs: [FloatTensor<Flex>; 4],
        scale: f32,
        per_step: usize,
    ) -> (Self, FloatTensor<Flex>) {
        let qkv_keep = inputs.map(contiguous);
        let shape = qkv_keep[0].layout().shape().clone();
        let [b, l, h, d] = [shape[0], shape[1], shape[2], shape[3]];
        let head = Head {
            len: l,
            dim: d,
            stride: h * d,
            per_step,
            scale,
        };
        let (per_batch, ll) = (l * h * d, l * l);
        let [q, k, v, keep] = qkv_keep.each_ref().map(values);
        // SAFETY: each head's kernel writes every value of its p and of
        // its columns of the context, and the heads cover them all.
        #[allow(unsafe_code)]
        let [p, out] = unsafe {
            written([b * h * ll, b * per_batch], |[p, out]| {
                p.par_chunks_mut(h * ll)
                    .zip(out.par_chunks_mut(per_batch))
                    .enumerate()
                    .for_each(|(i, (p, out))| {
                        let base = i * per_batch;
                        for (hh, p) in p.chunks_exact_mut(ll).enumerate() {
                            let at = base + hh * d..;
                            let keep = &keep[(i * h + hh) * ll..][..ll];
                            let (q, k, v) = (&q[at.clone()], &k[at.clone()], &v[at]);
                            forward_simd(head, q, k, v, keep, p, &mut out[hh * d..]);
                        }
                    });
            })
        };
        let state = Self {
            qkv_keep,
            p,
            head,
            heads: h,
        };
        (state, from_vec(out, shape))
    }

    /// The gradients of q, k and v from the context's.
    fn backward(&self, dout: FloatTensor<Flex>) -> [FloatTensor<Flex>; 3] {
        let dout = contiguous(dout);
        let dout = values(&dout);
        let shape = self.qkv_keep[0].layout().shape().clone();
        let (head, h) = (self.head, self.heads);
        let (per_batch, ll) = (head.len * head.stride, head.len * head.len);
        let [q, k, v, keep] = self.qkv_keep.each_ref().map(values);
        let n = shape.num_elements();
        // SAFETY: each head's kernel writes every value of its columns of
        // dq, dk and dv, and the heads cover them all.
        #[allow(unsafe_code)]
        let grads = unsafe {
            written([n; 3], |[dq, dk, dv]| {
                dq.par_chunks_mut(per_batch)
                    .zip(dk.par_chunks_mut(per_batch))
                    .zip(dv.par_chunks_mut(per_batch))
                    .enumerate()
                    .for_each(|(i, ((dq, dk), dv))| {
                        for hh in 0..h {
                            let at = i * per_batch + head.dim * hh..;
                            let pp = (i * h + hh) * ll..(i * h + hh + 1) * ll;
                            let c = head.dim * hh..;
                            backward_simd(
                                head,
                                &q[at.clone()],
                                &k[at.clone()],
                                &v[at.clone()],
                                &keep[pp.clone()],
                                &self.p[pp],
                                &dout[at],
                                &mut dq[c.clone()],
                                &mut dk[c.clone()],
                                &mut dv[c],
                            );
                        }
                    });
            })
        };
        grads.map(|g| from_vec(g, shape.clone()))
    }
}

/// What layer normalisation's backward needs: each row's x^ and
/// 1 / sqrt(var + eps), and gamma.
#[derive(Debug, Clone)]
struct NormState {
    normalised: super::fused_norm::Normalised,
    gamma: FloatTensor<Flex>,
    shape: Shape,
}

impl NormState {
    fn new(
        x: FloatTensor<Flex>,
        gamma: FloatTensor<Flex>,
        beta: FloatTensor<Flex>,
        eps: f32,
    ) -> (Self, FloatTensor<Flex>) {
        let [x, gamma, beta] = [x, gamma, beta].map(contiguous);
        let shape = x.layout().shape().clone();
        let dim = shape[shape.num_dims() - 1];
        let (y, normalised) =
            super::fused_norm::forward(values(&x), dim, values(&gamma), values(&beta), eps);
        let out = from_vec(y, shape.clone());
        (
            Self {
                normalised,
                gamma,
                shape,
            },
            out,
        )
    }

    /// The gradients of x, gamma and beta.
    fn backward(&self, dy: FloatTensor<Flex>) -> [FloatTensor<Flex>; 3] {
        let dy = contiguous(dy);
        let [dx, dgamma, dbeta] =
            super::fused_norm::backward(&self.normalised, values(&self.gamma), values(&dy));
        let dim = Shape::new([self.normalised.dim]);
        [
            from_vec(dx, self.shape.clone()),
            from_vec(dgamma, dim.clone()),
            from_vec(dbeta, dim),
        ]
    }
}

/// An op's state that gives the gradients of its three inputs from its
/// output's: those `wanted` (the tracked ones) at least.
trait ThreeInputs: Clone + Send + std::fmt::Debug + 'static {
    fn gradients(
        &self,
        grad: FloatTensor<Flex>,
        wanted: [bool; 3],
    ) -> [Option<FloatTensor<Flex>>; 3];
}

impl ThreeInputs for NormState {
    fn gradients(&self, grad: FloatTensor<Flex>, _: [bool; 3]) -> [Option<FloatTensor<Flex>>; 3] {
        self.backward(grad).map(Some)
    }
}

impl ThreeInputs for AttentionState {
    fn gradients(&self, grad: FloatTensor<Flex>, _: [bool; 3]) -> [Option<FloatTensor<Flex>>; 3] {
        self.backward(grad).map(Some)
    }
}

impl ThreeInputs for LinearState {
    fn gradients(
        &self,
        grad: FloatTensor<Flex>,
        wanted: [bool; 3],
    ) -> [Option<FloatTensor<Flex>>; 3] {
        self.backward(grad, wanted)
    }
}

/// The backward of an op whose state is an `S`: each tracked parent gets
/// its gradient.
#[derive(Debug)]
struct ThreeGradients<S>(std::marker::PhantomData<S>);

impl<S> Default for ThreeGradients<S> {
    fn default() -> Self {
        Self(std::marker::PhantomData)
    }
}

impl<S: ThreeInputs> Backward<Flex, 3> for ThreeGradients<S> {
    type State = S;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let grad = grads.consume::<Flex>(&ops.node);
        let wanted = ops.parents.each_ref().map(Option::is_some);
        let computed = ops.state.gradients(grad, wanted);
        register(grads, ops.parents.map(|p| p.map(|p| p.id)), computed);
    }
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn fused_layer_norm(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        eps: f32,
    ) -> FloatTensor<Self> {
        match ThreeGradients::<NormState>::default()
            .prepare::<C>([x.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (x, gamma, beta) = (
                    x.into_primitive(),
                    gamma.into_primitive(),
                    beta.into_primitive(),
                );
                let (state, out) = NormState::new(x, gamma, beta, eps);
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::fused_layer_norm(
                x.into_primitive(),
                gamma.into_primitive(),
                beta.into_primitive(),
                eps,
            )),
        }
    }

    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct GeluBackward;

        impl Backward<Flex, 1> for GeluBackward {
            /// The input: the backward recomputes erf from it.
            type State = FloatTensor<Flex>;

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let [parent] = ops.parents;
                let grad = grads.consume::<Flex>(&ops.node);
                if let Some(parent) = parent {
                    grads.register::<Flex>(parent.id, gelu_backward(ops.state, grad));
                }
            }
        }

        match GeluBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let out = Flex::fused_gelu(x.clone());
                prep.finish(x, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::fused_gelu(x.into_primitive())),
        }
    }

    fn fused_attention(
        q: FloatTensor<Self>,
        k: FloatTensor<Self>,
        v: FloatTensor<Self>,
        keep: FloatTensor<Self>,
        scale: f32,
        per_step: usize,
    ) -> FloatTensor<Self> {
        // The multipliers are data: no gradient flows to them.
        let keep = keep.into_primitive();
        match ThreeGradients::<AttentionState>::default()
            .prepare::<C>([q.node(), k.node(), v.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let inputs = [q, k, v].map(|x| x.into_primitive());
                let [q, k, v] = inputs;
                let inputs = [q, k, v, keep];
                let (state, out) = AttentionState::new(inputs, scale, per_step);
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::fused_attention(
                q.into_primitive(),
                k.into_primitive(),
                v.into_primitive(),
                keep,
                scale,
                per_step,
            )),
        }
    }

    fn fused_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        match ThreeGradients::<LinearState>::default()
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let state = LinearState::new(x.into_primitive(), weight.into_primitive());
                let out = state.forward(&contiguous(bias.into_primitive()));
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::fused_linear(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
            )),
        }
    }
}

/// Each tracked parent's gradient, where computed, into `grads`.
fn register<const N: usize>(
    grads: &mut Gradients,
    parents: [Option<NodeId>; N],
    computed: [Option<FloatTensor<Flex>>; N],
) {
    for (parent, g) in parents.into_iter().zip(computed) {
        if let (Some(parent), Some(g)) = (parent, g) {
            grads.register::<Flex>(parent, g);
        }
    }
}

/// Block-causal attention (see [`FusedOps::fused_attention`]) with the
/// fused kernel: for tensors the kernels take ([`takes`]). q, k, v and the
/// context are `[batch, len, heads, dim]`.
pub fn attention(
    [q, k, v]: [Tensor<4>; 3],
    keep: Option<Tensor<4>>,
    scale: f32,
    per_step: usize,
) -> Tensor<4> {
    let keep = keep.unwrap_or_else(|| {
        let [b, l, h, _] = q.dims();
        Tensor::ones([b, h, l, l], &q.device())
    });
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_attention(
        q.into_dispatch(),
        k.into_dispatch(),
        v.into_dispatch(),
        keep.into_dispatch(),
        scale,
        per_step,
    ))
}

/// `norm` (built with epsilon `eps`: burn keeps its own private) on the
/// last dimension of `x`: the fused op on flex f32 tensors (numerics 5),
/// burn's `LayerNorm::forward` elsewhere or without a beta.
pub fn layer_norm<const D: usize>(norm: &burn::nn::LayerNorm, x: Tensor<D>, eps: f64) -> Tensor<D> {
    let Some(beta) = norm.beta.as_ref().filter(|_| takes(&x)) else {
        return norm.forward(x);
    };
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_layer_norm(
        x.into_dispatch(),
        norm.gamma.val().into_dispatch(),
        beta.val().into_dispatch(),
        eps as f32,
    ))
}

/// GELU, `x * Phi(x)`: the fused kernel on flex f32 tensors, burn's
/// `activation::gelu` elsewhere.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !takes(&x) {
        return activation::gelu(x);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_gelu(x.into_dispatch()))
}

/// `layer` on the last dimension of `x`: numerics 4's product
/// ([`FusedOps::fused_linear`]) on flex f32 tensors for a layer with a
/// bias, burn's `Linear::forward` otherwise.
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    let Some(bias) = layer.bias.as_ref().filter(|_| takes(&x)) else {
        return layer.forward(x);
    };
    let dims = x.dims();
    let rows = dims[..D - 1].iter().product();
    let y = affine(
        x.reshape([rows, dims[D - 1]]),
        layer.weight.val(),
        bias.val(),
    );
    let mut shape = dims;
    shape[D - 1] = y.dims()[1];
    y.reshape(shape)
}

/// `x weight + bias` (x `[m, in]`, weight `[in, out]`) with
/// [`FusedOps::fused_linear`]: for tensors the kernels take ([`takes`]).
pub fn affine(x: Tensor<2>, weight: Tensor<2>, bias: Tensor<1>) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_linear(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
    ))
}

/// Whether the fused kernels compute on `x`: f32 on flex.
pub fn takes<const D: usize>(x: &Tensor<D>) -> bool {
    x.dtype() == DType::F32 && is_flex(&x.device())
}

/// Whether `device` computes on flex (with or without autodiff).
pub fn is_flex(device: &Device) -> bool {
    matches!(
        device.clone().inner().as_dispatch(),
        DispatchDevice::Flex(_)
    )
}

/// `x` with its values in row-major order in its storage.
pub(super) fn contiguous(x: FloatTensor<Flex>) -> FloatTensor<Flex> {
    if x.is_contiguous() {
        x
    } else {
        x.to_contiguous()
    }
}

/// The values of a [`contiguous`] tensor.
pub(super) fn values(x: &FloatTensor<Flex>) -> &[f32] {
    let start = x.layout().start_offset();
    &x.storage::<f32>()[start..start + x.layout().num_elements()]
}

pub(super) fn from_vec(values: Vec<f32>, shape: Shape) -> FloatTensor<Flex> {
    Flex::float_from_data(TensorData::new(values, shape), &Default::default())
}

/// Elements per task of the element-wise ops on the thread pool.
const CHUNK: usize = 1 << 14;

/// GELU of the values of `x`, chunk by chunk on the thread pool, into a
/// new tensor of its shape.
fn gelu_forward(x: FloatTensor<Flex>) -> FloatTensor<Flex> {
    let x = contiguous(x);
    let shape = x.layout().shape().clone();
    let x = values(&x);
    // SAFETY: the chunks cover the output, and `gelu_slice` writes each of
    // its chunk's values (x's chunks are as long).
    #[allow(unsafe_code)]
    let [out] = unsafe {
        written([x.len()], |[out]| {
            out.par_chunks_mut(CHUNK)
                .zip(x.par_chunks(CHUNK))
                .for_each(|(out, x)| gelu_slice(x, out));
        })
    };
    from_vec(out, shape)
}

fn gelu_backward(x: FloatTensor<Flex>, grad: FloatTensor<Flex>) -> FloatTensor<Flex> {
    let grad = contiguous(grad);
    let g = values(&grad);
    let x = contiguous(x);
    let shape = x.layout().shape().clone();
    let x = values(&x);
    assert_eq!(g.len(), x.len(), "the gradient is not x's shape");
    // SAFETY: the chunks cover the output, and `gelu_grad_slice` writes
    // each of its chunk's values (x's and g's chunks are as long).
    #[allow(unsafe_code)]
    let [out] = unsafe {
        written([x.len()], |[out]| {
            out.par_chunks_mut(CHUNK)
                .zip(x.par_chunks(CHUNK).zip(g.par_chunks(CHUNK)))
                .for_each(|(out, (x, g))| gelu_grad_slice(x, g, out));
        })
    };
    from_vec(out, shape)
}

#[macerator::with_simd]
// `S` picks the instruction set the body is compiled for.
#[allow(clippy::extra_unused_type_parameters)]
fn gelu_slice<S: macerator::Simd>(x: &[f32], out: &mut [MaybeUninit<f32>]) {
    for (o, &x) in out.iter_mut().zip(x) {
        o.write(gelu_one(x));
    }
}

#[macerator::with_simd]
// `S` picks the instruction set the body is compiled for.
#[allow(clippy::extra_unused_type_parameters)]
fn gelu_grad_slice<S: macerator::Simd>(x: &[f32], g: &[f32], out: &mut [MaybeUninit<f32>]) {
    for ((o, &x), &g) in out.iter_mut().zip(x).zip(g) {
        o.write(g * gelu_grad_one(x));
    }
}

const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// 1 / sqrt(2 pi).
const FRAC_1_SQRT_2PI: f32 = 0.398_942_3;

/// GELU, `x Phi(x)`.
#[inline(always)]
pub fn gelu_one(x: f32) -> f32 {
    x * phi(x)
}

/// d gelu / dx = Phi(x) + x phi'(x).
#[inline(always)]
pub fn gelu_grad_one(x: f32) -> f32 {
    let pdf = FRAC_1_SQRT_2PI * exp(-0.5 * x * x);
    phi(x) + x * pdf
}

/// The standard normal CDF, `erfc(-x / sqrt 2) / 2`, with erfc of |x| /
/// sqrt 2 from its Chebyshev fit (Numerical Recipes' `erfcc`: relative
/// error under 1.2e-7 everywhere) and `1 - erfc / 2` for x > 0: no
/// branches, and no cancellation in the left tail, where burn's `(1 +
/// erf) / 2` loses its digits (both give the same values to a few units
/// in the last place elsewhere).
#[inline(always)]
pub fn phi(x: f32) -> f32 {
    let z = x.abs() * FRAC_1_SQRT_2;
    let t = 1.0 / (1.0 + 0.5 * z);
    let mut p = 0.170_872_77_f32;
    for c in [
        -0.822_152_2,
        1.488_515_9,
        -1.135_204,
        0.278_868_07,
        -0.186_288_06,
        0.096_784_18,
        0.374_091_96,
        1.000_023_7,
        -1.265_512_2,
    ] {
        p = p.mul_add(t, c);
    }
    let half_erfc = 0.5 * t * exp(p - z * z);
    if x < 0.0 { half_erfc } else { 1.0 - half_erfc }
}

/// e^x for x in [-87, 88] (clamped: below, about 1.6e-38 instead of a
/// denormal or 0), as 2^n e^r with |r| <= ln(2) / 2 and e^r a degree-7
/// Taylor polynomial (relative error under 1e-8 before rounding).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    // Adding 1.5 * 2^23 rounds to an integer without a rounding
    // instruction (SSE2 has none), and leaves that integer in the low
    // bits of the sum: 2^n comes from integer arithmetic, no conversion.
    const ROUND: f32 = 12_582_912.0;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = if x < -87.0 { -87.0 } else { x };
    let x = if x > 88.0 { 88.0 } else { x };
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p: f32 = 1.0 / 5040.0;
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p.mul_add(r, c);
    }
    // n is in [-126, 127]: 2^n is the float with exponent n + 127.
    let n = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    p * f32::from_bits(n.wrapping_add(127) << 23)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every value of [-8, 8) in steps of 2^-12, and some far ones: an
    /// even count.
    fn grid() -> Vec<f32> {
        let mut xs: Vec<f32> = (-32768..32768).map(|i| i as f32 / 4096.0).collect();
        xs.extend([-1e4, -100.0, -20.0, 20.0, 100.0, 1e4]);
        xs
    }

    #[test]
    fn phi_and_exp_are_libms_to_a_few_units_in_the_last_place() {
        let (mut phi_worst, mut phi_near, mut exp_worst) = (0.0f64, 0.0f64, 0.0f32);
        for x in grid() {
            let want = 0.5 * libm::erfc(-f64::from(x) * std::f64::consts::FRAC_1_SQRT_2);
            // Relative where the value is a normal float, absolute below.
            let error = (f64::from(phi(x)) - want).abs() / want.max(1e-30);
            if want > 1e-30 {
                phi_worst = phi_worst.max(error);
            }
            if x >= -4.0 {
                phi_near = phi_near.max(error);
            }
            let e = (-0.5 * x * x).max(-87.0);
            let want = e.exp();
            exp_worst = exp_worst.max(((exp(e) - want) / want).abs());
        }
        // The fit is good to 1e-7 (in f64); in f32 the rounding of the
        // exponent (about -9 at x = -4) costs 2e-6 of the tail's value
        // (5e-11 of 5e-5), and more further out. burn's (1 + erf) / 2
        // loses more there: libm's erf is 1 ulp of 1 (6e-8) from the
        // true one, 1e-3 of Phi(-4).
        assert!(
            phi_near < 2e-6,
            "Phi: largest relative difference above -4: {phi_near:e}"
        );
        assert!(
            phi_worst < 1e-5,
            "Phi: largest relative difference {phi_worst:e}"
        );
        assert!(
            exp_worst < 4e-7,
            "exp: largest relative difference {exp_worst:e}"
        );
    }

    #[test]
    fn the_fused_gelu_is_burns_forward_and_backward() {
        let device = Device::flex().autodiff();
        let xs = grid();
        let n = xs.len();
        let run = |fused: bool| {
            let x = Tensor::<1>::from_data(TensorData::new(xs.clone(), [n]), &device)
                .reshape([n / 2, 2])
                .swap_dims(0, 1)
                .require_grad();
            // A strided input and a non-trivial upstream gradient.
            let y = if fused {
                gelu(x.clone())
            } else {
                activation::gelu(x.clone())
            };
            let weights = Tensor::<2>::from_data(
                TensorData::new((0..n).map(|i| (i % 7) as f32 - 3.0).collect(), [2, n / 2]),
                &device,
            );
            let grads = (y.clone() * weights).sum().backward();
            let dx = x.grad(&grads).expect("x is tracked");
            (
                crate::policy::to_vec(y.inner()).expect("values"),
                crate::policy::to_vec(dx).expect("gradient"),
            )
        };
        let ((y, dy), (y_ref, dy_ref)) = (run(true), run(false));
        let worst = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
                .fold(0.0f32, f32::max)
        };
        assert_eq!(y.len(), y_ref.len());
        assert!(worst(&y, &y_ref) < 1e-6, "values {:e}", worst(&y, &y_ref));
        assert!(
            worst(&dy, &dy_ref) < 1e-5,
            "gradients {:e}",
            worst(&dy, &dy_ref)
        );
    }

    /// The attention op's context and gradients are the decomposition's
    /// (`model::attend` with the same multipliers): the op on the
    /// `[batch, len, heads, dim]` tensors the model's products give, the
    /// decomposition on their `[batch, heads, len, dim]` views.
    #[test]
    fn the_fused_attention_is_the_models_forward_and_backward() {
        use crate::policy::fused_attention::{Head, sample};
        use crate::policy::model::{attend, block_causal_mask};

        let (b, h, steps, per_step, d) = (2, 3, 4, 3, 8);
        let l = steps * per_step;
        let head = Head {
            len: l,
            dim: d,
            stride: d,
            per_step,
            scale: 0.35,
        };
        let [q, k, v, dout, keep] = sample(5, b * h, head, 0.2);
        let device = Device::flex().autodiff();
        // Stored as [batch, len, heads, dim].
        let t = |x: &[f32]| {
            Tensor::<4>::from_data(TensorData::new(x.to_vec(), [b, l, h, d]), &device)
                .require_grad()
        };
        let run = |fused: bool| {
            let [tq, tk, tv] = [&q, &k, &v].map(|x| t(x));
            let mask = Tensor::<4>::from_data(TensorData::new(keep.clone(), [b, h, l, l]), &device);
            // [batch, heads, len, dim]
            let context = if fused {
                attention(
                    [&tq, &tk, &tv].map(|x| x.clone()),
                    Some(mask),
                    head.scale,
                    per_step,
                )
                .swap_dims(1, 2)
            } else {
                let [sq, sk, sv] = [&tq, &tk, &tv].map(|x| x.clone().swap_dims(1, 2));
                let bias = Tensor::<2>::zeros([l, l], &device)
                    .mask_fill(block_causal_mask(steps, per_step, &device), -1e9)
                    .reshape([1, 1, l, l]);
                attend(sq, sk, sv, bias, f64::from(head.scale), |w| w * mask)
            };
            let upstream =
                Tensor::<4>::from_data(TensorData::new(dout.clone(), [b, h, l, d]), &device);
            let grads = (context.clone() * upstream).sum().backward();
            let mut out = vec![crate::policy::to_vec(context.inner()).expect("context")];
            for x in [&tq, &tk, &tv] {
                out.push(crate::policy::to_vec(x.grad(&grads).expect("tracked")).expect("grad"));
            }
            out
        };
        let (fused, reference) = (run(true), run(false));
        for (name, (got, want)) in ["context", "dq", "dk", "dv"]
            .iter()
            .zip(fused.iter().zip(&reference))
        {
            let worst = got
                .iter()
                .zip(want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{name}: largest difference {worst:e}");
        }
    }

    /// The fused layer norm's output and gradients (input, gamma, beta)
    /// are burn's `LayerNorm`'s, on a strided input of three dimensions
    /// with gamma and beta away from their initial 1 and 0.
    #[test]
    fn the_fused_layer_norm_is_burns_forward_and_backward() {
        use burn::module::Param;
        use burn::nn::LayerNormConfig;

        let device = Device::flex().autodiff();
        let (b, l, d) = (3, 5, 20);
        let mut norm = LayerNormConfig::new(d).init(&device);
        let wave = |n: usize, k: usize| -> Vec<f32> {
            (0..n).map(|i| ((i * k) % 13) as f32 / 6.0 - 1.0).collect()
        };
        norm.gamma =
            Param::from_tensor(Tensor::from_data(TensorData::new(wave(d, 5), [d]), &device));
        norm.beta = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(wave(d, 3), [d]),
            &device,
        )));
        let xs: Vec<f32> = (0..b * l * d)
            .map(|n| ((n * 31) % 19) as f32 / 4.0 - 2.0)
            .collect();
        let upstream = wave(b * l * d, 7);
        let eps = LayerNormConfig::new(1).epsilon;
        let run = |fused: bool| {
            let x = Tensor::<3>::from_data(TensorData::new(xs.clone(), [l, b, d]), &device)
                .swap_dims(0, 1)
                .require_grad();
            let y = if fused {
                layer_norm(&norm, x.clone(), eps)
            } else {
                norm.forward(x.clone())
            };
            let upstream =
                Tensor::<3>::from_data(TensorData::new(upstream.clone(), [b, l, d]), &device);
            let grads = (y.clone() * upstream).sum().backward();
            let beta = norm.beta.as_ref().expect("a beta").val();
            [y.inner(), x.grad(&grads).expect("x")]
                .map(|t| crate::policy::to_vec(t).expect("values"))
                .into_iter()
                .chain([norm.gamma.val(), beta].map(|p| {
                    crate::policy::to_vec(p.grad(&grads).expect("tracked")).expect("values")
                }))
                .collect::<Vec<_>>()
        };
        let (fused, reference) = (run(true), run(false));
        for (name, (got, want)) in ["y", "dx", "dgamma", "dbeta"]
            .iter()
            .zip(fused.iter().zip(&reference))
        {
            let worst = got
                .iter()
                .zip(want)
                .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{name}: largest difference {worst:e}");
        }
    }

    /// The fused linear layer's output and gradients (input, weight, bias)
    /// are burn's `Linear`'s, on a strided input of three dimensions.
    #[test]
    fn the_fused_linear_is_burns_forward_and_backward() {
        use burn::nn::LinearConfig;

        let device = Device::flex().autodiff();
        let (b, l, i, o) = (3, 7, 20, 37);
        let layer = LinearConfig::new(i, o).init(&device);
        let xs: Vec<f32> = (0..b * l * i)
            .map(|n| ((n * 31) % 19) as f32 / 9.0 - 1.0)
            .collect();
        let upstream: Vec<f32> = (0..b * l * o)
            .map(|n| ((n * 7) % 11) as f32 - 5.0)
            .collect();
        let run = |fused: bool| {
            let x = Tensor::<3>::from_data(TensorData::new(xs.clone(), [l, b, i]), &device)
                .swap_dims(0, 1)
                .require_grad();
            let y = if fused {
                linear(&layer, x.clone())
            } else {
                layer.forward(x.clone())
            };
            let upstream =
                Tensor::<3>::from_data(TensorData::new(upstream.clone(), [b, l, o]), &device);
            let grads = (y.clone() * upstream).sum().backward();
            let bias = layer.bias.as_ref().expect("a bias");
            use crate::policy::to_vec;
            [
                to_vec(y.inner()).expect("y"),
                to_vec(x.grad(&grads).expect("x")).expect("dx"),
                to_vec(layer.weight.val().grad(&grads).expect("weight")).expect("dw"),
                to_vec(bias.val().grad(&grads).expect("bias")).expect("db"),
            ]
        };
        let (fused, reference) = (run(true), run(false));
        for (name, (got, want)) in ["y", "dx", "dw", "db"]
            .iter()
            .zip(fused.iter().zip(&reference))
        {
            assert_eq!(got.len(), want.len(), "{name}");
            let worst = got
                .iter()
                .zip(want)
                .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{name}: largest difference {worst:e}");
        }
    }

    #[test]
    fn only_flex_takes_the_fused_path() {
        assert!(is_flex(&Device::flex()));
        assert!(is_flex(&Device::flex().autodiff()));
    }
}
