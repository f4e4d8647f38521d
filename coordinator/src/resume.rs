//! `ata resume RUN_DIR`: what a new coordinator needs to go on with a run
//! whose coordinator stopped, read from the run log's segments alone (a
//! segment cut short by the crash is read up to the cut: every whole message
//! before it, so every acknowledged result).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::ids::{JobId, RunId};
use ata_common::mcap_io;
use ata_common::runlog::{
    JOB_EVENT, JOB_RESULT, JobEvent, JobEventKind, JobResult, MANIFEST, RunManifest,
};

use crate::experiment::Experiment;
use crate::report::RunRecord;
use crate::server::Resume;

/// A stopped run, as its log tells it.
#[derive(Debug)]
pub struct StoppedRun {
    pub run: RunId,
    pub experiment: Experiment,
    pub resume: Resume,
    /// Segments read, each with why it ended early, if it did.
    pub segments: Vec<(PathBuf, Option<String>)>,
}

impl StoppedRun {
    pub fn read(run_dir: &Path) -> anyhow::Result<Self> {
        let paths = RunRecord::segments(run_dir)?;
        let mut manifest: Option<RunManifest> = None;
        let mut results: BTreeMap<JobId, JobResult> = BTreeMap::new();
        let mut last_leases: BTreeMap<JobId, u32> = BTreeMap::new();
        let mut segments = Vec::new();
        let mut next = 0;
        for path in &paths {
            let (messages, cut) = mcap_io::read_salvaged(path)
                .with_context(|| format!("while reading {}", path.display()))?;
            for m in &messages {
                if m.topic == MANIFEST.name {
                    let found: RunManifest = m.decode(&MANIFEST)?;
                    next = next.max(found.segment + 1);
                    if manifest.is_none() {
                        manifest = Some(found);
                    }
                } else if m.topic == JOB_RESULT.name {
                    let r: JobResult = m.decode(&JOB_RESULT)?;
                    results.entry(r.job.clone()).or_insert(r);
                } else if m.topic == JOB_EVENT.name {
                    let e: JobEvent = m.decode(&JOB_EVENT)?;
                    if e.event == JobEventKind::Leased {
                        let last = last_leases.entry(e.job).or_default();
                        *last = (*last).max(e.attempt.0);
                    }
                }
            }
            segments.push((path.clone(), cut));
        }
        let manifest = manifest.with_context(|| {
            format!(
                "no run manifest in {}: nothing to resume",
                run_dir.display()
            )
        })?;
        let experiment = Experiment::parse(&manifest.experiment_toml).with_context(|| {
            format!(
                "the experiment logged in {} no longer parses",
                run_dir.display()
            )
        })?;
        let run = RunId::new(manifest.run.as_str()).context("the logged run id is not valid")?;
        // A segment number never reused, even if a segment lost its manifest.
        let next = next.max(paths.len() as u32);
        Ok(Self {
            run,
            experiment,
            resume: Resume {
                segment: next,
                results: results.into_values().collect(),
                last_leases,
            },
            segments,
        })
    }
}
