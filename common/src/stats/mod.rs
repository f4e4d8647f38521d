//! Statistics every report needs: intervals, rank correlations and
//! permutation tests here; source-by-target matrices in [`matrix`]; tests
//! over seeds in [`seeds`]. Unit tests check each formula on a case worked
//! by hand; tests/e2e/stats.rs checks them against scipy on the same
//! numbers.

mod matrix;
mod seeds;

pub use matrix::{
    WithinTarget, double_centre, off_diagonal, within_target_spearman, within_target_stratified,
};
pub use seeds::{MAX_EXACT_SEEDS, sign_flip_p, t_test_p};

/// Wilson score 95% interval of `successes` out of `trials`: (low, high).
/// Unlike the normal approximation it stays inside [0, 1] and is honest at
/// 0 or n successes, which few-shot success rates often are.
pub fn wilson95(successes: u32, trials: u32) -> (f64, f64) {
    if trials == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let n = f64::from(trials);
    let p = f64::from(successes) / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z / denom * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Ranks of `xs` from 1, ties sharing their average rank.
pub fn ranks(xs: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..xs.len()).collect();
    order.sort_by(|&a, &b| xs[a].total_cmp(&xs[b]));
    let mut out = vec![0.0; xs.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && xs[order[j + 1]] == xs[order[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            out[k] = rank;
        }
        i = j + 1;
    }
    out
}

fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

/// Spearman's rank correlation (Pearson's of the average ranks); `None`
/// with fewer than two points, unequal lengths, or a constant side.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 2 {
        return None;
    }
    pearson(&ranks(x), &ranks(y))
}

/// Kendall's tau-b (ties on either side accounted for); `None` as for
/// [`spearman`].
pub fn kendall(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 2 {
        return None;
    }
    let (mut concordant, mut discordant, mut ties_x, mut ties_y) = (0i64, 0i64, 0i64, 0i64);
    for i in 0..x.len() {
        for j in i + 1..x.len() {
            let dx = x[i].total_cmp(&x[j]) as i64;
            let dy = y[i].total_cmp(&y[j]) as i64;
            match (dx, dy) {
                (0, 0) => {}
                (0, _) => ties_x += 1,
                (_, 0) => ties_y += 1,
                _ if dx == dy => concordant += 1,
                _ => discordant += 1,
            }
        }
    }
    let n0 = concordant + discordant;
    let denom = (((n0 + ties_x) * (n0 + ties_y)) as f64).sqrt();
    (denom > 0.0).then(|| (concordant - discordant) as f64 / denom)
}

/// Two-sided permutation p-value of a correlation `statistic` of `x` and
/// `y`: the share of `permutations` random orders of `y` (seeded) whose
/// |statistic| reaches the observed one, counting the observed order
/// itself ((hits + 1) / (permutations + 1), never 0).
pub fn permutation_p_value(
    x: &[f64],
    y: &[f64],
    statistic: fn(&[f64], &[f64]) -> Option<f64>,
    permutations: u32,
    seed: u64,
) -> Option<f64> {
    let observed = statistic(x, y)?.abs();
    let mut rng = crate::rng::Rng::new(seed);
    let mut shuffled = y.to_vec();
    let mut hits = 0u32;
    for _ in 0..permutations {
        rng.shuffle(&mut shuffled);
        // A tiny tolerance: equal statistics must count as reaching it.
        if statistic(x, &shuffled).is_some_and(|s| s.abs() >= observed - 1e-12) {
            hits += 1;
        }
    }
    Some(f64::from(hits + 1) / f64::from(permutations + 1))
}

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, 9 terms: about 15 digits).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (i, g) in G.iter().enumerate().skip(1) {
        a += g / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The continued fraction of the regularised incomplete beta (modified
/// Lentz), valid for `x < (a + 1) / (a + b + 2)`.
fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..300 {
        let m = f64::from(m);
        let num = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        for (k, num) in [
            (0, num),
            (
                1,
                -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0)),
            ),
        ] {
            let _ = k;
            d = 1.0 + num * d;
            if d.abs() < TINY {
                d = TINY;
            }
            c = 1.0 + num / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            h *= d * c;
        }
        if (d * c - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function I_x(a, b).
pub fn incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_fraction(a, b, x) / a
    } else {
        1.0 - front * beta_fraction(b, a, 1.0 - x) / b
    }
}

