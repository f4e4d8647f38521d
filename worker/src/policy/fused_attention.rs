//! The fused attention kernel on plain slices: one (batch, head)'s
//! block-causal attention with the dropout multipliers on its weights,
//! forward and hand-written backward, in one pass each; numerics 3's
//! attention on flex ([`super::fused`] makes it an op of the model).
//! `ata-worker bench attention` times it against the model's
//! decomposition under autodiff and checks they agree. Its loops are
//! written to vectorise (dot products over eight partial sums, the
//! polynomial exp of [`super::fused::exp`]), at the CPU's SIMD width
//! where the caller dispatches (`macerator::with_simd`).

/// One head's shapes: `len` tokens of `dim` values, `per_step` tokens per
/// time step (a token sees the tokens of its own and earlier steps).
#[derive(Debug, Clone, Copy)]
pub struct Head {
    pub len: usize,
    pub dim: usize,
    pub per_step: usize,
    /// Multiplies the scores (1 / sqrt(dim)).
    pub scale: f32,
}

impl Head {
    /// Keys token `i` sees: `0..visible(i)`.
    fn visible(&self, i: usize) -> usize {
        ((i / self.per_step + 1) * self.per_step).min(self.len)
    }
}

/// [`forward`] at the CPU's SIMD width.
#[macerator::with_simd]
// `S` picks the instruction set the body is compiled for.
#[allow(clippy::extra_unused_type_parameters)]
pub fn forward_simd<S: macerator::Simd>(
    h: Head,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    keep: &[f32],
    p: &mut [f32],
    out: &mut [f32],
) {
    forward(h, q, k, v, keep, p, out);
}

/// [`backward`] at the CPU's SIMD width.
#[macerator::with_simd]
// `S` picks the instruction set the body is compiled for.
#[allow(clippy::extra_unused_type_parameters)]
#[allow(clippy::too_many_arguments)]
pub fn backward_simd<S: macerator::Simd>(
    h: Head,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    keep: &[f32],
    p: &[f32],
    dout: &[f32],
    dq: &mut [f32],
    dk: &mut [f32],
    dv: &mut [f32],
) {
    backward(h, (q, k, v), keep, p, dout, dq, dk, dv);
}

/// Forward: q, k, v `[len, dim]`, keep `[len, len]` (0 or 1 / (1 - p)).
/// Writes `p` `[len, len]`, the softmax before dropout (0 where not
/// visible; the backward needs it), and `out` `[len, dim]`.
#[inline(always)]
pub fn forward(
    h: Head,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    keep: &[f32],
    p: &mut [f32],
    out: &mut [f32],
) {
    let (l, d) = (h.len, h.dim);
    for i in 0..l {
        let seen = h.visible(i);
        let qi = &q[i * d..(i + 1) * d];
        let row = &mut p[i * l..(i + 1) * l];
        let mut max = f32::NEG_INFINITY;
        for (j, s) in row[..seen].iter_mut().enumerate() {
            *s = dot(qi, &k[j * d..(j + 1) * d]) * h.scale;
            max = max.max(*s);
        }
        let mut sum = 0.0;
        for s in &mut row[..seen] {
            *s = super::fused::exp(*s - max);
            sum += *s;
        }
        for s in &mut row[..seen] {
            *s /= sum;
        }
        row[seen..].fill(0.0);
        let oi = &mut out[i * d..(i + 1) * d];
        oi.fill(0.0);
        for (j, (&w, &m)) in row[..seen].iter().zip(&keep[i * l..]).enumerate() {
            axpy(w * m, &v[j * d..(j + 1) * d], oi);
        }
    }
}

/// Backward from `dout` `[len, dim]`, with `p` from [`forward`]: writes
/// dq, dk, dv `[len, dim]`. With P the softmax, M the multipliers and s the
/// scale: dV = (P M)^T dO; dP = M (dO V^T); dS = P (dP - rowsum(dP P));
/// dQ = s dS K; dK = s dS^T Q.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn backward(
    h: Head,
    (q, k, v): (&[f32], &[f32], &[f32]),
    keep: &[f32],
    p: &[f32],
    dout: &[f32],
    dq: &mut [f32],
    dk: &mut [f32],
    dv: &mut [f32],
) {
    let (l, d) = (h.len, h.dim);
    dk.fill(0.0);
    dv.fill(0.0);
    let mut dp = vec![0.0f32; l];
    for i in 0..l {
        let seen = h.visible(i);
        let doi = &dout[i * d..(i + 1) * d];
        let (pi, mi) = (&p[i * l..(i + 1) * l], &keep[i * l..(i + 1) * l]);
        let mut rowsum = 0.0;
        for j in 0..seen {
            dp[j] = dot(doi, &v[j * d..(j + 1) * d]) * mi[j];
            rowsum += dp[j] * pi[j];
            axpy(pi[j] * mi[j], doi, &mut dv[j * d..(j + 1) * d]);
        }
        let qi = &q[i * d..(i + 1) * d];
        let dqi = &mut dq[i * d..(i + 1) * d];
        dqi.fill(0.0);
        for j in 0..seen {
            let ds = pi[j] * (dp[j] - rowsum) * h.scale;
            axpy(ds, &k[j * d..(j + 1) * d], dqi);
            axpy(ds, qi, &mut dk[j * d..(j + 1) * d]);
        }
    }
}

/// Buffers of every head of a batch: `[batch * heads, len, dim]` (`keep`:
/// `[batch * heads, len, len]`), contiguous head after head.
#[derive(Debug)]
pub struct Heads<'a> {
    pub q: &'a [f32],
    pub k: &'a [f32],
    pub v: &'a [f32],
    pub keep: &'a [f32],
    pub dout: &'a [f32],
}

