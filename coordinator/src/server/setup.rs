//! A run's set-up before its loop, in the order that leaves nothing behind
//! when a step is refused: the run directory, the scheduler with what a
//! resume or a reuse carries in, the artifact store, the run log's header
//! (manifest, plan, reused results); then the bus, with every key the
//! coordinator answers or follows declared in one place.

use std::collections::BTreeMap;
use std::path::Path;

use ata_common::ids::ArtifactHash;

use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;
use zenoh::sample::Sample;

use super::*;
use crate::store::Holding;

/// What the loop starts from: the scheduler with everything carried in,
/// its store, and the run log with its header written.
pub(super) struct Prepared {
    pub scheduler: Scheduler,
    pub store: ArtifactStore,
    pub log: RunLog,
    /// How long the results carried in took, for the ETA.
    pub pace: Pace,
    /// Finished jobs run again because an artifact they made was missing
    /// or damaged.
    pub remade: u32,
}

/// What [`prepare`] makes a run from.
pub(super) struct Setup<'a> {
    pub experiment: &'a Experiment,
    pub plan: Vec<PlannedJob>,
    pub run: &'a RunId,
    pub run_dir: &'a Path,
    /// Going on with a stopped run.
    pub resume: Option<&'a crate::resume::Resume>,
    /// An earlier run whose same jobs are taken.
    pub reuse: Option<&'a crate::reuse::Donor>,
    /// Endpoints the coordinator listens on without TLS beyond this host,
    /// for the manifest.
    pub insecure_listen: Vec<String>,
    pub live_view: Option<crate::live::LiveView>,
}

/// The run directory, scheduler, store and log header of a run, a resumed
/// run or a run that takes an earlier one's jobs.
pub(super) fn prepare(setup: Setup<'_>) -> anyhow::Result<Prepared> {
    let Setup {
        experiment,
        plan,
        run,
        run_dir,
        resume,
        reuse,
        insecure_listen,
        live_view,
    } = setup;
    let segment = resume.map_or(0, |r| r.segment);
    if resume.is_none() {
        crate::runlog::create_run_dir(run_dir, &experiment.text)?;
    }
    let mut scheduler = Scheduler::new(experiment.scheduler_config(), plan)
        .context("while planning the experiment")?;
    if let Some(r) = resume {
        crate::resume::restore(&mut scheduler, experiment, r)?;
    }
    let mut reused = match reuse {
        Some(donor) => crate::reuse::take(&mut scheduler, experiment, donor)?,
        None => Vec::new(),
    };
    let store = ArtifactStore::open(&run_dir.join("artifacts"))?;
    // A run carried to a fresh machine with its log alone: what the rest of
    // the run reads and no store holds is made again.
    // A damaged artifact is treated as a missing one: moved aside, named,
    // and made again by the job that produced it. Each is checked once.
    let checked = std::cell::RefCell::new(BTreeMap::<ArtifactHash, bool>::new());
    let store_error = std::cell::RefCell::new(None);
    let rerun = scheduler.reopen_missing(|h| {
        if let Some(&known) = checked.borrow().get(h) {
            return known;
        }
        let here = match store.holds_intact(h) {
            Ok(Holding::Intact) => true,
            Ok(Holding::Missing) => false,
            Ok(Holding::Damaged { got, moved_to }) => {
                eprintln!(
                    "warning: artifact {} was damaged (its bytes hash to {}): moved to {}; the job that made it runs again",
                    h.short(),
                    got.short(),
                    moved_to.display()
                );
                false
            }
            Err(err) => {
                store_error.borrow_mut().get_or_insert(err);
                false
            }
        };
        let has = here || reuse.is_some_and(|d| d.holds_intact(h));
        checked.borrow_mut().insert(h.clone(), has);
        has
    });
    if let Some(err) = store_error.into_inner() {
        return Err(err.into());
    }
    if !rerun.is_empty() {
        reused.retain(|r| !rerun.contains(&r.job));
        eprintln!(
            "{} finished jobs run again: unfinished jobs read their artifacts, which {} does not hold whole",
            rerun.len(),
            store.dir().display()
        );
    }
    let remade = rerun.len() as u32;
    let plan: Vec<PlannedJob> = scheduler.planned().into_iter().cloned().collect();
    // The earlier run's artifacts before the log: a missing one leaves no
    // log behind, so the same command can be given again once it is found.
    if let Some(donor) = reuse {
        donor.copy_artifacts(&reused, store.dir())?;
    }
    let mut log = RunLog::create(run_dir, segment)?;
    if let Some(view) = live_view {
        eprintln!("Foxglove: open a connection to {}", view.url());
        log = log.with_live_view(view);
    }
    log.manifest(&RunManifest {
        run: run.to_string(),
        segment,
        experiment: experiment.config.name.clone(),
        experiment_toml: experiment.text.clone(),
        seed: experiment.seeds[0],
        ata_version: env!("CARGO_PKG_VERSION").to_owned(),
        protocol: PROTOCOL_VERSION,
        git_revision: option_env!("ATA_GIT_REVISION").map(str::to_owned),
        host: bus::hostname(),
        started_unix_ms: crate::runlog::unix_ns() / 1_000_000,
        jobs: plan.len() as u32,
        insecure_listen,
        reused: reuse.map(|d| ata_common::runlog::Reused {
            run: d.run.clone(),
            jobs: reused.len() as u32,
        }),
        remade: rerun,
    })?;
    for job in &plan {
        log.planned(job.logged())?;
    }
    if let Some(donor) = reuse {
        for r in &reused {
            log.result(r)?;
        }
        log.flush()?;
        eprintln!(
            "reused {} of {} jobs from run {}",
            reused.len(),
            plan.len(),
            donor.run
        );
    }

    let mut pace = Pace::default();
    let carried = resume.into_iter().flat_map(|r| &r.results).chain(&reused);
    for result in carried {
        if let Some(job) = scheduler.job(&result.job) {
            pace.record(job.spec(), result.elapsed_ms);
        }
    }
    Ok(Prepared {
        scheduler,
        store,
        log,
        pace,
        remade,
    })
}

