//! Layer normalisation on plain slices, forward and hand-written backward,
//! one row of `dim` values at a time: numerics 5's layer norm
//! ([`super::fused`] makes it an op of the model). burn's layer norm under
//! autodiff is its decomposition (two means, a subtraction, a square, a
//! square root, a division, the scale and the shift), each a pass over
//! memory with its own backward.
//!
//! Per row x: mean m and biased variance v (each a sum over eight
//! partial sums, [`sum8`]), r = 1 / sqrt(v + eps), x^ = (x - m) r, and
//! y = x^ gamma + beta (one fused multiply-add). Backward from dy, with
//! g = dy gamma: dx = r (g - mean(g) - x^ mean(g x^)); dgamma and dbeta
//! are the sums over rows, in row order, of dy x^ and dy. Rows are
//! independent, so any split over threads gives the same bits.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::uninit::written;

/// Rows per task on the thread pool.
const ROWS: usize = 64;

/// What the backward needs: x^ and r of every row.
#[derive(Debug, Clone)]
pub struct Normalised {
    pub xhat: Vec<f32>,
    pub rstd: Vec<f32>,
    pub dim: usize,
}

/// The forward of rows of `x` (`dim` each): y, and what the backward needs.
pub fn forward(
    x: &[f32],
    dim: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
) -> (Vec<f32>, Normalised) {
    assert!(dim > 0 && x.len().is_multiple_of(dim), "rows of {dim}");
    assert!(
        gamma.len() == dim && beta.len() == dim,
        "gamma and beta of {dim}"
    );
    let rows = x.len() / dim;
    // SAFETY: `forward_rows` writes every value of its rows' y, x^ and r.
    #[allow(unsafe_code)]
    let [y, xhat, rstd] = unsafe {
        written([x.len(), x.len(), rows], |[y, xhat, rstd]| {
            y.par_chunks_mut(ROWS * dim)
                .zip(xhat.par_chunks_mut(ROWS * dim))
                .zip(rstd.par_chunks_mut(ROWS))
                .zip(x.par_chunks(ROWS * dim))
                .for_each(|(((y, xhat), rstd), x)| {
                    forward_rows(x, dim, gamma, beta, eps, y, xhat, rstd);
                });
        })
    };
    (y, Normalised { xhat, rstd, dim })
}

/// The gradients of x, gamma and beta from y's.
pub fn backward(state: &Normalised, gamma: &[f32], dy: &[f32]) -> [Vec<f32>; 3] {
    let dim = state.dim;
    assert_eq!(dy.len(), state.xhat.len(), "dy is not x's shape");
    // SAFETY: `backward_rows` writes every value of its rows' dx.
    #[allow(unsafe_code)]
    let [dx] = unsafe {
        written([dy.len()], |[dx]| {
            dx.par_chunks_mut(ROWS * dim)
                .zip(state.xhat.par_chunks(ROWS * dim))
                .zip(state.rstd.par_chunks(ROWS))
                .zip(dy.par_chunks(ROWS * dim))
                .for_each(|(((dx, xhat), rstd), dy)| {
                    backward_rows(xhat, rstd, dim, gamma, dy, dx);
                });
        })
    };
    let (mut dgamma, mut dbeta) = (vec![0.0f32; dim], vec![0.0f32; dim]);
    parameter_gradients(dy, &state.xhat, dim, &mut dgamma, &mut dbeta);
    [dx, dgamma, dbeta]
}

/// gamma's and beta's gradients, summed over the rows in order, at the
/// CPU's SIMD width: compiled for a CPU with FMA, `mul_add` is one
/// instruction instead of a call to the software `fmaf` (2% of a training
/// step), with the same bits (both round once).
#[macerator::with_simd]
// `S` picks the instruction set the body is compiled for.
#[allow(clippy::extra_unused_type_parameters)]
fn parameter_gradients<S: macerator::Simd>(
    dy: &[f32],
    xhat: &[f32],
    dim: usize,
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    for (dy, xhat) in dy.chunks_exact(dim).zip(xhat.chunks_exact(dim)) {
        for (((dg, db), &dy), &h) in dgamma.iter_mut().zip(dbeta.iter_mut()).zip(dy).zip(xhat) {
            *dg = dy.mul_add(h, *dg);
            *db += dy;
        }
    }
}

