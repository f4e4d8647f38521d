//! The paper's tables and figures from a run's results: a Markdown report
//! and SVG figures. Built from the experiment text and the job results
//! alone, so the live run (from the scheduler's state) and `ata replay`
//! (from the MCAP log) give the same bytes. Every cell is found by the
//! planner's own id functions ([`crate::plan::Replicate`]).
//!
//! This file reads a run and lays the report out, section by section: the
//! computation over results is in `context` and `analysis`, each section's
//! rendering in its own file (`tables`, `transfer`, `affinity`, `curves`),
//! the figures in `svg`, the page in `html`.

mod affinity;
pub mod analysis;
mod context;
mod curves;
mod gates;
pub mod html;
mod paper;
pub mod png;
mod primary;
pub mod svg;
mod tables;
#[cfg(test)]
mod tests;
mod transfer;

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::ids::{JobId, join_tasks};
use ata_common::protocol::JobOutput;

use crate::experiment::{Experiment, Score};
use crate::plan::Replicate;
use affinity::{
    affinity_reliability, describe_method, prediction_section, rank_sections, score_title,
};
use analysis::Matrix;
use context::Ctx;
pub use context::Estimate;
use curves::curve_section;
use transfer::transfer_sections;

/// What a report is made of.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub experiment: Experiment,
    /// Jobs planned (including those planned after the affinity).
    pub planned: usize,
    pub outputs: BTreeMap<JobId, JobOutput>,
    /// Results taken from an earlier run (`ata run --reuse`).
    pub reused: Option<ata_common::runlog::Reused>,
    /// Jobs the log holds a second result of (re-made in a later segment
    /// because their artifacts were missing); each counts once.
    pub remade: usize,
}

impl RunRecord {
    /// Reads MCAP segments (a run's `log-*.mcap`, in any order): the
    /// manifest's experiment, every planned job and every result.
    pub fn from_logs(paths: &[PathBuf]) -> anyhow::Result<Self> {
        let logged = crate::runlog::read_segments(paths)?;
        for (path, reason) in &logged.cuts {
            tracing::warn!(path = %path.display(), %reason, "run log cut short: read every whole message before the cut");
        }
        let experiment = Experiment::parse(&logged.manifest.experiment_toml)
            .context("the experiment in the run log no longer parses")?;
        Ok(Self {
            experiment,
            planned: logged.planned.len(),
            reused: logged.manifest.reused.clone(),
            remade: logged.remade.len(),
            outputs: logged
                .results
                .into_iter()
                .map(|(job, r)| (job, r.output))
                .collect(),
        })
    }
}

/// A written report: Markdown and figures (file name, SVG text).
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub markdown: String,
    pub figures: Vec<(String, String)>,
}

impl Report {
    /// The self-contained HTML page of the report.
    pub fn html(&self) -> String {
        let title = self
            .markdown
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("# "))
            .unwrap_or("ata report");
        html::page(title, &self.markdown, &self.figures)
    }

    /// Writes `report.md`, `report.html` and the figures into `dir`.
    pub fn write(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("while creating {}", dir.display()))?;
        let md = dir.join("report.md");
        std::fs::write(&md, &self.markdown)
            .with_context(|| format!("while writing {}", md.display()))?;
        let page = dir.join("report.html");
        std::fs::write(&page, self.html())
            .with_context(|| format!("while writing {}", page.display()))?;
        for (name, svg) in &self.figures {
            let p = dir.join(name);
            std::fs::write(&p, svg).with_context(|| format!("while writing {}", p.display()))?;
        }
        Ok(md)
    }

    /// Writes a PNG copy of every figure into `dir` (`NAME.png` beside
    /// `NAME.svg`); how many.
    pub fn write_png(&self, dir: &Path) -> anyhow::Result<usize> {
        let raster = png::Rasteriser::with_system_fonts()?;
        for (name, svg) in &self.figures {
            let p = dir.join(Path::new(name).with_extension("png"));
            let bytes = raster
                .png(svg)
                .with_context(|| format!("while rasterising {name}"))?;
            std::fs::write(&p, bytes).with_context(|| format!("while writing {}", p.display()))?;
        }
        Ok(self.figures.len())
    }
}

const PERMUTATIONS: u32 = 10_000;

