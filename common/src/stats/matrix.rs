//! Statistics of square `matrix[source][target]` tables whose diagonal (a
//! task with itself) is left out: the additive fit's residuals
//! (double-centring) and the correlation of two such tables within each
//! target, with permutations that may be held inside strata of sources.

use super::spearman;

/// Residuals are rounded to multiples of this share of the matrix's
/// largest |value| before anyone ranks them: mathematically equal
/// residuals (a success-rate matrix is full of them) then compare equal,
/// whatever order the sums ran in. A ten-billionth is far below any
/// difference a report prints, and a residual of rates with small
/// denominators (k / 60 and its fractions) never falls on a rounding
/// boundary, so the rounding cannot split two equal values.
const RESIDUAL_QUANTUM: f64 = 1e-10;

/// A square `matrix[source][target]` with its diagonal left out and its
/// row and column main effects removed: the residuals of the least-squares
/// additive fit `x_ij = grand + row_i + col_j` to the off-diagonal cells,
/// rounded as [`RESIDUAL_QUANTUM`] says. `None` if any off-diagonal cell
/// is missing or the matrix is smaller than 3 x 3.
///
/// The fit in closed form: with row sums `R_i`, column sums `C_i` and
/// total `T` of the off-diagonal cells, `grand = T / (n (n - 1))`, and per
/// task `(n - 1) row_k - col_k = R_k - (n - 1) grand` and `-row_k + (n - 1)
/// col_k = C_k - (n - 1) grand`, a 2 x 2 system of determinant `n (n - 2)`
/// (the normal equations with the effects summing to zero).
pub fn double_centre(matrix: &[Vec<Option<f64>>]) -> Option<Vec<Vec<Option<f64>>>> {
    let n = matrix.len();
    if n < 3 {
        return None;
    }
    if matrix.iter().any(|row| row.len() < n) {
        return None;
    }
    let mut x = vec![vec![0.0; n]; n];
    for (i, (xi, cells)) in x.iter_mut().zip(matrix).enumerate() {
        for (j, (xij, cell)) in xi.iter_mut().zip(cells).enumerate() {
            if i != j {
                *xij = (*cell)?;
            }
        }
    }
    let k = (n - 1) as f64;
    let row_sum: Vec<f64> = (0..n)
        .map(|i| (0..n).filter(|&j| j != i).map(|j| x[i][j]).sum())
        .collect();
    let col_sum: Vec<f64> = (0..n)
        .map(|j| (0..n).filter(|&i| i != j).map(|i| x[i][j]).sum())
        .collect();
    let grand = row_sum.iter().sum::<f64>() / (n as f64 * k);
    let det = (n * (n - 2)) as f64;
    let (mut row, mut col) = (vec![0.0; n], vec![0.0; n]);
    for t in 0..n {
        let a = row_sum[t] - k * grand;
        let b = col_sum[t] - k * grand;
        row[t] = (k * a + b) / det;
        col[t] = (a + k * b) / det;
    }
    let scale = x.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let quantum = scale * RESIDUAL_QUANTUM;
    let snap = |e: f64| {
        if quantum > 0.0 {
            // `+ 0.0` turns a rounded -0.0 into 0.0, so zeros are one value.
            (e / quantum).round() * quantum + 0.0
        } else {
            0.0
        }
    };
    Some(
        (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| (i != j).then(|| snap(x[i][j] - grand - row[i] - col[j])))
                    .collect()
            })
            .collect(),
    )
}

/// The off-diagonal cells in row-major order; `None` if one is missing.
pub fn off_diagonal(matrix: &[Vec<Option<f64>>]) -> Option<Vec<f64>> {
    let mut out = Vec::new();
    for (i, row) in matrix.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            if i != j {
                out.push((*v)?);
            }
        }
    }
    Some(out)
}

/// A within-target correlation and its permutation test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WithinTarget {
    /// The mean over targets of Spearman's rho between their sources' two
    /// values.
    pub rho: f64,
    /// Two-sided permutation p-value.
    pub p: f64,
    /// Targets with a defined rho (neither side constant).
    pub targets: usize,
}