/// [`forward`] of whole rows, at the CPU's SIMD width: each value of y,
/// x^ and r written once.
#[macerator::with_simd]
// `S` picks the instruction set the body is compiled for.
#[allow(clippy::extra_unused_type_parameters, clippy::too_many_arguments)]
fn forward_rows<S: macerator::Simd>(
    x: &[f32],
    dim: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    y: &mut [MaybeUninit<f32>],
    xhat: &mut [MaybeUninit<f32>],
    rstd: &mut [MaybeUninit<f32>],
) {
    for (((y, xhat), r), x) in y
        .chunks_exact_mut(dim)
        .zip(xhat.chunks_exact_mut(dim))
        .zip(rstd.iter_mut())
        .zip(x.chunks_exact(dim))
    {
        let n = dim as f32;
        let mean = sum8(x) / n;
        // The squares of x - m, each rounded as x^ before its scaling.
        let var = fold8(x, x, |x, _| (x - mean) * (x - mean)) / n;
        let r = *r.write(1.0 / (var + eps).sqrt());
        for (((y, h), &x), (&g, &b)) in y
            .iter_mut()
            .zip(xhat.iter_mut())
            .zip(x)
            .zip(gamma.iter().zip(beta))
        {
            let h = h.write((x - mean) * r);
            y.write(h.mul_add(g, b));
        }
    }
}

/// [`backward`]'s dx of whole rows, at the CPU's SIMD width.
#[macerator::with_simd]
// `S` picks the instruction set the body is compiled for.
#[allow(clippy::extra_unused_type_parameters)]
fn backward_rows<S: macerator::Simd>(
    xhat: &[f32],
    rstd: &[f32],
    dim: usize,
    gamma: &[f32],
    dy: &[f32],
    dx: &mut [MaybeUninit<f32>],
) {
    // A row's g = dy gamma, until its last pass writes dx.
    let mut g = vec![0.0f32; dim];
    for (((dx, xhat), &r), dy) in dx
        .chunks_exact_mut(dim)
        .zip(xhat.chunks_exact(dim))
        .zip(rstd)
        .zip(dy.chunks_exact(dim))
    {
        let n = dim as f32;
        for ((g, &dy), &w) in g.iter_mut().zip(dy).zip(gamma) {
            *g = dy * w;
        }
        let mean_g = sum8(&g) / n;
        let mean_gx = sum8_products(&g, xhat) / n;
        for ((dx, &g), &h) in dx.iter_mut().zip(&g).zip(xhat) {
            dx.write(r * ((g - mean_g) - h * mean_gx));
        }
    }
}

/// The sum of `x` over eight partial sums (element i into sum i mod 8, in
/// order), added pairwise, then the remainder in order: a fixed order the
/// compiler vectorises.
#[inline(always)]
fn sum8(x: &[f32]) -> f32 {
    fold8(x, x, |a, _| a)
}

#[inline(always)]
fn sum8_products(a: &[f32], b: &[f32]) -> f32 {
    fold8(a, b, |a, b| a * b)
}

