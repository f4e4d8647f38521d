//! `ata resume RUN_DIR`: what a new coordinator needs to go on with a run
//! whose coordinator stopped, read from the run log's segments alone (a
//! segment cut short by the crash is read up to the cut: every whole message
//! before it, so every acknowledged result).

use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::ids::{JobId, RunId};
use ata_common::runlog::JobResult;

use crate::experiment::Experiment;
use crate::plan;
use crate::scheduler::Scheduler;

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

/// What a resumed coordinator starts from: the old segments' results and
/// last lease numbers, and the number of its own new segment.
#[derive(Debug, Clone, Default)]
pub struct Resume {
    pub segment: u32,
    pub results: Vec<JobResult>,
    pub last_leases: std::collections::BTreeMap<JobId, u32>,
}

/// Marks the finished jobs of a stopped run done, adds the arms their
/// results made possible, and marks those done too where they finished.
pub fn restore(
    scheduler: &mut Scheduler,
    experiment: &Experiment,
    r: &Resume,
) -> anyhow::Result<()> {
    let results: Vec<_> = r
        .results
        .iter()
        .map(|x| (x.job.clone(), x.attempt, x.worker.clone(), x.output.clone()))
        .collect();
    let mut restored = scheduler.restore(&results, &r.last_leases);
    loop {
        let more = plan::follow_up(experiment, &scheduler.outputs());
        let added = scheduler
            .extend(more)
            .context("while planning the jobs that follow the affinity")?;
        if added.is_empty() {
            break;
        }
        restored += scheduler.restore(&results, &r.last_leases);
    }
    tracing::info!(
        restored,
        planned = scheduler.counts().total,
        "resumed: finished jobs are not run again"
    );
    Ok(())
}
