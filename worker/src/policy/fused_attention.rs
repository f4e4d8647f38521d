//! The fused attention kernel on plain slices: one (batch, head)'s
//! block-causal attention with the dropout multipliers on its weights,
//! forward and hand-written backward, in one pass each; numerics 3's
//! attention on flex ([`super::fused`] makes it an op of the model).
//! `ata-worker bench attention` times it against the model's
//! decomposition under autodiff and checks they agree. Its loops are
//! written to vectorise (dot products over eight partial sums, the
//! polynomial exp of [`super::fused::exp`]), at the CPU's SIMD width
//! where the caller dispatches (`macerator::with_simd`).

use std::mem::MaybeUninit;

use super::uninit::as_uninit;

/// One head's shapes: `len` tokens of `dim` values, `per_step` tokens per
/// time step (a token sees the tokens of its own and earlier steps). Its
/// tokens' rows are `stride` values apart in q, k, v, the context and
/// their gradients: `dim` for a head stored alone, `heads * dim` for the
/// heads of a token side by side (`[len, heads, dim]`, as the model's
/// products give them: no transpose to a head's own rows and back).
#[derive(Debug, Clone, Copy)]
pub struct Head {
    pub len: usize,
    pub dim: usize,
    pub stride: usize,
    pub per_step: usize,
    /// Multiplies the scores (1 / sqrt(dim)).
    pub scale: f32,
}

impl Head {
    /// Token `i`'s row of a head's q, k, v (or their gradients).
    #[inline(always)]
    fn row(&self, i: usize) -> std::ops::Range<usize> {
        i * self.stride..i * self.stride + self.dim
    }

    /// The rows `from..` of `x`.
    #[inline(always)]
    fn rows<'a>(&self, x: &'a [f32], from: usize) -> impl Iterator<Item = &'a [f32]> + Clone {
        let h = *self;
        (from..h.len).map(move |j| &x[h.row(j)])
    }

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
    p: &mut [MaybeUninit<f32>],
    out: &mut [MaybeUninit<f32>],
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
    dq: &mut [MaybeUninit<f32>],
    dk: &mut [MaybeUninit<f32>],
    dv: &mut [MaybeUninit<f32>],
) {
    backward(h, (q, k, v), keep, p, dout, dq, dk, dv);
}

/// Forward: q, k, v `len` rows of `dim` (`stride` apart), keep `[len,
/// len]` (0 or 1 / (1 - p)). Writes `p` `[len, len]`, the softmax before
/// dropout (0 where not visible; the backward needs it), and `out`'s rows:
/// each value once, before any read (their memory need not be initialised).
///
/// Every value is computed as `reference::forward` (the kernel as first
/// written) computes it, term by term in the same order (so the same bits), but laid out for SIMD: the
/// scores of eight keys at once against the transposed keys (no
/// horizontal sums), the exponentials in a pass of their own, and each
/// output row summed in registers.
#[inline(always)]
pub fn forward(
    h: Head,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    keep: &[f32],
    p: &mut [MaybeUninit<f32>],
    out: &mut [MaybeUninit<f32>],
) {
    let l = h.len;
    let kt = Transposed::of(h, k);
    let mut scores = vec![0.0f32; kt.width];
    for i in 0..l {
        let seen = h.visible(i);
        kt.dots(&q[h.row(i)], seen, &mut scores);
        let row = &mut p[i * l..(i + 1) * l];
        for (s, &dot) in row[..seen].iter_mut().zip(&scores) {
            s.write(dot * h.scale);
        }
        for s in &mut row[seen..] {
            s.write(0.0);
        }
        // SAFETY: the two loops above wrote every value of the row.
        #[allow(unsafe_code)]
        let row = unsafe { row.assume_init_mut() };
        let max = max(&row[..seen]);
        for s in &mut row[..seen] {
            *s = super::fused::exp(*s - max);
        }
        let mut sum = 0.0;
        for s in &row[..seen] {
            sum += *s;
        }
        for s in &mut row[..seen] {
            *s /= sum;
        }
        let weights = row[..seen].iter().zip(&keep[i * l..]).map(|(&w, &m)| w * m);
        combine(&mut out[h.row(i)], weights.zip(h.rows(v, 0)));
    }
}