/// The mean over targets (columns) of Spearman's rho between two
/// matrices' off-diagonal entries of that column, with a two-sided
/// permutation p-value that shuffles the sources within each target (so
/// each target's own scale never counts).
pub fn within_target_spearman(
    x: &[Vec<Option<f64>>],
    y: &[Vec<Option<f64>>],
    permutations: u32,
    seed: u64,
) -> Option<WithinTarget> {
    within_target_stratified(x, y, |_, _| 0, permutations, seed)
}

/// [`within_target_spearman`] whose permutations move a source's `y` only
/// among the sources of the same `stratum(source, target)`: with the
/// stratum "shares the target's spot", the p-value asks whether `x` orders
/// sources beyond what the stratum already tells. With one stratum it is
/// the plain test, draw for draw.
pub fn within_target_stratified(
    x: &[Vec<Option<f64>>],
    y: &[Vec<Option<f64>>],
    stratum: impl Fn(usize, usize) -> u32,
    permutations: u32,
    seed: u64,
) -> Option<WithinTarget> {
    struct Column {
        x: Vec<f64>,
        y: Vec<f64>,
        /// Positions of each stratum, each in source order.
        groups: Vec<Vec<usize>>,
    }
    let n = x.len();
    let columns: Vec<Column> = (0..n)
        .filter_map(|j| {
            let (mut a, mut b, mut keys) = (Vec::new(), Vec::new(), Vec::new());
            for i in (0..n).filter(|&i| i != j) {
                a.push(x[i][j]?);
                b.push(y.get(i)?.get(j).copied()??);
                keys.push(stratum(i, j));
            }
            spearman(&a, &b)?;
            let mut order: Vec<u32> = keys.clone();
            order.sort_unstable();
            order.dedup();
            let groups = order
                .iter()
                .map(|k| (0..keys.len()).filter(|&p| keys[p] == *k).collect())
                .collect();
            Some(Column { x: a, y: b, groups })
        })
        .collect();
    if columns.is_empty() {
        return None;
    }
    let mean_rho = |ys: &[Vec<f64>]| {
        columns
            .iter()
            .zip(ys)
            .filter_map(|(c, y)| spearman(&c.x, y))
            .sum::<f64>()
            / columns.len() as f64
    };
    let originals: Vec<Vec<f64>> = columns.iter().map(|c| c.y.clone()).collect();
    let observed = mean_rho(&originals);
    let mut rng = crate::rng::Rng::new(seed);
    let mut shuffled = originals.clone();
    let mut values = Vec::new();
    let mut hits = 0u32;
    for _ in 0..permutations {
        for (c, ys) in columns.iter().zip(shuffled.iter_mut()) {
            for group in &c.groups {
                values.clear();
                values.extend(group.iter().map(|&p| c.y[p]));
                rng.shuffle(&mut values);
                for (&p, &v) in group.iter().zip(&values) {
                    ys[p] = v;
                }
            }
        }
        // A tiny tolerance: equal statistics must count as reaching it.
        if mean_rho(&shuffled).abs() >= observed.abs() - 1e-12 {
            hits += 1;
        }
    }
    Some(WithinTarget {
        rho: observed,
        p: f64::from(hits + 1) / f64::from(permutations + 1),
        targets: columns.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn full(f: impl Fn(usize, usize) -> f64, n: usize) -> Vec<Vec<Option<f64>>> {
        (0..n)
            .map(|i| (0..n).map(|j| (i != j).then(|| f(i, j))).collect())
            .collect()
    }

    #[test]
    fn double_centring_removes_row_and_column_effects() {
        // Row effects + column effects + an interaction on (0, 1) and (1, 0).
        let n = 4;
        let m = full(
            |i, j| {
                let x = 10.0 * i as f64 + 3.0 * j as f64;
                if (i, j) == (0, 1) || (i, j) == (1, 0) {
                    x + 1.0
                } else {
                    x
                }
            },
            n,
        );
        let dc = double_centre(&m).unwrap();
        assert_eq!(dc[2][2], None);
        let cells = off_diagonal(&dc).unwrap();
        // Only the interaction is left: (0, 1) is the largest cell.
        let max = cells.iter().copied().fold(f64::MIN, f64::max);
        assert!((dc[0][1].unwrap() - max).abs() < 1e-12);
        // Residuals sum to zero along every row and column, up to the
        // snapping: each residual moves by at most half a quantum of the
        // largest cell (39 here).
        let tolerance = n as f64 * 39.0 * RESIDUAL_QUANTUM;
        for (t, row) in dc.iter().enumerate() {
            let r: f64 = row.iter().flatten().sum();
            let c: f64 = dc.iter().filter_map(|other| other[t]).sum();
            assert!(r.abs() < tolerance && c.abs() < tolerance, "{r} {c}");
        }
        let additive = full(|i, j| 10.0 * i as f64 + 3.0 * j as f64, n);
        assert!(
            off_diagonal(&double_centre(&additive).unwrap())
                .unwrap()
                .iter()
                .all(|v| *v == 0.0)
        );
        let mut missing = additive.clone();
        missing[0][1] = None;
        assert_eq!(double_centre(&missing), None);
    }

    #[test]
    fn equal_residuals_compare_equal_whatever_the_task_order() {
        // Success rates k / 60: a transfer matrix's mean over three seeds
        // of 20 rollouts. Reordering the tasks reorders every sum.
        let k = [
            [0, 57, 3, 60, 12],
            [60, 0, 57, 3, 12],
            [3, 60, 0, 57, 12],
            [57, 3, 60, 0, 12],
            [30, 30, 30, 30, 0],
        ];
        let m = full(|i, j| f64::from(k[i][j]) / 60.0, 5);
        let order = [3, 0, 4, 2, 1];
        let permuted = full(|i, j| f64::from(k[order[i]][order[j]]) / 60.0, 5);
        let a = double_centre(&m).unwrap();
        let b = double_centre(&permuted).unwrap();
        for i in 0..5 {
            for j in 0..5 {
                assert_eq!(a[order[i]][order[j]], b[i][j], "cell ({i}, {j})");
            }
        }
        // The fifth row is constant: its residuals are exactly equal.
        let last: Vec<f64> = (0..4).filter_map(|j| a[4][j]).collect();
        assert!(last.windows(2).all(|w| w[0] == w[1]), "{last:?}");
    }

    #[test]
    fn within_target_correlation_ignores_each_targets_scale() {
        // y = each column's own offset + the same order as x.
        let n = 5;
        let x = full(|i, j| (i * 7 + j * 3) as f64 % 11.0, n);
        let y = full(
            |i, j| ((i * 7 + j * 3) as f64 % 11.0) * 0.1 + 100.0 * j as f64,
            n,
        );
        let w = within_target_spearman(&x, &y, 2000, 3).unwrap();
        assert_eq!(w.targets, n);
        assert!((w.rho - 1.0).abs() < 1e-12, "{}", w.rho);
        assert!(w.p < 0.01, "{}", w.p);
    }

    #[test]
    fn a_stratum_that_explains_the_order_leaves_nothing_to_find() {
        // Six tasks, spots 0,0,0,1,1,1. Transfer is the spot alone; x is
        // the spot plus noise inside each spot: it correlates with y, but
        // within a spot it orders nothing y orders.
        let spot = [0, 0, 0, 1, 1, 1];
        let same = |i: usize, j: usize| u32::from(spot[i] == spot[j]);
        let y = full(|i, j| f64::from(same(i, j)), 6);
        let x = full(
            |i, j| f64::from(same(i, j)) + ((i * 5 + j * 3) % 7) as f64 / 100.0,
            6,
        );
        let plain = within_target_spearman(&x, &y, 4000, 1).unwrap();
        assert!(plain.rho > 0.8 && plain.p < 0.01, "{plain:?}");
        let beyond = within_target_stratified(&x, &y, same, 4000, 1).unwrap();
        assert_eq!(beyond.rho, plain.rho);
        assert!(beyond.p > 0.99, "{beyond:?}");
        // One stratum: the plain test, draw for draw.
        assert_eq!(
            within_target_stratified(&x, &y, |_, _| 7, 4000, 1),
            Some(plain)
        );
    }
}
