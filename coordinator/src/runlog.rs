//! The run directory and the run log (DESIGN.md, "Run log").
//!
//! ```text
//! RUN_DIR/experiment.toml      the experiment file, verbatim
//! RUN_DIR/log-000.mcap         run-log segments (a resumed run adds one)
//! RUN_DIR/artifacts/HASH       the artifact store
//! RUN_DIR/jobs/JOB.ATTEMPT.log each attempt's own log lines
//! RUN_DIR/workers/ID.log       output of the workers `--local` started
//! RUN_DIR/bus.json             where the coordinator listens (`ata status`)
//! ```

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use ata_common::ids::{Attempt, JobId};
use ata_common::mcap_io::{JsonWriter, McapIoError, WriterParams};
use ata_common::runlog::{
    CURVE, CurveRecord, JOB_EVENT, JOB_RESULT, JobEvent, JobEventKind, JobPlanned, JobResult,
    MANIFEST, PLAN, ROLLOUT_SCENE, RunManifest, WORKER_EVENT, WorkerEvent, WorkerEventKind,
};

use crate::scheduler::Effect;

#[derive(Debug, thiserror::Error)]
pub enum RunLogError {
    #[error("cannot write {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write the run log {path}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: McapIoError,
    },
}

/// Wall-clock nanoseconds since the Unix epoch: the run log's time base.
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The log of an attempt, relative to the run directory.
pub fn job_log_path(job: &JobId, attempt: Attempt) -> String {
    format!("jobs/{job}.{attempt}.log")
}

/// One segment of a run log being written.
pub struct RunLog {
    dir: PathBuf,
    path: PathBuf,
    writer: Option<JsonWriter<BufWriter<File>>>,
    /// Every message written also goes to this Foxglove server.
    live: Option<crate::live::LiveView>,
}

impl std::fmt::Debug for RunLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunLog").field("path", &self.path).finish()
    }
}

/// Small chunks: each acknowledged result closes its chunk anyway, and a
/// crash between results loses at most this much of events and curves.
const CHUNK_BYTES: u64 = 16 * 1024;

impl RunLog {
    /// Creates segment `segment` in `dir` (which must exist).
    pub fn create(dir: &Path, segment: u32) -> Result<Self, RunLogError> {
        let path = dir.join(format!("log-{segment:03}.mcap"));
        let writer = JsonWriter::create(
            &path,
            WriterParams {
                chunk_size: CHUNK_BYTES,
            },
        )
        .map_err(|source| RunLogError::Mcap {
            path: path.clone(),
            source,
        })?;
        for sub in ["jobs", "workers"] {
            let p = dir.join(sub);
            std::fs::create_dir_all(&p).map_err(|source| RunLogError::Io { path: p, source })?;
        }
        Ok(Self {
            dir: dir.to_owned(),
            path,
            writer: Some(writer),
            live: None,
        })
    }