/// The CDF of Student's t with `df` degrees of freedom.
pub fn t_cdf(t: f64, df: f64) -> f64 {
    let tail = 0.5 * incomplete_beta(df / 2.0, 0.5, df / (df + t * t));
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// The `p` quantile of Student's t with `df` degrees of freedom (bisection
/// on [`t_cdf`]; `p` in (0, 1)).
pub fn t_quantile(p: f64, df: f64) -> f64 {
    let (mut lo, mut hi) = (-1e4, 1e4);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if t_cdf(mid, df) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// A mean over replicates with its Student t 95% interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanInterval {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    /// Replicates it is over.
    pub n: usize,
}

/// The mean of `xs` and its t 95% interval (none for fewer than two
/// values: an interval over one replicate does not exist).
pub fn mean_t95(xs: &[f64]) -> Option<MeanInterval> {
    let n = xs.len();
    if n < 2 {
        return None;
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let half = t_quantile(0.975, (n - 1) as f64) * (var / n as f64).sqrt();
    Some(MeanInterval {
        mean,
        lo: mean - half,
        hi: mean + half,
        n,
    })
}

/// The reliability of the mean of `k` replicates from the correlation `r`
/// of two single ones (Spearman-Brown).
pub fn spearman_brown(r: f64, k: usize) -> f64 {
    let k = k as f64;
    k * r / (1.0 + (k - 1.0) * r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_correlations_against_hand_computed_values() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [5.0, 6.0, 7.0, 8.0, 7.0];
        assert_eq!(ranks(&y), vec![1.0, 2.0, 3.5, 5.0, 3.5]);
        // Ranks (1..5) against (1, 2, 3.5, 5, 3.5): 8 / sqrt(10 * 9.5).
        let rho = spearman(&x, &y).unwrap();
        assert!((rho - 8.0 / 95f64.sqrt()).abs() < 1e-12, "{rho}");
        // 8 concordant, 1 discordant, 1 tie in y: 7 / sqrt(10 * 9).
        let tau = kendall(&x, &y).unwrap();
        assert!((tau - 7.0 / 90f64.sqrt()).abs() < 1e-12, "{tau}");
        let rev: Vec<f64> = x.iter().rev().copied().collect();
        assert_eq!(spearman(&x, &rev), Some(-1.0));
        assert_eq!(kendall(&x, &rev), Some(-1.0));
        assert_eq!(spearman(&x, &[1.0; 5]), None);
        assert_eq!(kendall(&x[..1], &y[..1]), None);
    }

    #[test]
    fn permutation_p_values() {
        let x: Vec<f64> = (0..8).map(f64::from).collect();
        // A perfect order of 8: 2 of 8! orders reach |rho| = 1.
        let p = permutation_p_value(&x, &x, spearman, 2000, 1).unwrap();
        assert!(p < 0.01, "{p}");
        let noise = [3.0, 7.0, 0.0, 5.0, 1.0, 6.0, 2.0, 4.0];
        let p = permutation_p_value(&x, &noise, kendall, 2000, 1).unwrap();
        assert!(p > 0.2, "{p}");
        assert_eq!(
            permutation_p_value(&x, &noise, kendall, 500, 9),
            permutation_p_value(&x, &noise, kendall, 500, 9)
        );
    }

    #[test]
    fn known_values() {
        // Reference values from the closed form.
        let (lo, hi) = wilson95(10, 20);
        assert!(
            (lo - 0.2993).abs() < 1e-3 && (hi - 0.7007).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson95(0, 50);
        assert!(lo == 0.0 && (hi - 0.0713).abs() < 1e-3, "{hi}");
        let (lo, hi) = wilson95(50, 50);
        assert!((lo - 0.9287).abs() < 1e-3 && (hi - 1.0).abs() < 1e-12);
    }

    #[test]
    fn t_quantiles_and_intervals() {
        // Student's t 97.5% quantiles (tables).
        for (df, q) in [
            (1.0, 12.706),
            (2.0, 4.303),
            (4.0, 2.776),
            (30.0, 2.042),
            (1000.0, 1.962),
        ] {
            let got = t_quantile(0.975, df);
            assert!((got - q).abs() < 1e-3, "df {df}: {got}");
        }
        assert!((t_cdf(0.0, 3.0) - 0.5).abs() < 1e-12);
        let m = mean_t95(&[0.2, 0.4, 0.6]).unwrap();
        assert!((m.mean - 0.4).abs() < 1e-12);
        // sd 0.2, n 3: half-width 4.303 * 0.2 / sqrt(3).
        assert!((m.hi - m.mean - 4.303 * 0.2 / 3f64.sqrt()).abs() < 1e-3);
        assert_eq!(mean_t95(&[0.5]), None);
        assert!((spearman_brown(0.5, 3) - 0.75).abs() < 1e-12);
    }
}
