//! `ata bench scale`: the scheduler alone on a graph of the shape a
//! LIBERO-90 + LIBERO-10 transfer matrix has (per seed, a pre-training per
//! task, then a fine-tune and an evaluation for every source and target),
//! with as many one-slot workers as a cluster allocation would bring, on a
//! fake clock: how long the plan takes to build and to load, what it holds
//! in memory, and how many leases per second the scheduler hands out when
//! nothing else runs. No bus, no disk: the coordinator's own ceiling.

use std::time::Instant;

use anyhow::Context;
use ata_common::ids::{ArtifactHash, Attempt, JobId};
use ata_common::protocol::jobs::SleepSpec;
use ata_common::protocol::{ArtifactRef, Hello, JobOutput, JobSpec, LeaseReply, Outcome};

use crate::scheduler::{Millis, Needs, PlannedJob, Scheduler, SchedulerConfig, SchedulerEvent};

#[derive(Debug, clap::Args)]
pub struct ScaleArgs {
    /// Tasks of the matrix (LIBERO-90 and LIBERO-10: 100).
    #[arg(long, default_value_t = 100)]
    pub tasks: u32,
    /// Seeds, each a whole matrix.
    #[arg(long, default_value_t = 5)]
    pub seeds: u32,
    /// One-slot workers (a 64-node allocation of 16 slots: 1024).
    #[arg(long, default_value_t = 1024)]
    pub workers: u32,
    /// Simulated duration of a pre-training, a fine-tune and an evaluation.
    #[arg(long, value_delimiter = ',', default_value = "600000,60000,40000")]
    pub durations_ms: Vec<u64>,
}

/// The graph: per seed, `tasks` pre-trainings, then for each (source,
/// target) a fine-tune on the source's checkpoint and an evaluation of it.
pub fn matrix_graph(
    tasks: u32,
    seeds: u32,
    durations: [u64; 3],
) -> anyhow::Result<Vec<PlannedJob>> {
    let id = |parts: &[&str]| JobId::from_parts(parts).context("a bench job id");
    let sleep = |ms: u64, input: Option<&JobId>| {
        JobSpec::Sleep(SleepSpec {
            ms,
            inputs: input
                .map(|j| vec![ArtifactRef::Output(j.clone())])
                .unwrap_or_default(),
            output_bytes: 1,
            fail_attempts: 0,
            seed: 0,
        })
    };
    let mut jobs = Vec::new();
    for s in 0..seeds {
        let seed = format!("seed-{s}");
        for i in 0..tasks {
            let source = format!("t{i}");
            let pre = id(&[&seed, "pretrain", &source])?;
            jobs.push(PlannedJob::new(
                pre.clone(),
                sleep(durations[0], None),
                Needs::default(),
            ));
            for j in 0..tasks {
                let target = format!("t{j}");
                let fine = id(&[&seed, "finetune", &source, &target])?;
                let eval = id(&[&seed, "eval", &source, &target])?;
                jobs.push(PlannedJob::new(
                    fine.clone(),
                    sleep(durations[1], Some(&pre)),
                    Needs::default(),
                ));
                jobs.push(PlannedJob::new(
                    eval,
                    sleep(durations[2], Some(&fine)),
                    Needs::default(),
                ));
            }
        }
    }
    Ok(jobs)
}

/// Resident and peak memory of this process, in KiB (Linux; 0 elsewhere).
fn memory_kib() -> (u64, u64) {
    (super::status_kib("VmRSS:"), super::status_kib("VmHWM:"))
}

/// What one simulation measured.
#[derive(Debug, Clone)]
pub struct ScaleRun {
    pub jobs: usize,
    pub build_s: f64,
    pub load_s: f64,
    pub simulate_s: f64,
    /// Scheduler calls in the simulation: hellos and reports.
    pub calls: u64,
    pub leases: u64,
    pub makespan_ms: u64,
    pub ideal_ms: f64,
    /// Mean cost of one clock tick with every worker holding a lease.
    pub tick_us: f64,
}

/// Artifacts a simulated worker says it has cached: the most recent ones
/// it fetched or made.
const CACHED: usize = 32;

