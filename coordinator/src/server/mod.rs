//! The coordinator's bus loop: queryables for leases, reports, uploads,
//! downloads and status; liveliness of workers; progress; the clock. It
//! feeds the pure [`Scheduler`] and writes what it decides to the run log.
//! Here the select loop; the run's set-up is in `setup.rs`, what each
//! message does in `handlers.rs`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use ata_common::bus::{self, BusArgs, Role};
use ata_common::ids::{ArtifactHash, JobId, RunId, WorkerId};
use ata_common::protocol::coordinator_to_worker::{FailureStatus, StatusReport, WorkerStatus};
use ata_common::protocol::jobs::{JobOutput, RolloutRecording};
use ata_common::protocol::{
    Hello, LeaseReply, Outcome, PROTOCOL_VERSION, ProtocolError, Report, ReportAck, StatusQuery,
    Upload, UploadAck, decode, encode, keys, version_of,
};
use ata_common::runlog::{
    CurveRecord, JobEvent, JobResult, RunManifest, WorkerEvent, WorkerEventKind,
};
use ata_common::usage::{CoreUsage, UsageTally};
use tokio::sync::mpsc;
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use crate::display::{Display, Pace};
use crate::experiment::Experiment;
use crate::local::{LocalWorkers, WorkerParams};
use crate::plan;
use crate::runlog::{BusFile, RunLog, job_log_path};
use crate::scheduler::{
    Effect, JobState, Millis, PlannedJob, ReportDecision, Scheduler, SchedulerEvent,
};
use crate::store::ArtifactStore;

mod handlers;
mod setup;

pub(crate) use handlers::Dropped;

use setup::{Prepared, Setup};

/// A parked lease query is answered `Wait` after this long (workers wait
/// up to 10 s for an answer).
const LONG_POLL: Duration = Duration::from_secs(2);
/// The clock of the scheduler.
const TICK: Duration = Duration::from_millis(100);
/// After the last job, keep answering `Done` this long so that polling
/// workers hear it and exit.
const LINGER: Duration = Duration::from_millis(1500);

/// Everything a run needs.
#[derive(Debug)]
pub struct RunParams {
    pub experiment: Experiment,
    pub plan: Vec<PlannedJob>,
    pub run: RunId,
    pub run_dir: PathBuf,
    pub bus: BusArgs,
    /// Workers to spawn on this machine (`--local W`).
    pub local: Option<WorkerParams>,
    /// Draw a live status line on the terminal.
    pub live: bool,
    /// Going on with a run whose coordinator stopped (`ata resume`).
    pub resume: Option<crate::resume::Resume>,
    /// An earlier run whose same jobs are taken, not run (`ata run --reuse`).
    pub reuse: Option<crate::reuse::Donor>,
    /// Serve the run log live to Foxglove on this `HOST:PORT`.
    pub foxglove: Option<String>,
}

/// How a run ended.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub run: RunId,
    pub run_dir: PathBuf,
    pub log: PathBuf,
    pub wall: Duration,
    /// From the first lease to the last result.
    pub makespan: Option<Duration>,
    pub done: u32,
    pub failed: Vec<(JobId, String)>,
    pub skipped: u32,
    pub total: u32,
    pub outputs: std::collections::BTreeMap<JobId, ata_common::protocol::JobOutput>,
    /// Core utilisation over the makespan, when the workers told.
    pub usage: Option<CoreUsage>,
}

struct Parked {
    query: Query,
    hello: Hello,
    until: Instant,
}

struct Coordinator {
    run: RunId,
    run_dir: PathBuf,
    experiment_name: String,
    /// Finished jobs this segment runs again (artifacts missing or damaged).
    remade: u32,
    experiment: Experiment,
    scheduler: Scheduler,
    log: RunLog,
    store: ArtifactStore,
    start: Instant,
    parked: Vec<Parked>,
    first_lease: Option<Instant>,
    last_result: Option<Instant>,
    usage: UsageTally,
    /// How long finished jobs took, by their work, for the ETA.
    pace: Pace,
    /// What was dropped as not the protocol's.
    dropped: handlers::Dropped,
    /// Workers refused so far (another protocol version), each logged once.
    refused: std::collections::BTreeSet<WorkerId>,
    /// The last curve epoch logged of each leased job, and its attempt.
    curve_epochs: std::collections::HashMap<JobId, (ata_common::ids::Attempt, u32)>,
}

