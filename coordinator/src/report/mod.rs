//! The paper's tables and figures from a run's results: a Markdown report
//! and SVG figures. Built from the experiment text and the job results
//! alone, so the live run (from the scheduler's state) and `ata replay`
//! (from the MCAP log) give the same bytes. Every cell is found by the
//! planner's own id functions ([`crate::plan::Replicate`]).

pub mod analysis;
pub mod html;
pub mod svg;
#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::ids::JobId;
use ata_common::protocol::JobOutput;
use ata_common::protocol::jobs::AffinityLoss;
use ata_common::stats::{kendall, permutation_p_value, spearman, wilson95};

use crate::experiment::{Experiment, Paper, Score};
use crate::plan::{Replicate, others};
use analysis::{Layout, Matrix, over_seeds};

/// What a report is made of.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub experiment: Experiment,
    /// Jobs planned (including those planned after the affinity).
    pub planned: usize,
    pub outputs: BTreeMap<JobId, JobOutput>,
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
}

/// A success rate over seeds: pooled counts, and the mean with its 95%
/// interval (Wilson's for one seed, Student's t over per-seed rates for
/// several).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub mean: f64,
    pub lo: f64,
    pub hi: f64,
    pub successes: u32,
    pub trials: u32,
    pub seeds: usize,
}

impl Estimate {
    /// From (successes, trials) per seed; `None` without any.
    pub fn of(per_seed: &[(u32, u32)]) -> Option<Self> {
        let per_seed: Vec<(u32, u32)> = per_seed.iter().copied().filter(|(_, n)| *n > 0).collect();
        if per_seed.is_empty() {
            return None;
        }
        let successes = per_seed.iter().map(|(k, _)| k).sum();
        let trials = per_seed.iter().map(|(_, n)| n).sum();
        let n = per_seed.len();
        if n == 1 {
            let (lo, hi) = wilson95(successes, trials);
            return Some(Self {
                mean: f64::from(successes) / f64::from(trials),
                lo,
                hi,
                successes,
                trials,
                seeds: 1,
            });
        }
        let rates: Vec<f64> = per_seed
            .iter()
            .map(|(k, t)| f64::from(*k) / f64::from(*t))
            .collect();
        let mean = rates.iter().sum::<f64>() / n as f64;
        let var = rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let t = ata_common::stats::t_quantile(0.975, (n - 1) as f64);
        let half = t * (var / n as f64).sqrt();
        Some(Self {
            mean,
            lo: (mean - half).max(0.0),
            hi: (mean + half).min(1.0),
            successes,
            trials,
            seeds: n,
        })
    }

    fn cells(&self) -> String {
        format!(
            "{:.3} | [{:.2}, {:.2}] | {}/{}",
            self.mean, self.lo, self.hi, self.successes, self.trials
        )
    }
}

/// (successes, trials) of an evaluation job, if it finished.
fn counts(outputs: &BTreeMap<JobId, JobOutput>, job: &JobId) -> Option<(u32, u32)> {
    match outputs.get(job) {
        Some(JobOutput::Evaluate {
            successes, trials, ..
        }) => Some((*successes, *trials)),
        _ => None,
    }
}

/// An arm of a table: per replicate and target, the evaluation job that
/// measures it (`None` when it cannot be planned yet, e.g. before the
/// affinity).
struct Arm {
    name: String,
    paper: Option<f64>,
    jobs: Vec<Vec<Option<JobId>>>,
}

struct Ctx<'a> {
    paper: &'a Paper,
    reps: Vec<Replicate>,
    outputs: &'a BTreeMap<JobId, JobOutput>,
}