/// The report of a run; `None` for synthetic experiments.
pub fn build(run: &RunRecord) -> Option<Report> {
    let paper = run.experiment.paper()?;
    let ctx = Ctx {
        paper,
        reps: Replicate::all(&run.experiment),
        outputs: &run.outputs,
    };
    let s = &paper.scale;
    let mut md = String::new();
    let mut figures = Vec::new();
    let _ = writeln!(md, "# ata report: {}\n", run.experiment.config.name);
    // Runs at an epoch budget keep the header they always had.
    let training = match s.pretrain_steps {
        Some(steps) => format!(
            "{steps} pre-training steps and {} fine-tuning epochs",
            s.finetune_epochs
        ),
        None => format!(
            "{} pre-training and {} fine-tuning epochs",
            s.pretrain_epochs, s.finetune_epochs
        ),
    };
    let policy = recipe(s);
    // Only a LIBERO run says its suite: the look-alike's reports, every one
    // logged before LIBERO, rebuild as they were written.
    if s.suite == ata_common::ids::SuiteName::LiberoObject {
        let _ = writeln!(
            md,
            "Suite: LIBERO-Object itself (LIBERO's task files, objects and initial states, robosuite's Panda under OSC_POSE): demonstrations from placements drawn from each object's region, evaluation rollout k of a target from LIBERO's initial state k.\n"
        );
    }
    let _ = writeln!(
        md,
        "Tasks: {}. Seeds: {:?}. Scale: {} source demos, {} target demos, {training} ({} selection rollouts per epoch), {} evaluation rollouts, model `{}`.{policy}\n",
        join_tasks(&s.tasks, ", "),
        run.experiment.seeds,
        s.source_demos,
        s.target_demos,
        s.epoch_eval_trials,
        s.eval_trials,
        spelled(&s.model)
    );
    let finished = run.outputs.len();
    let reused = run
        .reused
        .as_ref()
        .map(|r| {
            format!(
                " {} of them were taken from the earlier run {} (`ata run --reuse`): the same jobs, not run again.",
                r.jobs, r.run
            )
        })
        .unwrap_or_default();
    let remade = match run.remade {
        0 => String::new(),
        n => format!(
            " {n} of them were made again in a later segment, their artifacts missing from the store or damaged there: each counts once, by its first result."
        ),
    };
    let _ = writeln!(
        md,
        "Jobs with a result: {finished} of {} planned.{reused}{remade}\n",
        run.planned
    );
    let _ = writeln!(
        md,
        "Success rates pool every target's evaluation rollouts: with one seed the interval is Wilson's 95% interval of the pooled counts, with several it is Student's t interval of the per-seed rates. Paper numbers are LIBERO-Object with 10 tasks and 50 rollouts per target; a row without one has no counterpart in the paper.\n"
    );

    primary::primary_section(&ctx, &mut md);
    tables::paper_tables(&ctx, &mut md, &mut figures);
    gates::multitask_gate_section(&ctx, &mut md);

    // Labels of the rendered matrices.
    let tasks: Vec<String> = ctx.tasks().iter().map(|t| t.to_string()).collect();
    let transfer = paper.transfer_matrix.as_ref().map(|_| ctx.transfer_rates());
    // Each replicate's transfer matrix and their test-retest, once: the
    // transfer sections and the prediction's ceiling both read them.
    let transfer_reps: Vec<Matrix> = ctx.reps.iter().map(|r| ctx.transfer_of(r)).collect();
    let transfer_retest = analysis::retest(&transfer_reps);
    if let Some(rates) = &transfer {
        let _ = writeln!(md, "## Transfer matrix (figure 4b)\n");
        let _ = writeln!(
            md,
            "Success on the target after pre-training on the source ({} demos) and fine-tuning on {} target demos; mean over seeds.\n",
            s.source_demos, s.target_demos
        );
        matrix_table(&mut md, "source \\ target", &tasks, rates, 2);
        let _ = writeln!(md, "![transfer](transfer.svg)\n");
        figures.push((
            "transfer.svg".to_owned(),
            svg::heatmap(&svg::Heatmap {
                title: "Transfer: success on target after pre-training on source",
                row_title: "pre-trained on (source)",
                col_title: "fine-tuned and evaluated on (target)",
                rows: &tasks,
                cols: &tasks,
                values: rates,
                scale: svg::ColorScale::Unit,
                digits: 2,
            }),
        ));
        if let Some(t) = &paper.transfer_matrix {
            transfer_sections(
                &ctx,
                (&transfer_reps, &transfer_retest),
                t.competence_floor,
                &mut md,
            );
        }
    }
    // Both formulas' matrices, once: the heatmaps, figure 5 and the
    // correlations all read them.
    let scores: Vec<Scored> = match &paper.affinity {
        Some(a) => a
            .methods
            .iter()
            .flat_map(|m| {
                // The cosine has one score; the look-aheads both formulas.
                let cosine = matches!(
                    m.kind,
                    ata_common::protocol::jobs::AffinityKind::Cosine { .. }
                );
                let formulas: &[Score] = if cosine {
                    &[Score::SignSafe]
                } else {
                    &[Score::SignSafe, Score::Paper]
                };
                let ctx = &ctx;
                formulas.iter().map(move |&score| Scored {
                    key: format!("{}_{}", m.name, score.name()),
                    title: if cosine {
                        format!("{}, cosine of the gradients", m.name)
                    } else {
                        format!("{}, {}", m.name, score_title(score))
                    },
                    method: m.name.clone(),
                    score,
                    values: ctx.affinity_scores(&m.name, score),
                })
            })
            .collect(),
        None => Vec::new(),
    };
    if let Some(a) = &paper.affinity {
        let _ = writeln!(md, "## Affinity matrix (figure 4a)\n");
        let _ = writeln!(
            md,
            "From {}, averaged over its checkpoints at {:?} of its pre-training. Rows: the source; columns: the target whose loss is measured. Methods:\n",
            if a.few_shot_target {
                "a theta per target pre-trained on every task with the target at its few demos (Algorithm 1)"
            } else {
                "one theta pre-trained on every task"
            },
            a.checkpoints
        );
        for m in &a.methods {
            let _ = writeln!(md, "- `{}`: {}", m.name, describe_method(m));
        }
        let _ = writeln!(md);
        for sc in &scores {
            let _ = writeln!(md, "### {}\n", sc.title);
            matrix_table(&mut md, "source \\ target", &tasks, &sc.values, 5);
            let name = format!("affinity_{}.svg", sc.key);
            let _ = writeln!(md, "![affinity {}]({name})\n", sc.key);
            figures.push((
                name,
                svg::heatmap(&svg::Heatmap {
                    title: &format!("Affinity ({})", sc.title),
                    row_title: "source",
                    col_title: "target",
                    rows: &tasks,
                    cols: &tasks,
                    values: &sc.values,
                    scale: svg::ColorScale::Diverging,
                    digits: 4,
                }),
            ));
        }
    }
    if paper.affinity.is_some() {
        affinity_reliability(&ctx, &scores, &mut md);
    }
    if let (Some(rates), Some(_)) = (&transfer, &paper.affinity) {
        prediction_section(&ctx, rates, transfer_retest.projected, &scores, &mut md);
        rank_sections(&ctx, rates, &scores, &mut md, &mut figures);
    }
    curve_section(run, &mut md, &mut figures);
    Some(Report {
        markdown: md,
        figures,
    })
}

