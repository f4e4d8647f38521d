//! The `ata` command line's arguments: every command and flag with its
//! help text (`every_flag_and_command_has_help_text` keeps them all
//! documented). What each command does is in `mod.rs`.

use super::*;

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
    /// everything into a new run directory. SIGTERM or Ctrl-C stops it
    /// after the leased jobs deliver (nothing more is leased); a second
    /// signal stops at once.
    Run(RunArgs),
    /// Go on with a run whose coordinator stopped (killed, crashed): its
    /// state from the run log, finished jobs kept, the rest re-queued,
    /// running workers' results accepted. Refused by a build that plans the
    /// logged jobs otherwise (use `ata run --reuse` then).
    Resume(ResumeArgs),
    /// Print the jobs an experiment plans, without running anything: a
    /// count per kind, or every job as the run log records it (`--json`).
    Plan(PlanArgs),
    /// Ask a running coordinator how its run is going.
    Status(StatusArgs),
    /// Write the paper's tables and figures of a run (Markdown and SVG)
    /// from its run log.
    Report(ReportArgs),
    /// Rebuild a run's report from MCAP segments alone, and optionally
    /// play the logged messages again at their original pace: on the bus
    /// (`--publish`) or to Foxglove (`--foxglove`).
    Replay(ReplayArgs),
    /// A run's results as flat CSV files (results, training curves,
    /// affinity rows), one row per record, for a spreadsheet or pandas.
    Export(ExportArgs),
    /// A zenoh router for runs spread over machines: coordinator and
    /// workers connect to it (`--connect`) and it routes between them. The
    /// same security rules as `ata run --listen`. Runs until SIGTERM or
    /// Ctrl-C.
    Router(RouterArgs),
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
    /// A finished run's jobs replayed through the scheduler on a fake
    /// clock, each taking its logged time, with this build's leasing and
    /// with depth first to the end, against the even share of the work.
    Schedule(crate::bench::ScheduleArgs),
    /// The scheduler alone on a transfer matrix's graph at cluster scale
    /// (100 tasks x 5 seeds: 100,500 jobs, 1,024 workers) on a fake clock:
    /// plan and load time, memory per job, leases per second.
    Scale(crate::bench::ScaleArgs),
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Experiment file (see `experiments/`).
    pub experiment: PathBuf,
    /// Directory for run directories.
    #[arg(long, default_value = "runs")]
    pub out: PathBuf,
    /// Name of the run (default: the experiment name and the start time).
    #[arg(long)]
    pub run_id: Option<String>,
    #[command(flatten)]
    pub workers: LocalArgs,
    #[command(flatten)]
    pub bus: BusArgs,
    /// Serve the run log live on a Foxglove WebSocket server at HOST:PORT
    /// (e.g. 127.0.0.1:8765; port 0 picks one): open it in Foxglove with
    /// deploy/foxglove-layout.json.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// Take the finished jobs of an earlier run instead of running them
    /// again, wherever they are the same job (same id, spec and
    /// dependencies, every dependency taken too), with their artifacts:
    /// re-evaluate a run's policies with more rollouts, or add an affinity
    /// method, without training anything twice. The new run's log holds
    /// the taken results, so it stands alone.
    #[arg(long, value_name = "EARLIER_RUN_DIR")]
    pub reuse: Option<PathBuf>,
    /// The arithmetic of the training and affinity jobs (and from
    /// numerics 6 of the evaluations), 1 to this
    /// build's newest (default: the `--reuse` run's, else the newest):
    /// numerics 1 computes what the builds before numerics versions
    /// computed, so a run they started can be re-run or extended with the
    /// same numbers.
    #[arg(long, value_name = "N", value_parser = Numerics::parse_known)]
    pub numerics: Option<Numerics>,
}

#[derive(Debug, clap::Args)]
pub struct ResumeArgs {
    /// The run directory of the stopped run.
    pub run_dir: PathBuf,
    #[command(flatten)]
    pub workers: LocalArgs,
    /// Where to listen (default: where the stopped coordinator listened,
    /// from RUN_DIR/bus.json, so its workers reconnect by themselves).
    #[command(flatten)]
    pub bus: BusArgs,
    /// Serve the new segment live on a Foxglove WebSocket server at
    /// HOST:PORT, as `ata run --foxglove`.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
}

