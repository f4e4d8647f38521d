//! The `ata` command line: what each command does (the arguments are in
//! `args.rs`).
//!
//! Past 500 lines with its unit tests (about 460 without): the commands
//! share their printing of plans, summaries and status, kept beside them.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use ata_common::bus::{self, BusArgs, Role};
use ata_common::ids::RunId;
use ata_common::protocol::coordinator_to_worker::StatusReport;
use ata_common::protocol::jobs::Numerics;
use ata_common::protocol::{Backend, StatusQuery, decode, encode, keys};
use clap::{Parser, Subcommand};

use crate::experiment::Experiment;
use crate::local::WorkerParams;
use crate::report::RunRecord;
use crate::server::{self, RunParams, RunSummary};

mod args;
pub use args::*;

/// Installs the `RUST_LOG`-filtered tracing subscriber on stderr. Under
/// the live status line of `ata run` on a terminal only warnings are shown
/// by default, so that log lines do not tear the status line.
pub fn init_tracing(args: &Args) {
    let live = matches!(args.command, Command::Run(_) | Command::Resume(_))
        && std::io::stderr().is_terminal();
    // Zenoh's own line for a client its access-control list denies stays
    // visible (a refused login is logged by the client that tried it; the
    // router logs it only at debug, with every accepted link).
    const REFUSALS: &str = "zenoh::net::routing::interceptor::access_control=info";
    // resvg skips the zero-height bars of a 0.00 rate with a warning each.
    const RASTER: &str = "usvg=error";
    let filter = if live {
        format!("warn,{REFUSALS},{RASTER}")
    } else {
        format!("info,zenoh=warn,{REFUSALS},{RASTER}")
    };
    ata_common::logging::init(&filter);
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("while starting the async runtime")?;
    match args.command {
        Command::Run(args) => finish(runtime.block_on(run_experiment(&args))?),
        Command::Resume(args) => match runtime.block_on(resume_run(&args))? {
            Some(ran) => finish(ran),
            None => Ok(()),
        },
        Command::Plan(args) => {
            let mut experiment = Experiment::read(&args.experiment)?;
            let donor = match &args.reuse {
                Some(dir) => Some(crate::reuse::Donor::read(dir)?),
                None => None,
            };
            experiment.numerics = numerics_for(args.numerics, donor.as_ref())?;
            print!("{}", plan_text(&experiment, args.json, donor.as_ref())?);
            Ok(())
        }
        Command::Status(args) => runtime.block_on(status(&args)),
        Command::Report(args) => {
            let segments = run_segments(&args.run)?;
            let out = match &args.out {
                Some(out) => out.clone(),
                None if args.run.is_dir() => args.run.join("report"),
                None => args.run.with_file_name("report"),
            };
            write_report(&RunRecord::from_logs(&segments)?, &out, args.png)
        }
        Command::Replay(args) => {
            let record = RunRecord::from_logs(&args.logs)?;
            let out = args
                .out
                .clone()
                .unwrap_or_else(|| args.logs[0].with_file_name("replay"));
            write_report(&record, &out, false)?;
            if let Some(addr) = &args.foxglove {
                runtime.block_on(crate::replay::to_foxglove(&args.logs, args.speed, addr))?;
            }
            if args.publish {
                runtime.block_on(crate::replay::publish(&args.logs, args.speed, &args.bus))?;
            }
            Ok(())
        }
        Command::Export(args) => {
            let count = crate::export::write_csv(&run_segments(&args.run)?, &args.csv)?;
            println!(
                "exported {count} results to {}",
                args.csv.join("results.csv").display()
            );
            Ok(())
        }
        Command::Router(args) => runtime.block_on(router(&args)),
        Command::Bench {
            command: BenchCommand::Dispatch(args),
        } => runtime.block_on(crate::bench::dispatch(&args)),
        Command::Bench {
            command: BenchCommand::Schedule(args),
        } => crate::bench::schedule(&args),
        Command::Bench {
            command: BenchCommand::Scale(args),
        } => crate::bench::scale(&args),
    }
}

