//! The report's statistics against scipy on the same numbers (the test
//! venv's scipy, from scripts/test-tools.sh): Spearman, Kendall, Wilson,
//! Student t quantiles and intervals, the permutation p-value, the
//! double-centring fit, the within-target correlation (plain and with
//! permutations held inside strata), and the per-seed t and sign-flip tests.

use std::process::Command;

use ata_common::stats::{
    double_centre, kendall, mean_t95, off_diagonal, permutation_p_value, sign_flip_p, spearman,
    t_quantile, t_test_p, wilson95, within_target_spearman, within_target_stratified,
};

use crate::harness::{run, test_tool, text};
use crate::runs::LIMIT;

/// scipy's answers for the inputs the script holds, as JSON.
const SCIPY: &str = r#"
import itertools, json
import numpy as np
from scipy import stats

x = [0.2, 0.9, 0.4, 0.4, 0.7, 0.1]
y = [0.3, 0.8, 0.5, 0.2, 0.9, 0.0]
out = {}
out["spearman"] = stats.spearmanr(x, y).statistic
out["kendall"] = stats.kendalltau(x, y).statistic  # tau-b
ci = stats.binomtest(7, 20).proportion_ci(method="wilson")
out["wilson"] = [ci.low, ci.high]
out["t975"] = {str(df): stats.t.ppf(0.975, df) for df in [1, 2, 3, 5, 9, 29, 60]}
rates = [0.55, 0.70, 0.45, 0.80]
iv = stats.t.interval(0.95, len(rates) - 1, loc=np.mean(rates), scale=stats.sem(rates))
out["t_interval"] = [float(np.mean(rates)), iv[0], iv[1]]
# Exact two-sided permutation p of Spearman's rho over all 6! pairings
# (what scipy.stats.permutation_test computes with n_resamples=inf, which
# takes minutes with a non-vectorised statistic).
obs = abs(stats.spearmanr(x, y).statistic)
perms = [abs(stats.spearmanr(x, [y[i] for i in p]).statistic)
         for p in itertools.permutations(range(len(y)))]
out["perm_p"] = float(np.mean([s >= obs - 1e-12 for s in perms]))

# Double centring with the diagonal missing: the least-squares additive fit.
m = np.array([[0.0, 0.9, 0.2, 0.4, 0.6],
              [0.5, 0.0, 0.7, 0.1, 0.3],
              [0.8, 0.2, 0.0, 0.9, 0.4],
              [0.3, 0.6, 0.5, 0.0, 0.2],
              [0.1, 0.4, 0.9, 0.7, 0.0]])
n = len(m)
rows, cols, vals = [], [], []
for i in range(n):
    for j in range(n):
        if i != j:
            r = np.zeros(2 * n + 1); r[0] = 1; r[1 + i] = 1; r[1 + n + j] = 1
            rows.append(r); vals.append(m[i, j])
A = np.array(rows); b = np.array(vals)
coef, *_ = np.linalg.lstsq(A, b, rcond=None)
out["residuals"] = list(b - A @ coef)

# Within targets: the mean over columns of Spearman between two matrices.
t = np.array([[0.0, 0.5, 0.1, 0.9, 0.3],
              [0.7, 0.0, 0.6, 0.2, 0.1],
              [0.6, 0.1, 0.0, 0.8, 0.5],
              [0.2, 0.9, 0.4, 0.0, 0.4],
              [0.3, 0.3, 0.8, 0.5, 0.0]])
rhos = []
for j in range(n):
    src = [i for i in range(n) if i != j]
    rhos.append(stats.spearmanr(m[src, j], t[src, j]).statistic)
observed = float(np.mean(rhos))
# Exact: every permutation of each column's four sources (24^5 is too
# many; the columns are independent, so enumerate the distribution of
# each column's rho and convolve by Monte Carlo over 40000 draws).
rng = np.random.default_rng(0)
per_col = []
for j in range(n):
    src = [i for i in range(n) if i != j]
    a = m[src, j]
    per_col.append([stats.spearmanr(a, t[src, j][list(p)]).statistic
                    for p in itertools.permutations(range(n - 1))])
draws = np.mean([rng.choice(c, 40000) for c in per_col], axis=0)
out["within"] = [observed, float(np.mean(np.abs(draws) >= abs(observed) - 1e-12))]

# The same, with each source's transfer moved only among the sources on
# its side of a spot split (tasks 0-1 at one spot, 2-4 at the other).
spot = [0, 0, 1, 1, 1]
per_col = []
for j in range(n):
    src = [i for i in range(n) if i != j]
    a, b = m[src, j], t[src, j]
    groups = [[k for k, i in enumerate(src) if (spot[i] == spot[j]) == same]
              for same in (False, True)]
    col = []
    for pa in itertools.permutations(groups[0]):
        for pb in itertools.permutations(groups[1]):
            shuffled = b.copy()
            for g, p in ((groups[0], pa), (groups[1], pb)):
                shuffled[g] = b[list(p)]
            col.append(stats.spearmanr(a, shuffled).statistic)
    per_col.append(col)