impl Ctx<'_> {
    fn tasks(&self) -> &[String] {
        &self.paper.scale.tasks
    }

    /// An arm whose job per (replicate, target) is `job`.
    fn arm(
        &self,
        name: impl Into<String>,
        paper: Option<f64>,
        job: impl Fn(&Replicate, &str) -> Option<JobId>,
    ) -> Arm {
        Arm {
            name: name.into(),
            paper,
            jobs: self
                .reps
                .iter()
                .map(|rep| self.tasks().iter().map(|t| job(rep, t)).collect())
                .collect(),
        }
    }

    /// Pooled over targets per replicate; a replicate missing a target is
    /// left out (and the row says how many targets it has).
    fn pooled(&self, arm: &Arm) -> (Option<Estimate>, usize) {
        let mut per_seed = Vec::new();
        let mut complete_targets = usize::MAX;
        for jobs in &arm.jobs {
            let cells: Vec<(u32, u32)> = jobs
                .iter()
                .filter_map(|j| j.as_ref().and_then(|j| counts(self.outputs, j)))
                .collect();
            complete_targets = complete_targets.min(cells.len());
            if cells.len() == jobs.len() {
                per_seed.push((
                    cells.iter().map(|c| c.0).sum(),
                    cells.iter().map(|c| c.1).sum(),
                ));
            }
        }
        (
            Estimate::of(&per_seed),
            complete_targets.min(self.tasks().len()),
        )
    }

    /// One target's estimate over replicates.
    fn cell(&self, arm: &Arm, target: usize) -> Option<Estimate> {
        let per_seed: Vec<(u32, u32)> = arm
            .jobs
            .iter()
            .filter_map(|jobs| jobs[target].as_ref().and_then(|j| counts(self.outputs, j)))
            .collect();
        Estimate::of(&per_seed)
    }

    /// `rate[source][target]` of the transfer matrix, mean over replicates.
    fn transfer_rates(&self) -> Vec<Vec<Option<f64>>> {
        let tasks = self.tasks();
        tasks
            .iter()
            .map(|source| {
                tasks
                    .iter()
                    .map(|target| {
                        let per_seed: Vec<(u32, u32)> = self
                            .reps
                            .iter()
                            .filter_map(|rep| {
                                counts(
                                    self.outputs,
                                    &rep.few_shot_eval(
                                        self.paper,
                                        std::slice::from_ref(source),
                                        target,
                                    ),
                                )
                            })
                            .collect();
                        Estimate::of(&per_seed).map(|e| e.mean)
                    })
                    .collect()
            })
            .collect()
    }

    /// One replicate's transfer matrix: success rates.
    fn transfer_of(&self, rep: &Replicate) -> Matrix {
        let tasks = self.tasks();
        tasks
            .iter()
            .map(|source| {
                tasks
                    .iter()
                    .map(|target| {
                        let job =
                            rep.few_shot_eval(self.paper, std::slice::from_ref(source), target);
                        counts(self.outputs, &job).map(|(k, n)| f64::from(k) / f64::from(n.max(1)))
                    })
                    .collect()
            })
            .collect()
    }

    /// One replicate's affinity matrix by `method` and `score`.
    fn affinity_of(&self, rep: &Replicate, method: &str, score: Score) -> Matrix {
        rep.affinity_matrix(self.paper, method, self.outputs)
            .iter()
            .map(|row| {
                row.iter()
                    .map(|e| e.as_ref().map(|e| score.of(e)))
                    .collect()
            })
            .collect()
    }

    /// Each source's own-task success before fine-tuning, per replicate:
    /// `[replicate][task]`.
    fn competence(&self) -> Vec<Vec<Option<f64>>> {
        self.reps
            .iter()
            .map(|rep| {
                self.tasks()
                    .iter()
                    .map(|t| {
                        counts(self.outputs, &rep.competence_eval(t))
                            .map(|(k, n)| f64::from(k) / f64::from(n.max(1)))
                    })
                    .collect()
            })
            .collect()
    }

    /// An arm's success pooled over targets, per replicate (`None` for a
    /// replicate missing a target).
    fn per_seed(&self, arm: &Arm) -> Vec<Option<f64>> {
        arm.jobs
            .iter()
            .map(|jobs| {
                let cells: Option<Vec<(u32, u32)>> = jobs
                    .iter()
                    .map(|j| j.as_ref().and_then(|j| counts(self.outputs, j)))
                    .collect();
                let cells = cells?;
                let (k, n): (u32, u32) = cells.iter().fold((0, 0), |(k, n), c| (k + c.0, n + c.1));
                Some(f64::from(k) / f64::from(n.max(1)))
            })
            .collect()
    }

    /// `score[source][target]` of the affinity, mean over replicates.
    fn affinity_scores(&self, method: &str, score: Score) -> Vec<Vec<Option<f64>>> {
        let n = self.tasks().len();
        let matrices: Vec<_> = self
            .reps
            .iter()
            .map(|rep| rep.affinity_matrix(self.paper, method, self.outputs))
            .collect();
        (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| {
                        let values: Vec<f64> = matrices
                            .iter()
                            .filter_map(|m| m[i][j].as_ref().map(|e| score.of(e)))
                            .collect();
                        (!values.is_empty())
                            .then(|| values.iter().sum::<f64>() / values.len() as f64)
                    })
                    .collect()
            })
            .collect()
    }
}

