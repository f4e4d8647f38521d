//! The affinity's sections: each method's reliability between seeds, how
//! well it predicts transfer within targets, figure 5 (success against
//! affinity rank), the scatter of affinity against transfer and the pooled
//! rank correlations.

use std::fmt::Write;

use ata_common::protocol::jobs::AffinityLoss;
use ata_common::stats::{
    kendall, off_diagonal, permutation_p_value, spearman, within_target_spearman,
    within_target_stratified,
};

use super::analysis::{self, Matrix};
use super::context::Ctx;
use super::{PERMUTATIONS, Scored, fmt_opt, spelled, svg};
use crate::experiment::Score;

/// Per affinity method and formula: test-retest between seeds, top-1
/// agreement, self-affinity ranks, and what the top picks share with the
/// target.
pub(super) fn affinity_reliability(ctx: &Ctx<'_>, scores: &[Scored], md: &mut String) {
    let tasks = ctx.tasks();
    let layout: Vec<_> = tasks.iter().map(|t| t.layout()).collect();
    let _ = writeln!(md, "### Reliability of each affinity method\n");
    let _ = writeln!(
        md,
        "Test-retest: Spearman's rho between two seeds' double-centred off-diagonal matrices (each target's and each source's main effect removed), mean over seed pairs, and its Spearman-Brown projection to the mean of every seed (where the rho is positive), with that number of seeds; top-1: how often two seeds pick the same best source for a target. Self rank: the rank of each task's score with itself in its own column, per seed (1 = the task is most similar to itself). Spot / family: the share of top-1 picks on the target's spot or of its family.\n"
    );
    let _ = writeln!(
        md,
        "| method | test-retest rho | projected (to seeds) | top-1 agreement | self rank per column, per seed | self highest | top-1 on the target's spot | top-1 of its family |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for sc in scores {
        let per_rep: Vec<Matrix> = ctx
            .reps
            .iter()
            .map(|r| ctx.affinity_of(r, &sc.method, sc.score))
            .collect();
        let r = analysis::retest(&per_rep);
        let ranks: Vec<String> = per_rep
            .iter()
            .map(|m| {
                analysis::self_ranks(m)
                    .iter()
                    .map(|r| r.map_or("-".into(), |r| r.to_string()))
                    .collect::<Vec<_>>()
                    .join(",")
            })
            .collect();
        let all_ranks: Vec<usize> = per_rep
            .iter()
            .flat_map(analysis::self_ranks)
            .flatten()
            .collect();
        let highest = (!all_ranks.is_empty())
            .then(|| all_ranks.iter().filter(|&&r| r == 1).count() as f64 / all_ranks.len() as f64);
        let (mut spot, mut family, mut picks) = (0usize, 0usize, 0usize);
        for m in &per_rep {
            for (j, pick) in analysis::top1(m).iter().enumerate() {
                if let Some(i) = pick {
                    let (a, b) = (layout[j], layout[*i]);
                    picks += 1;
                    spot += usize::from(a.1 == b.1);
                    family += usize::from(a.0 == b.0);
                }
            }
        }
        let share = |k: usize| (picks > 0).then(|| k as f64 / picks as f64);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            sc.key,
            fmt_opt(r.rho, 3),
            r.projected
                .map_or("-".into(), |p| format!("{p:.3} ({})", r.replicates)),
            fmt_opt(r.top1, 2),
            ranks.join(" / "),
            fmt_opt(highest, 2),
            fmt_opt(share(spot), 2),
            fmt_opt(share(family), 2)
        );
    }
    // TAG's linearity check, where a method took one.
    let mut lines = Vec::new();
    if let Some(a) = &ctx.paper.affinity {
        for m in &a.methods {
            let values: Vec<f64> = ctx
                .reps
                .iter()
                .flat_map(|rep| rep.affinity_matrix(ctx.paper, &m.name, ctx.outputs))
                .flatten()
                .flatten()
                .filter_map(|e| e.linearity)
                .collect();
            if !values.is_empty() {
                let mean = values.iter().sum::<f64>() / values.len() as f64;
                let lo = values.iter().copied().fold(f64::MAX, f64::min);
                let hi = values.iter().copied().fold(f64::MIN, f64::max);
                lines.push(format!("- `{}`: dL(a) / (2 dL(a/2)) mean {mean:.3}, range [{lo:.3}, {hi:.3}] over {} cells (1 in the linear regime)", m.name, values.len()));
            }
        }
    }
    if !lines.is_empty() {
        let _ = writeln!(md, "\nLinearity of TAG's step:\n\n{}", lines.join("\n"));
    }
    let _ = writeln!(md);
}

