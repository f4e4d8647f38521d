//! The worker's bus loop: hello and lease, run jobs on their slots,
//! progress, deliver reports, hand back on stop. When to ask and when to
//! exit are `leasing.rs`'s rules (a state machine, tested with a fake
//! clock); artifacts move in `transfer.rs`, each job's log is captured in
//! `joblog.rs`.
//!
//! One file past 500 lines on purpose: the bus side of a lease from hello
//! to acknowledgement (query, heartbeat, delivery with retries, hand back),
//! each step short and reading the agent's shared state.

mod joblog;
mod leasing;
mod transfer;

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use ata_common::bus::{self, Role};
use ata_common::ids::{ArtifactHash, Incarnation, JobId, RunId, WorkerId};
use ata_common::protocol::coordinator_to_worker::Lease;
use ata_common::protocol::worker_to_coordinator::Held;
use ata_common::protocol::{
    CHUNK_BYTES, Fetch, FetchReply, Hello, JobFailure, LeaseReply, Outcome, Progress,
    ProtocolError, Report, ReportAck, Upload, UploadAck, decode_as, encode_as, keys,
};
use tokio::sync::{mpsc, oneshot};
use zenoh::Session;
use zenoh::qos::CongestionControl;

use super::ServeArgs;
use super::cache::ArtifactCache;
use super::jobs::{JobContext, JobNews, Produced, execute};
use leasing::{Answer, LeaseLoop, Next, Stop};

/// A lease query waits this long for the coordinator (which holds it open
/// for at most a couple of seconds when nothing is ready).
const LEASE_TIMEOUT: Duration = Duration::from_secs(10);
/// Any other query.
const QUERY_TIMEOUT: Duration = Duration::from_secs(10);

struct Agent {
    session: Session,
    run: RunId,
    me: WorkerId,
    /// This process, told apart from any other under the same id.
    incarnation: Incarnation,
    host: String,
    /// The backend's device as [`crate::policy::device::describe`] names it, told to the
    /// coordinator with every hello.
    device: String,
    /// The class of arithmetic its CPU kernels compute in (none on a GPU),
    /// told with every hello.
    arithmetic: Option<String>,
    args: ServeArgs,
    cache: Arc<ArtifactCache>,
    pool: Arc<rayon::ThreadPool>,
    /// Leases held until their report is acknowledged, each saying whether
    /// it has run.
    held: Mutex<BTreeMap<JobId, Held>>,
    /// `RUST_LOG` for job threads, parsed once (a job's subscriber is
    /// built per job).
    log_filter: tracing_subscriber::filter::Targets,
}

/// `RUST_LOG` as target=level directives; `info` when unset or not of
/// that simple form.
fn log_filter() -> tracing_subscriber::filter::Targets {
    std::env::var("RUST_LOG")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| {
            tracing_subscriber::filter::Targets::new()
                .with_default(tracing::level_filters::LevelFilter::INFO)
        })
}

/// A job's progress through its slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JobDone {
    /// The work is done: the slot is free.
    Ran,
    /// The report is acknowledged: the lease is no longer held.
    Delivered,
}

#[derive(Debug)]
enum LeaseError {
    NoReply,
    Protocol(ProtocolError),
    Bus(bus::BusError),
}

