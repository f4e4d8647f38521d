//! The affinity's sections: each method's reliability between seeds, how
//! well it predicts transfer within targets, figure 5 (success against
//! affinity rank), the scatter of affinity against transfer and the pooled
//! rank correlations.

use std::fmt::Write;

use ata_common::protocol::jobs::AffinityLoss;
use ata_common::stats::{kendall, permutation_p_value, spearman};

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
        "Test-retest: Spearman's rho between two seeds' double-centred off-diagonal matrices (each target's and each source's main effect removed), mean over seed pairs, and its Spearman-Brown projection to the mean of every seed; top-1: how often two seeds pick the same best source for a target. Self rank: the rank of each task's score with itself in its own column, per seed (1 = the task is most similar to itself). Spot / family: the share of top-1 picks on the target's spot or of its family.\n"
    );
    let _ = writeln!(
        md,
        "| method | test-retest rho | projected ({} seeds) | top-1 agreement | self rank per column, per seed | self highest | top-1 on the target's spot | top-1 of its family |",
        ctx.reps.len()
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
            fmt_opt(r.projected, 3),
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

/// Does the affinity predict transfer within targets? Per method and
/// formula, on the means over seeds, with the ceiling the two matrices'
/// reliabilities put on any correlation.
pub(super) fn prediction_section(
    ctx: &Ctx<'_>,
    rates: &Matrix,
    transfer_r: Option<f64>,
    scores: &[Scored],
    md: &mut String,
) {
    let _ = writeln!(md, "## Does affinity predict transfer, within targets?\n");
    let _ = writeln!(
        md,
        "Within targets: the mean over targets of Spearman's rho between a target's sources' affinity and their transfer success (the diagonal left out), with a two-sided p-value from {PERMUTATIONS} seeded permutations of the sources within each target; double-centred: Spearman's rho between both matrices with every row and column main effect removed. Both on the means over seeds. Ceiling: the largest correlation the two matrices' measured reliabilities allow, sqrt(R_affinity x R_transfer), with each R the Spearman-Brown projection for this run's seeds.\n"
    );
    let _ = writeln!(
        md,
        "| method | targets | within-target rho | p | double-centred rho | ceiling |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- |");
    for sc in scores {
        let seed = ata_common::seed::derive_seed(0, &["report", "within", &sc.key]);
        let within =
            ata_common::stats::within_target_spearman(&sc.values, rates, PERMUTATIONS, seed);
        let dc = match (
            ata_common::stats::double_centre(&sc.values)
                .and_then(|d| ata_common::stats::off_diagonal(&d)),
            ata_common::stats::double_centre(rates)
                .and_then(|d| ata_common::stats::off_diagonal(&d)),
        ) {
            (Some(a), Some(b)) => spearman(&a, &b),
            _ => None,
        };
        let aff_reps: Vec<Matrix> = ctx
            .reps
            .iter()
            .map(|r| ctx.affinity_of(r, &sc.method, sc.score))
            .collect();
        let ceiling = match (analysis::retest(&aff_reps).projected, transfer_r) {
            (Some(a), Some(t)) if a > 0.0 && t > 0.0 => Some((a * t).sqrt()),
            _ => None,
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} |",
            sc.key,
            within.map_or("-".into(), |w| w.2.to_string()),
            fmt_opt(within.map(|w| w.0), 3),
            fmt_opt(within.map(|w| w.1), 3),
            fmt_opt(dc, 3),
            fmt_opt(ceiling, 3)
        );
    }
    let _ = writeln!(md);
}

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
