//! A small-matrix product on plain slices, for the linear layers' shapes
//! (a thousand rows or so by tens to hundreds of columns): a candidate
//! for the products flex hands the gemm crate, which `bench matmul` finds
//! about 2x slower than PyTorch's on these shapes. Not yet the model's:
//! `ata-worker bench matmul` times it beside flex and PyTorch.
//!
//! C = op(A) B with B row-major `[k, n]`, A either row-major `[m, k]` or,
//! transposed, the row-major `[k, m]` whose transpose it is (a weight
//! gradient `x^T dy`). Blocks of 6 rows by two vectors of columns of C
//! are summed in registers over the whole of k (no packing: these k are
//! small, or the block's operands stream), each a fused multiply-add of a
//! broadcast value of A and a row of B's block, at the CPU's SIMD width
//! (`macerator::with_simd`). Ragged edges go through the same kernel a
//! row at a time or with a zero-padded copy of B's columns.

use macerator::{Scalar, Simd, Vector, vload_unaligned, vstore_unaligned};

/// Rows of C per register block; its columns are two vectors.
const MR: usize = 6;

/// C (`[m, n]`, overwritten) = op(A) B.
#[allow(clippy::too_many_arguments)]
pub fn gemm(m: usize, k: usize, n: usize, a: &[f32], a_transposed: bool, b: &[f32], c: &mut [f32]) {
    assert_eq!(a.len(), m * k, "A is not {m} x {k}");
    assert_eq!(b.len(), k * n, "B is not {k} x {n}");
    assert_eq!(c.len(), m * n, "C is not {m} x {n}");
    gemm_simd(m, k, n, a, a_transposed, b, c);
}

/// A vector of the first lanes of `x`.
#[allow(unsafe_code)]
#[inline(always)]
fn load<S: Simd>(x: &[f32]) -> Vector<S, f32> {
    assert!(x.len() >= f32::lanes::<S>());
    // SAFETY: `x` holds at least a vector's elements (checked above).
    unsafe { vload_unaligned::<S, f32>(x.as_ptr()) }
}

/// `v` into the first lanes of `out`.
#[allow(unsafe_code)]
#[inline(always)]
fn store<S: Simd>(v: Vector<S, f32>, out: &mut [f32]) {
    assert!(out.len() >= f32::lanes::<S>());
    // SAFETY: `out` holds at least a vector's elements (checked above).
    unsafe { vstore_unaligned::<S, f32>(out.as_mut_ptr(), v) }
}

#[allow(clippy::too_many_arguments)]
#[macerator::with_simd]
fn gemm_simd<S: Simd>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    a_transposed: bool,
    b: &[f32],
    c: &mut [f32],
) {
    let lanes = f32::lanes::<S>();
    let nr = 2 * lanes;
    // B with its columns padded with zeros to whole blocks, where ragged.
    let width = n.div_ceil(nr) * nr;
    let padded;
    let b = if width == n {
        b
    } else {
        let mut p = vec![0.0f32; k * width];
        for (to, from) in p.chunks_exact_mut(width).zip(b.chunks_exact(n)) {
            to[..n].copy_from_slice(from);
        }
        padded = p;
        &padded[..]
    };
    let mut pack = vec![0.0f32; k * MR];
    let mut out = vec![0.0f32; MR * nr];
    let mut i = 0;
    while i < m {
        let rows = if m - i >= MR { MR } else { 1 };
        // A's rows i..i + rows, as [k, rows]: one contiguous run per p.
        let pack = &mut pack[..k * rows];
        if a_transposed {
            for (to, from) in pack.chunks_exact_mut(rows).zip(a.chunks_exact(m)) {
                to.copy_from_slice(&from[i..i + rows]);
            }
        } else {
            let block = &a[i * k..(i + rows) * k];
            for (r, row) in block.chunks_exact(k).enumerate() {
                for (to, &x) in pack[r..].iter_mut().step_by(rows).zip(row) {
                    *to = x;
                }
            }
        }
        for j in (0..n).step_by(nr) {
            if rows == MR {
                block::<S, MR>(&mut out, pack, b, width, j);
            } else {
                block::<S, 1>(&mut out, pack, b, width, j);
            }
            let cols = nr.min(n - j);
            for r in 0..rows {
                c[(i + r) * n + j..(i + r) * n + j + cols]
                    .copy_from_slice(&out[r * nr..r * nr + cols]);
            }
        }
        i += rows;
    }
}

/// out[r][..] = sum over p of pack[p][r] * b[p][j..], two vectors wide,
/// for r < R.
#[inline(always)]
fn block<S: Simd, const R: usize>(
    out: &mut [f32],
    pack: &[f32],
    b: &[f32],
    width: usize,
    j: usize,
) {
    let lanes = f32::lanes::<S>();
    let zero = 0.0f32.splat::<S>();
    let mut acc = [[zero; 2]; R];
    for (x, row) in pack.chunks_exact(R).zip(b[j..].chunks(width)) {
        let (b0, b1) = (load::<S>(row), load::<S>(&row[lanes..]));
        for (acc, &x) in acc.iter_mut().zip(x) {
            let x = x.splat::<S>();
            acc[0] = x.fma(b0, acc[0]);
            acc[1] = x.fma(b1, acc[1]);
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        store::<S>(acc[0], &mut out[2 * r * lanes..]);
        store::<S>(acc[1], &mut out[(2 * r + 1) * lanes..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f32], t: bool, b: &[f32]) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0f64;
                for p in 0..k {
                    let x = if t { a[p * m + i] } else { a[i * k + p] };
                    s += f64::from(x) * f64::from(b[p * n + j]);
                }
                c[i * n + j] = s as f32;
            }
        }
        c
    }

    #[test]
    fn the_small_product_is_the_product_on_ragged_shapes_both_ways() {
        for (m, k, n) in [
            (13, 7, 35),
            (6, 64, 16),
            (40, 3, 5),
            (1, 1, 1),
            (20, 33, 48),
        ] {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 37) % 17) as f32 / 8.0 - 1.0)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 11) % 13) as f32 / 6.0 - 1.0)
                .collect();
            for t in [false, true] {
                let mut c = vec![f32::NAN; m * n];
                gemm(m, k, n, &a, t, &b, &mut c);
                let want = naive(m, k, n, &a, t, &b);
                for (x, y) in c.iter().zip(&want) {
                    assert!(
                        (x - y).abs() < 1e-4,
                        "{m}x{k}x{n} transposed {t}: {x} against {y}"
                    );
                }
            }
        }
    }
}