/// `ata plan`: the planned jobs, counted by kind or as JSON lines.
fn plan_text(
    experiment: &Experiment,
    json: bool,
    donor: Option<&crate::reuse::Donor>,
) -> anyhow::Result<String> {
    let mut plan = crate::plan::plan(experiment);
    // With an earlier run: what it would give, the arms its affinities make
    // possible included, as `ata run --reuse` takes it.
    let taken: std::collections::BTreeSet<ata_common::ids::JobId> = match donor {
        Some(donor) => {
            let mut scheduler =
                crate::scheduler::Scheduler::new(experiment.scheduler_config(), plan)
                    .context("while planning the experiment")?;
            let taken = crate::reuse::take(&mut scheduler, experiment, donor)?;
            let rerun = scheduler.reopen_missing(|h| donor.holds(h));
            plan = scheduler.planned().into_iter().cloned().collect();
            taken
                .into_iter()
                .map(|r| r.job)
                .filter(|j| !rerun.contains(j))
                .collect()
        }
        None => Default::default(),
    };
    let mut out = String::new();
    if json {
        for job in plan.iter().filter(|j| !taken.contains(j.id())) {
            out.push_str(&serde_json::to_string(&job.logged())?);
            out.push('\n');
        }
        return Ok(out);
    }
    let mut kinds: std::collections::BTreeMap<&str, (usize, usize)> = Default::default();
    for job in &plan {
        let entry = kinds.entry(job.spec().kind()).or_default();
        entry.0 += 1;
        entry.1 += usize::from(taken.contains(job.id()));
    }
    out.push_str(&format!(
        "{}: {} jobs for seeds {:?}\n",
        experiment.config.name,
        plan.len(),
        experiment.seeds
    ));
    for (kind, (n, t)) in kinds {
        match donor {
            Some(_) => out.push_str(&format!("  {kind:<9} {n} ({t} reused)\n")),
            None => out.push_str(&format!("  {kind:<9} {n}\n")),
        }
    }
    if let Some(donor) = donor {
        out.push_str(&format!(
            "{} of {} jobs would be taken from run {}, {} run\n",
            taken.len(),
            plan.len(),
            donor.run,
            plan.len() - taken.len()
        ));
    }
    // The arms of a seed whose affinities were taken are planned above.
    let affinity_to_run = plan
        .iter()
        .any(|j| j.spec().kind() == "affinity" && !taken.contains(j.id()));
    if experiment.paper().is_some_and(|p| p.ata.is_some()) && affinity_to_run {
        out.push_str(
            "and, during the run, ATA's arms: planned once a seed's affinity matrix is complete, as they depend on its ranking\n",
        );
    }
    Ok(out)
}

/// The log segments of a run directory, or the one segment given.
fn run_segments(run: &std::path::Path) -> anyhow::Result<Vec<PathBuf>> {
    if run.is_dir() {
        crate::runlog::segments(run)
    } else if run.is_file() {
        Ok(vec![run.to_owned()])
    } else {
        bail!("{} is neither a run directory nor a run log", run.display())
    }
}

/// `ata router`: a router session that only routes, until SIGTERM/Ctrl-C.
async fn router(args: &RouterArgs) -> anyhow::Result<()> {
    let session = bus::open(bus::config(&args.bus, Role::Router)?).await?;
    let endpoints = bus::endpoints(&session).await;
    tracing::info!(endpoints = ?endpoints, zid = %session.zid(), "router listening");
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("while installing SIGTERM")?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    tracing::info!("router stopping");
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("while closing the router session: {e}"))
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

/// What a coordinator's run leaves: its experiment, its summary, and the
/// run directory's lock, held until the report is written.
pub type Ran = (Experiment, RunSummary, crate::lock::RunLock);

/// The end of `ata run` and `ata resume`: the summary, the report, and a
/// failure exit status when a job failed for good.
fn finish((experiment, summary, _lock): Ran) -> anyhow::Result<()> {
    print_summary(&summary);
    // From the log, as `ata report` reads it: one way to a report.
    let record = RunRecord::from_logs(&crate::runlog::segments(&summary.run_dir)?)?;
    anyhow::ensure!(
        record.experiment.text == experiment.text
            && record.outputs.keys().eq(summary.outputs.keys()),
        "the run log of {} does not hold the results this coordinator accepted",
        summary.run_dir.display()
    );
    write_report(&record, &summary.run_dir.join("report"), false)?;
    if !summary.failed.is_empty() {
        bail!("{} job(s) failed", summary.failed.len());
    }
    Ok(())
}

