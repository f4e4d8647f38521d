//! The `ata` command line.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use ata_common::bus::{self, BusArgs, Role};
use ata_common::ids::RunId;
use ata_common::protocol::coordinator_to_worker::StatusReport;
use ata_common::protocol::{Backend, StatusQuery, decode, encode, keys};
use clap::{Parser, Subcommand};

use crate::experiment::Experiment;
use crate::local::WorkerParams;
use crate::server::{self, RunParams, RunSummary};

/// ata: which of your tasks help a new one? Runs the experiments of
/// Affinity-based Task Adaptation across workers over zenoh and logs every
/// result to MCAP.
#[derive(Debug, Parser)]
#[command(name = "ata", version)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run an experiment: plan its jobs, lease them to workers, log
    /// everything into a new run directory.
    Run(RunArgs),
    /// Ask a running coordinator how its run is going.
    Status(StatusArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Dispatch overhead with no-op jobs, and the makespan of a synthetic
    /// 10 x 10 pre-train/fine-tune graph against its ideal schedule.
    Dispatch(crate::bench::DispatchArgs),
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Experiment file (see `experiments/`).
    pub experiment: PathBuf,
    /// Start W workers on this machine (loopback only, no router needed).
    /// Without it, the coordinator waits for workers to connect.
    #[arg(long, value_name = "W")]
    pub local: Option<u32>,
    /// Directory for run directories.
    #[arg(long, default_value = "runs")]
    pub out: PathBuf,
    /// Name of the run (default: the experiment name and the start time).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Backend of the local workers.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// CPU threads per local worker (default: cores / W).
    #[arg(long)]
    pub worker_threads: Option<usize>,
    /// The `ata-worker` binary for local workers (default: beside `ata`).
    #[arg(long)]
    pub worker_bin: Option<PathBuf>,
    /// An extra argument for every local worker (repeatable).
    #[arg(long = "worker-arg", hide = true, allow_hyphen_values = true)]
    pub worker_args: Vec<String>,
    #[command(flatten)]
    pub bus: BusArgs,
}

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    /// A run directory (its `bus.json` says where the coordinator is) or a
    /// run id (then give `--connect`).
    pub run: String,
    /// Print the coordinator's answer as JSON.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Installs the `RUST_LOG`-filtered tracing subscriber on stderr. Under
/// the live status line of `ata run` on a terminal only warnings are shown
/// by default, so that log lines do not tear the status line.
pub fn init_tracing(args: &Args) {
    let live = matches!(args.command, Command::Run(_)) && std::io::stderr().is_terminal();
    ata_common::logging::init(if live { "warn" } else { "info,zenoh=warn" });
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("while starting the async runtime")?;
    match args.command {
        Command::Run(args) => {
            let summary = runtime.block_on(run_experiment(&args))?;
            print_summary(&summary);
            if !summary.failed.is_empty() {
                bail!("{} job(s) failed", summary.failed.len());
            }
            Ok(())
        }
        Command::Status(args) => runtime.block_on(status(&args)),
        Command::Bench {
            command: BenchCommand::Dispatch(args),
        } => runtime.block_on(crate::bench::dispatch(&args)),
    }
}

/// `YYYYMMDD-HHMMSS` (UTC) of a Unix time, for run names.
pub fn timestamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        secs / 3600,
        (secs % 3600) / 60,
        secs % 60
    )
}

pub async fn run_experiment(args: &RunArgs) -> anyhow::Result<RunSummary> {
    let experiment = Experiment::read(&args.experiment)?;
    let plan = crate::plan::plan(&experiment);
    let run = match &args.run_id {
        Some(id) => RunId::new(id.as_str())
            .with_context(|| format!("--run-id {id:?}: use letters, digits, `_`, `-`, `.`"))?,
        None => {
            let now = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            let base = format!("{}-{}", experiment.config.name, timestamp(now));
            let mut name = base.clone();
            let mut n = 2;
            while args.out.join(&name).exists() {
                name = format!("{base}-{n}");
                n += 1;
            }
            RunId::new(name).context("the experiment name does not make a run id")?
        }
    };
    let run_dir = args.out.join(run.as_str());
    if run_dir.join("log-000.mcap").exists() {
        bail!(
            "{} already holds a run; pick another --run-id",
            run_dir.display()
        );
    }
    let local = match args.local {
        Some(0) => bail!("--local needs at least one worker"),
        Some(count) => Some(WorkerParams {
            count,
            binary: match &args.worker_bin {
                Some(path) => path.clone(),
                None => WorkerParams::default_binary()?,
            },
            backend: args.backend,
            threads: args
                .worker_threads
                .unwrap_or_else(|| WorkerParams::threads_for(count)),
            extra_args: args.worker_args.clone(),
        }),
        None => None,
    };
    eprintln!(
        "run {run}: {} jobs, directory {}",
        plan.len(),
        run_dir.display()
    );
    server::run(RunParams {
        experiment,
        plan,
        run,
        run_dir,
        bus: args.bus.clone(),
        local,
        live: std::io::stderr().is_terminal(),
    })
    .await
}