    /// Sends every message written from now on to `live` as well.
    pub fn with_live_view(mut self, live: crate::live::LiveView) -> Self {
        self.live = Some(live);
        self
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write<T: serde::Serialize>(
        &mut self,
        topic: &ata_common::mcap_io::Topic,
        message: &T,
    ) -> Result<(), RunLogError> {
        self.write_at(topic, unix_ns(), message)
    }

    /// Writes `message` at `log_time` into the segment and to the live
    /// view, encoded once for both.
    fn write_at<T: serde::Serialize>(
        &mut self,
        topic: &ata_common::mcap_io::Topic,
        log_time: u64,
        message: &T,
    ) -> Result<(), RunLogError> {
        let Some(w) = self.writer.as_mut() else {
            return Ok(());
        };
        let mcap = |source| RunLogError::Mcap {
            path: self.path.clone(),
            source,
        };
        let data = ata_common::mcap_io::encode(topic, message).map_err(mcap)?;
        w.write_encoded(topic, log_time, &data).map_err(mcap)?;
        if let Some(live) = &self.live {
            live.publish(topic.name, log_time, &data);
        }
        Ok(())
    }

    pub fn manifest(&mut self, manifest: &RunManifest) -> Result<(), RunLogError> {
        self.write(&MANIFEST, manifest)
    }

    pub fn planned(&mut self, job: &JobPlanned) -> Result<(), RunLogError> {
        self.write(&PLAN, job)
    }

    pub fn result(&mut self, result: &JobResult) -> Result<(), RunLogError> {
        self.write(&JOB_RESULT, result)
    }

    /// One step of a recorded rollout, at its own log time.
    pub fn scene(&mut self, log_time: u64, update: &serde_json::Value) -> Result<(), RunLogError> {
        self.write_at(&ROLLOUT_SCENE, log_time, update)
    }

    pub fn curve(&mut self, point: &CurveRecord) -> Result<(), RunLogError> {
        self.write(&CURVE, point)
    }

    /// Records the scheduler's effects.
    pub fn effects(&mut self, effects: &[Effect]) -> Result<(), RunLogError> {
        for effect in effects {
            match effect {
                Effect::Job(event) => {
                    let mut event = event.clone();
                    if matches!(event.event, JobEventKind::Failed | JobEventKind::Finished) {
                        event.log = Some(job_log_path(&event.job, event.attempt));
                    }
                    self.write(&JOB_EVENT, &event)?;
                }
                Effect::Worker(event) => self.worker_event(event)?,
            }
        }
        Ok(())
    }

    pub fn usage(&mut self, usage: &ata_common::usage::CoreUsage) -> Result<(), RunLogError> {
        self.write(&ata_common::runlog::CORE_USAGE, usage)
    }

    pub fn worker_event(&mut self, event: &WorkerEvent) -> Result<(), RunLogError> {
        self.write(&WORKER_EVENT, event)
    }

    /// Hands everything written so far to the operating system.
    pub fn flush(&mut self) -> Result<(), RunLogError> {
        let path = &self.path;
        match self.writer.as_mut() {
            Some(w) => w.flush().map_err(|source| RunLogError::Mcap {
                path: path.clone(),
                source,
            }),
            None => Ok(()),
        }
    }

    /// Writes an attempt's log file; returns its path relative to the run
    /// directory.
    pub fn job_log(
        &self,
        job: &JobId,
        attempt: Attempt,
        text: &str,
    ) -> Result<String, RunLogError> {
        let rel = job_log_path(job, attempt);
        let path = self.dir.join(&rel);
        std::fs::write(&path, text).map_err(|source| RunLogError::Io { path, source })?;
        Ok(rel)
    }

    /// [`Self::job_log`] unless the attempt's log is already there: a
    /// repeated report never replaces what the first one left.
    pub fn job_log_once(
        &self,
        job: &JobId,
        attempt: Attempt,
        text: &str,
    ) -> Result<String, RunLogError> {
        let rel = job_log_path(job, attempt);
        if self.dir.join(&rel).exists() {
            return Ok(rel);
        }
        self.job_log(job, attempt, text)
    }

    /// Writes the summary. Must be called: a dropped writer loses the
    /// summary silently.
    pub fn finish(&mut self) -> Result<(), RunLogError> {
        let path = &self.path;
        match self.writer.take() {
            Some(w) => w.finish().map(|_| ()).map_err(|source| RunLogError::Mcap {
                path: path.clone(),
                source,
            }),
            None => Ok(()),
        }
    }
}

/// The segments of a run directory (`log-*.mcap`), in order.
pub fn segments(run_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    use anyhow::Context;
    let mut segments: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .with_context(|| format!("while listing {}", run_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("log-") && n.ends_with(".mcap"))
        })
        .collect();
    segments.sort();
    if segments.is_empty() {
        anyhow::bail!("{} holds no log-*.mcap segment", run_dir.display());
    }
    Ok(segments)
}

/// Rewrites a segment that a crashed coordinator cut short as a whole MCAP
/// file of the messages before the cut (exactly what a resume and a report
/// read of it), so that every segment of a resumed run opens in any MCAP
/// reader. The cut original stays beside it as `log-NNN.mcap.cut`, which
/// no reader of the run lists. Returns how many messages it kept, or None
/// when the segment is whole.
pub fn seal_cut_segment(path: &Path) -> anyhow::Result<Option<usize>> {
    use anyhow::Context;
    let (messages, cut) = ata_common::mcap_io::read_salvaged(path)?;
    if cut.is_none() {
        return Ok(None);
    }
    let name = |suffix: &str| {
        let mut p = path.as_os_str().to_owned();
        p.push(suffix);
        PathBuf::from(p)
    };
    let (original, sealing) = (name(".cut"), name(".sealing"));
    let mut w = JsonWriter::create(&sealing, WriterParams::default())?;
    for m in &messages {
        let topic = ata_common::runlog::topic(&m.topic).with_context(|| {
            format!(
                "{} holds a message on {}, no topic of the run log",
                path.display(),
                m.topic
            )
        })?;
        w.write_encoded(topic, m.log_time_ns, &m.data)?;
    }
    w.finish()?;
    // The original under its new name first, then the sealed file over the
    // old name in one rename: a crash in between leaves the cut segment
    // where it was, and the next resume seals it again.
    if !original.exists() {
        std::fs::hard_link(path, &original).with_context(|| {
            format!("while keeping {} as {}", path.display(), original.display())
        })?;
    }
    std::fs::rename(&sealing, path)
        .with_context(|| format!("while replacing {} by its sealed copy", path.display()))?;
    Ok(Some(messages.len()))
}

/// Creates a new run's directory and writes its experiment file there.
pub fn create_run_dir(run_dir: &Path, experiment_toml: &str) -> anyhow::Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(run_dir)
        .with_context(|| format!("while creating the run directory {}", run_dir.display()))?;
    let path = run_dir.join("experiment.toml");
    std::fs::write(&path, experiment_toml)
        .with_context(|| format!("while writing {}", path.display()))
}

/// `RUN_DIR/bus.json`: the run and the endpoints its coordinator listens
/// on, written by the coordinator, read by `ata status` and `ata resume`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BusFile {
    pub run: String,
    pub endpoints: Vec<String>,
}