/// Does the affinity predict transfer within targets, and beyond the
/// layout? Per method and formula, on the means over seeds, beside the
/// one-bit layout rules (same spot, same family) measured the same way.
pub(super) fn prediction_section(
    ctx: &Ctx<'_>,
    rates: &Matrix,
    transfer_r: Option<f64>,
    scores: &[Scored],
    md: &mut String,
) {
    let layout: Vec<_> = ctx.tasks().iter().map(|t| t.layout()).collect();
    let spot_rule = analysis::layout_rule(ctx.tasks(), analysis::same_spot);
    let family_rule = analysis::layout_rule(ctx.tasks(), analysis::same_family);
    let stratum = |i: usize, j: usize| u32::from(analysis::same_spot(layout[i], layout[j]));
    let _ = writeln!(md, "## Does affinity predict transfer, within targets?\n");
    let _ = writeln!(
        md,
        "Within targets: the mean over targets of Spearman's rho between a target's sources' affinity and their transfer success (the diagonal left out), with a two-sided p-value from {PERMUTATIONS} seeded permutations of the sources within each target; within spot: the same test with each source's transfer moved only among the sources on the same side of the spot split (sharing the target's spot or not), so it asks what the affinity tells beyond the spot. Double-centred: Spearman's rho between both matrices with every row and column main effect removed, beside its ceiling, sqrt(R_affinity x R_transfer), each R the Spearman-Brown projection for this run's seeds (1 for a rule). All on the means over seeds. The layout rules are the one-bit predictors \"the source shares the target's spot\" and \"... its shape family\": a method predicts transfer here only where its within-target rho beats the same-spot rule's and its within-spot p is below 0.05.\n"
    );
    let _ = writeln!(
        md,
        "| predictor | targets | within-target rho | p | p within spot | double-centred rho | its ceiling | beats the same-spot rule |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    let centred_rates = ata_common::stats::double_centre(rates).and_then(|d| off_diagonal(&d));
    let row = |key: &str, values: &Matrix, reliability: Option<f64>| {
        let seed = ata_common::seed::derive_seed(0, &["report", "within", key]);
        let within = within_target_spearman(values, rates, PERMUTATIONS, seed);
        let seed = ata_common::seed::derive_seed(0, &["report", "within-spot", key]);
        let stratified = within_target_stratified(values, rates, stratum, PERMUTATIONS, seed);
        let dc = match (
            ata_common::stats::double_centre(values).and_then(|d| off_diagonal(&d)),
            &centred_rates,
        ) {
            (Some(a), Some(b)) => spearman(&a, b),
            _ => None,
        };
        let ceiling = match (reliability, transfer_r) {
            (Some(a), Some(t)) if a > 0.0 && t > 0.0 => Some((a * t).sqrt()),
            _ => None,
        };
        (within, stratified.map(|w| w.p), dc, ceiling)
    };
    let spot = row("layout_same_spot", &spot_rule, Some(1.0));
    let family = row("layout_same_family", &family_rule, Some(1.0));
    let line = |md: &mut String, key: &str, r: &Row, verdict: &str| {
        let (within, stratified, dc, ceiling) = r;
        let _ = writeln!(
            md,
            "| {key} | {} | {} | {} | {} | {} | {} | {verdict} |",
            within.map_or("-".into(), |w| w.targets.to_string()),
            fmt_opt(within.map(|w| w.rho), 3),
            fmt_opt(within.map(|w| w.p), 3),
            fmt_opt(*stratified, 3),
            fmt_opt(*dc, 3),
            fmt_opt(*ceiling, 3)
        );
    };
    for sc in scores {
        let aff_reps: Vec<Matrix> = ctx
            .reps
            .iter()
            .map(|r| ctx.affinity_of(r, &sc.method, sc.score))
            .collect();
        let r = row(&sc.key, &sc.values, analysis::retest(&aff_reps).projected);
        let verdict = match (r.0, r.1, spot.0) {
            (Some(w), Some(p), Some(s)) => {
                if w.rho > s.rho && p < 0.05 {
                    "yes"
                } else {
                    "no"
                }
            }
            _ => "-",
        };
        line(md, &sc.key, &r, verdict);
    }
    line(md, "layout: same spot", &spot, "-");
    line(md, "layout: same family", &family, "-");
    let _ = writeln!(md);
}

/// A predictor's row of the prediction table: within-target test, the
/// within-spot p, double-centred rho and its ceiling.
type Row = (
    Option<ata_common::stats::WithinTarget>,
    Option<f64>,
    Option<f64>,
    Option<f64>,
);

/// One line on what an affinity method does.
pub(super) fn describe_method(m: &ata_common::protocol::jobs::AffinityMethod) -> String {
    use ata_common::protocol::jobs::{AffinityKind, LookaheadData};
    let data = |d: &LookaheadData| match d {
        LookaheadData::Full => "every source demonstration".to_owned(),
        LookaheadData::Sampled { trajectories } => {
            format!("{trajectories} sampled source trajectories")
        }
    };
    let what = match &m.kind {
        AffinityKind::Lookahead {
            data: d,
            steps,
            step_size,
            optimizer,
        } => format!(
            "look-ahead, {steps} {} steps of {step_size} on {}",
            spelled(optimizer),
            data(d)
        ),
        AffinityKind::Tag { data: d, step_size } => format!(
            "TAG, one SGD step of {step_size} along the gradient of {}, divided by the step",
            data(d)
        ),
        AffinityKind::Cosine { data: d } => {
            format!("cosine of the gradients of {} and of the target", data(d))
        }
    };
    let loss = match m.loss {
        AffinityLoss::Nll => "nll".to_owned(),
        AffinityLoss::FlooredNll { min_std } => format!("floored_nll (min_std {min_std})"),
        AffinityLoss::ModeMse => "mode_mse".to_owned(),
    };
    format!("{what}; parameters {}; loss {loss}", spelled(&m.params))
}

/// A look-ahead formula's name in a heading.
pub(super) fn score_title(score: Score) -> &'static str {
    match score {
        Score::SignSafe => "sign-safe (L_before - L_after) / |L_before|",
        Score::Paper => "paper's 1 - L_after / L_before",
    }
}