fn print_summary(s: &RunSummary) {
    println!(
        "run {}: {}/{} jobs done, {} failed, {} skipped in {}{}",
        s.run,
        s.done,
        s.total,
        s.failed.len(),
        s.skipped,
        crate::display::fmt_secs(s.wall.as_secs_f64()),
        s.makespan
            .map(|m| format!(" (first lease to last result {:.1} s)", m.as_secs_f64()))
            .unwrap_or_default()
    );
    println!("run log: {}", s.log.display());
    if let Some(table) = transfer_table(&s.outputs) {
        print!("{table}");
    }
    if let Some(table) = affinity_table(&s.outputs) {
        print!("{table}");
    }
    for (job, reason) in &s.failed {
        println!("failed: {job}: {reason}");
    }
}

/// The success rates of `eval.SOURCE.TARGET` jobs as a matrix (sources as
/// rows), with successes/trials in each cell; `None` without such jobs.
pub fn transfer_table(
    outputs: &std::collections::BTreeMap<ata_common::ids::JobId, ata_common::protocol::JobOutput>,
) -> Option<String> {
    use std::collections::{BTreeMap, BTreeSet};
    let mut cells = BTreeMap::new();
    let (mut sources, mut targets) = (BTreeSet::new(), BTreeSet::new());
    for (job, output) in outputs {
        let parts: Vec<&str> = job.as_str().split('.').collect();
        if let (
            ["eval", source, target],
            ata_common::protocol::JobOutput::Evaluate {
                successes, trials, ..
            },
        ) = (parts.as_slice(), output)
        {
            sources.insert(source.to_string());
            targets.insert(target.to_string());
            cells.insert(
                (source.to_string(), target.to_string()),
                (*successes, *trials),
            );
        }
    }
    if cells.is_empty() {
        return None;
    }
    let rows: Vec<&str> = sources.iter().map(String::as_str).collect();
    let cols: Vec<&str> = targets.iter().map(String::as_str).collect();
    Some(matrix(
        "success of the final evaluations (rows: the arm, e.g. the pre-training source; columns: target)",
        &rows,
        &cols,
        |r, c| {
            cells
                .get(&(rows[r].to_owned(), cols[c].to_owned()))
                .map(|(k, n)| format!("{k}/{n}"))
                .unwrap_or_else(|| "-".into())
        },
    ))
}

/// A titled text matrix: row labels in 18 columns, each cell right-aligned
/// to the widest column name (at least 9).
fn matrix(
    title: &str,
    rows: &[&str],
    cols: &[&str],
    cell: impl Fn(usize, usize) -> String,
) -> String {
    let width = cols.iter().map(|c| c.len()).max().unwrap_or(0).max(9);
    let mut out = format!("{title}\n{:<18}", "");
    for c in cols {
        out.push_str(&format!(" {c:>width$}"));
    }
    out.push('\n');
    for (r, label) in rows.iter().enumerate() {
        out.push_str(&format!("{label:<18}"));
        for c in 0..cols.len() {
            out.push_str(&format!(" {:>width$}", cell(r, c)));
        }
        out.push('\n');
    }
    out
}

/// The rows of `affinity.SOURCE` jobs as two matrices (sources as rows):
/// the paper's score and the sign-safe one; `None` without such jobs.
pub fn affinity_table(
    outputs: &std::collections::BTreeMap<ata_common::ids::JobId, ata_common::protocol::JobOutput>,
) -> Option<String> {
    use ata_common::protocol::JobOutput;
    use ata_common::protocol::jobs::AffinityEntry;
    let rows: Vec<(&ata_common::ids::TaskId, &Vec<AffinityEntry>)> = outputs
        .values()
        .filter_map(|o| match o {
            JobOutput::Affinity { source, row } => Some((source, row)),
            _ => None,
        })
        .collect();
    let mut rows = rows;
    let first = rows.first()?;
    let targets: Vec<&str> = first.1.iter().map(|e| e.target.as_str()).collect();
    // Rows in the columns' (the experiment's) order, so the diagonal is one.
    rows.sort_by_key(|(source, _)| {
        targets
            .iter()
            .position(|t| *t == source.as_str())
            .unwrap_or(usize::MAX)
    });
    let labels: Vec<&str> = rows.iter().map(|(source, _)| source.as_str()).collect();
    type Score = fn(&AffinityEntry) -> f64;
    let scores: [(&str, Score); 2] = [
        ("affinity, the paper's 1 - L_after/L_before", |e| e.paper),
        ("affinity, sign-safe (L_before - L_after)/|L_before|", |e| {
            e.sign_safe
        }),
    ];
    let mut out = String::new();
    for (title, score) in scores {
        out.push_str(&matrix(
            &format!("{title} (rows: look-ahead on; columns: target)"),
            &labels,
            &targets,
            |r, c| {
                rows[r]
                    .1
                    .get(c)
                    .map(|e| format!("{:.5}", score(e)))
                    .unwrap_or_else(|| "-".into())
            },
        ));
    }
    Some(out)
}