/// Backward from `dout` (rows as q's), with `p` from [`forward`]: writes
/// the rows of dq, dk, dv (each value once: their memory need not be
/// initialised). With P the softmax, M the multipliers and s the
/// scale: dV = (P M)^T dO; dP = M (dO V^T); dS = P (dP - rowsum(dP P));
/// dQ = s dS K; dK = s dS^T Q.
///
/// The same bits as `reference::backward`: dP eight keys at a time as
/// in [`forward`], then each row of dQ, dK and dV summed in registers over
/// the same terms in the same order (a key's gradients over the queries
/// that see it, in increasing order, as the reference's outer loop adds
/// them).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn backward(
    h: Head,
    (q, k, v): (&[f32], &[f32], &[f32]),
    keep: &[f32],
    p: &[f32],
    dout: &[f32],
    dq: &mut [MaybeUninit<f32>],
    dk: &mut [MaybeUninit<f32>],
    dv: &mut [MaybeUninit<f32>],
) {
    let l = h.len;
    let vt = Transposed::of(h, v);
    let mut dots = vec![0.0f32; vt.width];
    // dS (scale included) and P M, row by row; 0 where not visible.
    let mut ds = vec![0.0f32; l * l];
    let mut pm = vec![0.0f32; l * l];
    for i in 0..l {
        let seen = h.visible(i);
        vt.dots(&dout[h.row(i)], seen, &mut dots);
        let r = i * l..i * l + seen;
        let (pi, mi) = (&p[r.clone()], &keep[r.clone()]);
        let mut rowsum = 0.0;
        for ((dp, &pij), &mij) in dots[..seen].iter_mut().zip(pi).zip(mi) {
            *dp *= mij;
            rowsum += *dp * pij;
        }
        for (((ds, pm), (&dp, &pij)), &mij) in ds[r.clone()]
            .iter_mut()
            .zip(&mut pm[r])
            .zip(dots.iter().zip(pi))
            .zip(mi)
        {
            *ds = pij * (dp - rowsum) * h.scale;
            *pm = pij * mij;
        }
    }
    for i in 0..l {
        let seen = h.visible(i);
        let terms = ds[i * l..i * l + seen].iter().copied();
        combine(&mut dq[h.row(i)], terms.zip(h.rows(k, 0)));
    }
    for j in 0..l {
        // The queries that see key j: from the first of its step on.
        let first = j / h.per_step * h.per_step;
        let dsj = ds[first * l + j..].iter().step_by(l).copied();
        let pmj = pm[first * l + j..].iter().step_by(l).copied();
        combine(&mut dk[h.row(j)], dsj.zip(h.rows(q, first)));
        combine(&mut dv[h.row(j)], pmj.zip(h.rows(dout, first)));
    }
}

/// A head's keys (or values) transposed, `[dim, width]`, the width the
/// length rounded up to eight (zeros past it): eight keys' same component
/// side by side, for `Transposed::dots`.
struct Transposed {
    values: Vec<f32>,
    dim: usize,
    width: usize,
}

impl Transposed {
    /// The head's rows of `x`.
    fn of(h: Head, x: &[f32]) -> Self {
        let (len, dim) = (h.len, h.dim);
        let width = len.div_ceil(LANES) * LANES;
        let mut values = vec![0.0f32; dim * width];
        for (j, row) in h.rows(x, 0).enumerate() {
            for (c, &x) in row.iter().enumerate() {
                values[c * width + j] = x;
            }
        }
        Self { values, dim, width }
    }

