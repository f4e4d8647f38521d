use super::*;
use crate::plan::{follow_up, plan};
use ata_common::ids::TaskId;
use ata_common::protocol::jobs::AffinityEntry;
use ata_common::runlog::{JobPlanned, JobResult, RunManifest};
use ata_common::stats::wilson95;
use std::collections::BTreeSet;

const TASKS: [&str; 4] = ["milk", "butter", "ketchup", "cream_cheese"];

/// Successes of 10 rollouts after pre-training on row, fine-tuning on
/// column (the diagonal is never used by the rank figures).
const TRANSFER: [[u32; 4]; 4] = [[9, 2, 5, 1], [4, 8, 3, 6], [6, 7, 9, 2], [1, 5, 8, 7]];

fn task(name: &str) -> TaskId {
    TaskId::parse(name).unwrap()
}

fn experiment(seeds: &str) -> Experiment {
    Experiment::parse(&format!(
        "name = \"r\"\n{seeds}\n[scale]\ntasks = [\"milk\", \"butter\", \"ketchup\", \"cream_cheese\"]\nsource_demos = 5\ntarget_demos = 2\npretrain_epochs = 1\nfinetune_epochs = 1\nepoch_eval_trials = 0\neval_trials = 10\n[transfer_matrix]\n[affinity_matrix]\nstep_size = 0.01\n[ata]\nk = 1\ntop = [1, 2]\nrandom = 1\n[lfs_demos]\ndemos = [2, 5]\n[multitask_complement]\n"
    ))
    .unwrap()
}

fn eval(successes: u32) -> JobOutput {
    JobOutput::Evaluate {
        successes,
        trials: 10,
        mean_steps: 100.0,
        recording: None,
    }
}

/// A finished run: the affinity says exactly what the transfer matrix says
/// (sign-safe score = successes / 10, the paper's its negative), every
/// transfer cell is `TRANSFER`, every other evaluation `other`.
fn finished_run(e: &Experiment, other: u32) -> RunRecord {
    let paper = e.paper().unwrap();
    let mut outputs = BTreeMap::new();
    for rep in Replicate::all(e) {
        for (i, s) in TASKS.map(task).into_iter().enumerate() {
            for (j, t) in TASKS.map(task).into_iter().enumerate() {
                let score = f64::from(TRANSFER[i][j]) / 10.0;
                let entry = AffinityEntry {
                    method: "lookahead".into(),
                    target: t,
                    loss_before: -10.0,
                    loss_after: Some(-10.0 - 10.0 * score),
                    paper: -score,
                    sign_safe: score,
                    linearity: None,
                };
                outputs.insert(
                    rep.affinity_job(paper, s, t),
                    JobOutput::Affinity {
                        source: s,
                        row: vec![entry],
                    },
                );
            }
        }
    }
    let mut jobs = plan(e);
    jobs.extend(follow_up(e, &outputs));
    for job in &jobs {
        if job.id().as_str().contains("eval.") {
            outputs.insert(job.id().clone(), eval(other));
        }
    }
    for rep in Replicate::all(e) {
        for (i, s) in TASKS.map(task).into_iter().enumerate() {
            for (j, t) in TASKS.map(task).into_iter().enumerate() {
                let id = rep.few_shot_eval(paper, &[s], t);
                outputs.insert(id, eval(TRANSFER[i][j]));
            }
        }
    }
    let planned = jobs.iter().map(|j| j.id()).collect::<BTreeSet<_>>().len();
    RunRecord {
        experiment: e.clone(),
        planned,
        outputs,
        reused: None,
        remade: 0,
    }
}

fn row<'a>(md: &'a str, starts: &str) -> &'a str {
    md.lines()
        .find(|l| l.starts_with(starts))
        .unwrap_or_else(|| panic!("no row {starts:?} in\n{md}"))
}

