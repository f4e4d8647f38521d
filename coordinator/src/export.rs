//! `ata export RUN --csv DIR`: a run's results as flat files, for a
//! spreadsheet, pandas or R.
//!
//! Three files, each with a header and one row per record, in job order
//! (the same log gives the same bytes):
//! - `results.csv`: one row per recorded job result;
//! - `curves.csv`: one row per training-curve point of a recorded result;
//! - `affinity.csv`: one row per (source, method, target) of an affinity
//!   job.
//!
//! A job id is `[seed-N.]KIND[.GROUP][.TARGET]` (docs/experiments.md);
//! its parts become the `seed`, `kind`, `group` and `target` columns as the
//! id spells them: `group` is the source set of a pre-training or transfer
//! cell (`milk`, `alphabet_soup-milk`), `pre-S` for a source's own-task
//! evaluation, `lfs-N` for learning from scratch.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::protocol::jobs::JobOutput;
use ata_common::runlog::JobResult;

/// The columns of `results.csv`.
pub const RESULT_COLUMNS: &str = "job,seed,kind,group,target,attempt,worker,elapsed_ms,successes,trials,rate,wilson_low,wilson_high,mean_steps,final_loss,best_epoch,artifact";
/// The columns of `curves.csv`.
pub const CURVE_COLUMNS: &str = "job,seed,kind,group,target,epoch,loss,success";
/// The columns of `affinity.csv`.
pub const AFFINITY_COLUMNS: &str =
    "job,seed,source,method,target,loss_before,loss_after,paper,sign_safe,linearity";

/// The parts of a job id: seed (empty without one), kind, group, target.
pub(crate) fn id_parts(job: &str) -> [String; 4] {
    let mut parts: Vec<&str> = job.split('.').collect();
    let seed = match parts.first() {
        Some(first) if first.starts_with("seed-") => {
            let s = first.trim_start_matches("seed-").to_owned();
            parts.remove(0);
            s
        }
        _ => String::new(),
    };
    let kind = parts.first().copied().unwrap_or("").to_owned();
    let rest = &parts[parts.len().min(1)..];
    let (group, target) = match (kind.as_str(), rest) {
        // One part after the kind: a dataset's task, or a pre-training's
        // source set, or an affinity row's source.
        ("demos", [task]) => (String::new(), (*task).to_owned()),
        (_, [group]) => ((*group).to_owned(), String::new()),
        (_, [group, target]) => ((*group).to_owned(), (*target).to_owned()),
        (_, rest) => (rest.join("."), String::new()),
    };
    [seed, kind, group, target]
}

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// The three files' text from a run's recorded results.
pub fn tables<'a>(results: impl IntoIterator<Item = &'a JobResult>) -> [String; 3] {
    let mut rows = format!("{RESULT_COLUMNS}\n");
    let mut curves = format!("{CURVE_COLUMNS}\n");
    let mut affinity = format!("{AFFINITY_COLUMNS}\n");
    for r in results {
        let job = r.job.as_str();
        let [seed, kind, group, target] = id_parts(job);
        let ids = [job, &seed, &kind, &group, &target].map(field).join(",");
        let (mut successes, mut trials, mut rate, mut low, mut high) =
            (None, None, None, None, None);
        let (mut mean_steps, mut final_loss, mut best_epoch, mut artifact) =
            (None, None, None, None);
        match &r.output {
            JobOutput::Demos {
                dataset,
                mean_steps: m,
                ..
            } => {
                mean_steps = Some(*m);
                artifact = Some(dataset.to_string());
            }
            JobOutput::Train {
                checkpoint,
                curve,
                best_epoch: best,
                ..
            } => {
                final_loss = curve.last().map(|p| p.loss);
                best_epoch = *best;
                artifact = Some(checkpoint.to_string());
                for p in curve {
                    let _ = writeln!(curves, "{ids},{},{},{}", p.epoch, p.loss, opt(p.success));
                }
            }
            JobOutput::Evaluate {
                successes: k,
                trials: n,
                mean_steps: m,
                ..
            } => {
                let (lo, hi) = ata_common::stats::wilson95(*k, *n);
                successes = Some(*k);
                trials = Some(*n);
                rate = (*n > 0).then(|| f64::from(*k) / f64::from(*n));
                low = Some(lo);
                high = Some(hi);
                mean_steps = Some(*m);
            }
            JobOutput::Affinity { source, row } => {
                for e in row {
                    let _ = writeln!(
                        affinity,
                        "{},{},{},{},{},{},{},{},{},{}",
                        field(job),
                        field(&seed),
                        field(source.as_str()),
                        field(&e.method),
                        field(e.target.as_str()),
                        e.loss_before,
                        opt(e.loss_after),
                        e.paper,
                        e.sign_safe,
                        opt(e.linearity),
                    );
                }
            }
            _ => {}
        }
        let _ = writeln!(
            rows,
            "{ids},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.attempt.0,
            field(r.worker.as_str()),
            r.elapsed_ms,
            opt(successes),
            opt(trials),
            opt(rate),
            opt(low),
            opt(high),
            opt(mean_steps),
            opt(final_loss),
            opt(best_epoch),
            opt(artifact),
        );
    }
    [rows, curves, affinity]
}

/// Writes the three files for the run logs at `paths` into `dir`; returns
/// the number of results.
pub fn write_csv(paths: &[PathBuf], dir: &Path) -> anyhow::Result<usize> {
    let logged = crate::runlog::read_segments(paths)?;
    for (path, reason) in &logged.cuts {
        tracing::warn!(path = %path.display(), %reason, "run log cut short: exporting every whole message before the cut");
    }
    std::fs::create_dir_all(dir).with_context(|| format!("while creating {}", dir.display()))?;
    let [results, curves, affinity] = tables(logged.results.values());
    for (name, text) in [
        ("results.csv", results),
        ("curves.csv", curves),
        ("affinity.csv", affinity),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("while writing {}", path.display()))?;
    }
    Ok(logged.results.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_ids_split_into_seed_kind_group_and_target() {
        let p = |s: &str| id_parts(s).map(|x| x.to_owned());
        assert_eq!(
            p("seed-2.eval.alphabet_soup-milk.butter"),
            ["2", "eval", "alphabet_soup-milk", "butter"]
        );
        assert_eq!(p("eval.pre-milk.milk"), ["", "eval", "pre-milk", "milk"]);
        assert_eq!(p("seed-0.demos.milk"), ["0", "demos", "", "milk"]);
        assert_eq!(
            p("seed-0.pretrain.milk-butter"),
            ["0", "pretrain", "milk-butter", ""]
        );
        assert_eq!(p("seed-1.affinity.milk"), ["1", "affinity", "milk", ""]);
        assert_eq!(
            p("seed-0.train.lfs-10.milk"),
            ["0", "train", "lfs-10", "milk"]
        );
    }

    #[test]
    fn fields_with_commas_or_quotes_are_quoted() {
        assert_eq!(field("milk"), "milk");
        assert_eq!(field("a,b"), "\"a,b\"");
        assert_eq!(field("say \"hi\""), "\"say \"\"hi\"\"\"");
    }
}