#[inline(always)]
fn fold8(a: &[f32], b: &[f32], term: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let rest = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .fold(0.0f32, |s, (&a, &b)| s + term(a, b));
    for (a, b) in ca.zip(cb) {
        for ((acc, &a), &b) in acc.iter_mut().zip(a).zip(b) {
            *acc += term(a, b);
        }
    }
    let [a0, a1, a2, a3, a4, a5, a6, a7] = acc;
    ((a0 + a4) + (a1 + a5)) + ((a2 + a6) + (a3 + a7)) + rest
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same bits on one thread and on three, rows of a width with a
    /// remainder past the partial sums.
    #[test]
    fn the_threads_do_not_change_a_bit() {
        let dim = 13;
        let x: Vec<f32> = (0..300 * dim)
            .map(|i| ((i * 37) % 101) as f32 / 17.0 - 3.0)
            .collect();
        let dy: Vec<f32> = (0..300 * dim)
            .map(|i| ((i * 11) % 23) as f32 / 7.0 - 1.5)
            .collect();
        let gamma: Vec<f32> = (0..dim).map(|i| 0.5 + i as f32 / 10.0).collect();
        let beta: Vec<f32> = (0..dim).map(|i| i as f32 / 20.0 - 0.3).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool");
            pool.install(|| {
                let (y, state) = forward(&x, dim, &gamma, &beta, 1e-5);
                let [dx, dg, db] = backward(&state, &gamma, &dy);
                [y, dx, dg, db].map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
            })
        };
        assert_eq!(run(1), run(3));
    }

    /// The rows as first written (x^ stored, then its squares summed, then
    /// scaled; g stored in dx), bit for bit: the kernels that write each
    /// value once compute the same terms in the same order.
    #[test]
    fn the_same_bits_as_the_rows_first_written() {
        fn forward_first(x: &[f32], dim: usize, gamma: &[f32], beta: &[f32], eps: f32) -> Vec<u32> {
            let (mut y, mut xhat, mut rstd) = (vec![0.0; x.len()], vec![0.0; x.len()], vec![]);
            for ((y, xhat), x) in y
                .chunks_exact_mut(dim)
                .zip(xhat.chunks_exact_mut(dim))
                .zip(x.chunks_exact(dim))
            {
                let n = dim as f32;
                let mean = sum8(x) / n;
                for (h, &x) in xhat.iter_mut().zip(x) {
                    *h = x - mean;
                }
                let var = fold8(xhat, xhat, |a, b| a * b) / n;
                let r = 1.0 / (var + eps).sqrt();
                rstd.push(r);
                for ((y, h), (&g, &b)) in y
                    .iter_mut()
                    .zip(xhat.iter_mut())
                    .zip(gamma.iter().zip(beta))
                {
                    *h *= r;
                    *y = h.mul_add(g, b);
                }
            }
            [y, xhat, rstd]
                .concat()
                .iter()
                .map(|v| v.to_bits())
                .collect()
        }
        fn backward_first(state: &Normalised, gamma: &[f32], dy: &[f32]) -> Vec<u32> {
            let dim = state.dim;
            let mut dx = vec![0.0f32; dy.len()];
            for (((dx, xhat), &r), dy) in dx
                .chunks_exact_mut(dim)
                .zip(state.xhat.chunks_exact(dim))
                .zip(&state.rstd)
                .zip(dy.chunks_exact(dim))
            {
                let n = dim as f32;
                for ((g, &dy), &w) in dx.iter_mut().zip(dy).zip(gamma) {
                    *g = dy * w;
                }
                let mean_g = sum8(dx) / n;
                let mean_gx = sum8_products(dx, xhat) / n;
                for (g, &h) in dx.iter_mut().zip(xhat) {
                    *g = r * ((*g - mean_g) - h * mean_gx);
                }
            }
            dx.iter().map(|v| v.to_bits()).collect()
        }
        for dim in [13, 64] {
            let x: Vec<f32> = (0..150 * dim)
                .map(|i| ((i * 37) % 101) as f32 / 17.0 - 3.0)
                .collect();
            let dy: Vec<f32> = (0..150 * dim)
                .map(|i| ((i * 11) % 23) as f32 / 7.0 - 1.5)
                .collect();
            let gamma: Vec<f32> = (0..dim).map(|i| 0.5 + i as f32 / 10.0).collect();
            let beta: Vec<f32> = (0..dim).map(|i| i as f32 / 20.0 - 0.3).collect();
            let (y, state) = forward(&x, dim, &gamma, &beta, 1e-5);
            let got: Vec<u32> = [&y[..], &state.xhat, &state.rstd]
                .concat()
                .iter()
                .map(|v| v.to_bits())
                .collect();
            assert_eq!(
                got,
                forward_first(&x, dim, &gamma, &beta, 1e-5),
                "forward, dim {dim}"
            );
            let [dx, ..] = backward(&state, &gamma, &dy);
            let got: Vec<u32> = dx.iter().map(|v| v.to_bits()).collect();
            assert_eq!(
                got,
                backward_first(&state, &gamma, &dy),
                "backward, dim {dim}"
            );
        }
    }
}