#[test]
fn tables_recompute_from_the_cells() {
    let e = experiment("seed = 1");
    let run = finished_run(&e, 4);
    let report = build(&run).unwrap();
    let md = &report.markdown;
    // ATA (top 1 by sign-safe affinity = by transfer): each target's best
    // other source: milk <- ketchup 6, butter <- ketchup 7, ketchup <-
    // cream_cheese 8, cream_cheese <- butter 6: 27 of 40.
    let (lo, hi) = wilson95(27, 40);
    assert_eq!(
        row(md, "| ATA (top 1, lookahead, sign_safe)"),
        format!(
            "| ATA (top 1, lookahead, sign_safe) | 0.675 | [{lo:.2}, {hi:.2}] | 27/40 | 0.775 | 4/4 |"
        )
    );
    // Multi and LFS are the `other` cells: 16 of 40.
    assert!(row(md, "| Multi |").starts_with("| Multi | 0.400 |"));
    assert!(row(md, "| LFS (2 demos)").contains("16/40"));
    let (lo, hi) = wilson95(16, 40);
    let lfs5 = format!("| LFS-5 | 0.400 | [{lo:.2}, {hi:.2}] | 16/40 | 0.010 | 4/4 |");
    assert!(
        md.lines().any(|l| l == lfs5),
        "table 2 with the paper's LFS-5:\n{md}"
    );
    // Top 2 of milk is {ketchup, butter}: a set of its own, `other`.
    assert!(row(md, "| Top 2 |").contains("16/40"));
    // Figure 5, sign-safe: rank 1 averages 6, 7, 8, 6 -> 0.675; the best
    // line is the same; the random line the mean of each column's others.
    let figure = md
        .split("### lookahead, sign-safe")
        .nth(2)
        .expect("figure 5's sign-safe section");
    let bars = figure.lines().find(|l| l.starts_with("| success")).unwrap();
    let random = [
        (4 + 6 + 1) as f64,
        (2 + 7 + 5) as f64,
        (5 + 3 + 8) as f64,
        (1 + 6 + 2) as f64,
    ]
    .iter()
    .map(|s| s / 30.0)
    .sum::<f64>()
        / 4.0;
    assert!(
        bars.starts_with("| success | 0.675 |")
            && bars.ends_with(&format!("| 0.675 | {random:.3} |")),
        "{bars}"
    );
    // Affinity equals transfer, so sign-safe ranks perfectly and the
    // paper's formula (its negative here) perfectly backwards.
    row(
        md,
        "| lookahead_sign_safe | all pairs | 12 | 1.000 | 0.000 | 1.000 | 0.000 |",
    ); // panics without the row
    row(
        md,
        "| lookahead_paper | all pairs | 12 | -1.000 | 0.000 | -1.000 | 0.000 |",
    ); // panics without the row
    let names: Vec<&str> = report.figures.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "table_1.svg",
            "table_2.svg",
            "table_3.svg",
            "table_4.svg",
            "transfer.svg",
            "affinity_lookahead_sign_safe.svg",
            "affinity_lookahead_paper.svg",
            "rank_lookahead_sign_safe.svg",
            "scatter_lookahead_sign_safe.svg",
            "rank_lookahead_paper.svg",
            "scatter_lookahead_paper.svg"
        ]
    );
    let figure = |name: &str| &report.figures.iter().find(|(n, _)| n == name).unwrap().1;
    assert!(
        figure("transfer.svg").contains(">0.90<"),
        "milk -> milk cell"
    );
    // Heatmaps carry a colour bar: its twenty steps and its end labels.
    let transfer = figure("transfer.svg");
    assert_eq!(
        transfer.matches(r#"width="14" height"#).count(),
        21,
        "{transfer}"
    );
    assert!(transfer.contains(">1.00</text>") && transfer.contains(">0.00</text>"));
    // One point per off-diagonal pair (four targets, three sources each),
    // and one legend mark per target.
    let scatter = figure("scatter_lookahead_sign_safe.svg");
    assert_eq!(scatter.matches("<circle").count(), 12 + 4, "{scatter}");
    // Each arm of table 3 has its interval drawn as a whisker.
    let table = figure("table_3.svg");
    assert_eq!(
        table
            .matches(r##"stroke="#1b1b1f" stroke-width="1.5""##)
            .count(),
        4,
        "{table}"
    );
    // Within targets the affinity orders every target's sources exactly as
    // transfer does; the paper's formula exactly backwards.
    assert!(
        row(md, "| lookahead_sign_safe | 4 |").starts_with("| lookahead_sign_safe | 4 | 1.000 |")
    );
    assert!(row(md, "| lookahead_paper | 4 |").starts_with("| lookahead_paper | 4 | -1.000 |"));
    // The competence gate: every source's own task is an `other` cell
    // (4/10), below the 0.8 floor, and said so.
    assert!(row(md, "| milk | 0.40 |").contains("0.400"), "{md}");
    assert!(
        md.contains("**Below the competence floor of 0.80: milk (seed 1)"),
        "{md}"
    );
    // Paired differences need seeds: one seed gives the value, no interval.
    assert!(
        row(md, "| ATA - LFS (2 demos) |").contains("(one seed)"),
        "{md}"
    );
    assert_eq!(build(&run), Some(report), "deterministic");
}

#[test]
fn several_seeds_give_a_t_interval() {
    let e = experiment("seeds = [1, 2, 3]");
    let mut run = finished_run(&e, 4);
    // LFS-5 on every target: 4, 5 and 6 of 10 per seed.
    for (rep, k) in Replicate::all(&e).iter().zip([4, 5, 6]) {
        for t in TASKS.map(task) {
            run.outputs.insert(rep.lfs_eval(5, t), eval(k));
        }
    }
    let md = build(&run).unwrap().markdown;
    // Mean 0.5, sd 0.1, t(2) = 4.303: 0.5 +- 0.248.
    assert!(
        row(md.as_str(), "| LFS-5 |").starts_with("| LFS-5 | 0.500 | [0.25, 0.75] | 60/120 |"),
        "{}",
        row(md.as_str(), "| LFS-5 |")
    );
    let e = Estimate::of(&[(4, 10), (6, 10)]).unwrap();
    assert_eq!((e.lo, e.hi), (0.0, 1.0), "t(1) = 12.7 spans everything");
    // Every seed's transfer and affinity matrices are the same: test-retest
    // 1, projected 1, the same top source every time.
    let retest = md
        .lines()
        .skip_while(|l| !l.starts_with("### Reliability of the transfer matrix"))
        .find(|l| l.starts_with("| 1.000"))
        .unwrap_or_else(|| panic!("{md}"));
    assert_eq!(retest, "| 1.000 | 1.000 | 1.00 |");
    assert!(
        row(&md, "| lookahead_sign_safe | 1.000 | 1.000 (3) | 1.00 |")
            .contains("1,1,1,1 / 1,1,1,1 / 1,1,1,1 | 1.00 |"),
        "{md}"
    );
    // ATA - LFS(2 demos): LFS-2 is an `other` cell (0.4); ATA's picks give
    // 6, 7, 8, 6 of 10 (0.675) in every seed: a difference without spread.
    assert!(
        row(&md, "| ATA - LFS (2 demos) |")
            .contains("+0.275, +0.275, +0.275 | 0.275 [0.275, 0.275]"),
        "{md}"
    );
}

#[test]
fn missing_cells_are_dashes_not_zeros() {
    let e = experiment("seed = 1");
    let mut run = finished_run(&e, 4);
    let rep = &Replicate::all(&e)[0];
    let paper = e.paper().unwrap();
    run.outputs
        .remove(&rep.few_shot_eval(paper, &[task("milk")], task("butter")));
    run.outputs
        .retain(|id, _| !id.as_str().starts_with("affinity."));
    let md = build(&run).unwrap().markdown;
    row(&md, "| milk | 0.90 | - |"); // panics without the row
    assert!(
        row(&md, "| ATA (top 1, lookahead, sign_safe)")
            .starts_with("| ATA (top 1, lookahead, sign_safe) | - | - | - |")
    );
    assert!(md.contains("- seed 1: affinity incomplete"));
}

#[test]
fn the_report_from_a_written_log_equals_the_one_from_memory() {
    use crate::runlog::RunLog;
    use ata_common::ids::{Attempt, WorkerId};
    let e = experiment("seed = 1");
    let run = finished_run(&e, 3);
    let dir = tempfile::tempdir().unwrap();
    let mut log = RunLog::create(dir.path(), 0).unwrap();
    let manifest = RunManifest {
        run: "r".into(),
        segment: 0,
        experiment: "r".into(),
        experiment_toml: e.text.clone(),
        seed: 1,
        ata_version: "test".into(),
        protocol: 0,
        git_revision: None,
        host: "here".into(),
        started_unix_ms: 0,
        jobs: 0,
        insecure_listen: Vec::new(),
        reused: None,
        remade: Vec::new(),
    };
    log.manifest(&manifest).unwrap();
    let mut jobs = plan(&e);
    jobs.extend(follow_up(&e, &run.outputs));
    for job in &jobs {
        log.planned(&JobPlanned {
            job: job.id().clone(),
            kind: job.spec().kind().to_owned(),
            deps: job.deps().to_vec(),
            spec: job.spec().clone(),
        })
        .unwrap();
    }
    for (job, output) in &run.outputs {
        log.result(&JobResult {
            job: job.clone(),
            attempt: Attempt(1),
            worker: WorkerId::new("w").unwrap(),
            elapsed_ms: 1,
            output: output.clone(),
        })
        .unwrap();
    }
    log.finish().unwrap();
    let read = RunRecord::from_logs(&crate::runlog::segments(dir.path()).unwrap()).unwrap();
    assert_eq!(read.planned, run.planned);
    assert_eq!(read.outputs, run.outputs);
    assert_eq!(read.remade, 0);
    assert_eq!(build(&read), build(&run));

    // A later segment re-makes one job (its artifact gone from a fresh
    // store) and its manifest says so: the log then holds two results for
    // it, the reader keeps the original whatever order it reads the
    // segments in, counts the job once, and the report says so.
    let (job, original) = run.outputs.iter().next().unwrap();
    let mut log = RunLog::create(dir.path(), 1).unwrap();
    log.manifest(&RunManifest {
        segment: 1,
        remade: vec![job.clone()],
        ..manifest.clone()
    })
    .unwrap();
    let remake = eval(10);
    assert_ne!(&remake, original);
    log.result(&JobResult {
        job: job.clone(),
        attempt: Attempt(2),
        worker: WorkerId::new("w").unwrap(),
        elapsed_ms: 1,
        output: remake,
    })
    .unwrap();
    log.finish().unwrap();
    let mut segments = crate::runlog::segments(dir.path()).unwrap();
    assert_eq!(segments.len(), 2);
    for _ in 0..2 {
        let read = RunRecord::from_logs(&segments).unwrap();
        assert_eq!(read.outputs, run.outputs, "the original result kept");
        assert_eq!(read.remade, 1);
        let md = build(&read).unwrap().markdown;
        assert!(
            md.contains("1 of them were made again in a later segment"),
            "{md}"
        );
        segments.reverse();
    }
}

/// The header says every learner and expert option a run sets: the
/// within-spot run's recipe in full, and nothing for the defaults.
#[test]
fn the_header_names_the_recipe() {
    let text = include_str!("../../../experiments/within_spot.toml");
    let e = Experiment::parse(text).unwrap();
    let words = recipe(&e.paper().unwrap().scale);
    for phrase in [
        "training windows padded",
        "a floor of 0.05 under every mode's standard deviation",
        "changes phase while still moving",
        "(DART, SD 0.5)",
    ] {
        assert!(words.contains(phrase), "{phrase}: {words}");
    }
    assert_eq!(recipe(&experiment("seed = 0").paper().unwrap().scale), "");
}

fn with(e: &Experiment, extra: &str) -> Experiment {
    Experiment::parse(&format!("{}{extra}", e.text)).unwrap()
}

/// The primary analysis leads the report, per seed and over seeds; the
/// rest is labelled secondary. ATA's pick (transfer = affinity here)
/// against the same-spot sources' mean, by hand: milk (spot A) picks
/// ketchup 6 against butter and ketchup's 5, butter picks ketchup 7
/// against 4.5, ketchup picks cream_cheese 8 against 4; cream_cheese is
/// alone on spot B and left out. (0.1 + 0.25 + 0.4) / 3 = 0.25 per seed.
#[test]
fn the_primary_analysis_comes_first() {
    let e = with(
        &experiment("seeds = [1, 2, 3]"),
        "[analysis]\nprimary = \"ata_minus_same_spot\"\n",
    );
    let md = build(&finished_run(&e, 4)).unwrap().markdown;
    let primary = md
        .find("## Primary analysis: `ata_minus_same_spot`")
        .unwrap();
    assert!(primary < md.find("## Table 1").unwrap(), "{md}");
    for seed in 1..=3 {
        row(&md, &format!("| {seed} | +0.2500 |"));
    }
    row(
        &md,
        "| mean [Student t 95% interval] | +0.2500 [+0.2500, +0.2500] |",
    );
    // All three seeds positive: 2 of 8 sign patterns reach the sum.
    row(
        &md,
        "| exact sign-flip p (two-sided, all 2^3 sign patterns) | 0.2500 |",
    );
    row(&md, "| one-sample t p (two-sided) | - |");
    assert!(md.contains("cannot reach 0.05 whatever the values"), "{md}");
    assert!(md.contains("Everything below is secondary"), "{md}");
    assert!(!md.contains("No primary analysis was named"));

    // Without [analysis] the report says so; with a shared theta it warns.
    let e = with(&experiment("seed = 1"), "");
    let md = build(&finished_run(&e, 4)).unwrap().markdown;
    assert!(md.contains("No primary analysis was named"), "{md}");
    assert!(!md.contains("**Warning: the affinity saw more"));
    let shared = Experiment::parse(&experiment("seed = 1").text.replace(
        "step_size = 0.01",
        "step_size = 0.01\nfew_shot_target = false",
    ))
    .unwrap();
    let md = build(&finished_run(&shared, 4)).unwrap().markdown;
    assert!(md.contains("**Warning: the affinity saw more"), "{md}");
}

/// A run that measures the learner names LFS at its most demos minus at
/// its fewest: LFS-5 succeeds 9 times in 10 on every task, LFS-2 4 times
/// (`finished_run`'s default), so +0.5 at each seed.
#[test]
fn the_learner_primary_compares_lfs_at_its_demo_counts() {
    let e = with(
        &experiment("seeds = [1, 2]"),
        "[analysis]\nprimary = \"lfs_most_minus_fewest\"\n",
    );
    let mut run = finished_run(&e, 4);
    for rep in Replicate::all(&e) {
        for t in TASKS.map(task) {
            run.outputs.insert(rep.lfs_eval(5, t), eval(9));
        }
    }
    let md = build(&run).unwrap().markdown;
    assert!(
        md.contains("## Primary analysis: `lfs_most_minus_fewest`"),
        "{md}"
    );
    row(&md, "| 1 | +0.5000 |");
    row(&md, "| 2 | +0.5000 |");
    row(
        &md,
        "| mean [Student t 95% interval] | +0.5000 [+0.5000, +0.5000] |",
    );
}

/// Pre-training on another task against none, by hand: `TRANSFER`'s
/// off-diagonal column means are 11/30, 14/30, 16/30 and 9/30, so 50/120
/// over the targets; LFS-2 succeeds 4 times in 10 (`finished_run`'s
/// default) at seed 2 and never at seed 1.
#[test]
fn transfer_is_tested_against_learning_from_scratch() {
    let e = with(
        &experiment("seeds = [1, 2]"),
        "[analysis]\nprimary = \"transfer_minus_lfs\"\n",
    );
    let mut run = finished_run(&e, 4);
    let first = &Replicate::all(&e)[0];
    for t in TASKS.map(task) {
        run.outputs.insert(first.lfs_eval(2, t), eval(0));
    }
    let md = build(&run).unwrap().markdown;
    assert!(
        md.contains("## Primary analysis: `transfer_minus_lfs`"),
        "{md}"
    );
    row(&md, "| 1 | +0.4167 |");
    row(&md, "| 2 | +0.0167 |");
    // An unfinished cell leaves its seed out rather than counting a part.
    let milk = task("milk");
    run.outputs
        .remove(&first.few_shot_eval(e.paper().unwrap(), &[task("butter")], milk));
    let md = build(&run).unwrap().markdown;
    row(&md, "| 1 | - (incomplete) |");
    row(&md, "| 2 | +0.0167 |");
}

/// The per-seed difference of the affinity's within-target rho and the
/// same-spot rule's: 1 (the affinity is the transfer) minus the rule's
/// mean over milk, butter and ketchup of 0.866, 0 and -0.866 (cream_cheese
/// has no same-spot source: the rule is constant there).
#[test]
fn the_affinity_is_tested_against_the_layout_rule() {
    let e = with(
        &experiment("seeds = [1, 2]"),
        "[analysis]\nprimary = \"affinity_minus_layout\"\n",
    );
    let md = build(&finished_run(&e, 4)).unwrap().markdown;
    row(&md, "| 1 | +1.0000 |");
    row(&md, "| 2 | +1.0000 |");
    // The prediction table: the rules beside the methods, and the verdict.
    assert!(
        row(&md, "| layout: same spot | 3 |").starts_with("| layout: same spot | 3 | 0.000 |"),
        "{md}"
    );
    row(&md, "| layout: same family | "); // panics without the row
    assert!(
        row(&md, "| lookahead_sign_safe | 4 | 1.000 |").ends_with("| yes |"),
        "{md}"
    );
    assert!(
        row(&md, "| lookahead_paper | 4 | -1.000 |").ends_with("| no |"),
        "{md}"
    );
}