/// Writes the report of `record` into `out` and prints where; a synthetic
/// experiment has none.
fn write_report(record: &RunRecord, out: &std::path::Path, png: bool) -> anyhow::Result<()> {
    match crate::report::build(record) {
        Some(report) => {
            let path = report.write(out)?;
            println!("report: {}", path.display());
            if png {
                let n = report.write_png(out)?;
                println!("{n} PNG figures beside it");
            }
        }
        None => println!(
            "no report: {} is a synthetic experiment",
            record.experiment.config.name
        ),
    }
    Ok(())
}

/// The numerics a new run plans: `--numerics`, else those of the run it
/// reuses (so that run's jobs are the same computation), else this build's
/// newest.
fn numerics_for(
    asked: Option<Numerics>,
    donor: Option<&crate::reuse::Donor>,
) -> anyhow::Result<Numerics> {
    match (asked, donor) {
        (Some(n), _) => Ok(n),
        (None, Some(donor)) => donor.numerics(),
        (None, None) => Ok(Numerics::CURRENT),
    }
}

pub async fn run_experiment(args: &RunArgs) -> anyhow::Result<Ran> {
    let mut experiment = Experiment::read(&args.experiment)?;
    let reuse = match &args.reuse {
        Some(dir) => Some(crate::reuse::Donor::read(dir)?),
        None => None,
    };
    experiment.numerics = numerics_for(args.numerics, reuse.as_ref())?;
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
    // Before anything in the directory is read or written.
    let lock = crate::lock::RunLock::acquire(&run_dir, "run")?;
    if run_dir.join("log-000.mcap").exists() {
        bail!(
            "{} already holds a run; pick another --run-id",
            run_dir.display()
        );
    }
    let local = args.workers.params()?;
    eprintln!(
        "run {run}: {} jobs, directory {}",
        plan.len(),
        run_dir.display()
    );
    let summary = server::run(RunParams {
        experiment: experiment.clone(),
        plan,
        run,
        run_dir,
        bus: args.bus.clone(),
        local,
        live: std::io::stderr().is_terminal(),
        resume: None,
        reuse,
        foxglove: args.foxglove.clone(),
    })
    .await?;
    Ok((experiment, summary, lock))
}

/// `ata resume`: a new coordinator for a stopped run, in a new segment of
/// its log; finished jobs are not run again. A finished run is left as it
/// is (its report rebuilt if missing): `None`, and a supervisor may start
/// this blindly.
pub async fn resume_run(args: &ResumeArgs) -> anyhow::Result<Option<Ran>> {
    if !args.run_dir.join("log-000.mcap").is_file() {
        bail!("{} holds no run (no log-000.mcap)", args.run_dir.display());
    }
    // Before anything in the directory is read or written.
    let lock = crate::lock::RunLock::acquire(&args.run_dir, "resume")?;
    let stopped = crate::resume::StoppedRun::read(&args.run_dir)?;
    if let Some(total) = stopped.finished()? {
        println!(
            "run {} is finished: all {total} jobs have a result; nothing to resume, nothing written",
            stopped.run
        );
        let report = args.run_dir.join("report");
        if !report.join("report.md").is_file() {
            let record = RunRecord::from_logs(&crate::runlog::segments(&args.run_dir)?)?;
            write_report(&record, &report, false)?;
        }
        drop(lock);
        return Ok(None);
    }
    for (path, reason) in &stopped.cuts {
        eprintln!(
            "{} was cut short ({reason}): read every whole message before the cut",
            path.display()
        );
        // A whole file of what was read, for readers that stop at a cut;
        // the resume does not depend on it.
        match crate::runlog::seal_cut_segment(path) {
            Ok(Some(kept)) => eprintln!(
                "sealed {}: its {kept} messages in a whole MCAP file; the cut original is {}.cut",
                path.display(),
                path.display()
            ),
            Ok(None) => {}
            Err(err) => eprintln!("could not seal {}: {err:#}", path.display()),
        }
    }
    let mut bus = args.bus.clone();
    if bus.listen.is_empty() && bus.zenoh_config.is_none() {
        match crate::runlog::BusFile::read(&args.run_dir) {
            Ok((_, endpoints)) if !endpoints.is_empty() => bus.listen = endpoints,
            _ => {}
        }
    }
    let plan = crate::plan::plan(&stopped.experiment);
    eprintln!(
        "resuming run {}: {} results already logged, writing segment {}",
        stopped.run,
        stopped.resume.results.len(),
        stopped.resume.segment
    );
    let experiment = stopped.experiment.clone();
    let summary = server::run(RunParams {
        experiment: stopped.experiment,
        plan,
        run: stopped.run,
        run_dir: args.run_dir.clone(),
        bus,
        local: args.workers.params()?,
        live: std::io::stderr().is_terminal(),
        resume: Some(stopped.resume),
        reuse: None,
        foxglove: args.foxglove.clone(),
    })
    .await?;
    Ok(Some((experiment, summary, lock)))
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
    if let Some(u) = &s.usage {
        println!(
            "core utilisation {:.2}: {:.0} busy core-seconds over {} core(s) x {:.1} s",
            u.utilisation, u.busy_core_s, u.cores, u.makespan_s
        );
    }
    println!("run log: {}", s.log.display());
    for (job, reason) in &s.failed {
        println!("failed: {job}: {reason}");
    }
}

