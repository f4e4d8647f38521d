//! The report's first section: the one analysis the experiment file named
//! before the run (`[analysis] primary`), one value per seed, tested over
//! seeds; and the warnings that change what every later number means.
//! Everything after it is secondary.

use std::fmt::Write;

use ata_common::stats::{
    MAX_EXACT_SEEDS, mean_t95, off_diagonal, sign_flip_p, t_test_p, within_target_spearman,
};

use super::analysis;
use super::context::{Ctx, counts};
use super::tables::{self, few_shot_arms};
use crate::experiment::Primary;

/// Warnings about the protocol, then the primary analysis (or that none
/// was named).
pub(super) fn primary_section(ctx: &Ctx<'_>, md: &mut String) {
    let paper = ctx.paper;
    if let Some(a) = &paper.affinity
        && !a.few_shot_target
    {
        let s = &paper.scale;
        let _ = writeln!(
            md,
            "**Warning: the affinity saw more of each target than the few-shot budget.** Its theta was pre-trained once on every task at {} demos, each target's included, while the target's fine-tune has {} (`[affinity_matrix] few_shot_target = false`). Sources picked from it are not a few-shot choice; the paper's Algorithm 1 (`few_shot_target = true`, the default) pre-trains one theta per target with the target at its few demos.\n",
            s.source_demos, s.target_demos
        );
    }
    let Some(primary) = paper.primary else {
        let _ = writeln!(
            md,
            "No primary analysis was named in the experiment file before this run (`[analysis] primary`): every number in this report is secondary, exploratory and uncorrected for the many comparisons it makes.\n"
        );
        return;
    };
    let _ = writeln!(md, "## Primary analysis: `{}`\n", primary.name());
    let (what, values) = match primary {
        Primary::AtaMinusSameSpot => (
            "ATA's top-1 source against a source drawn at random among those sharing the target's spot: per seed, the mean over targets of the transfer matrix's cell of the pick minus the mean cell of the same-spot sources (targets with none left out). Positive: the affinity picks better than the layout rule alone.",
            ata_minus_same_spot(ctx),
        ),
        Primary::AffinityMinusLayout => (
            "Per seed, the within-target Spearman of the ranking method's affinity with transfer minus that of the one-bit rule \"the source shares the target's spot\", each the mean over targets. Positive: the affinity orders sources better than the layout.",
            affinity_minus_layout(ctx),
        ),
        Primary::AtaMinusLfs => (
            "Table 3's paired difference ATA minus LFS at the few-shot budget, each seed's success pooled over targets.",
            arm_difference(ctx, tables::LFS),
        ),
        Primary::AtaMinusMulti => (
            "Table 3's paired difference ATA minus Multi, each seed's success pooled over targets.",
            arm_difference(ctx, tables::MULTI),
        ),
        Primary::AtaMinusRandom => (
            "Table 3's paired difference ATA minus Random-k, each seed's success pooled over targets.",
            arm_difference(ctx, tables::RANDOM),
        ),
        Primary::LfsMostMinusFewest => (
            "Table 2's learning from scratch: per seed, own-task success at the largest demo count minus at the smallest, each pooled over tasks. Positive: more demonstrations help the learner on this suite.",
            lfs_most_minus_fewest(ctx),
        ),
        Primary::TransferMinusLfs => (
            "Pre-training on another task against none: per seed, the mean over targets of the mean off-diagonal transfer cell into the target (pre-trained on one other task, fine-tuned on the target's few-shot demos) minus learning from scratch on those demos. Positive: a source helps the few-shot target on average, whichever it is.",
            transfer_minus_lfs(ctx),
        ),
    };
    let _ = writeln!(
        md,
        "{what} Named in the experiment file before the run; the seed is the unit of replication, and the tests ask whether the per-seed values are centred on zero.\n"
    );
    let _ = writeln!(md, "| seed | value |");
    let _ = writeln!(md, "| --- | --- |");
    for (rep, v) in ctx.reps.iter().zip(&values) {
        let cell = v.map_or("- (incomplete)".into(), |v| format!("{v:+.4}"));
        let _ = writeln!(md, "| {} | {cell} |", rep.seed);
    }
    let done: Vec<f64> = values.iter().flatten().copied().collect();
    let fmt = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.4}"));
    let interval = match (done.as_slice(), mean_t95(&done)) {
        ([v], _) => format!("{v:+.4} (one seed: no interval)"),
        (_, Some(m)) => {
            let (lo, hi) = range(primary);
            format!(
                "{:+.4} [{:+.4}, {:+.4}]",
                m.mean,
                m.lo.clamp(lo, hi),
                m.hi.clamp(lo, hi)
            )
        }
        _ => "-".into(),
    };
    let _ = writeln!(md, "\n| over {} seeds | |", done.len());
    let _ = writeln!(md, "| --- | --- |");
    let _ = writeln!(md, "| mean [Student t 95% interval] | {interval} |");
    let _ = writeln!(
        md,
        "| exact sign-flip p (two-sided, all 2^{} sign patterns) | {} |",
        done.len(),
        fmt(sign_flip_p(&done))
    );
    let _ = writeln!(
        md,
        "| one-sample t p (two-sided) | {} |",
        fmt(t_test_p(&done))
    );
    let k = done.len();
    if (1..=MAX_EXACT_SEEDS).contains(&k) {
        let floor = 2.0 / f64::from(1u32 << k);
        let reach = if floor > 0.05 {
            format!(
                " With {k} seeds the sign-flip test cannot reach 0.05 whatever the values: its smallest p is 2 / 2^{k} = {floor:.4}; six seeds are the fewest that can."
            )
        } else {
            String::new()
        };
        let _ = writeln!(
            md,
            "\nThe sign-flip test assumes only that each seed's value is symmetric about zero when there is no effect; the t test assumes them normal.{reach}\n"
        );
    }
    let _ = writeln!(
        md,
        "Everything below is secondary: exploratory, and not corrected for the many comparisons it makes.\n"
    );
}