pub async fn run(
    args: ServeArgs,
    device: String,
    arithmetic: Option<String>,
    cache: Arc<ArtifactCache>,
    pool: Arc<rayon::ThreadPool>,
) -> anyhow::Result<()> {
    let config = bus::config(&args.bus, Role::Worker)?;
    // Said before opening the session, which waits until it reaches a
    // router: a bare `ata-worker` where nothing runs yet would look hung.
    let to = match (&args.bus.zenoh_config, args.bus.connect.as_slice()) {
        (_, [_, ..]) => args.bus.connect.join(", "),
        (Some(file), []) => format!("the endpoints of {}", file.display()),
        (None, []) => bus::DEFAULT_ENDPOINT.to_owned(),
    };
    match &args.run {
        Some(run) => tracing::info!(
            "connecting to {to}, to join run {run}; `ata-worker --help` for the commands"
        ),
        None => tracing::info!(
            "connecting to {to}, to join the run of the first coordinator there (--connect ENDPOINT for another, --run RUN for a named one; `ata-worker --help` for the commands)"
        ),
    }
    let session = bus::open(config).await?;
    let run = match &args.run {
        Some(name) => {
            RunId::new(name.as_str()).with_context(|| format!("--run {name:?} is not a run id"))?
        }
        None => discover(&session).await?,
    };
    let host = bus::hostname();
    let me = match &args.id {
        Some(id) => WorkerId::new(id.as_str())
            .with_context(|| format!("--id {id:?}: use letters, digits, `_`, `-`, `.`"))?,
        None => default_id(&host),
    };
    let incarnation = Incarnation::fresh();
    let token_key = keys::worker_token(&run, &me, incarnation);
    let token = session
        .liveliness()
        .declare_token(&token_key)
        .await
        .map_err(|source| bus::BusError::Zenoh {
            what: "liveliness token",
            key: token_key.clone(),
            source,
        })?;
    tracing::info!(worker = %me, %incarnation, run = %run, backend = %args.backend, slots = args.slots, cache = %cache.dir().display(), "joined");
    let slots = args.slots;
    let agent = Arc::new(Agent {
        session,
        run,
        me,
        incarnation,
        host,
        device,
        arithmetic,
        args,
        cache,
        pool,
        held: Mutex::new(BTreeMap::new()),
        log_filter: log_filter(),
    });
    let result = agent.clone().serve(slots).await;
    // Best effort: the session is going away anyway.
    let _ = token.undeclare().await;
    let _ = agent.session.close().await;
    result
}

fn default_id(host: &str) -> WorkerId {
    let clean: String = host
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let name = format!("{clean}-{}", std::process::id());
    WorkerId::new(name).unwrap_or_else(|| {
        WorkerId::new(format!("worker-{}", std::process::id()))
            .unwrap_or_else(|| unreachable!("a valid literal id"))
    })
}

/// The one run whose coordinator is on the bus; waits for one to appear.
async fn discover(session: &Session) -> anyhow::Result<RunId> {
    let mut said = false;
    loop {
        let key = keys::any_coordinator_token();
        let replies = session
            .liveliness()
            .get(&key)
            .timeout(Duration::from_secs(2))
            .await
            .map_err(|source| bus::BusError::Zenoh {
                what: "liveliness get",
                key: key.clone(),
                source,
            })?;
        let mut runs = BTreeSet::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result()
                && let Some(run) = keys::parse_coordinator_token(sample.key_expr().as_str())
            {
                runs.insert(run);
            }
        }
        match runs.len() {
            0 => {
                if !said {
                    tracing::info!("waiting for a coordinator");
                    said = true;
                }
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            1 => return Ok(runs.into_iter().next().unwrap_or_else(|| unreachable!())),
            _ => {
                let names: Vec<String> = runs.iter().map(ToString::to_string).collect();
                bail!(
                    "several runs are on this bus ({}): pick one with --run",
                    names.join(", ")
                )
            }
        }
    }
}

