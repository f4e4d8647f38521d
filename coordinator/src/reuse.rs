//! `ata run --reuse EARLIER_RUN`: a new run that takes the finished jobs of
//! an earlier one instead of running them again, wherever they are the same
//! job. Re-evaluating a run's policies with more rollouts, or adding an
//! affinity method, then costs the new jobs alone.
//!
//! A job is the same when its id, its kind, its dependencies and its spec
//! are equal to what the earlier run logged, and every job it depends on is
//! taken too: a spec names its inputs by the job that made them, so equal
//! specs over taken inputs are the same computation. The taken results are
//! written into the new run's log (the new run stands alone: report,
//! replay, export and resume read it without the earlier one) and their
//! artifacts are copied into its store, each checked against its hash.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::ids::{ArtifactHash, JobId};
use ata_common::protocol::jobs::Numerics;
use ata_common::runlog::{JobPlanned, JobResult};

use crate::experiment::Experiment;
use crate::plan;
use crate::scheduler::{JobState, PlannedJob, Scheduler};

/// An earlier run whose finished jobs a new run may take.
#[derive(Debug)]
pub struct Donor {
    pub run: String,
    dir: PathBuf,
    planned: BTreeMap<JobId, JobPlanned>,
    results: BTreeMap<JobId, JobResult>,
}

impl Donor {
    /// Reads every log segment of the run in `dir`.
    pub fn read(dir: &Path) -> anyhow::Result<Self> {
        let logged = crate::runlog::read_segments(&crate::runlog::segments(dir)?)
            .with_context(|| format!("while reading the run to reuse, {}", dir.display()))?;
        Ok(Self {
            run: logged.manifest.run,
            dir: dir.to_owned(),
            planned: logged.planned,
            results: logged.results,
        })
    }

    /// The arithmetic the earlier run's training and affinity jobs were
    /// planned with, which a run reusing it plans with too unless told
    /// otherwise: its jobs are then the same computation.
    pub fn numerics(&self) -> anyhow::Result<Numerics> {
        crate::resume::logged_numerics(&self.planned)
            .with_context(|| format!("the run to reuse, {}", self.dir.display()))
    }

    /// The earlier results of the jobs in `plan` that are the same job
    /// there (see the module's documentation), in `plan`'s order.
    pub fn matching(&self, plan: &[&PlannedJob]) -> Vec<JobResult> {
        let by_id: BTreeMap<&JobId, &PlannedJob> = plan.iter().map(|j| (j.id(), *j)).collect();
        let mut taken: BTreeMap<&JobId, bool> = BTreeMap::new();
        plan.iter()
            .filter(|j| self.same(j.id(), &by_id, &mut taken))
            .map(|j| self.results[j.id()].clone())
            .collect()
    }

    fn same<'a>(
        &self,
        id: &'a JobId,
        plan: &BTreeMap<&'a JobId, &'a PlannedJob>,
        taken: &mut BTreeMap<&'a JobId, bool>,
    ) -> bool {
        if let Some(&known) = taken.get(id) {
            return known;
        }
        // Plans are acyclic (the scheduler checks), so this ends; marking
        // the job first keeps a malformed log from recursing forever.
        taken.insert(id, false);
        let Some(job) = plan.get(id) else {
            return false;
        };
        let same = self.results.contains_key(id)
            && self.planned.get(id) == Some(job.logged())
            && job.deps().iter().all(|d| self.same(d, plan, taken));
        taken.insert(id, same);
        same
    }

    /// Whether the earlier run's store holds this artifact.
    pub fn holds(&self, hash: &ArtifactHash) -> bool {
        self.dir.join("artifacts").join(hash.as_str()).exists()
    }

    /// Whether the earlier run's store holds this artifact whole; a damaged
    /// one is named in a warning and counts as missing (left where it is:
    /// the earlier run's directory is not this run's to change).
    pub fn holds_intact(&self, hash: &ArtifactHash) -> bool {
        let path = self.dir.join("artifacts").join(hash.as_str());
        let Ok(bytes) = std::fs::read(&path) else {
            return false;
        };
        let got = ArtifactHash::of(&bytes);
        if &got == hash {
            return true;
        }
        eprintln!(
            "warning: artifact {} in {} is damaged (its bytes hash to {}): not taken; the job that made it runs again",
            hash.short(),
            path.display(),
            got.short()
        );
        false
    }

    /// Copies the artifacts `results` name into the store at `store`,
    /// checking each against its hash; an artifact already there is kept,
    /// one the earlier run does not hold is left out (the run reopened
    /// every job whose artifacts it still needs,
    /// [`Scheduler::reopen_missing`]), and so is a damaged one, which
    /// [`Donor::holds_intact`] reported and the run reopened.
    pub fn copy_artifacts(&self, results: &[JobResult], store: &Path) -> anyhow::Result<u64> {
        let mut copied = 0;
        let mut seen = BTreeSet::new();
        for r in results {
            for hash in r.output.artifacts() {
                if !seen.insert(hash.clone())
                    || store.join(hash.as_str()).exists()
                    || !self.holds(hash)
                {
                    continue;
                }
                let from = self.dir.join("artifacts").join(hash.as_str());
                let bytes = std::fs::read(&from).with_context(|| {
                    format!(
                        "cannot read artifact {} of job {} of run {} at {}",
                        hash.short(),
                        r.job,
                        self.run,
                        from.display()
                    )
                })?;
                if &ArtifactHash::of(&bytes) != hash {
                    // Reported, and its job reopened, by `holds_intact`.
                    continue;
                }
                let to = store.join(hash.as_str());
                let tmp = store.join(format!(".{}.partial", hash.as_str()));
                std::fs::write(&tmp, &bytes)
                    .and_then(|()| std::fs::rename(&tmp, &to))
                    .with_context(|| format!("while writing {}", to.display()))?;
                copied += bytes.len() as u64;
            }
        }
        Ok(copied)
    }
}