/// What `primary`'s per-seed value can be, where its t interval is cut:
/// a difference of two success rates, or of two mean Spearman rhos.
fn range(primary: Primary) -> (f64, f64) {
    match primary {
        Primary::AffinityMinusLayout => (-2.0, 2.0),
        Primary::AtaMinusSameSpot
        | Primary::AtaMinusLfs
        | Primary::AtaMinusMulti
        | Primary::AtaMinusRandom
        | Primary::LfsMostMinusFewest
        | Primary::TransferMinusLfs => analysis::DIFFERENCE,
    }
}

/// Per seed: ATA's arm minus the arm at `other` in [`few_shot_arms`].
fn arm_difference(ctx: &Ctx<'_>, other: usize) -> Vec<Option<f64>> {
    let Some(arms) = few_shot_arms(ctx) else {
        return vec![None; ctx.reps.len()];
    };
    ctx.per_seed(&arms[tables::ATA])
        .iter()
        .zip(ctx.per_seed(&arms[other]))
        .map(|(a, b)| Some((*a)? - b?))
        .collect()
}

/// Per seed: LFS at the largest `[lfs_demos]` count minus at the smallest.
fn lfs_most_minus_fewest(ctx: &Ctx<'_>) -> Vec<Option<f64>> {
    let counts = ctx.paper.lfs.as_ref().map(|l| &l.demos);
    let (Some(&most), Some(&fewest)) = (
        counts.and_then(|d| d.iter().max()),
        counts.and_then(|d| d.iter().min()),
    ) else {
        return vec![None; ctx.reps.len()];
    };
    let lfs = |n: u32| {
        ctx.arm(format!("LFS-{n}"), None, move |rep, t| {
            Some(rep.lfs_eval(n, t))
        })
    };
    ctx.per_seed(&lfs(most))
        .iter()
        .zip(ctx.per_seed(&lfs(fewest)))
        .map(|(a, b)| Some((*a)? - b?))
        .collect()
}