/// The paper's numbers (LIBERO-Object, 10 tasks, 20 rollouts each; see
/// DESIGN.md), each typed once: the reports print them beside the run's.
mod paper {
    /// Table 2: LFS by the target's demos.
    const LFS: [(u32, f64); 4] = [(5, 0.01), (10, 0.15), (25, 0.66), (50, 0.81)];
    /// Table 3 (10 target demos): LFS, Multi, Random 3, ATA.
    pub const FEW_SHOT_LFS: f64 = 0.145;
    pub const MULTI: f64 = 0.625;
    /// Tables 3 and 4: three random sources.
    pub const RANDOM_3: f64 = 0.455;
    /// Table 3's ATA: its top source.
    pub const ATA: f64 = 0.775;
    /// Table 4: ATA's top k.
    const TOP: [(u32, f64); 3] = [(1, ATA), (3, 0.740), (5, 0.605)];

    fn lookup(table: &[(u32, f64)], n: u32) -> Option<f64> {
        table.iter().find(|(k, _)| *k == n).map(|(_, v)| *v)
    }

    pub fn lfs(demos: u32) -> Option<f64> {
        lookup(&LFS, demos)
    }

    pub fn top(k: u32) -> Option<f64> {
        lookup(&TOP, k)
    }

    /// Random with `n` sources (the paper drew three).
    pub fn random(n: u32) -> Option<f64> {
        (n == 3).then_some(RANDOM_3)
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
    let _ = writeln!(
        md,
        "Tasks: {}. Seeds: {:?}. Scale: {} source demos, {} target demos, {training} ({} selection rollouts per epoch), {} evaluation rollouts, model `{}`.{policy}\n",
        s.tasks.join(", "),
        run.experiment.seeds,
        s.source_demos,
        s.target_demos,
        s.epoch_eval_trials,
        s.eval_trials,
        spelled(&s.model)
    );
    let finished = run.outputs.len();
    let _ = writeln!(
        md,
        "Jobs with a result: {finished} of {} planned.\n",
        run.planned
    );
    let _ = writeln!(
        md,
        "Success rates pool every target's evaluation rollouts: with one seed the interval is Wilson's 95% interval of the pooled counts, with several it is Student's t interval of the per-seed rates. Paper numbers are LIBERO-Object with 10 tasks and 50 rollouts per target; a row without one has no counterpart in the paper.\n"
    );

    let table = |md: &mut String,
                 figures: &mut Vec<(String, String)>,
                 title: &str,
                 figure: &str,
                 arms: &[Arm]| {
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
        let _ = writeln!(md, "| arm | {} |", ctx.tasks().join(" | "));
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
    };

    if let Some(c) = &paper.complement {
        let arms = [
            ctx.arm(
                format!("LFS-{}", c.target_demos),
                (c.target_demos == 50).then_some(0.81),
                |rep, t| Some(rep.lfs_eval(c.target_demos, t)),
            ),
            ctx.arm(
                "Multitask complement + fine-tune",
                (c.target_demos == 50).then_some(0.70),
                |rep, t| Some(rep.complement_eval(paper, t)),
            ),
        ];
        table(
            &mut md,
            &mut figures,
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
            &mut md,
            &mut figures,
            "Table 2: learning from scratch with N demos",
            "table_2",
            &arms,
        );
    }
    if let Some(ata) = &paper.ata {
        let outputs = ctx.outputs;
        let tasks: &[String] = &paper.scale.tasks;
        let top_k = |k: u32| {
            move |rep: &Replicate, t: &str| {
                let ranked = rep.ranked_sources(paper, &ata.method, ata.score, outputs)?;
                let j = tasks.iter().position(|x| x == t)?;
                let chosen = &ranked[j][..(k as usize).min(ranked[j].len())];
                Some(rep.few_shot_eval(paper, chosen, t))
            }
        };
        let random = |rep: &Replicate, t: &str| {
            Some(rep.few_shot_eval(paper, &rep.random_sources(paper, ata.random, t), t))
        };
        let few = s.target_demos;
        let multi = if s.pretrain_steps.is_some() {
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
                random,
            ),
            ctx.arm(
                format!("ATA (top {}, {}, {})", ata.k, ata.method, ata.score.name()),
                (ata.k == 1).then_some(paper::ATA),
                top_k(ata.k),
            ),
        ];
        if ata.multi_equal_epochs {
            arms.push(
                ctx.arm("Multi (equal epochs)", Some(paper::MULTI), |rep, t| {
                    Some(rep.equal_epochs_eval(paper, &others(paper, t), t))
                }),
            );
        }
        table(
            &mut md,
            &mut figures,
            &format!("Table 3: few-shot adaptation ({few} target demos)"),
            "table_3",
            &arms,
        );
        // Seeds are the replicates: each difference is taken within a seed.
        let _ = writeln!(
            md,
            "Paired differences, ATA minus each baseline: per seed the difference of the two arms' success pooled over targets, then the mean over seeds with its Student t 95% interval (none with one seed).\n"
        );
        let _ = writeln!(md, "| difference | per seed | mean [95% interval] |");
        let _ = writeln!(md, "| --- | --- | --- |");
        let ata_arm = &arms[3];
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
                "| ATA - {} | {} | {} |",
                other.name,
                if cells.is_empty() {
                    "-".into()
                } else {
                    cells.join(", ")
                },
                over_seeds(&diffs)
            );
        }
        let _ = writeln!(md);
        let mut arms: Vec<Arm> = ata
            .top
            .iter()
            .map(|&k| ctx.arm(format!("Top {k}"), paper::top(k), top_k(k)))
            .collect();
        arms.push(ctx.arm(
            format!("Random {}", ata.random),
            paper::random(ata.random),
            random,
        ));
        table(
            &mut md,
            &mut figures,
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
                    let _ = writeln!(md, "- seed {}, {t}: {}", rep.seed, sources.join(", "));
                }
            } else {
                let _ = writeln!(md, "- seed {}: affinity incomplete", rep.seed);
            }
        }
        let _ = writeln!(md);
    }

    let tasks: Vec<String> = ctx.tasks().to_vec();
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