/// The header's words for every learner and expert option the run sets
/// (nothing for the defaults, so older reports keep their bytes).
fn recipe(s: &crate::experiment::Scale) -> String {
    use ata_common::protocol::jobs::{GraspRule, Switches};
    let mut policy = Vec::new();
    if s.pad_start {
        policy.push("training windows padded before each demo's start".to_owned());
    }
    if s.chunk > 1 {
        policy.push(format!("chunks of {} actions", s.chunk));
    }
    if s.relative_objects {
        policy.push("object positions relative to the gripper".to_owned());
    }
    if s.gripper_head {
        policy.push("the gripper as its own binary head".to_owned());
    }
    if let Some(decay) = s.ema {
        policy.push(format!(
            "a moving average of the weights kept (decay {decay})"
        ));
    }
    if let Some(min_std) = s.min_std {
        policy.push(format!(
            "a floor of {min_std} under every mode's standard deviation"
        ));
    }
    if s.grasp != GraspRule::Wait {
        policy.push(format!("the {} expert", spelled(&s.grasp)));
    }
    if s.switches != Switches::AtRest {
        policy.push("an expert that changes phase while still moving".to_owned());
    }
    if s.perturb > 0.0 {
        policy.push(format!(
            "the expert's executed motion perturbed with its labels correcting it (DART, SD {})",
            s.perturb
        ));
    }
    if policy.is_empty() {
        String::new()
    } else {
        format!(" Policy: {}.", policy.join(", "))
    }
}

/// One affinity matrix of the report: a method under one formula.
struct Scored {
    /// `method_formula`: names its figures.
    key: String,
    title: String,
    /// The method's name, for per-replicate matrices.
    method: String,
    score: Score,
    /// Mean over replicates.
    values: Vec<Vec<Option<f64>>>,
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map(|v| format!("{v:.digits$}"))
        .unwrap_or_else(|| "-".into())
}

/// A value as the experiment file spells it (its serde name), not Rust's
/// debug formatting.
fn spelled<T: serde::Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => String::new(),
    }
}

fn matrix_table(
    md: &mut String,
    corner: &str,
    tasks: &[String],
    values: &[Vec<Option<f64>>],
    digits: usize,
) {
    let _ = writeln!(md, "| {corner} | {} |", tasks.join(" | "));
    let _ = writeln!(md, "| --- |{}", " --- |".repeat(tasks.len()));
    for (name, row) in tasks.iter().zip(values) {
        let cells: Vec<String> = row
            .iter()
            .map(|v| {
                v.map(|v| format!("{v:.digits$}"))
                    .unwrap_or_else(|| "-".into())
            })
            .collect();
        let _ = writeln!(md, "| {name} | {} |", cells.join(" | "));
    }
    let _ = writeln!(md);
}