type Channel<T> = FifoChannelHandler<T>;

/// The coordinator's side of the bus: its session, where it listens, and
/// every queryable and subscriber of the run, held for the run's length
/// (the liveliness token with it).
pub(super) struct BusSide {
    pub session: zenoh::Session,
    pub endpoints: Vec<String>,
    /// Workers see the coordinator alive while this is held.
    _token: LivelinessToken,
    pub lease_q: Queryable<Channel<zenoh::query::Query>>,
    pub report_q: Queryable<Channel<zenoh::query::Query>>,
    pub upload_q: Queryable<Channel<zenoh::query::Query>>,
    pub status_q: Queryable<Channel<zenoh::query::Query>>,
    /// Workers' liveliness tokens, those alive already first.
    pub tokens: Subscriber<Channel<Sample>>,
    pub progress: Subscriber<Channel<Sample>>,
    /// Serves artifact downloads from the store.
    pub fetch_task: tokio::task::JoinHandle<()>,
}

/// Opens the session, writes `bus.json` (where workers find it) and
/// declares every key of the run.
pub(super) async fn open_bus(
    bus_config: zenoh::Config,
    run: &RunId,
    run_dir: &Path,
    store: &ArtifactStore,
) -> anyhow::Result<BusSide> {
    let session = bus::open(bus_config).await?;
    let endpoints = bus::endpoints(&session).await;
    BusFile {
        run: run.to_string(),
        endpoints: endpoints.clone(),
    }
    .write(run_dir)?;
    tracing::info!(run = %run, endpoints = ?endpoints, dir = %run_dir.display(), "coordinator listening");

    let zerr =
        |what: &'static str, key: String| move |source| bus::BusError::Zenoh { what, key, source };
    let token = session
        .liveliness()
        .declare_token(keys::coordinator_token(run))
        .await
        .map_err(zerr("liveliness token", keys::coordinator_token(run)))?;
    let lease_q = bus::queryable(&session, &keys::lease(run)).await?;
    let report_q = bus::queryable(&session, &keys::report(run)).await?;
    let upload_q = bus::queryable(&session, &keys::upload(run)).await?;
    let status_q = bus::queryable(&session, &keys::status(run)).await?;
    let tokens = session
        .liveliness()
        .declare_subscriber(keys::all_worker_tokens(run))
        .history(true)
        .await
        .map_err(zerr("liveliness subscriber", keys::all_worker_tokens(run)))?;
    let progress = session
        .declare_subscriber(keys::all_progress(run))
        .await
        .map_err(zerr("subscriber", keys::all_progress(run)))?;
    let fetch_task = crate::fetch::spawn(&session, run, store.dir().to_owned()).await?;

    Ok(BusSide {
        session,
        endpoints,
        _token: token,
        lease_q,
        report_q,
        upload_q,
        status_q,
        tokens,
        progress,
        fetch_task,
    })
}