impl Agent {
    async fn serve(self: Arc<Self>, slots: u32) -> anyhow::Result<()> {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate()).context("while installing SIGTERM")?;
        let mut int = signal(SignalKind::interrupt()).context("while installing SIGINT")?;
        let (done_tx, mut done_rx) = mpsc::unbounded_channel::<JobDone>();
        let (lease_tx, mut lease_rx) = mpsc::channel::<Result<LeaseReply, LeaseError>>(1);
        let mut state = LeaseLoop::new(slots, Instant::now());
        loop {
            let until = match state.next(Instant::now(), self.held().is_empty()) {
                Next::Exit => {
                    tracing::info!("all jobs delivered; exiting");
                    return Ok(());
                }
                Next::Ask { free } => {
                    let agent = self.clone();
                    let tx = lease_tx.clone();
                    tokio::spawn(async move {
                        let t = Instant::now();
                        let outcome = agent.request_lease(free).await;
                        tracing::debug!(lease_us = t.elapsed().as_micros(), "lease timing");
                        let _ = tx.send(outcome).await;
                    });
                    None
                }
                Next::Wait { until } => until,
            };
            let wake = until.map(tokio::time::Instant::from_std);
            tokio::select! {
                _ = term.recv() => {
                    if self.stop(state.on_stop(), "SIGTERM").await {
                        return Ok(());
                    }
                }
                _ = int.recv() => {
                    if self.stop(state.on_stop(), "interrupted").await {
                        return Ok(());
                    }
                }
                Some(done) = done_rx.recv() => {
                    if done == JobDone::Ran {
                        state.on_ran(Instant::now());
                    }
                }
                Some(outcome) = lease_rx.recv() => {
                    let now = Instant::now();
                    match outcome {
                        Ok(reply) => match state.on_reply(now, reply) {
                            Answer::Start(lease) => self.start(*lease, done_tx.clone()),
                            Answer::Continue => {}
                            Answer::Exit => {
                                tracing::info!("the run is over; exiting");
                                return Ok(());
                            }
                            Answer::Refused(reason) => {
                                bail!("the coordinator refused this worker: {reason}")
                            }
                        },
                        Err(LeaseError::NoReply) => {
                            if state.on_no_reply(now) {
                                tracing::warn!(run = %self.run, "no coordinator answers; retrying");
                            }
                        }
                        Err(LeaseError::Protocol(ProtocolError::Version { ours, theirs })) => {
                            bail!("the coordinator speaks protocol version {theirs}, this worker {ours}: run the same ata release on both sides")
                        }
                        Err(LeaseError::Protocol(err)) => {
                            return Err(err).context("while reading the coordinator's lease reply");
                        }
                        Err(LeaseError::Bus(err)) => {
                            tracing::warn!(error = %format!("{:#}", anyhow::Error::from(err)), "lease query failed; retrying");
                            state.on_query_failed(now);
                        }
                    }
                }
                _ = tokio::time::sleep_until(wake.unwrap_or_else(tokio::time::Instant::now)), if wake.is_some() => {}
            }
        }
    }

    /// Carries out a stop signal; true when the worker should exit now.
    async fn stop(&self, stop: Stop, what: &str) -> bool {
        match stop {
            Stop::HandBack => {
                self.hand_back().await;
                true
            }
            Stop::Drain { running } => {
                tracing::info!(
                    running,
                    "{what}: finishing the running jobs, then exiting (again: hand them back now)"
                );
                false
            }
        }
    }

    fn held(&self) -> Vec<Held> {
        self.held
            .lock()
            .map(|h| h.values().cloned().collect())
            .unwrap_or_default()
    }

    async fn request_lease(&self, free: u32) -> Result<LeaseReply, LeaseError> {
        let hello = Hello {
            worker: self.me.clone(),
            incarnation: self.incarnation,
            host: self.host.clone(),
            cores: ata_common::usage::cores(),
            pid: std::process::id(),
            backend: self.args.backend,
            device: Some(self.device.clone()),
            arithmetic: self.arithmetic.clone(),
            free_slots: free,
            cached: self.cache.list(),
            holding: self.held(),
        };
        let payload = encode_as(self.args.protocol_version, &hello, &[]);
        match bus::query(
            &self.session,
            &keys::lease(&self.run),
            payload,
            LEASE_TIMEOUT,
        )
        .await
        {
            Ok(Some(bytes)) => decode_as(self.args.protocol_version, &bytes)
                .map(|(reply, _)| reply)
                .map_err(LeaseError::Protocol),
            Ok(None) => Err(LeaseError::NoReply),
            Err(err) => Err(LeaseError::Bus(err)),
        }
    }

    fn start(self: &Arc<Self>, lease: Lease, done: mpsc::UnboundedSender<JobDone>) {
        if let Ok(mut held) = self.held.lock() {
            let entry = Held {
                job: lease.job.clone(),
                attempt: lease.attempt,
                ran: false,
            };
            held.insert(lease.job.clone(), entry);
        }
        let agent = self.clone();
        tokio::spawn(async move {
            let (job, attempt) = (lease.job.clone(), lease.attempt);
            agent.clone().run_job(lease, &done).await;
            // Only this attempt's entry: a retried job's next attempt may be
            // leased to this worker while this one's report is acknowledged,
            // and dropping it would make the next hello disown the new lease
            // (re-queued, leased again, disowned again: a job given up after
            // ten "lost" leases).
            if let Ok(mut held) = agent.held.lock()
                && held.get(&job).is_some_and(|h| h.attempt == attempt)
            {
                held.remove(&job);
            }
            let _ = done.send(JobDone::Delivered);
        });
    }

    /// Fetch, run, upload, deliver: one lease from start to acknowledgement.
    /// The slot is free (`JobDone::Ran`) as soon as the work is done, so the
    /// next lease overlaps the upload and the report.
    async fn run_job(self: Arc<Self>, lease: Lease, done: &mpsc::UnboundedSender<JobDone>) {
        let started = Instant::now();
        CPU_AT_FIRST_LEASE.get_or_init(|| ata_common::usage::process_cpu().unwrap_or_default());
        tracing::info!(job = %lease.job, attempt = %lease.attempt, kind = lease.spec.kind(), "leased");
        let log = Arc::new(Mutex::new(Vec::<u8>::new()));
        let outcome = match self.fetch_inputs(&lease).await {
            Err(failure) => Err(failure),
            Ok(()) => self.execute(&lease, log.clone()).await,
        };
        let ran_us = started.elapsed().as_micros();
        // Hellos from now on say so: the coordinator may wait for this
        // report before leasing, when it unlocks the chain's next job.
        if let Ok(mut held) = self.held.lock()
            && let Some(h) = held.get_mut(&lease.job)
            && h.attempt == lease.attempt
        {
            h.ran = true;
        }
        let _ = done.send(JobDone::Ran);
        let mut artifacts = Vec::new();
        let outcome = match outcome {
            Ok(produced) => match self.upload_all(&produced.artifacts).await {
                Ok(()) => {
                    artifacts = produced.artifacts;
                    Outcome::Finished(produced.output)
                }
                Err(failure) => Outcome::Failed(failure),
            },
            Err(failure) => Outcome::Failed(failure),
        };
        if let Outcome::Failed(f) = &outcome {
            tracing::warn!(job = %lease.job, attempt = %lease.attempt, error = %f.message, "job failed");
        }
        // A job thread that panicked while writing its log leaves the lock
        // poisoned; what it wrote before is still the job's log.
        let log = {
            let bytes = log.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            ata_common::protocol::clip_job_log(String::from_utf8_lossy(&bytes).into_owned())
        };
        let report = Report {
            worker: self.me.clone(),
            incarnation: self.incarnation,
            job: lease.job.clone(),
            attempt: lease.attempt,
            outcome,
            elapsed_ms: started.elapsed().as_millis() as u64,
            log,
            process_cpu_ms: process_cpu_ms(),
        };
        let t = Instant::now();
        self.deliver(&report, &artifacts).await;
        tracing::debug!(job = %lease.job, ran_us, deliver_us = t.elapsed().as_micros(), "job timing");
    }

    async fn execute(
        self: &Arc<Self>,
        lease: &Lease,
        log: Arc<Mutex<Vec<u8>>>,
    ) -> Result<Produced, JobFailure> {
        let (news_tx, mut news_rx) = mpsc::unbounded_channel::<JobNews>();
        let (result_tx, mut result_rx) = oneshot::channel();
        let spec = lease.spec.clone();
        let attempt = lease.attempt;
        let cache = self.cache.clone();
        let pool = self.pool.clone();
        let backend = self.args.backend;
        let filter = self.log_filter.clone();
        // On a pool thread, so burn's parallel kernels start where the job
        // runs (and no thread is created per job).
        pool.spawn(move || {
            let news = move |n: JobNews| {
                let _ = news_tx.send(n);
            };
            let ctx = JobContext {
                cache: &cache,
                attempt,
                backend,
                news: &news,
            };
            let subscriber = joblog::job_subscriber(log, filter);
            let result = tracing::subscriber::with_default(subscriber, || {
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| execute(&spec, &ctx)))
            });
            let result = result.unwrap_or_else(|panic| {
                let what = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                    .unwrap_or_else(|| "unknown panic".into());
                Err(JobFailure::job(format!("the job panicked: {what}"), false))
            });
            let _ = result_tx.send(result);
        });
        let mut beat = tokio::time::interval(Duration::from_millis(lease.heartbeat_ms.max(50)));
        let mut fraction = None;
        loop {
            tokio::select! {
                result = &mut result_rx => {
                    return result.unwrap_or_else(|_| Err(JobFailure::infrastructure("the job thread vanished")));
                }
                Some(news) = news_rx.recv() => match news {
                    JobNews::Fraction(f) => fraction = Some(f),
                    JobNews::Epoch(point) => self.publish(lease, fraction, Some(point)).await,
                },
                _ = beat.tick() => self.publish(lease, fraction, None).await,
            }
        }
    }

    async fn publish(
        &self,
        lease: &Lease,
        fraction: Option<f64>,
        curve: Option<ata_common::protocol::jobs::CurvePoint>,
    ) {
        let progress = Progress {
            worker: self.me.clone(),
            incarnation: self.incarnation,
            job: lease.job.clone(),
            attempt: lease.attempt,
            fraction,
            curve,
        };
        let key = keys::progress(&self.run, &lease.job);
        let payload = encode_as(self.args.protocol_version, &progress, &[]);
        // Block, not Drop: curve points are part of the run log.
        if let Err(err) = self
            .session
            .put(&key, payload)
            .congestion_control(CongestionControl::Block)
            .await
        {
            tracing::debug!(%key, error = %err, "progress not sent");
        }
    }

    /// A query that must get an answer: retried with backoff while nobody
    /// answers (the coordinator restarting).
    async fn must_query(&self, key: &str, payload: Vec<u8>) -> Vec<u8> {
        let mut pause = Duration::from_millis(100);
        loop {
            match bus::query(&self.session, key, payload.clone(), QUERY_TIMEOUT).await {
                Ok(Some(bytes)) => return bytes,
                Ok(None) => {}
                Err(err) => {
                    tracing::warn!(%key, error = %format!("{:#}", anyhow::Error::from(err)), "query failed")
                }
            }
            tokio::time::sleep(pause).await;
            pause = (pause * 2).min(Duration::from_secs(2));
        }
    }

    /// Sends the report until the coordinator acknowledges it. A report
    /// rejected for a missing artifact (a coordinator that restarted
    /// mid-upload) uploads again and retries, a few times.
    async fn deliver(&self, report: &Report, artifacts: &[ArtifactHash]) {
        let version = self.args.protocol_version;
        let payload = encode_as(version, report, &[]);
        for round in 1..=3 {
            let reply = self
                .must_query(&keys::report(&self.run), payload.clone())
                .await;
            match decode_as::<ReportAck>(version, &reply) {
                Ok((ReportAck::Recorded, _)) => {
                    tracing::info!(job = %report.job, attempt = %report.attempt, ms = report.elapsed_ms, "delivered");
                    return;
                }
                Ok((ReportAck::Rejected { reason }, _)) if round < 3 && !artifacts.is_empty() => {
                    tracing::warn!(job = %report.job, %reason, "report rejected; uploading again");
                    if let Err(f) = self.upload_all(artifacts).await {
                        tracing::warn!(job = %report.job, error = %f.message, "upload failed");
                    }
                }
                Ok((ack, _)) => {
                    tracing::info!(job = %report.job, attempt = %report.attempt, ?ack, "result not recorded");
                    return;
                }
                Err(err) => {
                    tracing::warn!(job = %report.job, error = %err, "bad report acknowledgement");
                    return;
                }
            }
        }
    }

    /// Second signal: tell the coordinator the running jobs are coming back.
    async fn hand_back(&self) {
        for held in self.held() {
            let report = Report {
                worker: self.me.clone(),
                incarnation: self.incarnation,
                job: held.job.clone(),
                attempt: held.attempt,
                outcome: Outcome::Failed(JobFailure::infrastructure("the worker was stopped")),
                elapsed_ms: 0,
                log: String::new(),
                process_cpu_ms: process_cpu_ms(),
            };
            let payload = encode_as(self.args.protocol_version, &report, &[]);
            // One try each: the user wants out now.
            let _ = bus::query(
                &self.session,
                &keys::report(&self.run),
                payload,
                Duration::from_secs(2),
            )
            .await;
            tracing::info!(job = %held.job, "handed back");
        }
    }
}

/// This process's CPU time when its first lease began: what starting up
/// took is not the run's work.
static CPU_AT_FIRST_LEASE: std::sync::OnceLock<std::time::Duration> = std::sync::OnceLock::new();

/// This process's CPU time since its first lease, for the run's core
/// utilisation.
fn process_cpu_ms() -> Option<u64> {
    let base = CPU_AT_FIRST_LEASE.get()?;
    let now = ata_common::usage::process_cpu()?;
    Some(now.saturating_sub(*base).as_millis() as u64)
}