/// Marks done the jobs an earlier run finished that are the same job here
/// (see the module's documentation), adding the arms their results made possible and
/// taking those too where they are the same; returns the results taken.
pub fn take(
    scheduler: &mut Scheduler,
    experiment: &Experiment,
    donor: &Donor,
) -> anyhow::Result<Vec<JobResult>> {
    let mut taken = Vec::new();
    loop {
        let fresh: Vec<JobResult> = donor
            .matching(&scheduler.planned())
            .into_iter()
            .filter(|r| !matches!(scheduler.state(&r.job), Some(JobState::Done(_))))
            .collect();
        if fresh.is_empty() {
            return Ok(taken);
        }
        let results: Vec<_> = fresh
            .iter()
            .map(|x| (x.job.clone(), x.attempt, x.worker.clone(), x.output.clone()))
            .collect();
        scheduler.restore(&results, &Default::default());
        taken.extend(fresh);
        let more = plan::follow_up(experiment, &scheduler.outputs());
        scheduler
            .extend(more)
            .context("while planning the jobs that follow the affinity")?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ata_common::ids::{Attempt, WorkerId};
    use ata_common::protocol::JobOutput;

    use crate::experiment::Experiment;

    const SYNTHETIC: &str = "name = \"s\"\nseed = 1\n[synthetic]\nsources = 2\ntargets = 2\npretrain_ms = 5\nfinetune_ms = 5\n";

    fn result(job: &JobId) -> JobResult {
        JobResult {
            job: job.clone(),
            attempt: Attempt(1),
            worker: WorkerId::new("w").unwrap(),
            elapsed_ms: 1,
            output: JobOutput::Sleep { artifact: None },
        }
    }

    fn donor(plan: &[PlannedJob], finished: impl Fn(&JobId) -> bool) -> Donor {
        Donor {
            run: "earlier".into(),
            dir: PathBuf::from("/nonexistent"),
            planned: plan
                .iter()
                .map(|j| (j.id().clone(), j.logged().clone()))
                .collect(),
            results: plan
                .iter()
                .filter(|j| finished(j.id()))
                .map(|j| (j.id().clone(), result(j.id())))
                .collect(),
        }
    }

    /// The same plan takes every finished job; a job whose spec changed is
    /// run again, and so is everything that depends on it, even where
    /// their own specs did not change.
    #[test]
    fn only_the_same_jobs_over_taken_inputs_are_taken() {
        let e = Experiment::parse(SYNTHETIC).unwrap();
        let plan = crate::plan::plan(&e);
        let refs: Vec<&PlannedJob> = plan.iter().collect();
        let all = donor(&plan, |_| true);
        assert_eq!(all.matching(&refs).len(), plan.len());

        let changed = plan
            .iter()
            .find(|j| j.deps().is_empty())
            .unwrap()
            .id()
            .clone();
        let dependents: BTreeSet<JobId> = plan
            .iter()
            .filter(|j| j.deps().contains(&changed))
            .map(|j| j.id().clone())
            .collect();
        assert!(!dependents.is_empty());
        let mut earlier = donor(&plan, |_| true);
        let mut old = earlier.planned[&changed].clone();
        old.kind = "something else".into();
        earlier.planned.insert(changed.clone(), old);
        let taken: BTreeSet<JobId> = earlier.matching(&refs).into_iter().map(|r| r.job).collect();
        assert!(!taken.contains(&changed));
        assert!(taken.is_disjoint(&dependents));
        assert_eq!(taken.len(), plan.len() - 1 - dependents.len());

        let unfinished = donor(&plan, |id| id != &changed);
        let taken: BTreeSet<JobId> = unfinished
            .matching(&refs)
            .into_iter()
            .map(|r| r.job)
            .collect();
        assert!(!taken.contains(&changed) && taken.is_disjoint(&dependents));
    }

    /// A run planned with numerics 1 gives its numerics to a run that
    /// reuses it, which then takes all its training; planned with the
    /// newest, that run would take no training job.
    #[test]
    fn a_reusing_run_plans_the_numerics_of_the_run_it_reuses() {
        let text = "name = \"p\"\nseed = 1\n[scale]\ntasks = [\"milk\", \"butter\"]\nsource_demos = 2\ntarget_demos = 1\npretrain_epochs = 1\nfinetune_epochs = 1\nepoch_eval_trials = 0\neval_trials = 2\n[transfer_matrix]\n";
        let mut old = Experiment::parse(text).unwrap();
        old.numerics = Numerics::FIRST;
        let old_plan = crate::plan::plan(&old);
        let earlier = donor(&old_plan, |_| true);
        assert_eq!(earlier.numerics().unwrap(), Numerics::FIRST);
        let mut new = Experiment::parse(text).unwrap();
        let trains = |plan: &[PlannedJob]| {
            plan.iter()
                .filter(|j| j.spec().numerics().is_some())
                .count()
        };
        let taken_trains = |e: &Experiment| {
            let plan = crate::plan::plan(e);
            let refs: Vec<&PlannedJob> = plan.iter().collect();
            let taken: BTreeSet<JobId> =
                earlier.matching(&refs).into_iter().map(|r| r.job).collect();
            plan.iter()
                .filter(|j| j.spec().numerics().is_some() && taken.contains(j.id()))
                .count()
        };
        assert!(trains(&old_plan) > 0);
        assert_eq!(taken_trains(&new), 0, "another arithmetic is another job");
        new.numerics = earlier.numerics().unwrap();
        assert_eq!(taken_trains(&new), trains(&old_plan));
    }

    #[test]
    fn a_missing_or_damaged_artifact_is_left_out() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("new");
        std::fs::create_dir_all(dir.path().join("old/artifacts")).unwrap();
        std::fs::create_dir_all(&store).unwrap();
        let bytes = b"a checkpoint".to_vec();
        let hash = ArtifactHash::of(&bytes);
        let job = JobId::from_parts(&["seed-0", "pretrain", "milk"]).unwrap();
        let r = JobResult {
            output: JobOutput::Demos {
                dataset: hash.clone(),
                demos: 1,
                episodes: 1,
                mean_steps: 1.0,
            },
            ..result(&job)
        };
        let earlier = Donor {
            run: "earlier".into(),
            dir: dir.path().join("old"),
            planned: BTreeMap::new(),
            results: BTreeMap::new(),
        };
        // Not held: left out (the run made it again where it reads it).
        let missing = earlier.copy_artifacts(std::slice::from_ref(&r), &store);
        assert_eq!(missing.unwrap(), 0);
        assert!(!store.join(hash.as_str()).exists());

        let at = dir.path().join("old/artifacts").join(hash.as_str());
        std::fs::write(&at, b"another checkpoint").unwrap();
        // Damaged: not held whole, so the run made it again, and never
        // copied.
        assert!(earlier.holds(&hash) && !earlier.holds_intact(&hash));
        let damaged = earlier.copy_artifacts(std::slice::from_ref(&r), &store);
        assert_eq!(damaged.unwrap(), 0);
        assert!(!store.join(hash.as_str()).exists());

        std::fs::write(&at, &bytes).unwrap();
        let copied = earlier
            .copy_artifacts(std::slice::from_ref(&r), &store)
            .unwrap();
        assert_eq!(copied, bytes.len() as u64);
        assert_eq!(std::fs::read(store.join(hash.as_str())).unwrap(), bytes);
    }
}