    /// `out[j] = dot(a, x_j)` for the first `n` rows x_j (`out` at least
    /// `n` rounded up to eight long), each exactly as the reference `dot` computes it:
    /// per key, eight partial sums over the components c, c + 8, ..., the
    /// same pairwise total, then the remainder's products in order.
    #[inline(always)]
    fn dots(&self, a: &[f32], n: usize, out: &mut [f32]) {
        let (dim, width) = (self.dim, self.width);
        let full = dim / LANES * LANES;
        for j0 in (0..n).step_by(LANES) {
            let column = |c: usize| &self.values[c * width + j0..c * width + j0 + LANES];
            // acc[c][t]: partial sum c of key j0 + t.
            let mut acc = [[0.0f32; LANES]; LANES];
            for chunk in (0..full).step_by(LANES) {
                for (c, acc) in acc.iter_mut().enumerate() {
                    let (ac, xc) = (a[chunk + c], column(chunk + c));
                    for (acc, &x) in acc.iter_mut().zip(xc) {
                        *acc = ac.mul_add(x, *acc);
                    }
                }
            }
            let [a0, a1, a2, a3, a4, a5, a6, a7] = acc;
            // The remainder's sum, as the reference writes it (an empty
            // sum is a constant, but the reference adds it).
            let mut tail = [std::iter::empty::<f32>().sum::<f32>(); LANES];
            if full < dim {
                for (t, tail) in tail.iter_mut().enumerate() {
                    *tail = (full..dim).map(|c| a[c] * column(c)[t]).sum();
                }
            }
            for (t, out) in out[j0..j0 + LANES].iter_mut().enumerate() {
                *out = ((a0[t] + a4[t]) + (a1[t] + a5[t]))
                    + ((a2[t] + a6[t]) + (a3[t] + a7[t]))
                    + tail[t];
            }
        }
    }
}

const LANES: usize = 8;

/// The largest of `x` (not empty, no NaN) over eight running maxima: the
/// same value as one running maximum (a maximum does not depend on the
/// order but for the sign of a zero, and `exp(s - max)` not on that).
#[inline(always)]
fn max(x: &[f32]) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let rest = chunks
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |m, &x| m.max(x));
    for chunk in chunks {
        for (m, &x) in lanes.iter_mut().zip(chunk) {
            *m = m.max(x);
        }
    }
    lanes.iter().fold(rest, |m, &x| m.max(x))
}

/// `out = sum over terms (a, x) of a x`, from zero, one fused multiply-add
/// per term and component in the terms' order (what the reference's `axpy`
/// into a zeroed row computes), sixteen components at a time in registers.
#[inline(always)]
fn combine<'a>(
    out: &mut [MaybeUninit<f32>],
    terms: impl Iterator<Item = (f32, &'a [f32])> + Clone,
) {
    let mut start = 0;
    while out.len() - start >= 16 {
        combine_block::<16>(&mut out[start..start + 16], start, terms.clone());
        start += 16;
    }
    while out.len() - start >= LANES {
        combine_block::<LANES>(&mut out[start..start + LANES], start, terms.clone());
        start += LANES;
    }
    for c in start..out.len() {
        combine_block::<1>(&mut out[c..=c], c, terms.clone());
    }
}

#[inline(always)]
fn combine_block<'a, const W: usize>(
    out: &mut [MaybeUninit<f32>],
    start: usize,
    terms: impl Iterator<Item = (f32, &'a [f32])>,
) {
    let mut acc = [0.0f32; W];
    for (a, x) in terms {
        let x = &x[start..start + W];
        for (acc, &x) in acc.iter_mut().zip(x) {
            *acc = a.mul_add(x, *acc);
        }
    }
    out.write_copy_of_slice(&acc);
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
        let keep = &x.keep[rp];
        // SAFETY: the kernels write only initialised values.
        #[allow(unsafe_code)]
        forward_simd(
            h,
            qkv.0,
            qkv.1,
            qkv.2,
            keep,
            unsafe { as_uninit(p) },
            unsafe { as_uninit(out) },
        );
        let (q, k, v) = qkv;
        // SAFETY: as above.
        #[allow(unsafe_code)]
        let [dq, dk, dv] = [dq, dk, dv].map(|g| unsafe { as_uninit(g) });
        backward_simd(h, q, k, v, keep, p, &x.dout[r], dq, dk, dv);
    }
}

