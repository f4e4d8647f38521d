//! The linear layers' matrix products on plain slices, for their shapes (a
//! thousand rows or so by tens to hundreds of columns, k from a few to a
//! thousand): numerics 4's products ([`super::fused`]'s linear op), in
//! place of the gemm crate's, which `ata-worker bench matmul` finds about
//! 2x slower than PyTorch's (MKL) on these shapes.
//!
//! C = op(A) op(B) (+ a bias row), each operand row-major or, transposed,
//! the row-major matrix whose transpose it is (a weight gradient `x^T dy`
//! has A transposed, an input gradient `dy w^T` B). Blocked the classic
//! way: B packed once into panels of [`NR`] columns (zero-padded), C in
//! blocks of [`MC`] rows (a task each on the worker's threads), k in
//! slices of [`KC`], and a register tile of MR x NR values of C summed
//! from a broadcast value of A (read where it is: A's rows stream) times a
//! row of B's panel per step. The tile is written with AVX2 and FMA
//! intrinsics (12 accumulators of 8 lanes) where the CPU has them, in
//! plain Rust elsewhere.
//!
//! Every element of C is the same arithmetic whatever the tile, the
//! blocking or the threads: the bias (or 0), then one fused multiply-add
//! per p in order `p = 0, 1, .., k - 1`. So numerics 4 gives the same bits
//! on every machine, which [`tests`] check against a scalar loop written
//! that way.
//!
//! The hot loop moves its pointers by `wrapping_add` and the worker is
//! built without debug assertions even in dev builds (Cargo.toml): the
//! standard library's debug checks of every `add` and every intrinsic load
//! made the loop three times slower.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::uninit::{as_uninit, written};

/// Rows of a register tile.
pub const MR: usize = 6;
/// Columns of a register tile and of B's packed panels.
pub const NR: usize = 16;
/// Steps of k per pass over a tile: a panel's slice of B (16 KiB) stays in
/// the L1 cache while a block's rows of A are read from L2.
pub const KC: usize = 256;
/// Rows of C per block (a task on the thread pool).
pub const MC: usize = 72;

/// The shape of a product: C is `m x n`, the sum is over `k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub m: usize,
    pub k: usize,
    pub n: usize,
}

/// An operand's values, row-major, or (`transposed`) the row-major values
/// of its transpose.
#[derive(Debug, Clone, Copy)]
pub struct Operand<'a> {
    pub values: &'a [f32],
    pub transposed: bool,
}

impl<'a> Operand<'a> {
    pub fn rows(values: &'a [f32]) -> Self {
        Self {
            values,
            transposed: false,
        }
    }

    pub fn transposed(values: &'a [f32]) -> Self {
        Self {
            values,
            transposed: true,
        }
    }

    /// Element (row `r`, column `c`) of the `rows x cols` matrix it holds.
    #[cfg(test)]
    fn at(&self, r: usize, c: usize, rows: usize, cols: usize) -> f32 {
        self.values[self.offset(r, c, rows, cols)]
    }

    /// Where element (`r`, `c`) of the `rows x cols` matrix is.
    #[inline(always)]
    fn offset(&self, r: usize, c: usize, rows: usize, cols: usize) -> usize {
        if self.transposed {
            c * rows + r
        } else {
            r * cols + c
        }
    }
}

/// C (`[m, n]`, overwritten) = op(A) op(B) + bias (one value per column,
/// added first), A `m x k`, B `k x n`.
pub fn gemm(dims: Dims, a: Operand, b: Operand, bias: Option<&[f32]>, c: &mut [f32]) {
    // SAFETY: `compute` writes only initialised values.
    #[allow(unsafe_code)]
    let c = unsafe { as_uninit(c) };
    compute(dims, a, b, bias, c);
}

/// [`gemm`] into a new C, `m * n` values: memory the product writes once
/// (a zeroed C was a pass of its own, 2% of a training step).
pub fn product(dims: Dims, a: Operand, b: Operand, bias: Option<&[f32]>) -> Vec<f32> {
    // SAFETY: `compute` writes every value of C.
    #[allow(unsafe_code)]
    let [c] = unsafe { written([dims.m * dims.n], |[c]| compute(dims, a, b, bias, c)) };
    c
}

