//! `ata bench dispatch`: what the orchestrator costs per job, and how close
//! a dependency graph of fixed-duration jobs comes to its ideal schedule;
//! `ata bench schedule`: a logged run's jobs replayed through the
//! scheduler; `ata bench scale`: the scheduler alone on a 100k-job graph.

mod scale;
mod schedule;
pub use scale::{ScaleArgs, scale};
pub use schedule::{ScheduleArgs, schedule};

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use ata_common::bus::BusArgs;
use ata_common::ids::RunId;
use ata_common::protocol::Backend;

use crate::experiment::Experiment;
use crate::local::WorkerParams;
use crate::server::{self, RunParams, RunSummary};

#[derive(Debug, clap::Args)]
pub struct DispatchArgs {
    /// No-op jobs per overhead measurement.
    #[arg(long, default_value_t = 2000)]
    pub jobs: u32,
    /// Worker counts of the overhead measurement.
    #[arg(long, value_delimiter = ',', default_value = "1,4")]
    pub workers: Vec<u32>,
    /// Slots of each worker (jobs it runs at once).
    #[arg(long, default_value_t = 1)]
    pub slots: u32,
    /// Workers for the 10 x 10 graph.
    #[arg(long, default_value_t = 4)]
    pub graph_workers: u32,
    /// Duration of each of the graph's 10 pre-training jobs.
    #[arg(long, default_value_t = 1000)]
    pub pretrain_ms: u64,
    /// Duration of each of its 100 fine-tuning jobs.
    #[arg(long, default_value_t = 500)]
    pub finetune_ms: u64,
    /// Where the benchmark's run directories go (default: a temporary one).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The `ata-worker` binary (default: beside `ata`).
    #[arg(long)]
    pub worker_bin: Option<PathBuf>,
}

/// Lower bound of the makespan of `sources` jobs of `p` each, every one
/// followed by `targets` jobs of `f`, on `w` workers: the critical path or
/// the total work spread evenly, whichever is longer. The greedy schedule
/// reaches it for the default sizes (every worker busy from start to end).
pub fn ideal_makespan(sources: u32, targets: u32, p: f64, f: f64, w: u32) -> f64 {
    let total = f64::from(sources) * p + f64::from(sources * targets) * f;
    let critical = p + if targets > 0 { f } else { 0.0 };
    critical.max(total / f64::from(w.max(1)))
}

/// A field of this process's `/proc/self/status` in KiB (`VmRSS:`,
/// `VmHWM:`); 0 off Linux.
fn status_kib(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// The hello of simulated one-slot worker `i` of `host`, with nothing
/// cached.
fn simulated_hello(
    i: u32,
    host: String,
    cores: u32,
) -> anyhow::Result<ata_common::protocol::Hello> {
    Ok(ata_common::protocol::Hello {
        worker: ata_common::ids::WorkerId::new(format!("w{i}"))
            .context("a simulated worker's id")?,
        incarnation: ata_common::ids::Incarnation(u64::from(i) + 1),
        host,
        cores,
        pid: i,
        backend: Backend::Cpu,
        device: None,
        arithmetic: None,
        free_slots: 1,
        cached: Vec::new(),
        holding: Vec::new(),
    })
}

async fn synthetic_run(
    args: &DispatchArgs,
    dir: &std::path::Path,
    name: &str,
    toml: String,
    workers: u32,
) -> anyhow::Result<RunSummary> {
    let experiment = Experiment::parse(&toml).map_err(|e| anyhow::anyhow!("{e}"))?;
    let plan = crate::plan::plan(&experiment);
    let run = RunId::new(name).context("bench run id")?;
    let binary = match &args.worker_bin {
        Some(p) => p.clone(),
        None => WorkerParams::default_binary()?,
    };
    let summary = server::run(RunParams {
        experiment,
        plan,
        run,
        run_dir: dir.join(name),
        bus: BusArgs::default(),
        local: Some(WorkerParams {
            count: workers,
            binary,
            backend: Backend::Cpu,
            threads: 1,
            slots: args.slots,
            extra_args: Vec::new(),
        }),
        live: false,
        resume: None,
        reuse: None,
        foxglove: None,
    })
    .await?;
    anyhow::ensure!(
        summary.done == summary.total,
        "benchmark run {name}: only {}/{} jobs done",
        summary.done,
        summary.total
    );
    Ok(summary)
}

pub async fn dispatch(args: &DispatchArgs) -> anyhow::Result<()> {
    let tmp = tempfile::tempdir().context("while making a temporary directory")?;
    let dir = args.out.clone().unwrap_or_else(|| tmp.path().to_owned());
    println!(
        "no-op jobs ({} per run): first lease to last result",
        args.jobs
    );
    println!(
        "{:>8} {:>6} {:>10} {:>10} {:>16} {:>12} {:>14}",
        "workers", "slots", "seconds", "jobs/s", "overhead/job", "log B/job", "peak RSS MiB"
    );
    for &w in &args.workers {
        let toml = format!(
            "name = \"noop\"\nseed = 0\n[synthetic]\nsources = {}\ntargets = 0\npretrain_ms = 0\nfinetune_ms = 0\n",
            args.jobs
        );
        let s = synthetic_run(args, &dir, &format!("noop-w{w}"), toml, w).await?;
        let secs = s.makespan.unwrap_or(s.wall).as_secs_f64();
        // Each worker spends this long per job: all of it is overhead,
        // the jobs do nothing.
        let slots = w * args.slots;
        let overhead = secs * f64::from(slots) / f64::from(args.jobs);
        let log_bytes: u64 = std::fs::read_dir(&s.run_dir)
            .with_context(|| format!("while reading {}", s.run_dir.display()))?
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with("log-"))
            .filter_map(|e| e.metadata().ok())
            .map(|m| m.len())
            .sum();
        println!(
            "{w:>8} {slots:>6} {secs:>10.2} {:>10.0} {:>13.3} ms {:>12.0} {:>14.1}",
            f64::from(args.jobs) / secs,
            overhead * 1e3,
            log_bytes as f64 / f64::from(args.jobs),
            status_kib("VmHWM:") as f64 / 1024.0
        );
    }
    let (p, f, w) = (args.pretrain_ms, args.finetune_ms, args.graph_workers);
    let toml = format!(
        "name = \"graph\"\nseed = 0\n[synthetic]\nsources = 10\ntargets = 10\npretrain_ms = {p}\nfinetune_ms = {f}\nartifact_bytes = 65536\n"
    );
    let s = synthetic_run(args, &dir, &format!("graph-w{w}"), toml, w).await?;
    let measured = s.makespan.unwrap_or(s.wall).as_secs_f64();
    let ideal = ideal_makespan(10, 10, p as f64 / 1e3, f as f64 / 1e3, w);
    println!();
    println!(
        "10 x 10 graph (10 pre-trains of {p} ms, 100 fine-tunes of {f} ms, 64 KiB artifacts) on {w} workers:"
    );
    println!(
        "makespan {measured:.2} s, ideal {ideal:.2} s, ideal/measured {:.3} (wall with worker start-up {:.2} s)",
        ideal / measured,
        s.wall.as_secs_f64()
    );
    drop(tmp);
    tokio::time::sleep(Duration::from_millis(10)).await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ideal_is_the_longer_bound() {
        assert!((ideal_makespan(10, 10, 1.0, 0.5, 4) - 15.0).abs() < 1e-9);
        assert!((ideal_makespan(1, 1, 1.0, 0.5, 100) - 1.5).abs() < 1e-9);
        assert!((ideal_makespan(8, 0, 1.0, 0.0, 4) - 2.0).abs() < 1e-9);
    }
}
