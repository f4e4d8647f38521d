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

#[cfg(test)]
mod tests {
    use super::*;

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