/// [`gemm`] on C's memory, initialised or not: writes every value of C
/// before any read.
fn compute(dims: Dims, a: Operand, b: Operand, bias: Option<&[f32]>, c: &mut [MaybeUninit<f32>]) {
    let Dims { m, k, n } = dims;
    assert_eq!(a.values.len(), m * k, "A is not {m} x {k}");
    assert_eq!(b.values.len(), k * n, "B is not {k} x {n}");
    assert_eq!(c.len(), m * n, "C is not {m} x {n}");
    if let Some(bias) = bias {
        assert_eq!(bias.len(), n, "the bias is not {n} values");
    }
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        for row in c.chunks_exact_mut(n) {
            for (j, x) in row.iter_mut().enumerate() {
                x.write(bias.map_or(0.0, |bias| bias[j]));
            }
        }
        return;
    }
    let packed = PackedB::new(dims, b, bias);
    let tile = Tile::for_this_cpu();
    // At least a block per thread where there are rows enough.
    let threads = rayon::current_num_threads();
    let rows = MC.min(m.div_ceil(threads).div_ceil(MR) * MR);
    if threads == 1 || m <= rows {
        for (i, c) in c.chunks_mut(rows * n).enumerate() {
            block(dims, a, i * rows, &packed, tile, c);
        }
    } else {
        c.par_chunks_mut(rows * n)
            .enumerate()
            .for_each(|(i, c)| block(dims, a, i * rows, &packed, tile, c));
    }
}

/// B in panels of [`NR`] columns, each `k` rows of NR values (the last
/// zero-padded), and the bias (or zeros) padded to whole panels.
struct PackedB {
    panels: Vec<f32>,
    bias: Vec<f32>,
}

impl PackedB {
    fn new(Dims { k, n, .. }: Dims, b: Operand, bias: Option<&[f32]>) -> Self {
        let count = n.div_ceil(NR);
        // Written in order, each value once (a zeroed buffer was a pass of
        // its own over the largest operand, a weight gradient's dy).
        let mut panels = Vec::with_capacity(count * k * NR);
        for j0 in (0..n).step_by(NR) {
            let cols = NR.min(n - j0);
            if b.transposed {
                // Column j of B is row j of the stored transpose.
                for p in 0..k {
                    panels.extend((j0..j0 + cols).map(|j| b.values[j * k + p]));
                    panels.extend(std::iter::repeat_n(0.0, NR - cols));
                }
            } else {
                for from in b.values.chunks_exact(n) {
                    panels.extend_from_slice(&from[j0..j0 + cols]);
                    panels.extend(std::iter::repeat_n(0.0, NR - cols));
                }
            }
        }
        assert_eq!(panels.len(), count * k * NR);
        let mut padded = vec![0.0f32; count * NR];
        if let Some(bias) = bias {
            padded[..n].copy_from_slice(bias);
        }
        Self {
            panels,
            bias: padded,
        }
    }
}

/// What a register tile sums: `kc` steps of a column of MR values of A
/// (row r's values from `rows[r]`, `step` apart) times a row of NR values
/// of B's panel (`b`, NR apart), onto MR rows of NR values of C (`out`,
/// `ldc` apart), which start as `start` (one row for every row) or, with
/// none, as their own values.
struct TileArgs {
    kc: usize,
    rows: [*const f32; MR],
    step: usize,
    b: *const f32,
    out: *mut f32,
    ldc: usize,
    start: Option<*const f32>,
}

/// A register tile's arithmetic, as this CPU computes it fastest: every
/// implementation gives the same bits (one fused multiply-add per step, in
/// order).
#[derive(Clone, Copy)]
struct Tile(unsafe fn(&TileArgs));

impl Tile {
    fn for_this_cpu() -> Self {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            return Self(avx2::tile);
        }
        Self(portable_tile)
    }
}