/// Runs the scheduler over [`matrix_graph`] with `workers` one-slot
/// workers: each free worker asks, naming what it has cached, a lease ends
/// after its job's time, and idle workers stop asking within a step once
/// one of them is told to wait (as a long poll would hold them).
pub fn simulate(args: &ScaleArgs) -> anyhow::Result<ScaleRun> {
    let [p, f, e] = <[u64; 3]>::try_from(args.durations_ms.as_slice())
        .ok()
        .context("--durations-ms: three durations, pre-training, fine-tune, evaluation")?;
    anyhow::ensure!(args.workers > 0, "--workers: at least one");
    let t = Instant::now();
    let plan = matrix_graph(args.tasks, args.seeds, [p, f, e])?;
    let build_s = t.elapsed().as_secs_f64();
    let jobs = plan.len();
    let duration = |job: &JobId| {
        let s = job.as_str();
        if s.contains(".pretrain.") {
            p
        } else if s.contains(".finetune.") {
            f
        } else {
            e
        }
    };
    let t = Instant::now();
    let mut s = Scheduler::new(SchedulerConfig::default(), plan)?;
    let load_s = t.elapsed().as_secs_f64();
    let mut hellos: Vec<Hello> = (0..args.workers)
        .map(|i| super::simulated_hello(i, format!("node-{}", i / 16), 16))
        .collect::<anyhow::Result<_>>()?;
    let mut running: Vec<Option<(u64, JobId, Attempt)>> = vec![None; hellos.len()];
    let (mut now, mut calls, mut leases) = (0u64, 0u64, 0u64);
    let mut tick_us = 0.0;
    let t = Instant::now();
    while !s.finished() {
        for (slot, hello) in running.iter_mut().zip(hellos.iter_mut()) {
            if slot.is_some() {
                continue;
            }
            calls += 1;
            match s.handle(Millis(now), SchedulerEvent::Hello(hello)) {
                Some(LeaseReply::Job(lease)) => {
                    leases += 1;
                    let fetched = lease
                        .spec
                        .inputs()
                        .into_iter()
                        .filter_map(|i| i.hash().cloned());
                    let made = ArtifactHash::of(lease.job.as_str().as_bytes());
                    for hash in fetched.chain([made]) {
                        hello.cached.retain(|h| *h != hash);
                        hello.cached.push(hash);
                    }
                    let over = hello.cached.len().saturating_sub(CACHED);
                    hello.cached.drain(..over);
                    *slot = Some((now + duration(&lease.job), lease.job.clone(), lease.attempt));
                }
                _ => break,
            }
        }
        // Once, with every worker busy: what a tick of the clock costs.
        if tick_us == 0.0 && running.iter().all(Option::is_some) {
            const TICKS: u32 = 200;
            let t = Instant::now();
            for _ in 0..TICKS {
                s.handle(Millis(now), SchedulerEvent::Tick);
            }
            tick_us = t.elapsed().as_secs_f64() * 1e6 / f64::from(TICKS);
        }
        now = running
            .iter()
            .flatten()
            .map(|(end, _, _)| *end)
            .min()
            .context("the simulation stalled: jobs left and none leased")?;
        for slot in running.iter_mut() {
            let Some((_, job, attempt)) = slot.take_if(|(end, _, _)| *end == now) else {
                continue;
            };
            calls += 1;
            let artifact = Some(ArtifactHash::of(job.as_str().as_bytes()));
            s.handle(
                Millis(now),
                SchedulerEvent::Reported {
                    job: &job,
                    attempt,
                    outcome: Outcome::Finished(JobOutput::Sleep { artifact }),
                },
            );
        }
        s.drain_effects();
    }
    let simulate_s = t.elapsed().as_secs_f64();
    let (tasks, seeds) = (f64::from(args.tasks), f64::from(args.seeds));
    let work = seeds * tasks * (p as f64 + tasks * (f + e) as f64);
    let critical = (p + f + e) as f64;
    Ok(ScaleRun {
        jobs,
        build_s,
        load_s,
        simulate_s,
        calls,
        leases,
        makespan_ms: now,
        ideal_ms: critical.max(work / f64::from(args.workers)),
        tick_us,
    })
}

pub fn scale(args: &ScaleArgs) -> anyhow::Result<()> {
    let (rss0, _) = memory_kib();
    let r = simulate(args)?;
    let (rss, peak) = memory_kib();
    println!(
        "{} jobs ({} tasks x {} seeds: pre-train, then fine-tune and evaluate per source and target), {} one-slot workers",
        r.jobs, args.tasks, args.seeds, args.workers
    );
    println!("build the plan      {:>8.2} s", r.build_s);
    println!("load the scheduler  {:>8.2} s", r.load_s);
    println!(
        "memory              {:>8.1} MiB resident after (from {:.1}), peak {:.1} MiB: {:.2} KiB per job",
        rss as f64 / 1024.0,
        rss0 as f64 / 1024.0,
        peak as f64 / 1024.0,
        (peak.saturating_sub(rss0)) as f64 / r.jobs as f64
    );
    println!(
        "simulate            {:>8.2} s: {} leases, {} scheduler calls, {:.0} leases/s, {:.1} us per call",
        r.simulate_s,
        r.leases,
        r.calls,
        r.leases as f64 / r.simulate_s,
        r.simulate_s * 1e6 / r.calls as f64
    );
    println!(
        "clock tick          {:>8.1} us with every worker leased (10 ticks/s: {:.2}% of one core)",
        r.tick_us,
        r.tick_us * 10.0 / 1e4
    );
    println!(
        "simulated makespan  {:>8.2} h, ideal {:.2} h, ideal/makespan {:.3}",
        r.makespan_ms as f64 / 3.6e6,
        r.ideal_ms / 3.6e6,
        r.ideal_ms / r.makespan_ms as f64
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small matrix runs to the end: every job leased once, and the
    /// makespan no shorter than the bound.
    #[test]
    fn a_small_matrix_is_leased_whole() {
        let args = ScaleArgs {
            tasks: 4,
            seeds: 2,
            workers: 5,
            durations_ms: vec![100, 10, 5],
        };
        let r = simulate(&args).unwrap();
        assert_eq!(r.jobs, 2 * (4 + 2 * 16));
        assert_eq!(r.leases, r.jobs as u64);
        assert!(r.makespan_ms as f64 >= r.ideal_ms, "{r:?}");
        let bad = ScaleArgs {
            durations_ms: vec![1, 2],
            ..args
        };
        assert!(
            simulate(&bad)
                .unwrap_err()
                .to_string()
                .contains("three durations")
        );
    }
}