async fn status(args: &StatusArgs) -> anyhow::Result<()> {
    let as_dir = PathBuf::from(&args.run);
    let mut bus_args = args.bus.clone();
    if as_dir.is_dir() {
        match crate::lock::holder(&as_dir) {
            Some(holder) => println!("held by {holder}"),
            None => println!("no coordinator holds {}", as_dir.display()),
        }
    }
    let run = if as_dir.join("bus.json").exists() {
        let (run, endpoints) = crate::runlog::BusFile::read(&as_dir)?;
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
    if r.remade > 0 {
        println!(
            "  {} finished jobs made again: artifacts they made were missing or damaged",
            r.remade
        );
    }
    for w in &r.workers {
        let jobs: Vec<&str> = w.jobs.iter().map(|j| j.as_str()).collect();
        println!(
            "  worker {:<20} {:<5} {:<5} {}",
            w.worker.as_str(),
            w.backend.to_string(),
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
    fn every_flag_and_command_has_help_text() {
        use clap::CommandFactory;
        let missing = ata_common::cli::undocumented(&Args::command());
        assert!(missing.is_empty(), "no help text: {missing:?}");
    }

    /// `ata plan --json` is the plan the run log would record, line by
    /// line; the summary counts it by kind.
    #[test]
    fn plan_prints_every_job_the_run_would_plan() {
        let experiment =
            Experiment::parse(include_str!("../../../experiments/quick.toml")).unwrap();
        let plan = crate::plan::plan(&experiment);
        let json = plan_text(&experiment, true, None).unwrap();
        let lines: Vec<ata_common::runlog::JobPlanned> = json
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(
            lines,
            plan.iter().map(|j| j.logged().clone()).collect::<Vec<_>>()
        );
        let summary = plan_text(&experiment, false, None).unwrap();
        assert!(
            summary.starts_with(&format!("quick: {} jobs for seeds", plan.len())),
            "{summary}"
        );
        let counted: usize = summary
            .lines()
            .skip(1)
            .filter_map(|l| l.split_whitespace().nth(1)?.parse::<usize>().ok())
            .sum();
        assert_eq!(counted, plan.len(), "{summary}");
        assert!(summary.contains("ATA's arms"), "{summary}");
    }

    #[test]
    fn timestamps() {
        assert_eq!(timestamp(0), "19700101-000000");
        // 2026-12-12 14:15:03 UTC
        assert_eq!(timestamp(1_797_084_903), "20261212-141503");
        assert_eq!(timestamp(951_782_400), "20000229-000000");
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
        assert_eq!(run.workers.local, Some(2));
        assert_eq!(run.bus.listen, vec!["tcp/127.0.0.1:0".to_owned()]);
        assert!(Args::try_parse_from(["ata", "run"]).is_err());
        assert!(Args::try_parse_from(["ata", "run", "e.toml", "--local", "x"]).is_err());
    }
}