/// Whether the products take the AVX2/FMA tile here (the same bits as the
/// portable one, faster).
pub(crate) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The rows `i0..` of C that `c` holds (whole rows, at most [`MC`]); the
/// first pass over k writes every value, later ones read them back.
fn block(
    dims: Dims,
    a: Operand,
    i0: usize,
    packed: &PackedB,
    tile: Tile,
    c: &mut [MaybeUninit<f32>],
) {
    let Dims { m, k, n } = dims;
    let rows = c.len() / n;
    assert!(
        rows <= MC && i0 + rows <= m,
        "rows {i0}.. of {m} are not a block"
    );
    // A's column step, in elements.
    let step = if a.transposed { m } else { 1 };
    let mut edge = [MaybeUninit::new(0.0f32); MR * NR];
    for p0 in (0..k).step_by(KC) {
        let kc = KC.min(k - p0);
        let first = p0 == 0;
        for jp in 0..n.div_ceil(NR) {
            let j0 = jp * NR;
            let cols = NR.min(n - j0);
            let b = &packed.panels[(jp * k + p0) * NR..(jp * k + p0 + kc) * NR];
            let bias = &packed.bias[j0..j0 + NR];
            for r0 in (0..rows).step_by(MR) {
                let live = MR.min(rows - r0);
                // Each row's first value; a ragged tile's missing rows read
                // its last row again (and are not stored).
                let rows_at = std::array::from_fn(|r| {
                    let offset = a.offset(i0 + r0 + r.min(live - 1), p0, m, k);
                    // Its last value, kc - 1 steps on, is in A.
                    assert!(offset + (kc - 1) * step < a.values.len());
                    a.values[offset..].as_ptr()
                });
                let whole = live == MR && cols == NR;
                // A whole tile in place; a ragged one through `edge`.
                let (out, ldc) = if whole {
                    (&mut c[r0 * n + j0..(r0 + MR - 1) * n + j0 + NR], n)
                } else {
                    if !first {
                        for r in 0..live {
                            edge[r * NR..r * NR + cols]
                                .copy_from_slice(&c[(r0 + r) * n + j0..(r0 + r) * n + j0 + cols]);
                        }
                    }
                    (&mut edge[..], NR)
                };
                assert!(out.len() > (MR - 1) * ldc + NR - 1 && b.len() == kc * NR);
                let args = TileArgs {
                    kc,
                    rows: rows_at,
                    step,
                    b: b.as_ptr(),
                    out: out.as_mut_ptr().cast::<f32>(),
                    ldc,
                    start: first.then_some(bias.as_ptr()),
                };
                // SAFETY: every read and write of the tile is inside the
                // slices checked above (each row's kc values, the panel's
                // kc rows, the tile's MR rows of NR values and the bias's NR
                // values), and the CPU has the features the tile was chosen
                // for.
                #[allow(unsafe_code)]
                unsafe {
                    (tile.0)(&args)
                };
                if !whole {
                    for r in 0..live {
                        c[(r0 + r) * n + j0..(r0 + r) * n + j0 + cols]
                            .copy_from_slice(&edge[r * NR..r * NR + cols]);
                    }
                }
            }
        }
    }
}

/// The tile in plain Rust (`mul_add` is fused on every target), for CPUs
/// without AVX2 and FMA.
///
/// # Safety
/// The reads and writes [`TileArgs`] describes are in bounds.
#[allow(unsafe_code)]
unsafe fn portable_tile(t: &TileArgs) {
    let mut acc = [[0.0f32; NR]; MR];
    // SAFETY: in bounds (the caller's promise).
    unsafe {
        for (r, row) in acc.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = match t.start {
                    Some(start) => start.add(j).read(),
                    None => t.out.add(r * t.ldc + j).read(),
                };
            }
        }
        for p in 0..t.kc {
            let b = std::slice::from_raw_parts(t.b.add(p * NR), NR);
            for (row, acc) in t.rows.iter().zip(&mut acc) {
                let x = row.add(p * t.step).read();
                for (acc, &y) in acc.iter_mut().zip(b) {
                    *acc = x.mul_add(y, *acc);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            std::ptr::copy_nonoverlapping(row.as_ptr(), t.out.add(r * t.ldc), NR);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_storeu_ps,
    };

    use super::TileArgs;

    /// The tile with AVX2 and FMA: 12 accumulators of 8 lanes, two loads
    /// of B and six broadcasts of A per step. Pointers move by
    /// `wrapping_add` (the same addresses as `add`, without the debug
    /// build's check of every step, which doubled the loop).
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; the reads and writes [`TileArgs`]
    /// describes are in bounds.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn tile(t: &TileArgs) {
        let load = |p: *const f32| -> [__m256; 2] {
            // SAFETY: in bounds (the caller's promise).
            unsafe { [_mm256_loadu_ps(p), _mm256_loadu_ps(p.wrapping_add(8))] }
        };
        let mut acc: [[__m256; 2]; 6] = match t.start {
            Some(start) => [load(start); 6],
            None => std::array::from_fn(|r| load(t.out.wrapping_add(r * t.ldc))),
        };
        let [mut a0, mut a1, mut a2, mut a3, mut a4, mut a5] = t.rows;
        let mut b = t.b;
        for _ in 0..t.kc {
            let [b0, b1] = load(b);
            // SAFETY: in bounds (the caller's promise).
            let x = unsafe { [a0, a1, a2, a3, a4, a5].map(|a| _mm256_set1_ps(a.read_unaligned())) };
            for (acc, x) in acc.iter_mut().zip(x) {
                acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
            }
            a0 = a0.wrapping_add(t.step);
            a1 = a1.wrapping_add(t.step);
            a2 = a2.wrapping_add(t.step);
            a3 = a3.wrapping_add(t.step);
            a4 = a4.wrapping_add(t.step);
            a5 = a5.wrapping_add(t.step);
            b = b.wrapping_add(super::NR);
        }
        for (r, acc) in acc.iter().enumerate() {
            let out = t.out.wrapping_add(r * t.ldc);
            // SAFETY: in bounds (the caller's promise).
            unsafe {
                _mm256_storeu_ps(out, acc[0]);
                _mm256_storeu_ps(out.wrapping_add(8), acc[1]);
            }
        }
    }
}

