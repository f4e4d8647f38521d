//! What the transfer matrix says beyond its cells: the competence gate,
//! the learner's gates, its test-retest between seeds, and whether transfer
//! follows the target's spot or its shape family.

use std::fmt::Write;

use super::analysis::{self, DIFFERENCE, Layout, Matrix, RATE, over_seeds};
use super::context::Ctx;
use super::fmt_opt;

/// The competence gate, the learner's gates, test-retest and what
/// transfer follows: everything the transfer matrix says beyond its cells.
pub(super) fn transfer_sections(
    ctx: &Ctx<'_>,
    (per_rep, r): (&[Matrix], &analysis::Retest),
    floor: f64,
    md: &mut String,
) {
    let tasks = ctx.tasks();
    let competence = ctx.competence();
    let _ = writeln!(md, "### Sources before fine-tuning (the competence gate)\n");
    let _ = writeln!(
        md,
        "Each source's success on its own task after pre-training, before any fine-tuning ({} rollouts per seed). A source below {floor:.2} cannot show what transfers.\n",
        ctx.paper.scale.eval_trials
    );
    let _ = writeln!(
        md,
        "| source | per seed | mean | spread (best - worst seed) |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- |");
    let mut below = Vec::new();
    let mut spreads = Vec::new();
    for (t, task) in tasks.iter().enumerate() {
        let per: Vec<f64> = competence.iter().filter_map(|c| c[t]).collect();
        let cells: Vec<String> = competence.iter().map(|c| fmt_opt(c[t], 2)).collect();
        let spread = (per.len() > 1).then(|| {
            per.iter().copied().fold(f64::MIN, f64::max)
                - per.iter().copied().fold(f64::MAX, f64::min)
        });
        if let Some(sp) = spread {
            spreads.push(sp);
        }
        for (rep, c) in ctx.reps.iter().zip(&competence) {
            if c[t].is_some_and(|v| v < floor) {
                below.push(format!("{task} (seed {})", rep.seed));
            }
        }
        let mean = (!per.is_empty()).then(|| per.iter().sum::<f64>() / per.len() as f64);
        let _ = writeln!(
            md,
            "| {task} | {} | {} | {} |",
            cells.join(", "),
            fmt_opt(mean, 3),
            fmt_opt(spread, 2)
        );
    }
    if below.is_empty() {
        let _ = writeln!(
            md,
            "\nEvery measured source reaches the floor of {floor:.2}.\n"
        );
    } else {
        let _ = writeln!(
            md,
            "\n**Below the competence floor of {floor:.2}: {}.** Their rows say little about transfer.\n",
            below.join(", ")
        );
    }

    // The learner's gates.
    let diag_gap: Vec<f64> = per_rep
        .iter()
        .zip(&competence)
        .filter_map(|(m, c)| {
            let gaps: Option<Vec<f64>> = (0..tasks.len()).map(|t| Some(m[t][t]? - c[t]?)).collect();
            let gaps = gaps?;
            Some(gaps.iter().sum::<f64>() / gaps.len().max(1) as f64)
        })
        .collect();
    let diagonal: Vec<f64> = per_rep
        .iter()
        .filter_map(|m| {
            let d: Option<Vec<f64>> = (0..tasks.len()).map(|t| m[t][t]).collect();
            d.map(|d| d.iter().sum::<f64>() / d.len().max(1) as f64)
        })
        .collect();
    let layouts: Vec<Layout> = per_rep.iter().map(|m| Layout::of(m, tasks)).collect();
    let same_spot: Vec<f64> = layouts.iter().filter_map(|l| l.same_spot).collect();
    let _ = writeln!(md, "### The learner's gates\n");
    let _ = writeln!(md, "| gate | measured (mean over seeds [t 95% interval]) |");
    let _ = writeln!(md, "| --- | --- |");
    let _ = writeln!(
        md,
        "| seeds of one source agree: largest spread of own-task success over seeds (gate: at most 0.15) | {} |",
        fmt_opt(spreads.iter().copied().reduce(f64::max), 2)
    );
    let _ = writeln!(
        md,
        "| fine-tuning on more demos of the same task: diagonal minus own-task success before (gate: not below 0) | {} |",
        over_seeds(&diag_gap, DIFFERENCE)
    );
    let _ = writeln!(
        md,
        "| mean transfer diagonal | {} |",
        over_seeds(&diagonal, RATE)
    );
    let _ = writeln!(
        md,
        "| a fine-tune to a same-spot task learns it: mean same-spot off-diagonal success | {} |\n",
        over_seeds(&same_spot, RATE)
    );

    let _ = writeln!(md, "### Reliability of the transfer matrix\n");
    let _ = writeln!(
        md,
        "Test-retest between seeds: Spearman's rho between two seeds' double-centred off-diagonal matrices (row and column main effects removed, so only which source suits which target counts), the mean over {} seed pair(s); projected to the mean of {} seeds by Spearman-Brown (where the rho is positive); and how often two seeds agree on a target's best source.\n",
        r.pairs, r.replicates
    );
    let _ = writeln!(
        md,
        "| test-retest rho | projected ({} seeds) | top-1 agreement |",
        r.replicates
    );
    let _ = writeln!(md, "| --- | --- | --- |");
    let _ = writeln!(
        md,
        "| {} | {} | {} |\n",
        fmt_opt(r.rho, 3),
        fmt_opt(r.projected, 3),
        fmt_opt(r.top1, 2)
    );

    let _ = writeln!(
        md,
        "### What transfer follows: the target's spot or its shape family\n"
    );
    if !analysis::layout_is_crossed(tasks) {
        let _ = writeln!(
            md,
            "This task set does not cross spot and family, so the two cannot be told apart.\n"
        );
    }
    let spot: Vec<f64> = layouts.iter().filter_map(Layout::spot_effect).collect();
    let family: Vec<f64> = layouts.iter().filter_map(Layout::family_effect).collect();
    let mean_of = |f: &dyn Fn(&Layout) -> Option<f64>| {
        let v: Vec<f64> = layouts.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let _ = writeln!(
        md,
        "Off-diagonal transfer by whether source and target share the spot or the family (mean over seeds), and each factor's effect (same minus other) with its t interval over seeds.\n"
    );
    let _ = writeln!(md, "| factor | same | other | effect |");
    let _ = writeln!(md, "| --- | --- | --- | --- |");
    let _ = writeln!(
        md,
        "| spot | {} | {} | {} |",
        fmt_opt(mean_of(&|l| l.same_spot), 3),
        fmt_opt(mean_of(&|l| l.other_spot), 3),
        over_seeds(&spot, DIFFERENCE)
    );
    let _ = writeln!(
        md,
        "| family | {} | {} | {} |\n",
        fmt_opt(mean_of(&|l| l.same_family), 3),
        fmt_opt(mean_of(&|l| l.other_family), 3),
        over_seeds(&family, DIFFERENCE)
    );
}
