//! Tests whose replicates are training seeds: one value per seed (a paired
//! difference between two arms, or a per-seed correlation), tested against
//! zero.

use super::{mean_t95, t_cdf};

/// Seeds beyond which [`sign_flip_p`] would enumerate too many patterns.
pub const MAX_EXACT_SEEDS: usize = 20;

/// The exact two-sided p-value of the sign-flip (paired permutation) test
/// of `values` against zero: the share of the 2^k ways of flipping the
/// values' signs whose |sum| reaches the observed one, the observed
/// pattern included. Assumes only that each value is symmetric about zero
/// under the null. Its smallest possible value is 2 / 2^k: with five seeds
/// 0.0625, so no five-seed result is significant at 0.05 by this test.
/// `None` without values or past [`MAX_EXACT_SEEDS`].
pub fn sign_flip_p(values: &[f64]) -> Option<f64> {
    let k = values.len();
    if k == 0 || k > MAX_EXACT_SEEDS {
        return None;
    }
    let observed = values.iter().sum::<f64>().abs();
    // A relative tolerance, so the observed pattern and its mirror image
    // always count however the sum rounds.
    let tolerance = 1e-9
        * values
            .iter()
            .map(|v| v.abs())
            .sum::<f64>()
            .max(f64::MIN_POSITIVE);
    let patterns = 1u64 << k;
    let hits = (0..patterns)
        .filter(|&bits| {
            let sum: f64 = values
                .iter()
                .enumerate()
                .map(|(i, v)| if bits >> i & 1 == 1 { -v } else { *v })
                .sum();
            sum.abs() >= observed - tolerance
        })
        .count();
    Some(hits as f64 / patterns as f64)
}

/// The two-sided p-value of the one-sample t test of `values` against
/// zero (the paired t test when they are differences); `None` with fewer
/// than two values or none that differ.
pub fn t_test_p(values: &[f64]) -> Option<f64> {
    let m = mean_t95(values)?;
    let n = values.len() as f64;
    let var = values.iter().map(|v| (v - m.mean).powi(2)).sum::<f64>() / (n - 1.0);
    if var <= 0.0 {
        return None;
    }
    let t = m.mean / (var / n).sqrt();
    Some(2.0 * (1.0 - t_cdf(t.abs(), n - 1.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_flips_by_hand() {
        // All positive: only the pattern and its mirror reach the sum.
        assert_eq!(sign_flip_p(&[0.1, 0.2, 0.3]), Some(2.0 / 8.0));
        assert_eq!(sign_flip_p(&[0.1; 5]), Some(2.0 / 32.0));
        // 0.3, -0.1, 0.1: sums reaching |0.3| are +-(0.3 +- 0.1 +- 0.1)
        // with the small ones cancelling or adding: 6 of 8.
        assert_eq!(sign_flip_p(&[0.3, -0.1, 0.1]), Some(6.0 / 8.0));
        assert_eq!(sign_flip_p(&[0.0, 0.0]), Some(1.0));
        assert_eq!(sign_flip_p(&[]), None);
        assert_eq!(sign_flip_p(&[1.0; 21]), None);
    }

    #[test]
    fn t_test_by_hand() {
        // Mean 0.2, sd sqrt(0.02 / 3), n 4: t = 4.90 with 3 df, p about 0.016.
        let p = t_test_p(&[0.1, 0.2, 0.3, 0.2]).unwrap();
        let sd = (0.02f64 / 3.0).sqrt();
        let t = 0.2 / (sd / 2.0);
        assert!((p - 2.0 * (1.0 - t_cdf(t, 3.0))).abs() < 1e-12);
        assert!(p > 0.001 && p < 0.02, "{p}");
        assert_eq!(t_test_p(&[0.2, 0.2]), None);
        assert_eq!(t_test_p(&[0.2]), None);
    }
}
