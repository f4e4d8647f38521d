//! Statistics every report needs.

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
}