async fn status(args: &StatusArgs) -> anyhow::Result<()> {
    let as_dir = PathBuf::from(&args.run);
    let mut bus_args = args.bus.clone();
    let run = if as_dir.join("bus.json").exists() {
        let (run, endpoints) = server::read_bus_file(&as_dir)?;
        if bus_args.connect.is_empty() && bus_args.zenoh_config.is_none() {
            bus_args.connect = endpoints;
        }
        run
    } else {
        RunId::new(args.run.as_str()).with_context(|| {
            format!(
                "{:?} is neither a run directory (no bus.json) nor a run id",
                args.run
            )
        })?
    };
    let session = bus::open(bus::config(&bus_args, Role::Probe)?)
        .await
        .with_context(|| format!("while connecting to {:?}", bus_args.connect))?;
    let reply = bus::query(
        &session,
        &keys::status(&run),
        encode(&StatusQuery::default(), &[]),
        Duration::from_secs(3),
    )
    .await?;
    let _ = session.close().await;
    let Some(bytes) = reply else {
        bail!("no coordinator of run {run} answered (is it still running?)");
    };
    let (report, _): (StatusReport, _) = decode(&bytes)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    print_status(&report);
    Ok(())
}

fn print_status(r: &StatusReport) {
    let total: u32 = r.jobs.values().sum();
    let states: Vec<String> = r.jobs.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!(
        "run {} ({}): {total} jobs: {}; running {}{}",
        r.run,
        r.experiment,
        states.join(", "),
        crate::display::fmt_secs(r.elapsed_s),
        r.eta_s
            .map(|e| format!(", about {} left", crate::display::fmt_secs(e)))
            .unwrap_or_default()
    );
    for w in &r.workers {
        let jobs: Vec<&str> = w.jobs.iter().map(|j| j.as_str()).collect();
        println!(
            "  worker {:<20} {:<5} {:<5} {}",
            w.worker.as_str(),
            w.backend,
            if w.alive { "alive" } else { "lost" },
            if jobs.is_empty() {
                "idle".to_owned()
            } else {
                jobs.join(", ")
            }
        );
    }
    for f in &r.failures {
        println!(
            "  failed {} attempt {}: {} (log: {})",
            f.job, f.attempt, f.message, f.log
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps() {
        assert_eq!(timestamp(0), "19700101-000000");
        // 2026-12-12 14:15:03 UTC
        assert_eq!(timestamp(1_797_084_903), "20261212-141503");
        assert_eq!(timestamp(951_782_400), "20000229-000000");
    }

    #[test]
    fn transfer_table_lays_out_sources_by_targets() {
        use ata_common::ids::JobId;
        use ata_common::protocol::JobOutput;
        let mut outputs = std::collections::BTreeMap::new();
        for (s, t, k) in [
            ("milk", "milk", 9),
            ("milk", "butter", 3),
            ("butter", "milk", 1),
        ] {
            outputs.insert(
                JobId::from_parts(&["eval", s, t]).unwrap(),
                JobOutput::Evaluate {
                    successes: k,
                    trials: 10,
                    mean_steps: 50.0,
                },
            );
        }
        let table = transfer_table(&outputs).unwrap();
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 4, "{table}");
        assert!(
            lines[2].starts_with("butter") && lines[2].contains(" -") && lines[2].ends_with("1/10"),
            "{table}"
        );
        assert!(
            lines[3].contains("3/10") && lines[3].ends_with("9/10"),
            "{table}"
        );
        assert_eq!(transfer_table(&std::collections::BTreeMap::new()), None);
    }

    #[test]
    fn run_args_parse() {
        let args = Args::try_parse_from([
            "ata",
            "run",
            "e.toml",
            "--local",
            "2",
            "--listen",
            "tcp/127.0.0.1:0",
        ])
        .unwrap();
        let Command::Run(run) = args.command else {
            panic!()
        };
        assert_eq!(run.local, Some(2));
        assert_eq!(run.bus.listen, vec!["tcp/127.0.0.1:0".to_owned()]);
        assert!(Args::try_parse_from(["ata", "run"]).is_err());
        assert!(Args::try_parse_from(["ata", "run", "e.toml", "--local", "x"]).is_err());
    }
}