/// The kernel as first written (numerics 3): one query and one key at a
/// time. [`forward`] and [`backward`] compute its values in its order;
/// the tests hold them to its bits.
#[cfg(test)]
pub(crate) mod reference {
    use super::Head;

    /// Forward: q, k, v `[len, dim]`, keep `[len, len]` (0 or 1 / (1 - p)).
    /// Writes `p` `[len, len]`, the softmax before dropout (0 where not
    /// visible; the backward needs it), and `out` `[len, dim]`.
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
                *s = super::super::fused::exp(*s - max);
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
            stride: d,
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

    /// The SIMD layout computes the first kernel's values bit for bit:
    /// lengths that are and are not multiples of eight, head widths with
    /// and without a remainder past the partial sums, one to four tokens
    /// per step, weights dropped and not.
    #[test]
    fn the_kernel_is_the_first_kernels_bits() {
        for (len, dim, per_step, drop) in [
            (40, 16, 4, 0.1),
            (12, 16, 3, 0.0),
            (7, 12, 1, 0.3),
            (9, 64, 3, 0.1),
            (5, 3, 5, 0.2),
        ] {
            let head = Head {
                len,
                dim,
                stride: dim,
                per_step,
                scale: 1.0 / (dim as f32).sqrt(),
            };
            let [q, k, v, dout, keep] = sample(11, 1, head, drop);
            let run = |forward: Forward, backward: Backward| {
                let (mut p, mut out) = (vec![1.0; len * len], vec![1.0; len * dim]);
                let mut g = [
                    vec![1.0; len * dim],
                    vec![1.0; len * dim],
                    vec![1.0; len * dim],
                ];
                forward(head, &q, &k, &v, &keep, &mut p, &mut out);
                let [dq, dk, dv] = &mut g;
                backward(head, (&q, &k, &v), &keep, &p, &dout, dq, dk, dv);
                let bits = |x: &[f32]| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                [bits(&p), bits(&out), bits(dq), bits(dk), bits(dv)]
            };
            let want = run(reference::forward, reference::backward);
            for got in [
                run(scalar_forward, scalar_backward),
                run(simd_forward, simd_backward),
            ] {
                for (name, (got, want)) in ["p", "out", "dq", "dk", "dv"]
                    .iter()
                    .zip(got.iter().zip(&want))
                {
                    assert_eq!(
                        got, want,
                        "{name} at len {len}, dim {dim}, {per_step} per step"
                    );
                }
            }
        }
    }

