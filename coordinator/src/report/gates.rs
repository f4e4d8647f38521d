//! The multi-task pre-trainings' competence gate: each pre-training on two
//! or more tasks (Multi, Top-k and Random-k sets, Algorithm 1's thetas)
//! evaluated on each of its own tasks before fine-tuning, beside the same
//! floor as the sources'. A policy that does one of its tasks and ignores
//! the others' instructions cannot carry what the arms built on it claim.

use std::collections::BTreeMap;
use std::fmt::Write;

use ata_common::ids::TaskId;

use super::context::{Ctx, counts};
use super::fmt_opt;

/// The gate's table, where the run planned it (`[scale] multitask_gate`).
pub(super) fn multitask_gate_section(ctx: &Ctx<'_>, md: &mut String) {
    if !ctx.paper.scale.multitask_gate {
        return;
    }
    let floor = ctx.paper.transfer_matrix.as_ref().map_or_else(
        || crate::experiment::TransferMatrix::default().competence_floor,
        |t| t.competence_floor,
    );
    // (label, task) -> success per replicate, found by the planner's ids:
    // every set a replicate's outputs hold a gate evaluation of.
    let mut rows: BTreeMap<(String, usize), Vec<Option<f64>>> = BTreeMap::new();
    let tasks = ctx.tasks();
    for (r, rep) in ctx.reps.iter().enumerate() {
        for label in labels(ctx, rep) {
            for (t, &task) in tasks.iter().enumerate() {
                if let Some((k, n)) = counts(ctx.outputs, &rep.gate_eval(&label, task)) {
                    rows.entry((label.clone(), t))
                        .or_insert_with(|| vec![None; ctx.reps.len()])[r] =
                        Some(f64::from(k) / f64::from(n.max(1)));
                }
            }
        }
    }
    let _ = writeln!(
        md,
        "### Multi-task pre-trainings before fine-tuning (their competence gate)\n"
    );
    let _ = writeln!(
        md,
        "Each pre-training on two or more tasks evaluated on each of its own tasks after pre-training, before any fine-tuning ({} rollouts per seed): `fewshot-T` is Algorithm 1's theta for target T. A row below {floor:.2} is a policy that does not do what that task's instruction says, and the arms or affinity built on it rest on that.\n",
        ctx.paper.scale.eval_trials
    );
    if rows.is_empty() {
        let _ = writeln!(md, "No gate evaluation has a result yet.\n");
        return;
    }
    let _ = writeln!(md, "| pre-training | task | per seed | mean |");
    let _ = writeln!(md, "| --- | --- | --- | --- |");
    let mut below = Vec::new();
    for ((label, t), per) in &rows {
        let done: Vec<f64> = per.iter().flatten().copied().collect();
        let mean = (!done.is_empty()).then(|| done.iter().sum::<f64>() / done.len() as f64);
        for (rep, v) in ctx.reps.iter().zip(per) {
            if v.is_some_and(|v| v < floor) {
                below.push(format!("{label} on {} (seed {})", tasks[*t], rep.seed));
            }
        }
        let cells: Vec<String> = per.iter().map(|v| fmt_opt(*v, 2)).collect();
        let _ = writeln!(
            md,
            "| {label} | {} | {} | {} |",
            tasks[*t],
            cells.join(", "),
            fmt_opt(mean, 3)
        );
    }
    let gated = rows.values().flatten().flatten().count();
    if below.is_empty() {
        let _ = writeln!(
            md,
            "\nEvery one of the {gated} measured (pre-training, task, seed) reaches the floor of {floor:.2}.\n"
        );
    } else {
        let _ = writeln!(
            md,
            "\n**Below the competence floor of {floor:.2}: {} of {gated}:** {}.\n",
            below.len(),
            below.join(", ")
        );
    }
}

/// The labels of a replicate's multi-task pre-trainings that may hold a
/// gate: Algorithm 1's thetas (or the shared theta), Multi's sets, the
/// Random-k sets and, once the affinity ranks, the Top-k sets.
fn labels(ctx: &Ctx<'_>, rep: &crate::plan::Replicate) -> Vec<String> {
    use crate::plan::{others, set_label};
    let paper = ctx.paper;
    let tasks = ctx.tasks();
    let mut sets: Vec<Vec<TaskId>> = Vec::new();
    let mut out = Vec::new();
    if let Some(a) = &paper.affinity {
        if a.few_shot_target {
            out.extend(tasks.iter().map(|t| format!("fewshot-{t}")));
        } else {
            sets.push(tasks.to_vec());
        }
    }
    if let Some(ata) = &paper.ata {
        for &t in tasks {
            sets.push(others(paper, t));
            sets.push(rep.random_sources(paper, ata.random, t));
        }
        if let Some(ranked) = rep.ranked_sources(paper, &ata.method, ata.score, ctx.outputs) {
            for sources in ranked {
                for k in std::iter::once(ata.k).chain(ata.top.iter().copied()) {
                    sets.push(sources[..(k as usize).min(sources.len())].to_vec());
                }
            }
        }
    }
    if paper.complement.is_some() {
        sets.extend(tasks.iter().map(|&t| others(paper, t)));
    }
    out.extend(
        sets.iter()
            .filter(|s| s.len() >= 2)
            .map(|s| set_label(paper, s)),
    );
    out.sort();
    out.dedup();
    out
}