/// Per seed: the mean over targets of (the mean off-diagonal transfer cell
/// into the target minus LFS on its few-shot demos); a seed counts once
/// every one of those cells is in.
// Columns of source-by-target matrices: indices read better than iterators.
#[allow(clippy::needless_range_loop)]
fn transfer_minus_lfs(ctx: &Ctx<'_>) -> Vec<Option<f64>> {
    let tasks = ctx.tasks();
    let n = tasks.len();
    let budget = ctx.paper.scale.target_demos;
    ctx.reps
        .iter()
        .map(|rep| {
            let transfer = ctx.transfer_of(rep);
            let mut gains = Vec::new();
            for j in 0..n {
                let cells: Vec<f64> = (0..n)
                    .filter(|&i| i != j)
                    .map(|i| transfer[i][j])
                    .collect::<Option<_>>()?;
                if cells.is_empty() {
                    continue;
                }
                let (k, m) = counts(ctx.outputs, &rep.lfs_eval(budget, tasks[j]))?;
                let lfs = f64::from(k) / f64::from(m.max(1));
                gains.push(cells.iter().sum::<f64>() / cells.len() as f64 - lfs);
            }
            (!gains.is_empty()).then(|| gains.iter().sum::<f64>() / gains.len() as f64)
        })
        .collect()
}

/// Whether source `i` and target `j` share the spot, for every pair.
fn same_spot(ctx: &Ctx<'_>) -> impl Fn(usize, usize) -> bool {
    let layout: Vec<_> = ctx.tasks().iter().map(|t| t.layout()).collect();
    move |i, j| analysis::same_spot(layout[i], layout[j])
}

/// The ranking method and formula of `[ata]`.
fn ranking<'a>(ctx: &Ctx<'a>) -> Option<(&'a str, crate::experiment::Score)> {
    let ata = ctx.paper.ata.as_ref()?;
    Some((ata.method.as_str(), ata.score))
}

/// Per seed: the mean over targets of the transfer cell of ATA's top-1 pick
/// minus the mean cell of the sources sharing the target's spot (targets
/// with no such source left out).
// Columns of source-by-target matrices: indices read better than iterators.
#[allow(clippy::needless_range_loop)]
pub(super) fn ata_minus_same_spot(ctx: &Ctx<'_>) -> Vec<Option<f64>> {
    let tasks = ctx.tasks();
    let n = tasks.len();
    let spot = same_spot(ctx);
    let Some((method, score)) = ranking(ctx) else {
        return vec![None; ctx.reps.len()];
    };
    ctx.reps
        .iter()
        .map(|rep| {
            let ranked = rep.ranked_sources(ctx.paper, method, score, ctx.outputs)?;
            let transfer = ctx.transfer_of(rep);
            let mut gains = Vec::new();
            for j in 0..n {
                let pool: Vec<usize> = (0..n).filter(|&i| i != j && spot(i, j)).collect();
                if pool.is_empty() {
                    continue;
                }
                let first = *ranked[j].first()?;
                let pick = tasks.iter().position(|&t| t == first)?;
                let random =
                    pool.iter().map(|&i| transfer[i][j]).sum::<Option<f64>>()? / pool.len() as f64;
                gains.push(transfer[pick][j]? - random);
            }
            (!gains.is_empty()).then(|| gains.iter().sum::<f64>() / gains.len() as f64)
        })
        .collect()
}

fn affinity_minus_layout(ctx: &Ctx<'_>) -> Vec<Option<f64>> {
    let Some((method, score)) = ranking(ctx) else {
        return vec![None; ctx.reps.len()];
    };
    let rule = analysis::layout_rule(ctx.tasks(), analysis::same_spot);
    ctx.reps
        .iter()
        .map(|rep| {
            let transfer = ctx.transfer_of(rep);
            let affinity = ctx.affinity_of(rep, method, score);
            // A seed counts once both of its matrices are complete.
            off_diagonal(&transfer)?;
            off_diagonal(&affinity)?;
            // No permutations: only the statistic is used here.
            let a = within_target_spearman(&affinity, &transfer, 0, 0)?;
            let r = within_target_spearman(&rule, &transfer, 0, 0)?;
            Some(a.rho - r.rho)
        })
        .collect()
}
