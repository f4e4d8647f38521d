//! `ata resume RUN_DIR`: what a new coordinator needs to go on with a run
//! whose coordinator stopped, read from the run log's segments alone (a
//! segment cut short by the crash is read up to the cut: every whole message
//! before it, so every acknowledged result).

use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::ids::RunId;

use crate::experiment::Experiment;
use crate::server::Resume;

/// A stopped run, as its log tells it.
#[derive(Debug)]
pub struct StoppedRun {
    pub run: RunId,
    pub experiment: Experiment,
    pub resume: Resume,
    /// Segments that ended early, and why.
    pub cuts: Vec<(PathBuf, String)>,
}

impl StoppedRun {
    pub fn read(run_dir: &Path) -> anyhow::Result<Self> {
        let logged = crate::runlog::read_segments(&crate::runlog::segments(run_dir)?)?;
        let experiment =
            Experiment::parse(&logged.manifest.experiment_toml).with_context(|| {
                format!(
                    "the experiment logged in {} no longer parses",
                    run_dir.display()
                )
            })?;
        let run =
            RunId::new(logged.manifest.run.as_str()).context("the logged run id is not valid")?;
        Ok(Self {
            run,
            experiment,
            resume: Resume {
                segment: logged.next_segment,
                results: logged.results.into_values().collect(),
                last_leases: logged.last_leases,
            },
            cuts: logged.cuts,
        })
    }
}