/// Figure 5 and the rank correlations between affinity and transfer, for
/// both formulas; the diagonal (a task with itself) is left out.
// Columns of source-by-target matrices: indices read better than iterators.
#[allow(clippy::needless_range_loop)]
pub(super) fn rank_sections(
    ctx: &Ctx<'_>,
    rates: &[Vec<Option<f64>>],
    affinity: &[Scored],
    md: &mut String,
    figures: &mut Vec<(String, String)>,
) {
    let tasks = ctx.tasks();
    let n = tasks.len();
    let _ = writeln!(md, "## Success against affinity rank (figure 5)\n");
    let _ = writeln!(
        md,
        "Bar K: the transfer success of each target's K-th most similar source, averaged over targets. Best: each target's best source; random: the average source.\n"
    );
    // Best and random lines: over targets with every off-diagonal cell.
    let mut best = Vec::new();
    let mut mean = Vec::new();
    for j in 0..n {
        let column: Option<Vec<f64>> = (0..n).filter(|&i| i != j).map(|i| rates[i][j]).collect();
        if let Some(column) = column
            && !column.is_empty()
        {
            best.push(column.iter().copied().fold(f64::MIN, f64::max));
            mean.push(column.iter().sum::<f64>() / column.len() as f64);
        }
    }
    let avg = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    for sc in affinity {
        let scores = &sc.values;
        let mut by_rank: Vec<Vec<f64>> = vec![Vec::new(); n.saturating_sub(1)];
        for j in 0..n {
            let sources: Vec<(usize, f64)> = (0..n)
                .filter(|&i| i != j)
                .filter_map(|i| scores[i][j].map(|s| (i, s)))
                .collect();
            if sources.len() + 1 != n {
                continue;
            }
            // The planner's order: ATA's picks are these ranks.
            for (rank, i) in crate::plan::rank_desc(&sources).into_iter().enumerate() {
                if let Some(r) = rates[i][j] {
                    by_rank[rank].push(r);
                }
            }
        }
        let bars: Vec<Option<f64>> = by_rank.iter().map(|v| avg(v)).collect();
        let labels: Vec<String> = (1..n).map(|k| k.to_string()).collect();
        let _ = writeln!(md, "### {}\n", sc.title);
        let _ = writeln!(md, "| rank | {} | best | random |", labels.join(" | "));
        let _ = writeln!(md, "| --- |{} --- | --- |", " --- |".repeat(labels.len()));
        let fmt = |v: Option<f64>| v.map(|v| format!("{v:.3}")).unwrap_or_else(|| "-".into());
        let cells: Vec<String> = bars.iter().map(|b| fmt(*b)).collect();
        let _ = writeln!(
            md,
            "| success | {} | {} | {} |\n",
            cells.join(" | "),
            fmt(avg(&best)),
            fmt(avg(&mean))
        );
        let name = format!("rank_{}.svg", sc.key);
        let _ = writeln!(md, "![rank {}]({name})\n", sc.key);
        let mut lines = Vec::new();
        if let Some(b) = avg(&best) {
            lines.push(svg::Line {
                label: "best source".into(),
                value: b,
                color: "#c0392b",
            });
        }
        if let Some(r) = avg(&mean) {
            lines.push(svg::Line {
                label: "random source".into(),
                value: r,
                color: "#7f7f7f",
            });
        }
        figures.push((
            name,
            svg::bars(
                &format!("Success vs affinity rank ({})", sc.key),
                "affinity rank of the source (1 = most similar)",
                &labels,
                &bars,
                &[],
                &lines,
            ),
        ));
        // Every source's affinity against its transfer, a colour per target.
        let groups: Vec<svg::Group> = (0..n)
            .map(|j| svg::Group {
                label: ctx.tasks()[j].to_string(),
                color: svg::PALETTE[j % svg::PALETTE.len()],
                points: (0..n)
                    .filter(|&i| i != j)
                    .filter_map(|i| Some((scores[i][j]?, rates[i][j]?)))
                    .collect(),
            })
            .collect();
        let name = format!("scatter_{}.svg", sc.key);
        let _ = writeln!(md, "![affinity against transfer, {}]({name})\n", sc.key);
        figures.push((
            name,
            svg::scatter(
                &format!("Transfer against affinity ({})", sc.key),
                "affinity of the source to the target",
                "transfer success",
                &groups,
            ),
        ));
    }

    let _ = writeln!(md, "## Pooled over every pair\n");
    let _ = writeln!(
        md,
        "Spearman's rho and Kendall's tau-b between a source's affinity to a target and its transfer success on it (the diagonal left out), with two-sided permutation p-values ({PERMUTATIONS} seeded permutations). Per target over its sources, and over every pair pooled: the pooled numbers mix both matrices' target and source main effects, so the within-target section above is the one to read.\n"
    );
    let _ = writeln!(
        md,
        "| formula | target | pairs | Spearman | p | Kendall | p |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- |");
    for sc in affinity {
        let scores = &sc.values;
        let mut all = (Vec::new(), Vec::new());
        let mut rows = Vec::new();
        for j in 0..n {
            let (mut x, mut y) = (Vec::new(), Vec::new());
            for i in (0..n).filter(|&i| i != j) {
                if let (Some(a), Some(r)) = (scores[i][j], rates[i][j])
                    && a.is_finite()
                {
                    x.push(a);
                    y.push(r);
                }
            }
            all.0.extend(&x);
            all.1.extend(&y);
            rows.push((tasks[j].to_string(), x, y));
        }
        rows.push(("all pairs".to_owned(), all.0, all.1));
        for (label, x, y) in rows {
            let seed = ata_common::seed::derive_seed(0, &["report", &sc.key, &label]);
            let fmt = |v: Option<f64>, d: usize| {
                v.map(|v| format!("{v:.d$}")).unwrap_or_else(|| "-".into())
            };
            let _ = writeln!(
                md,
                "| {} | {label} | {} | {} | {} | {} | {} |",
                sc.key,
                x.len(),
                fmt(spearman(&x, &y), 3),
                fmt(permutation_p_value(&x, &y, spearman, PERMUTATIONS, seed), 3),
                fmt(kendall(&x, &y), 3),
                fmt(permutation_p_value(&x, &y, kendall, PERMUTATIONS, seed), 3),
            );
        }
    }
    let _ = writeln!(md);
}