/// The column sums of `x` (`[m, n]`), each summed over the rows in order:
/// a bias's gradient.
pub fn column_sums(m: usize, n: usize, x: &[f32]) -> Vec<f32> {
    assert_eq!(x.len(), m * n, "not {m} x {n}");
    let mut sums = vec![0.0f32; n];
    for row in x.chunks_exact(n) {
        for (s, &x) in sums.iter_mut().zip(row) {
            *s += x;
        }
    }
    sums
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The defining arithmetic, one element at a time: the bias, then a
    /// fused multiply-add per p in order.
    fn in_order(dims: Dims, a: Operand, b: Operand, bias: Option<&[f32]>) -> Vec<f32> {
        let Dims { m, k, n } = dims;
        let mut c = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = bias.map_or(0.0, |bias| bias[j]);
                for p in 0..k {
                    s = a.at(i, p, m, k).mul_add(b.at(p, j, k, n), s);
                }
                c[i * n + j] = s;
            }
        }
        c
    }

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| ((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.0 - 1.0)
            .collect()
    }

    const SHAPES: [(usize, usize, usize); 9] = [
        (13, 7, 35),
        (6, 64, 16),
        (40, 3, 5),
        (1, 1, 1),
        (20, 33, 48),
        (150, 300, 20),
        (7, 600, 17),
        (5, 0, 3),
        (80, 64, 128),
    ];

    #[test]
    fn every_element_is_the_in_order_fused_sum_on_ragged_shapes_and_layouts() {
        for (m, k, n) in SHAPES {
            let dims = Dims { m, k, n };
            let (a, b, bias) = (values(m * k, 1), values(k * n, 2), values(n, 3));
            for (at, bt, with_bias) in [
                (false, false, true),
                (true, false, false),
                (false, true, false),
                (true, true, true),
            ] {
                let op = |v, t| Operand {
                    values: v,
                    transposed: t,
                };
                let bias = with_bias.then_some(&bias[..]);
                let want = in_order(dims, op(&a, at), op(&b, bt), bias);
                let mut c = vec![f32::NAN; m * n];
                gemm(dims, op(&a, at), op(&b, bt), bias, &mut c);
                let same = |c: &[f32]| c.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(
                    same(&c),
                    "{m}x{k}x{n}, A^T {at}, B^T {bt}, bias {with_bias}"
                );
                // Into fresh memory: every value written.
                let fresh = product(dims, op(&a, at), op(&b, bt), bias);
                assert!(
                    fresh.len() == m * n && same(&fresh),
                    "product at {m}x{k}x{n}"
                );
            }
        }
    }

    #[test]
    fn the_threads_do_not_change_a_bit() {
        let dims = Dims {
            m: 1000,
            k: 70,
            n: 40,
        };
        let (a, b) = (values(1000 * 70, 4), values(70 * 40, 5));
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool");
            let mut c = vec![0.0f32; 1000 * 40];
            pool.install(|| gemm(dims, Operand::rows(&a), Operand::rows(&b), None, &mut c));
            c
        };
        assert_eq!(run(1), run(3));
    }

    /// Whichever tile this CPU takes, the portable one gives the same bits.
    #[test]
    fn the_portable_tile_is_the_fast_ones_bit_for_bit() {
        let dims = Dims {
            m: 50,
            k: 300,
            n: 37,
        };
        let (a, b, bias) = (values(50 * 300, 6), values(300 * 37, 7), values(37, 8));
        let packed = PackedB::new(dims, Operand::rows(&b), Some(&bias));
        let run = |tile: Tile| {
            let mut c = vec![MaybeUninit::new(0.0f32); 50 * 37];
            block(dims, Operand::transposed(&a), 0, &packed, tile, &mut c);
            // SAFETY: every value was initialised (to 0, then by the tile).
            #[allow(unsafe_code)]
            c.iter()
                .map(|x| unsafe { x.assume_init() }.to_bits())
                .collect::<Vec<u32>>()
        };
        // A transposed: the values are A^T's, the same count.
        assert_eq!(run(Tile::for_this_cpu()), run(Tile(portable_tile)));
    }

    #[test]
    fn column_sums_sum_each_column() {
        assert_eq!(
            column_sums(2, 3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            [5.0, 7.0, 9.0]
        );
    }
}