/// The competence gate, the learner's gates, test-retest and what
/// transfer follows: everything the transfer matrix says beyond its cells.
fn transfer_sections(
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
        over_seeds(&diag_gap)
    );
    let _ = writeln!(md, "| mean transfer diagonal | {} |", over_seeds(&diagonal));
    let _ = writeln!(
        md,
        "| a fine-tune to a same-spot task learns it: mean same-spot off-diagonal success | {} |\n",
        over_seeds(&same_spot)
    );

    let _ = writeln!(md, "### Reliability of the transfer matrix\n");
    let _ = writeln!(
        md,
        "Test-retest between seeds: Spearman's rho between two seeds' double-centred off-diagonal matrices (row and column main effects removed, so only which source suits which target counts), the mean over {} seed pair(s); projected to the mean of {} seeds by Spearman-Brown; and how often two seeds agree on a target's best source.\n",
        r.pairs,
        ctx.reps.len()
    );
    let _ = writeln!(
        md,
        "| test-retest rho | projected ({} seeds) | top-1 agreement |",
        ctx.reps.len()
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
        over_seeds(&spot)
    );
    let _ = writeln!(
        md,
        "| family | {} | {} | {} |\n",
        fmt_opt(mean_of(&|l| l.same_family), 3),
        fmt_opt(mean_of(&|l| l.other_family), 3),
        over_seeds(&family)
    );
}