draws = np.mean([rng.choice(c, 40000) for c in per_col], axis=0)
out["stratified"] = float(np.mean(np.abs(draws) >= abs(observed) - 1e-12))

# Per-seed differences: Student's one-sample t test and the exact
# sign-flip test (every one of the 2^k sign patterns).
d = [0.25, 0.10, -0.05, 0.30, 0.15]
out["t_p"] = stats.ttest_1samp(d, 0.0).pvalue
flips = [abs(np.mean([s * v for s, v in zip(signs, d)]))
         for signs in itertools.product([1, -1], repeat=len(d))]
out["flip_p"] = float(np.mean([f >= abs(np.mean(d)) - 1e-12 for f in flips]))
print(json.dumps(out))
"#;

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: ours {a}, scipy {b}");
}

fn matrix(rows: &[[f64; 5]]) -> Vec<Vec<Option<f64>>> {
    rows.iter()
        .enumerate()
        .map(|(i, r)| {
            r.iter()
                .enumerate()
                .map(|(j, v)| (i != j).then_some(*v))
                .collect()
        })
        .collect()
}

#[test]
fn the_reports_statistics_agree_with_scipy() {
    let out = run(
        Command::new(test_tool("venv/bin/python")).args(["-c", SCIPY]),
        LIMIT * 2,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let f = |v: &serde_json::Value| v.as_f64().unwrap();

    let x = [0.2, 0.9, 0.4, 0.4, 0.7, 0.1];
    let y = [0.3, 0.8, 0.5, 0.2, 0.9, 0.0];
    close(
        spearman(&x, &y).unwrap(),
        f(&s["spearman"]),
        1e-12,
        "spearman",
    );
    close(
        kendall(&x, &y).unwrap(),
        f(&s["kendall"]),
        1e-12,
        "kendall tau-b",
    );
    let (lo, hi) = wilson95(7, 20);
    close(lo, f(&s["wilson"][0]), 1e-9, "wilson low");
    close(hi, f(&s["wilson"][1]), 1e-9, "wilson high");
    for (df, q) in s["t975"].as_object().unwrap() {
        close(
            t_quantile(0.975, df.parse().unwrap()),
            f(q),
            1e-6,
            &format!("t quantile, df {df}"),
        );
    }
    let m = mean_t95(&[0.55, 0.70, 0.45, 0.80]).unwrap();
    close(m.mean, f(&s["t_interval"][0]), 1e-12, "t interval mean");
    close(m.lo, f(&s["t_interval"][1]), 1e-6, "t interval low");
    close(m.hi, f(&s["t_interval"][2]), 1e-6, "t interval high");
    // Ours is a seeded sample of orders, scipy's exact: within sampling error.
    let p = permutation_p_value(&x, &y, spearman, 20_000, 5).unwrap();
    close(p, f(&s["perm_p"]), 0.01, "permutation p");

    let a = [
        [0.0, 0.9, 0.2, 0.4, 0.6],
        [0.5, 0.0, 0.7, 0.1, 0.3],
        [0.8, 0.2, 0.0, 0.9, 0.4],
        [0.3, 0.6, 0.5, 0.0, 0.2],
        [0.1, 0.4, 0.9, 0.7, 0.0],
    ];
    let t = [
        [0.0, 0.5, 0.1, 0.9, 0.3],
        [0.7, 0.0, 0.6, 0.2, 0.1],
        [0.6, 0.1, 0.0, 0.8, 0.5],
        [0.2, 0.9, 0.4, 0.0, 0.4],
        [0.3, 0.3, 0.8, 0.5, 0.0],
    ];
    let residuals = off_diagonal(&double_centre(&matrix(&a)).unwrap()).unwrap();
    let want: Vec<f64> = s["residuals"].as_array().unwrap().iter().map(f).collect();
    assert_eq!(residuals.len(), want.len());
    for (k, (r, w)) in residuals.iter().zip(&want).enumerate() {
        close(*r, *w, 1e-9, &format!("double-centred cell {k}"));
    }
    let ata_common::stats::WithinTarget { rho, p, targets } =
        within_target_spearman(&matrix(&a), &matrix(&t), 50_000, 2).unwrap();
    assert_eq!(targets, 5);
    close(rho, f(&s["within"][0]), 1e-12, "within-target rho");
    close(p, f(&s["within"][1]), 0.02, "within-target permutation p");
    let spot = [0, 0, 1, 1, 1];
    let same = |i: usize, j: usize| u32::from(spot[i] == spot[j]);
    let strat = within_target_stratified(&matrix(&a), &matrix(&t), same, 50_000, 2).unwrap();
    assert_eq!(strat.rho, rho, "strata move the test, not the statistic");
    close(
        strat.p,
        f(&s["stratified"]),
        0.02,
        "stratified permutation p",
    );

    let d = [0.25, 0.10, -0.05, 0.30, 0.15];
    close(t_test_p(&d).unwrap(), f(&s["t_p"]), 1e-6, "one-sample t p");
    close(
        sign_flip_p(&d).unwrap(),
        f(&s["flip_p"]),
        1e-12,
        "sign-flip p",
    );
}