    /// Heads side by side in each token's row (`[len, heads, dim]`, the
    /// model's layout): each head's values and gradients are its bits
    /// alone, and nothing outside its columns is written.
    #[test]
    fn heads_side_by_side_are_each_heads_bits() {
        let (len, dim, heads, per_step) = (10, 8, 3, 2);
        let alone = Head {
            len,
            dim,
            stride: dim,
            per_step,
            scale: 0.3,
        };
        let side = Head {
            stride: heads * dim,
            ..alone
        };
        let [q, k, v, dout, keep] = sample(4, heads, alone, 0.1);
        // Head-major [heads, len, dim] to token-major [len, heads, dim].
        let interleave = |x: &[f32]| -> Vec<f32> {
            (0..len * heads * dim)
                .map(|n| {
                    let (i, hh, c) = (n / (heads * dim), n / dim % heads, n % dim);
                    x[(hh * len + i) * dim + c]
                })
                .collect()
        };
        let [qs, ks, vs, douts] = [&q, &k, &v, &dout].map(|x| interleave(x));
        let n = len * heads * dim;
        let (mut out, mut dq, mut dk, mut dv) =
            (vec![7.0; n], vec![7.0; n], vec![7.0; n], vec![7.0; n]);
        let mut p = vec![0.0; heads * len * len];
        for hh in 0..heads {
            let (c, pp) = (hh * dim.., hh * len * len..(hh + 1) * len * len);
            let keep = &keep[pp.clone()];
            simd_forward(
                side,
                &qs[c.clone()],
                &ks[c.clone()],
                &vs[c.clone()],
                keep,
                &mut p[pp.clone()],
                &mut out[c.clone()],
            );
            simd_backward(
                side,
                (&qs[c.clone()], &ks[c.clone()], &vs[c.clone()]),
                keep,
                &p[pp],
                &douts[c.clone()],
                &mut dq[c.clone()],
                &mut dk[c.clone()],
                &mut dv[c],
            );
        }
        let bits = |x: &[f32]| x.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut want = [vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        let mut want_p = vec![0.0; heads * len * len];
        for hh in 0..heads {
            let (r, pp) = (
                hh * len * dim..(hh + 1) * len * dim,
                hh * len * len..(hh + 1) * len * len,
            );
            let [o, gq, gk, gv] = &mut want;
            reference::forward(
                alone,
                &q[r.clone()],
                &k[r.clone()],
                &v[r.clone()],
                &keep[pp.clone()],
                &mut want_p[pp.clone()],
                &mut o[r.clone()],
            );
            let (o, gq, gk, gv) = (
                &mut o[r.clone()],
                &mut gq[r.clone()],
                &mut gk[r.clone()],
                &mut gv[r.clone()],
            );
            let _ = o;
            reference::backward(
                alone,
                (&q[r.clone()], &k[r.clone()], &v[r.clone()]),
                &keep[pp.clone()],
                &want_p[pp],
                &dout[r],
                gq,
                gk,
                gv,
            );
        }
        assert_eq!(bits(&p), bits(&want_p), "p");
        for (name, (got, want)) in ["out", "dq", "dk", "dv"]
            .iter()
            .zip([&out, &dq, &dk, &dv].into_iter().zip(&want))
        {
            assert_eq!(bits(got), bits(&interleave(want)), "{name}");
        }
    }

    // The kernels on initialised outputs, as the reference takes them.
    // SAFETY (each `as_uninit` below): the kernels write only initialised
    // values.

    fn scalar_forward(
        h: Head,
        q: &[f32],
        k: &[f32],
        v: &[f32],
        keep: &[f32],
        p: &mut [f32],
        out: &mut [f32],
    ) {
        #[allow(unsafe_code)]
        forward(h, q, k, v, keep, unsafe { as_uninit(p) }, unsafe {
            as_uninit(out)
        });
    }

    fn simd_forward(
        h: Head,
        q: &[f32],
        k: &[f32],
        v: &[f32],
        keep: &[f32],
        p: &mut [f32],
        out: &mut [f32],
    ) {
        #[allow(unsafe_code)]
        forward_simd(h, q, k, v, keep, unsafe { as_uninit(p) }, unsafe {
            as_uninit(out)
        });
    }

    #[allow(clippy::too_many_arguments)]
    fn scalar_backward(
        h: Head,
        qkv: (&[f32], &[f32], &[f32]),
        keep: &[f32],
        p: &[f32],
        dout: &[f32],
        dq: &mut [f32],
        dk: &mut [f32],
        dv: &mut [f32],
    ) {
        #[allow(unsafe_code)]
        let [dq, dk, dv] = [dq, dk, dv].map(|g| unsafe { as_uninit(g) });
        backward(h, qkv, keep, p, dout, dq, dk, dv);
    }

    #[allow(clippy::too_many_arguments)]
    fn simd_backward(
        h: Head,
        (q, k, v): (&[f32], &[f32], &[f32]),
        keep: &[f32],
        p: &[f32],
        dout: &[f32],
        dq: &mut [f32],
        dk: &mut [f32],
        dv: &mut [f32],
    ) {
        #[allow(unsafe_code)]
        let [dq, dk, dv] = [dq, dk, dv].map(|g| unsafe { as_uninit(g) });
        backward_simd(h, q, k, v, keep, p, dout, dq, dk, dv);
    }

    type Forward = fn(Head, &[f32], &[f32], &[f32], &[f32], &mut [f32], &mut [f32]);
    type Backward = fn(
        Head,
        (&[f32], &[f32], &[f32]),
        &[f32],
        &[f32],
        &[f32],
        &mut [f32],
        &mut [f32],
        &mut [f32],
    );
}
