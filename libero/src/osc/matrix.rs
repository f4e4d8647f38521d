//! Small dense matrices for the controller: products, an inverse, and the
//! pseudo-inverse of a symmetric matrix, on fixed-size row-major arrays
//! (`[[f64; C]; R]`, rows first, as MuJoCo and numpy store them).

/// `a @ b`.
pub fn mul<const R: usize, const K: usize, const C: usize>(
    a: &[[f64; K]; R],
    b: &[[f64; C]; K],
) -> [[f64; C]; R] {
    let mut out = [[0.0; C]; R];
    for (i, row) in out.iter_mut().enumerate() {
        for (k, bk) in b.iter().enumerate() {
            let aik = a[i][k];
            for (o, bkj) in row.iter_mut().zip(bk) {
                *o += aik * bkj;
            }
        }
    }
    out
}

/// `a @ v`.
pub fn mul_vec<const R: usize, const C: usize>(a: &[[f64; C]; R], v: &[f64; C]) -> [f64; R] {
    let mut out = [0.0; R];
    for (o, row) in out.iter_mut().zip(a) {
        *o = row.iter().zip(v).map(|(x, y)| x * y).sum();
    }
    out
}

pub fn transpose<const R: usize, const C: usize>(a: &[[f64; C]; R]) -> [[f64; R]; C] {
    let mut out = [[0.0; R]; C];
    for (i, row) in a.iter().enumerate() {
        for (j, x) in row.iter().enumerate() {
            out[j][i] = *x;
        }
    }
    out
}

/// The inverse by Gauss-Jordan elimination with partial pivoting (the LU
/// method `np.linalg.inv` uses), or `None` when a pivot is exactly zero,
/// where numpy raises `LinAlgError`.
pub fn inverse<const N: usize>(a: &[[f64; N]; N]) -> Option<[[f64; N]; N]> {
    let mut m = *a;
    let mut inv = [[0.0; N]; N];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for col in 0..N {
        let pivot = (col..N).max_by(|&r, &s| m[r][col].abs().total_cmp(&m[s][col].abs()))?;
        if m[pivot][col] == 0.0 {
            return None;
        }
        m.swap(col, pivot);
        inv.swap(col, pivot);
        let p = m[col][col];
        for j in 0..N {
            m[col][j] /= p;
            inv[col][j] /= p;
        }
        for r in 0..N {
            if r == col {
                continue;
            }
            let f = m[r][col];
            if f == 0.0 {
                continue;
            }
            for j in 0..N {
                m[r][j] -= f * m[col][j];
                inv[r][j] -= f * inv[col][j];
            }
        }
    }
    Some(inv)
}

/// numpy's default `rcond` for `np.linalg.pinv`: singular values at or below
/// `1e-15` times the largest are treated as zero.
pub const PINV_RCOND: f64 = 1e-15;

/// `np.linalg.pinv` of a symmetric matrix. For a symmetric matrix the
/// singular values are the eigenvalues' magnitudes and the singular vectors
/// its eigenvectors (up to sign), so `pinv = V diag(1/l) V^T` over the
/// eigenvalues `l` with `|l| > rcond * max |l|`: numpy's SVD cut-off. The
/// eigen-decomposition is cyclic Jacobi.
pub fn pinv_symmetric<const N: usize>(a: &[[f64; N]; N]) -> [[f64; N]; N] {
    let (values, vectors) = jacobi_eigen(a);
    let largest = values.iter().fold(0.0_f64, |m, l| m.max(l.abs()));
    let cutoff = PINV_RCOND * largest;
    let mut out = [[0.0; N]; N];
    for (k, &l) in values.iter().enumerate() {
        if l.abs() <= cutoff {
            continue;
        }
        let inv = 1.0 / l;
        for i in 0..N {
            for j in 0..N {
                out[i][j] += vectors[i][k] * inv * vectors[j][k];
            }
        }
    }
    out
}

/// Eigenvalues and eigenvectors (columns) of a symmetric matrix, by cyclic
/// Jacobi rotations until the off-diagonal is negligible.
fn jacobi_eigen<const N: usize>(a: &[[f64; N]; N]) -> ([f64; N], [[f64; N]; N]) {
    let mut m = *a;
    let mut v = [[0.0; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let scale: f64 = m.iter().flatten().map(|x| x * x).sum::<f64>();
    // Converges quadratically; 50 sweeps is far more than a 6 x 6 needs.
    for _ in 0..50 {
        let off: f64 = (0..N)
            .flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i][j] * m[i][j])
            .sum();
        if off <= f64::EPSILON * f64::EPSILON * scale || off == 0.0 {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                let apq = m[p][q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (m[q][q] - m[p][p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in m.iter_mut() {
                    let (mkp, mkq) = (row[p], row[q]);
                    row[p] = c * mkp - s * mkq;
                    row[q] = s * mkp + c * mkq;
                }
                let (upper, lower) = m.split_at_mut(q);
                for (mpk, mqk) in upper[p].iter_mut().zip(lower[0].iter_mut()) {
                    (*mpk, *mqk) = (c * *mpk - s * *mqk, s * *mpk + c * *mqk);
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut values = [0.0; N];
    for (i, l) in values.iter_mut().enumerate() {
        *l = m[i][i];
    }
    (values, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close<const R: usize, const C: usize>(
        a: &[[f64; C]; R],
        b: &[[f64; C]; R],
        tol: f64,
    ) -> bool {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .all(|(x, y)| (x - y).abs() < tol)
    }

    fn identity<const N: usize>() -> [[f64; N]; N] {
        let mut m = [[0.0; N]; N];
        for (i, row) in m.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        m
    }

    /// A symmetric positive-definite matrix: `B B^T + I`.
    fn spd() -> [[f64; 4]; 4] {
        let b = [
            [1.0, 2.0, 0.5, -1.0],
            [0.0, 1.5, -0.3, 2.0],
            [3.0, -1.0, 0.2, 0.0],
            [0.4, 0.0, 1.0, 1.0],
        ];
        let mut m = mul(&b, &transpose(&b));
        for (i, row) in m.iter_mut().enumerate() {
            row[i] += 1.0;
        }
        m
    }

    #[test]
    fn inverse_times_matrix_is_identity_and_singular_is_refused() {
        let a = spd();
        let inv = inverse(&a).expect("invertible");
        assert!(close(&mul(&a, &inv), &identity(), 1e-12));
        assert!(inverse(&[[0.0, 0.0], [0.0, 1.0]]).is_none());
    }

    #[test]
    fn pinv_of_an_invertible_symmetric_matrix_is_its_inverse() {
        let a = spd();
        let inv = inverse(&a).expect("invertible");
        assert!(close(&pinv_symmetric(&a), &inv, 1e-10));
    }

    #[test]
    fn pinv_of_a_rank_deficient_matrix_satisfies_penrose() {
        // Rank 1: v v^T with v = (1, 2, 3); pinv = v v^T / |v|^4.
        let v = [1.0, 2.0, 3.0];
        let mut a = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] = v[i] * v[j];
            }
        }
        let p = pinv_symmetric(&a);
        let mut expected = a;
        for x in expected.iter_mut().flatten() {
            *x /= 196.0;
        }
        assert!(close(&p, &expected, 1e-12), "{p:?}");
        assert!(close(&mul(&mul(&a, &p), &a), &a, 1e-10));
    }
}