/// Seeded values in [-0.5, 0.5) for `heads` heads of `h` (q, k, v, dout),
/// and dropout multipliers dropping about `drop` of the weights: what the
/// test and `bench attention` compare on. Returns `[q, k, v, dout, keep]`.
pub fn sample(seed: u64, heads: usize, h: Head, drop: f32) -> [Vec<f32>; 5] {
    let mut rng = ata_common::rng::Rng::new(seed);
    let mut values = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 - 0.5)
            .collect()
    };
    let n = heads * h.len * h.dim;
    let (q, k, v, dout) = (values(n), values(n), values(n), values(n));
    let keep = values(heads * h.len * h.len)
        .into_iter()
        .map(|x| {
            if x + 0.5 < drop {
                0.0
            } else {
                1.0 / (1.0 - drop)
            }
        })
        .collect();
    [q, k, v, dout, keep]
}

impl<'a> Heads<'a> {
    /// The buffers of a [`sample`].
    pub fn of([q, k, v, dout, keep]: &'a [Vec<f32>; 5]) -> Self {
        Self {
            q,
            k,
            v,
            keep,
            dout,
        }
    }
}

/// [`forward`] and [`backward`] of every head: writes `p` (`[batch *
/// heads, len, len]`), `out` and the gradients `[dq, dk, dv]`.
pub fn forward_backward(
    h: Head,
    x: &Heads<'_>,
    p: &mut [f32],
    out: &mut [f32],
    grads: &mut [Vec<f32>; 3],
) {
    let (ld, ll) = (h.len * h.dim, h.len * h.len);
    let [dq, dk, dv] = grads;
    for (bh, (((p, out), dq), (dk, dv))) in p
        .chunks_mut(ll)
        .zip(out.chunks_mut(ld))
        .zip(dq.chunks_mut(ld))
        .zip(dk.chunks_mut(ld).zip(dv.chunks_mut(ld)))
        .enumerate()
    {
        let (r, rp) = (bh * ld..(bh + 1) * ld, bh * ll..(bh + 1) * ll);
        let qkv = (&x.q[r.clone()], &x.k[r.clone()], &x.v[r.clone()]);
        forward_simd(h, qkv.0, qkv.1, qkv.2, &x.keep[rp.clone()], p, out);
        let (q, k, v) = qkv;
        backward_simd(h, q, k, v, &x.keep[rp], p, &x.dout[r], dq, dk, dv);
    }
}

/// a . b over eight partial sums (a fixed order, so vectorisable and
/// deterministic), added pairwise at the end.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for ((acc, x), y) in acc.iter_mut().zip(x).zip(y) {
            *acc = x.mul_add(*y, *acc);
        }
    }
    let [a0, a1, a2, a3, a4, a5, a6, a7] = acc;
    ((a0 + a4) + (a1 + a5)) + ((a2 + a6) + (a3 + a7)) + tail
}

/// y += a x
#[inline(always)]
fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y = a.mul_add(*x, *y);
    }
}

#[cfg(test)]
mod tests {
    use burn::prelude::*;

    use super::*;
    use crate::policy::model::{attend, block_causal_mask};

    /// The kernel's gradients are the model's decomposition's, on a
    /// window of 3 steps of 2 tokens with some weights dropped.
    #[test]
    fn the_fused_kernel_differentiates_the_models_attention() {
        let (b, hs, steps, per_step, d) = (2, 3, 3, 2, 4);
        let l = steps * per_step;
        let head = Head {
            len: l,
            dim: d,
            per_step,
            scale: 0.5,
        };
        let n = b * hs * l * d;
        let sampled = sample(3, b * hs, head, 0.2);
        let [q, k, v, dout, keep] = &sampled;
        let device = Device::flex().autodiff();
        let t = |x: &[f32], shape: [usize; 4]| {
            Tensor::<4>::from_data(TensorData::new(x.to_vec(), shape), &device)
        };
        let [tq, tk, tv] = [&q, &k, &v].map(|x| t(x, [b, hs, l, d]).require_grad());
        let bias = Tensor::<2>::zeros([l, l], &device)
            .mask_fill(block_causal_mask(steps, per_step, &device), -1e9)
            .reshape([1, 1, l, l]);
        let mask = t(keep, [b, hs, l, l]);
        let context = attend(tq.clone(), tk.clone(), tv.clone(), bias, 0.5, |w| w * mask);
        let expected_out = crate::policy::to_vec(context.clone()).unwrap();
        let grads = (context * t(dout, [b, hs, l, d])).sum().backward();
        let expected: Vec<Vec<f32>> = [&tq, &tk, &tv]
            .iter()
            .map(|x| crate::policy::to_vec(x.grad(&grads).unwrap()).unwrap())
            .collect();

        let (mut p, mut out) = (vec![0.0; b * hs * l * l], vec![0.0; n]);
        let mut grads = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        let heads = Heads::of(&sampled);
        forward_backward(head, &heads, &mut p, &mut out, &mut grads);
        let [dq, dk, dv] = &grads;
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
        assert!(close(&out, &expected_out), "forward");
        for (name, (got, want)) in ["dq", "dk", "dv"]
            .iter()
            .zip([dq, dk, dv].iter().zip(&expected))
        {
            assert!(close(got, want), "{name}: {got:?} against {want:?}");
        }
        // Future steps get nothing: the first token sees only its step.
        assert!(p[per_step..l].iter().all(|&x| x == 0.0));
    }
}