impl BusFile {
    pub fn write(&self, run_dir: &Path) -> anyhow::Result<()> {
        use anyhow::Context;
        let path = run_dir.join("bus.json");
        std::fs::write(&path, serde_json::to_vec_pretty(self)?)
            .with_context(|| format!("while writing {}", path.display()))
    }

    /// The run's id (checked) and its coordinator's endpoints.
    pub fn read(run_dir: &Path) -> anyhow::Result<(ata_common::ids::RunId, Vec<String>)> {
        use anyhow::Context;
        let path = run_dir.join("bus.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("while reading {}", path.display()))?;
        let file: Self = serde_json::from_str(&text)
            .with_context(|| format!("while parsing {}", path.display()))?;
        let run = ata_common::ids::RunId::new(file.run.as_str())
            .with_context(|| format!("{}: {:?} is not a run id", path.display(), file.run))?;
        Ok((run, file.endpoints))
    }
}

/// What a run's log segments say, read back by `ata report`, `ata replay`
/// and `ata resume`.
#[derive(Debug)]
pub struct LoggedRun {
    /// The first segment's manifest.
    pub manifest: RunManifest,
    /// A segment number no manifest has used yet.
    pub next_segment: u32,
    /// Every planned job, as its segment logged it.
    pub planned: std::collections::BTreeMap<JobId, JobPlanned>,
    /// The first recorded result of every job.
    pub results: std::collections::BTreeMap<JobId, JobResult>,
    /// Jobs with a second result: re-made in a later segment because their
    /// artifacts were missing. The result kept is the original, the one
    /// from a segment whose manifest does not name the job as re-made
    /// (logs from before manifests named them: the first read).
    pub remade: std::collections::BTreeSet<JobId>,
    /// The highest attempt number leased, per job.
    pub last_leases: std::collections::BTreeMap<JobId, u32>,
    /// Segments that end early, and why: each is read up to the cut
    /// (every whole message before it, so every acknowledged result).
    pub cuts: Vec<(PathBuf, String)>,
    /// The CPU arithmetic of the first worker that joined and named one.
    pub arithmetic: Option<String>,
}

/// Reads and merges MCAP segments, in any order.
pub fn read_segments(paths: &[PathBuf]) -> anyhow::Result<LoggedRun> {
    use anyhow::Context;
    let mut manifest: Option<RunManifest> = None;
    let mut next_segment = paths.len() as u32;
    let mut planned = std::collections::BTreeMap::new();
    let mut results = std::collections::BTreeMap::new();
    let mut last_leases = std::collections::BTreeMap::new();
    let mut remade = std::collections::BTreeSet::new();
    // Jobs whose kept result came from a re-make, and those the segment
    // being read re-makes.
    let mut from_remake = std::collections::BTreeSet::new();
    let mut remaking: std::collections::BTreeSet<JobId> = std::collections::BTreeSet::new();
    let mut cuts = Vec::new();
    let mut arithmetic = None;
    for path in paths {
        remaking.clear();
        let (messages, cut) = ata_common::mcap_io::read_salvaged(path)
            .with_context(|| format!("while reading the run log {}", path.display()))?;
        if let Some(reason) = cut {
            cuts.push((path.clone(), reason));
        }
        for m in &messages {
            if m.topic == MANIFEST.name {
                let found: RunManifest = m.decode(&MANIFEST)?;
                next_segment = next_segment.max(found.segment + 1);
                remaking = found.remade.iter().cloned().collect();
                manifest.get_or_insert(found);
            } else if m.topic == PLAN.name {
                let job: JobPlanned = m.decode(&PLAN)?;
                planned.insert(job.job.clone(), job);
            } else if m.topic == JOB_RESULT.name {
                let r: JobResult = m.decode(&JOB_RESULT)?;
                let remake = remaking.contains(&r.job);
                if results.contains_key(&r.job) {
                    remade.insert(r.job.clone());
                    // The original replaces a re-make read before it.
                    if !remake && from_remake.remove(&r.job) {
                        results.insert(r.job.clone(), r);
                    }
                } else {
                    if remake {
                        from_remake.insert(r.job.clone());
                    }
                    results.insert(r.job.clone(), r);
                }
            } else if m.topic == WORKER_EVENT.name && arithmetic.is_none() {
                let e: WorkerEvent = m.decode(&WORKER_EVENT)?;
                if matches!(e.event, WorkerEventKind::Joined | WorkerEventKind::Returned) {
                    arithmetic = e.arithmetic;
                }
            } else if m.topic == JOB_EVENT.name {
                let e: JobEvent = m.decode(&JOB_EVENT)?;
                if e.event == JobEventKind::Leased {
                    let last = last_leases.entry(e.job).or_insert(0);
                    *last = (*last).max(e.attempt.0);
                }
            }
        }
    }
    let manifest = manifest.with_context(|| {
        let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
        format!("no run manifest in {}", names.join(", "))
    })?;
    Ok(LoggedRun {
        manifest,
        next_segment,
        planned,
        results,
        remade,
        last_leases,
        cuts,
        arithmetic,
    })
}