/// Workers started on this machine.
#[derive(Debug, Clone, clap::Args)]
pub struct LocalArgs {
    /// Start W workers on this machine (loopback only, no router needed).
    /// Without it, the coordinator waits for workers to connect.
    #[arg(long, value_name = "W")]
    pub local: Option<u32>,
    /// Backend of the local workers.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// CPU threads per local worker (default: cores / W).
    #[arg(long)]
    pub worker_threads: Option<usize>,
    /// Jobs each local worker runs at once, sharing its threads: with
    /// `--local 1 --worker-slots 2` a job alone has every core for its
    /// parallel parts (rollouts, kernels), two jobs share them.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub worker_slots: u32,
    /// The `ata-worker` binary for local workers (default: beside `ata`).
    #[arg(long)]
    pub worker_bin: Option<PathBuf>,
    /// An extra argument for every local worker (repeatable).
    #[arg(long = "worker-arg", hide = true, allow_hyphen_values = true)]
    pub worker_args: Vec<String>,
}

impl LocalArgs {
    pub fn params(&self) -> anyhow::Result<Option<WorkerParams>> {
        Ok(match self.local {
            Some(0) => bail!("--local needs at least one worker"),
            Some(count) => Some(WorkerParams {
                count,
                binary: match &self.worker_bin {
                    Some(path) => path.clone(),
                    None => WorkerParams::default_binary()?,
                },
                backend: self.backend,
                threads: self
                    .worker_threads
                    .unwrap_or_else(|| WorkerParams::threads_for(count)),
                slots: self.worker_slots,
                extra_args: self.worker_args.clone(),
            }),
            None => None,
        })
    }
}

#[derive(Debug, clap::Args)]
pub struct PlanArgs {
    /// Experiment file (see `experiments/`)
    pub experiment: PathBuf,
    /// One JSON line per planned job (id, kind, dependencies, spec), as
    /// the run log's `/job/plan` records it: diff two builds' plans.
    #[arg(long)]
    pub json: bool,
    /// What `ata run --reuse EARLIER_RUN_DIR` would take from that run:
    /// per kind, how many jobs it would not run again (with `--json`, only
    /// the jobs left to run are printed).
    #[arg(long, value_name = "EARLIER_RUN_DIR")]
    pub reuse: Option<PathBuf>,
    /// The arithmetic of the training and affinity jobs (and from
    /// numerics 6 of the evaluations), 1 to this
    /// build's newest (default: the `--reuse` run's, else the newest):
    /// numerics 1 computes what the builds before numerics versions
    /// computed, so a run they started can be re-run or extended with the
    /// same numbers.
    #[arg(long, value_name = "N", value_parser = Numerics::parse_known)]
    pub numerics: Option<Numerics>,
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

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// A run directory (all its `log-*.mcap` segments are read) or one
    /// MCAP segment.
    pub run: PathBuf,
    /// Write `results.csv`, `curves.csv` and `affinity.csv` into this
    /// directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub csv: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct RouterArgs {
    /// Where to listen (`--listen`, default tcp/127.0.0.1:7447), or a
    /// zenoh configuration (`--zenoh-config`, e.g. deploy/zenohd.json5 or
    /// the secure config's).
    #[command(flatten)]
    pub bus: BusArgs,
}

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// A run directory (all its `log-*.mcap` segments are read) or one
    /// MCAP segment.
    pub run: PathBuf,
    /// Where to write `report.md` and the figures (default: RUN_DIR/report).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write a PNG copy of every figure beside its SVG, at twice its
    /// size, its labels in this machine's fonts (for slides and papers).
    #[arg(long)]
    pub png: bool,
}

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// MCAP segments of one run (no artifact store or run directory needed).
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Where to write the report (default: `replay/` beside the first log).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Re-emit every logged message on the bus, under
    /// `ata/RUN/replay/TOPIC`, spaced by their log times.
    #[arg(long)]
    pub publish: bool,
    /// Play the logged messages to Foxglove on a WebSocket server at
    /// HOST:PORT, spaced by their log times (at --speed), from the moment
    /// a client subscribes.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// With --publish or --foxglove: play this many times faster (0: as
    /// fast as possible).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    #[command(flatten)]
    pub bus: BusArgs,
}
