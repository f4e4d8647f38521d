//! `ata bench schedule`: a finished run's jobs replayed through the
//! scheduler on a fake clock, each taking the time its log says it took,
//! with the leasing rules of this build and with depth first to the end,
//! against the even share of the work (the best any schedule can do when no
//! chain is longer). The plan is the experiment's, with the arms that
//! follow the affinity added when its last affinity job finishes, as a run
//! adds them; workers have one slot each and an empty cache, and no time
//! passes between a job's end and the next lease.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use ata_common::ids::JobId;
use ata_common::protocol::{Hello, JobOutput, LeaseReply, Outcome};
use ata_common::runlog::JobResult;

use crate::experiment::Experiment;
use crate::scheduler::{Millis, Scheduler, SchedulerConfig, SchedulerEvent};

#[derive(Debug, clap::Args)]
pub struct ScheduleArgs {
    /// A finished run's directory (its log segments).
    pub run: PathBuf,
    /// Worker counts to replay on.
    #[arg(long, value_delimiter = ',', default_value = "2,3,4")]
    pub workers: Vec<u32>,
}

/// What one job took and gave in the logged run.
#[derive(Debug, Clone)]
pub struct Logged {
    pub elapsed_ms: u64,
    pub output: JobOutput,
}

/// Each job's logged duration and output.
pub fn logged(results: &[JobResult]) -> BTreeMap<JobId, Logged> {
    results
        .iter()
        .map(|r| {
            let job = Logged {
                elapsed_ms: r.elapsed_ms,
                output: r.output.clone(),
            };
            (r.job.clone(), job)
        })
        .collect()
}

/// The makespan of a replay, in milliseconds.
pub fn replay(
    experiment: &Experiment,
    logged: &BTreeMap<JobId, Logged>,
    workers: u32,
    tail_rule: bool,
) -> anyhow::Result<u64> {
    let config = SchedulerConfig {
        tail_rule,
        ..experiment.scheduler_config()
    };
    let mut s = Scheduler::new(config, crate::plan::plan(experiment))?;
    let hellos: Vec<Hello> = (0..workers)
        .map(|i| super::simulated_hello(i, "replay".into(), workers))
        .collect::<anyhow::Result<_>>()?;
    let mut running: Vec<Option<(u64, JobId, ata_common::ids::Attempt)>> = vec![None; hellos.len()];
    let mut now = 0;
    while !s.finished() {
        for (slot, hello) in running.iter_mut().zip(&hellos) {
            if slot.is_some() {
                continue;
            }
            if let Some(LeaseReply::Job(lease)) =
                s.handle(Millis(now), SchedulerEvent::Hello(hello))
            {
                let job = logged
                    .get(&lease.job)
                    .with_context(|| format!("job {} has no result in the log", lease.job))?;
                *slot = Some((now + job.elapsed_ms, lease.job.clone(), lease.attempt));
            }
        }
        now = running
            .iter()
            .flatten()
            .map(|(end, _, _)| *end)
            .min()
            .context("the replay stalled: jobs left and none leased")?;
        for slot in running.iter_mut() {
            let Some((_, job, attempt)) = slot.take_if(|(end, _, _)| *end == now) else {
                continue;
            };
            let output = logged[&job].output.clone();
            let affinity = matches!(output, JobOutput::Affinity { .. });
            s.handle(
                Millis(now),
                SchedulerEvent::Reported {
                    job: &job,
                    attempt,
                    outcome: Outcome::Finished(output),
                },
            );
            if affinity {
                s.extend(crate::plan::follow_up(experiment, &s.outputs()))?;
            }
        }
        s.drain_effects();
    }
    Ok(now)
}

pub fn schedule(args: &ScheduleArgs) -> anyhow::Result<()> {
    let stopped = crate::resume::StoppedRun::read(&args.run)?;
    let logged = logged(&stopped.resume.results);
    let work_ms: u64 = logged.values().map(|l| l.elapsed_ms).sum();
    println!(
        "{} jobs of {} replayed with their logged durations ({:.1} s of work), one slot per worker",
        logged.len(),
        args.run.display(),
        work_ms as f64 / 1e3
    );
    println!(
        "{:>8} {:>12} {:>12} {:>12} {:>12}",
        "workers", "depth first", "this build", "even share", "share/this"
    );
    for &w in &args.workers {
        anyhow::ensure!(w > 0, "--workers: a worker count is at least 1");
        let depth = replay(&stopped.experiment, &logged, w, false)?;
        let ours = replay(&stopped.experiment, &logged, w, true)?;
        let share = work_ms as f64 / f64::from(w);
        println!(
            "{w:>8} {:>10.1} s {:>10.1} s {:>10.1} s {:>12.3}",
            depth as f64 / 1e3,
            ours as f64 / 1e3,
            share / 1e3,
            share / ours as f64
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The main job's committed log (docs/quick) replayed on two to five
    /// workers: within 3% of the even share of the work, and on two workers
    /// within 1%; never more than 1% behind depth first (a rule of thumb
    /// need not be better everywhere), and well ahead of it where depth
    /// first leaves the long pre-trainings to the end.
    #[test]
    fn the_main_jobs_log_replays_near_its_even_share() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/quick");
        let stopped = crate::resume::StoppedRun::read(&dir).unwrap();
        let logged = logged(&stopped.resume.results);
        let work: u64 = logged.values().map(|l| l.elapsed_ms).sum();
        for w in 2..=5 {
            let depth = replay(&stopped.experiment, &logged, w, false).unwrap();
            let ours = replay(&stopped.experiment, &logged, w, true).unwrap();
            assert!(
                ours as f64 <= depth as f64 * 1.01,
                "{w} workers: {ours} against depth first's {depth}"
            );
            let share = (work / u64::from(w)) as f64;
            let within = if w == 2 { 1.01 } else { 1.03 };
            assert!(
                (share..=share * within).contains(&(ours as f64)),
                "{w} workers: {ours} ms against an even share of {share}"
            );
        }
        // Where the rule matters on this log: at four and five workers
        // depth first ends 8% and 10% over the even share (407.1 and
        // 330.6 s against 374.1 and 299.3 s, `ata bench schedule docs/quick
        // --workers 2,3,4,5`). The one-seed log it replaced showed it at two
        // workers; with two seeds there is enough work for depth first to
        // fill two slots too (749.1 against 748.2 s).
        for w in [4, 5] {
            let depth = replay(&stopped.experiment, &logged, w, false).unwrap();
            let share = (work / u64::from(w)) as f64;
            assert!(depth as f64 > share * 1.05, "{w} workers: {depth}");
        }
    }
}
