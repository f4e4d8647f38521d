//! The paper's tables 1 to 4: each arm's success pooled over targets with
//! its interval, per target, and as bars with whiskers; then ATA's paired
//! differences with each baseline and the sources it chose.

use std::fmt::Write;

use ata_common::ids::{JobId, TaskId, join_tasks};

use super::analysis::{DIFFERENCE, over_seeds};
use super::context::{Arm, Ctx, Estimate};
use super::{fmt_opt, paper, svg};
use crate::plan::{Replicate, others};
use ata_common::stats::{sign_flip_p, t_test_p};

/// One table: pooled, per target, and its figure.
fn table(
    ctx: &Ctx<'_>,
    md: &mut String,
    figures: &mut Vec<(String, String)>,
    title: &str,
    figure: &str,
    arms: &[Arm],
) {
    let _ = writeln!(md, "## {title}\n");
    let _ = writeln!(
        md,
        "| arm | success | 95% interval | successes | paper | targets |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- |");
    for arm in arms {
        let (estimate, targets) = ctx.pooled(arm);
        let paper = arm
            .paper
            .map(|p| format!("{p:.3}"))
            .unwrap_or_else(|| "-".into());
        let cells = estimate
            .map(|e| e.cells())
            .unwrap_or_else(|| "- | - | -".into());
        let _ = writeln!(
            md,
            "| {} | {cells} | {paper} | {targets}/{} |",
            arm.name,
            ctx.tasks().len()
        );
    }
    let _ = writeln!(md, "\nPer target (success rate, mean over seeds):\n");
    let _ = writeln!(md, "| arm | {} |", join_tasks(ctx.tasks(), " | "));
    let _ = writeln!(md, "| --- |{}", " --- |".repeat(ctx.tasks().len()));
    for arm in arms {
        let cells: Vec<String> = (0..ctx.tasks().len())
            .map(|t| {
                ctx.cell(arm, t)
                    .map(|e| format!("{:.2}", e.mean))
                    .unwrap_or_else(|| "-".into())
            })
            .collect();
        let _ = writeln!(md, "| {} | {} |", arm.name, cells.join(" | "));
    }
    let _ = writeln!(md);
    // The pooled rates as bars, their intervals as whiskers.
    let estimates: Vec<Option<Estimate>> = arms.iter().map(|a| ctx.pooled(a).0).collect();
    let name = format!("{figure}.svg");
    let _ = writeln!(md, "![{title}]({name})\n");
    figures.push((
        name,
        svg::bars(
            title,
            "arm (whiskers: the 95% interval of the table)",
            &arms.iter().map(|a| a.name.clone()).collect::<Vec<_>>(),
            &estimates
                .iter()
                .map(|e| e.map(|e| e.mean))
                .collect::<Vec<_>>(),
            &estimates
                .iter()
                .map(|e| e.map(|e| (e.lo, e.hi)))
                .collect::<Vec<_>>(),
            &[],
        ),
    ));
}

/// Every table the experiment's sections ask for.
pub(super) fn paper_tables(ctx: &Ctx<'_>, md: &mut String, figures: &mut Vec<(String, String)>) {
    let paper = ctx.paper;
    let s = &paper.scale;

    if let Some(c) = &paper.complement {
        let arms = [
            ctx.arm(
                format!("LFS-{}", c.target_demos),
                paper::lfs(c.target_demos).filter(|_| c.target_demos == 50),
                |rep, t| Some(rep.lfs_eval(c.target_demos, t)),
            ),
            ctx.arm(
                "Multitask complement + fine-tune",
                (c.target_demos == 50).then_some(paper::COMPLEMENT_50),
                |rep, t| Some(rep.complement_eval(paper, t)),
            ),
        ];
        table(
            ctx,
            md,
            figures,
            &format!("Table 1: training with {} target demos", c.target_demos),
            "table_1",
            &arms,
        );
    }
    if let Some(l) = &paper.lfs {
        let arms: Vec<Arm> = l
            .demos
            .iter()
            .map(|&n| {
                ctx.arm(format!("LFS-{n}"), paper::lfs(n), move |rep, t| {
                    Some(rep.lfs_eval(n, t))
                })
            })
            .collect();
        table(
            ctx,
            md,
            figures,
            "Table 2: learning from scratch with N demos",
            "table_2",
            &arms,
        );
    }
    if let (Some(ata), Some(arms)) = (&paper.ata, few_shot_arms(ctx)) {
        let few = s.target_demos;
        table(
            ctx,
            md,
            figures,
            &format!("Table 3: few-shot adaptation ({few} target demos)"),
            "table_3",
            &arms,
        );
        // Seeds are the replicates: each difference is taken within a seed.
        let _ = writeln!(
            md,
            "Paired differences, ATA minus each baseline: per seed the difference of the two arms' success pooled over targets, then the mean over seeds with its Student t 95% interval (none with one seed), the exact two-sided sign-flip p over the seeds and the one-sample t p.\n"
        );
        let _ = writeln!(
            md,
            "| difference | per seed | mean [95% interval] | sign-flip p | t p |"
        );
        let _ = writeln!(md, "| --- | --- | --- | --- | --- |");
        let ata_arm = &arms[ATA];
        for other in arms.iter().filter(|a| a.name != ata_arm.name) {
            let diffs: Vec<f64> = ctx
                .per_seed(ata_arm)
                .iter()
                .zip(ctx.per_seed(other))
                .filter_map(|(a, b)| Some((*a)? - b?))
                .collect();
            let cells: Vec<String> = diffs.iter().map(|d| format!("{d:+.3}")).collect();
            let _ = writeln!(
                md,
                "| ATA - {} | {} | {} | {} | {} |",
                other.name,
                if cells.is_empty() {
                    "-".into()
                } else {
                    cells.join(", ")
                },
                over_seeds(&diffs, DIFFERENCE),
                fmt_opt(sign_flip_p(&diffs), 3),
                fmt_opt(t_test_p(&diffs), 3)
            );
        }
        // The layout rule as a baseline: the transfer matrix's cell of
        // ATA's pick against the mean cell of the target's same-spot
        // sources (what a random same-spot pick gets on average).
        let layout: Vec<f64> = super::primary::ata_minus_same_spot(ctx)
            .into_iter()
            .flatten()
            .collect();
        if !layout.is_empty() {
            let cells: Vec<String> = layout.iter().map(|d| format!("{d:+.3}")).collect();
            let _ = writeln!(
                md,
                "| ATA's pick - a random same-spot source (transfer cells, mean over targets) | {} | {} | {} | {} |",
                cells.join(", "),
                over_seeds(&layout, DIFFERENCE),
                fmt_opt(sign_flip_p(&layout), 3),
                fmt_opt(t_test_p(&layout), 3)
            );
        }
        let _ = writeln!(md);
        let mut arms: Vec<Arm> = ata
            .top
            .iter()
            .map(|&k| ctx.arm(format!("Top {k}"), paper::top(k), top_k(ctx, k)))
            .collect();
        arms.push(ctx.arm(
            format!("Random {}", ata.random),
            paper::random(ata.random),
            random(ctx),
        ));
        table(
            ctx,
            md,
            figures,
            "Table 4: how many similar tasks to pre-train on",
            "table_4",
            &arms,
        );
        let _ = writeln!(
            md,
            "Sources chosen by affinity ({}), most similar first:\n",
            ata.score.name()
        );
        for rep in &ctx.reps {
            if let Some(ranked) = rep.ranked_sources(paper, &ata.method, ata.score, ctx.outputs) {
                for (t, sources) in ctx.tasks().iter().zip(ranked) {
                    let _ = writeln!(
                        md,
                        "- seed {}, {t}: {}",
                        rep.seed,
                        join_tasks(&sources, ", ")
                    );
                }
            } else {
                let _ = writeln!(md, "- seed {}: affinity incomplete", rep.seed);
            }
        }
        let _ = writeln!(md);
    }
}