/// Per affinity method and formula: test-retest between seeds, top-1
/// agreement, self-affinity ranks, and what the top picks share with the
/// target.
fn affinity_reliability(ctx: &Ctx<'_>, scores: &[Scored], md: &mut String) {
    let tasks = ctx.tasks();
    let layout: Vec<_> = tasks
        .iter()
        .map(|t| ata_common::ids::task_layout(t))
        .collect();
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
                if let (Some(i), Some(a), Some(b)) = (pick, layout[j], pick.and_then(|i| layout[i]))
                {
                    let _ = i;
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
fn prediction_section(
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
fn describe_method(m: &ata_common::protocol::jobs::AffinityMethod) -> String {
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

/// A value as the experiment file spells it (its serde name), not Rust's
/// debug formatting.
fn spelled<T: serde::Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => String::new(),
    }
}

fn score_title(score: Score) -> &'static str {
    match score {
        Score::SignSafe => "sign-safe (L_before - L_after) / |L_before|",
        Score::Paper => "paper's 1 - L_after / L_before",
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

/// Figure 5 and the rank correlations between affinity and transfer, for
/// both formulas; the diagonal (a task with itself) is left out.
// Columns of source-by-target matrices: indices read better than iterators.
#[allow(clippy::needless_range_loop)]
fn rank_sections(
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
            let mut sources: Vec<(f64, usize)> = (0..n)
                .filter(|&i| i != j)
                .filter_map(|i| scores[i][j].map(|s| (s, i)))
                .collect();
            if sources.len() + 1 != n {
                continue;
            }
            sources.sort_by(|a, b| {
                let key = |v: f64| if v.is_nan() { f64::NEG_INFINITY } else { v };
                key(b.0).total_cmp(&key(a.0)).then(a.1.cmp(&b.1))
            });
            for (rank, (_, i)) in sources.iter().enumerate() {
                if let Some(r) = rates[*i][j] {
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
                label: ctx.tasks()[j].clone(),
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
            rows.push((tasks[j].clone(), x, y));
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

/// Training curves, one figure per kind of training job: every job's mean
/// loss per epoch, and their mean.
fn curve_section(run: &RunRecord, md: &mut String, figures: &mut Vec<(String, String)>) {
    let mut by_kind: BTreeMap<String, Vec<&[ata_common::protocol::jobs::CurvePoint]>> =
        BTreeMap::new();
    for (job, output) in &run.outputs {
        if let JobOutput::Train { curve, .. } = output
            && !curve.is_empty()
        {
            let [_, kind, _, _] = crate::export::id_parts(job.as_str());
            by_kind.entry(kind).or_default().push(curve);
        }
    }
    if by_kind.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## Training curves\n\nEach training job's mean loss per epoch (the mixture's negative log-likelihood; epoch 0 is a fine-tune's loss before its first step), a grey line per job and their mean in blue, by kind of job.\n"
    );
    for (kind, curves) in &by_kind {
        let mut series: Vec<svg::Series> = curves
            .iter()
            .map(|c| svg::Series {
                points: c.iter().map(|p| (f64::from(p.epoch), p.loss)).collect(),
                color: "#c4c4c4",
                width: 1.0,
                label: None,
            })
            .collect();
        let mut per_epoch: BTreeMap<u32, (f64, usize)> = BTreeMap::new();
        for p in curves.iter().flat_map(|c| c.iter()) {
            let e = per_epoch.entry(p.epoch).or_default();
            e.0 += p.loss;
            e.1 += 1;
        }
        series.push(svg::Series {
            points: per_epoch
                .iter()
                .map(|(&epoch, &(sum, n))| (f64::from(epoch), sum / n as f64))
                .collect(),
            color: "#21529f",
            width: 2.5,
            label: Some(format!("mean of {} jobs", curves.len())),
        });
        let name = format!("curves_{kind}.svg");
        let _ = writeln!(md, "![training curves of `{kind}` jobs]({name})\n");
        figures.push((
            name,
            svg::lines(
                &format!("training loss: {kind}"),
                "epoch",
                "mean loss",
                &series,
            ),
        ));
    }
}