pub async fn run(params: RunParams) -> anyhow::Result<RunSummary> {
    let RunParams {
        experiment,
        plan,
        run,
        run_dir,
        bus: bus_args,
        local,
        live,
        resume,
        reuse,
        foxglove,
    } = params;
    let segment = resume.as_ref().map_or(0, |r| r.segment);
    // The bus first: a refused listen endpoint leaves no run behind. With
    // --local and no --listen, an OS-chosen port, so runs never collide.
    let mut bus_args = bus_args;
    if local.is_some() && bus_args.listen.is_empty() && bus_args.zenoh_config.is_none() {
        bus_args.listen = vec!["tcp/127.0.0.1:0".into()];
    }
    let bus_config = bus::config(&bus_args, Role::Coordinator)?;
    let insecure_listen = bus::exposed_endpoints(&bus_config);
    // The Foxglove server too: a port already taken leaves no run behind.
    let live_view = match &foxglove {
        Some(addr) => Some(crate::live::LiveView::start(addr, &format!("ata run {run}")).await?),
        None => None,
    };
    let Prepared {
        scheduler,
        store,
        log,
        pace,
        remade,
    } = setup::prepare(Setup {
        experiment: &experiment,
        plan,
        run: &run,
        run_dir: &run_dir,
        resume: resume.as_ref(),
        reuse: reuse.as_ref(),
        insecure_listen,
        live_view,
    })?;
    let bus = setup::open_bus(bus_config, &run, &run_dir, &store).await?;

    let mut workers = match &local {
        Some(params) => {
            let endpoint = bus
                .endpoints
                .iter()
                .find(|e| e.starts_with("tcp/127.0.0.1"))
                .or_else(|| bus.endpoints.first())
                .context("the coordinator listens nowhere: give --listen")?;
            Some(LocalWorkers::spawn(
                params, endpoint, &run, &run_dir, segment,
            )?)
        }
        None => {
            eprintln!(
                "waiting for workers: ata-worker --connect {} --run {run}",
                bus.endpoints
                    .first()
                    .map(String::as_str)
                    .unwrap_or("ENDPOINT")
            );
            None
        }
    };

    let mut c = Coordinator {
        run: run.clone(),
        run_dir: run_dir.clone(),
        experiment_name: experiment.config.name.clone(),
        remade,
        experiment: experiment.clone(),
        scheduler,
        log,
        store,
        start: Instant::now(),
        parked: Vec::new(),
        first_lease: None,
        last_result: None,
        usage: UsageTally::default(),
        pace,
        dropped: handlers::Dropped::default(),
        curve_epochs: std::collections::HashMap::new(),
        refused: std::collections::BTreeSet::new(),
    };
    c.record_effects()?;
    let counts = c.scheduler.counts();
    let mut display = Display::new(counts.total, live);
    let mut tick = tokio::time::interval(TICK);
    let (exit_tx, mut exit_rx) = mpsc::unbounded_channel::<(WorkerId, String)>();
    if let Some(w) = workers.as_mut() {
        w.watch(exit_tx);
    }
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("while installing SIGTERM")?;
    let mut finished_at: Option<Instant> = None;
    let mut stop = Stop::Running;
    let mut local_exits = 0usize;
    loop {
        tokio::select! {
            Ok(query) = bus.lease_q.recv_async() => c.on_lease(query).await?,
            Ok(query) = bus.report_q.recv_async() => c.on_report(query).await?,
            Ok(query) = bus.upload_q.recv_async() => c.on_upload(query).await?,
            Ok(query) = bus.status_q.recv_async() => c.on_status(query).await,
            Ok(sample) = bus.tokens.recv_async() => {
                match keys::parse_worker_token(&run, sample.key_expr().as_str()) {
                    Some((worker, incarnation)) if sample.kind() == SampleKind::Delete => {
                        c.scheduler.handle(c.now(), SchedulerEvent::WorkerLost { worker: &worker, incarnation });
                        c.record_effects()?;
                    }
                    Some(_) => {}
                    None => c.dropped.note("worker token", &format!("{:?} names no worker process", sample.key_expr().as_str())),
                }
            }
            Ok(sample) = bus.progress.recv_async() => {
                let bytes = sample.payload().to_bytes();
                c.on_progress(&bytes)?;
            }
            Some((worker, status)) = exit_rx.recv() => {
                local_exits += 1;
                let over = c.scheduler.finished();
                if !over {
                    tracing::warn!(worker = %worker, %status, log = %run_dir.join("workers").join(format!("{worker}.log")).display(), "local worker exited");
                }
                let all = workers.as_ref().map_or(0, LocalWorkers::len);
                if !over && local_exits >= all && all > 0 {
                    c.finish_log()?;
                    bail!(
                        "all {all} local workers exited before the run finished; see their logs in {}",
                        run_dir.join("workers").display()
                    );
                }
            }
            _ = tokio::signal::ctrl_c() => {
                if c.stop_or_drain(&mut stop).await? {
                    break;
                }
            }
            _ = term.recv() => {
                if c.stop_or_drain(&mut stop).await? {
                    break;
                }
            }
            _ = tick.tick() => {
                let now = c.now();
                c.scheduler.handle(now, SchedulerEvent::Tick);
                c.record_effects()?;
                c.retry_parked(Instant::now()).await?;
                display.update(&c.scheduler, &c.pace, now, c.start.elapsed());
                if stop == Stop::Draining && c.scheduler.drained() {
                    break;
                }
                if c.scheduler.finished() && finished_at.is_none() {
                    finished_at = Some(Instant::now());
                    c.release_parked().await;
                }
                if let Some(at) = finished_at {
                    let local_done = workers.as_ref().is_none_or(|w| local_exits >= w.len());
                    if at.elapsed() >= LINGER || (local.is_some() && local_done) {
                        break;
                    }
                }
            }
        }
    }
    display.finish();
    c.release_parked().await;
    bus.fetch_task.abort();
    if let Some(w) = workers.as_mut() {
        w.stop().await;
    }
    c.finish_log()?;
    let _ = bus.session.close().await;
    // A signal after the last result (while the workers are told the run
    // is over) stops nothing that was left.
    if c.scheduler.finished() {
        return Ok(c.summary());
    }
    match stop {
        Stop::Running => Ok(c.summary()),
        Stop::Draining => bail!(
            "stopped with every leased job delivered; the run log is in {}; carry the run on with `ata resume {}`",
            c.log.path().display(),
            run_dir.display()
        ),
        Stop::Now => bail!(
            "stopped at once: the jobs still running were lost and run again on `ata resume {}`; the run log so far is in {}",
            run_dir.display(),
            c.log.path().display()
        ),
    }
}

/// How the coordinator is being stopped: a first signal drains (nothing
/// new is leased, the leased jobs deliver, then it stops), a second stops
/// at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stop {
    Running,
    Draining,
    Now,
}

impl Coordinator {
    /// A stop signal: whether to leave the loop now.
    async fn stop_or_drain(&mut self, stop: &mut Stop) -> anyhow::Result<bool> {
        if *stop == Stop::Draining {
            *stop = Stop::Now;
            return Ok(true);
        }
        *stop = Stop::Draining;
        self.scheduler.handle(self.now(), SchedulerEvent::Stop);
        self.record_effects()?;
        self.release_parked().await;
        if self.scheduler.drained() {
            return Ok(true);
        }
        eprintln!(
            "stopping: leasing nothing more; waiting for the {} leased job(s) to deliver (signal again to stop now and lose them)",
            self.scheduler.counts().leased
        );
        Ok(false)
    }
}