/// Table 3's arms, in this order: LFS at the few-shot budget ([`LFS`]),
/// Multi ([`MULTI`]), Random-k ([`RANDOM`]), ATA ([`ATA`]), then Multi at
/// equal epochs where the file asks for it. `None` without `[ata]`.
pub(super) fn few_shot_arms(ctx: &Ctx<'_>) -> Option<Vec<Arm>> {
    let paper = ctx.paper;
    let ata = paper.ata.as_ref()?;
    let few = paper.scale.target_demos;
    let multi = if paper.scale.pretrain_steps.is_some() {
        "Multi (equal steps)"
    } else {
        "Multi"
    };
    let mut arms = vec![
        ctx.arm(
            format!("LFS ({few} demos)"),
            (few == 10).then_some(paper::FEW_SHOT_LFS),
            |rep, t| Some(rep.lfs_eval(few, t)),
        ),
        ctx.arm(multi, Some(paper::MULTI), |rep, t| {
            Some(rep.few_shot_eval(paper, &others(paper, t), t))
        }),
        ctx.arm(
            format!("Random-{}", ata.random),
            paper::random(ata.random),
            random(ctx),
        ),
        ctx.arm(
            format!("ATA (top {}, {}, {})", ata.k, ata.method, ata.score.name()),
            (ata.k == 1).then_some(paper::ATA),
            top_k(ctx, ata.k),
        ),
    ];
    if ata.multi_equal_epochs {
        arms.push(
            ctx.arm("Multi (equal epochs)", Some(paper::MULTI), |rep, t| {
                Some(rep.equal_epochs_eval(paper, &others(paper, t), t))
            }),
        );
    }
    Some(arms)
}

/// Positions in [`few_shot_arms`].
pub(super) const LFS: usize = 0;
pub(super) const MULTI: usize = 1;
pub(super) const RANDOM: usize = 2;
pub(super) const ATA: usize = 3;

/// The Top-k arm's evaluation: pre-trained on the target's `k` most
/// similar sources by `[ata]`'s method and formula.
fn top_k<'a>(ctx: &'a Ctx<'a>, k: u32) -> impl Fn(&Replicate, TaskId) -> Option<JobId> + 'a {
    move |rep: &Replicate, t: TaskId| {
        let paper = ctx.paper;
        let ata = paper.ata.as_ref()?;
        let ranked = rep.ranked_sources(paper, &ata.method, ata.score, ctx.outputs)?;
        let j = paper.scale.tasks.iter().position(|&x| x == t)?;
        let chosen = &ranked[j][..(k as usize).min(ranked[j].len())];
        Some(rep.few_shot_eval(paper, chosen, t))
    }
}

/// The Random-k arm's evaluation: `[ata] random` sources drawn by the seed.
fn random<'a>(ctx: &'a Ctx<'a>) -> impl Fn(&Replicate, TaskId) -> Option<JobId> + 'a {
    move |rep: &Replicate, t: TaskId| {
        let paper = ctx.paper;
        let k = paper.ata.as_ref()?.random;
        Some(rep.few_shot_eval(paper, &rep.random_sources(paper, k, t), t))
    }
}
