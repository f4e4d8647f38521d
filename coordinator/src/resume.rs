//! `ata resume RUN_DIR`: what a new coordinator needs to go on with a run
//! whose coordinator stopped, read from the run log's segments alone (a
//! segment cut short by the crash is read up to the cut: every whole message
//! before it, so every acknowledged result).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use ata_common::ids::{JobId, RunId};
use ata_common::protocol::jobs::Numerics;
use ata_common::runlog::{JobPlanned, JobResult};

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
        let mut experiment =
            Experiment::parse(&logged.manifest.experiment_toml).with_context(|| {
                format!(
                    "the experiment logged in {} no longer parses",
                    run_dir.display()
                )
            })?;
        experiment.numerics = logged_numerics(&logged.planned)
            .with_context(|| format!("the run in {}", run_dir.display()))?;
        let run =
            RunId::new(logged.manifest.run.as_str()).context("the logged run id is not valid")?;
        Ok(Self {
            run,
            experiment,
            resume: Resume {
                segment: logged.next_segment,
                results: logged.results.into_values().collect(),
                last_leases: logged.last_leases,
                planned: logged.planned,
                arithmetic: logged.arithmetic,
                started_by: match &logged.manifest.git_revision {
                    Some(rev) => format!("ata {} ({rev})", logged.manifest.ata_version),
                    None => format!("ata {}", logged.manifest.ata_version),
                },
            },
            cuts: logged.cuts,
        })
    }
}

impl StoppedRun {
    /// Every job the run plans, when each has a result in the log (the run
    /// is finished), else `None`.
    pub fn finished(&self) -> anyhow::Result<Option<u32>> {
        let mut scheduler = Scheduler::new(
            self.experiment.scheduler_config(),
            plan::plan(&self.experiment),
        )
        .context("while planning the experiment")?;
        restore(&mut scheduler, &self.experiment, &self.resume)?;
        let counts = scheduler.counts();
        Ok((counts.done == counts.total).then_some(counts.total))
    }
}

/// The arithmetic of the log's training and affinity jobs, which a resume
/// plans them with again (this build's newest where it planned none).
/// Refused where the log planned two, or one this build does not compute.
pub fn logged_numerics(planned: &BTreeMap<JobId, JobPlanned>) -> anyhow::Result<Numerics> {
    let mut seen = planned.values().filter_map(|p| p.spec.numerics());
    let Some(first) = seen.next() else {
        return Ok(Numerics::CURRENT);
    };
    if let Some(other) = seen.find(|n| *n != first) {
        anyhow::bail!("its log plans jobs of numerics {first} and of {other}, which no run mixes");
    }
    anyhow::ensure!(
        first.is_known(),
        "its log plans jobs of numerics {first}, and this build computes {} to {}: resume it with a newer build",
        Numerics::FIRST,
        Numerics::CURRENT
    );
    Ok(first)
}

/// What a resumed coordinator starts from: the old segments' results and
/// last lease numbers, and the number of its own new segment.
#[derive(Debug, Clone, Default)]
pub struct Resume {
    pub segment: u32,
    pub results: Vec<JobResult>,
    pub last_leases: BTreeMap<JobId, u32>,
    /// Every job as the run's log planned it.
    pub planned: BTreeMap<JobId, JobPlanned>,
    /// The build that wrote the first segment, to name in errors.
    pub started_by: String,
    /// The class of CPU arithmetic its workers computed in, when one said.
    pub arithmetic: Option<String>,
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
    if let Some(a) = &r.arithmetic {
        scheduler.keep_arithmetic(a.clone());
    }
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
    let changed = plan_changes(scheduler, &r.planned);
    if let Some((first, why)) = changed.first() {
        anyhow::bail!(
            "this build plans {} of the run's {} logged jobs otherwise than its log (first: {first}, {why}), so its results would mix two computations: resume it with the build that started it ({}), or start a new run that takes the unchanged jobs, `ata run EXPERIMENT --reuse RUN_DIR`",
            changed.len(),
            r.planned.len(),
            r.started_by
        );
    }
    tracing::info!(
        restored,
        planned = scheduler.counts().total,
        "resumed: finished jobs are not run again"
    );
    Ok(())
}

/// Jobs the log planned that the scheduler plans otherwise or not at all,
/// each with what differs. A build whose planner changed a spec (another
/// default, a new field) would otherwise take the logged results of the
/// old computation as results of the new one.
pub fn plan_changes(
    scheduler: &Scheduler,
    logged: &BTreeMap<JobId, JobPlanned>,
) -> Vec<(JobId, String)> {
    let mut changed = Vec::new();
    for (id, old) in logged {
        match scheduler.job(id).map(|j| j.logged()) {
            None => changed.push((id.clone(), "which it does not plan".to_owned())),
            Some(new) if new != old => {
                let old = serde_json::to_value(old).unwrap_or_default();
                let new = serde_json::to_value(new).unwrap_or_default();
                let at = first_difference(&old, &new, String::new());
                changed.push((id.clone(), format!("at `{at}`")));
            }
            Some(_) => {}
        }
    }
    changed
}

/// The path of the first place two JSON values differ (`spec.train.steps`).
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, path: String) -> String {
    use serde_json::Value;
    let join = |key: &str| {
        if path.is_empty() {
            key.to_owned()
        } else {
            format!("{path}.{key}")
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for key in keys {
                match (x.get(key), y.get(key)) {
                    (Some(u), Some(v)) if u == v => {}
                    (Some(u), Some(v)) => return first_difference(u, v, join(key)),
                    _ => return join(key),
                }
            }
            path
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                if u != v {
                    return first_difference(u, v, join(&i.to_string()));
                }
            }
            path
        }
        _ => path,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::Experiment;

    fn synthetic() -> Experiment {
        Experiment::parse(
            "name = \"s\"\nseed = 1\n[synthetic]\nsources = 2\ntargets = 1\npretrain_ms = 5\nfinetune_ms = 5\n",
        )
        .unwrap()
    }

    fn logged_plan(experiment: &Experiment) -> BTreeMap<JobId, JobPlanned> {
        plan::plan(experiment)
            .iter()
            .map(|j| (j.id().clone(), j.logged().clone()))
            .collect()
    }

    fn resume(planned: BTreeMap<JobId, JobPlanned>) -> Resume {
        Resume {
            planned,
            started_by: "ata 0.0.0 (abc1234)".into(),
            ..Resume::default()
        }
    }

    fn scheduler(experiment: &Experiment) -> Scheduler {
        Scheduler::new(experiment.scheduler_config(), plan::plan(experiment)).unwrap()
    }

    #[test]
    fn a_log_planned_as_this_build_plans_resumes() {
        let experiment = synthetic();
        let r = resume(logged_plan(&experiment));
        restore(&mut scheduler(&experiment), &experiment, &r).unwrap();
    }

    #[test]
    fn a_log_this_build_plans_otherwise_is_refused_naming_the_job_and_field() {
        let experiment = synthetic();
        let mut planned = logged_plan(&experiment);
        let id = JobId::from_parts(&["pretrain", "s1"]).unwrap();
        let mut old = planned[&id].clone();
        if let ata_common::protocol::JobSpec::Sleep(s) = &mut old.spec {
            s.ms += 1;
        }
        planned.insert(id, old);
        let err = restore(&mut scheduler(&experiment), &experiment, &resume(planned))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("1 of the run's 4 logged jobs")
                && err.contains("pretrain.s1, at `spec.sleep.ms`")
                && err.contains("abc1234")
                && err.contains("--reuse"),
            "{err}"
        );
    }

    /// A resumed run keeps the class of CPU arithmetic of its log's first
    /// joined worker that named one, and refuses a worker of another.
    #[test]
    fn a_resumed_run_keeps_its_logged_arithmetic() {
        use ata_common::ids::WorkerId;
        use ata_common::protocol::{Backend, Hello, LeaseReply};
        use ata_common::runlog::{RunManifest, WorkerEvent, WorkerEventKind};
        let experiment = Experiment::parse(
            "name = \"a\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 0\npretrain_ms = 0\nfinetune_ms = 0\n",
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut log = crate::runlog::RunLog::create(dir.path(), 0).unwrap();
        log.manifest(&RunManifest {
            run: "a".into(),
            segment: 0,
            experiment: "a".into(),
            experiment_toml: experiment.text.clone(),
            seed: 0,
            ata_version: "test".into(),
            protocol: 0,
            git_revision: None,
            host: "here".into(),
            started_unix_ms: 0,
            jobs: 0,
            insecure_listen: Vec::new(),
            reused: None,
            remade: Vec::new(),
        })
        .unwrap();
        let event = |worker: &str, event, arithmetic: Option<&str>| WorkerEvent {
            worker: WorkerId::new(worker).unwrap(),
            event,
            host: None,
            backend: Some(Backend::Cpu),
            device: None,
            arithmetic: arithmetic.map(str::to_owned),
            reason: None,
        };
        for e in [
            event("gpu", WorkerEventKind::Joined, None),
            event("odd", WorkerEventKind::Refused, Some("x86-64-v2")),
            event("w", WorkerEventKind::Joined, Some("x86-64-v3")),
            event("v", WorkerEventKind::Joined, Some("x86-64-v4")),
        ] {
            log.worker_event(&e).unwrap();
        }
        log.finish().unwrap();
        let stopped = StoppedRun::read(dir.path()).unwrap();
        assert_eq!(stopped.resume.arithmetic.as_deref(), Some("x86-64-v3"));
        let mut s = scheduler(&stopped.experiment);
        restore(&mut s, &stopped.experiment, &stopped.resume).unwrap();
        let hello = Hello {
            worker: WorkerId::new("late").unwrap(),
            incarnation: ata_common::ids::Incarnation(1),
            host: "h".into(),
            cores: 1,
            pid: 1,
            backend: Backend::Cpu,
            device: None,
            arithmetic: Some("x86-64-v2".into()),
            free_slots: 1,
            cached: Vec::new(),
            holding: Vec::new(),
        };
        let reply = s.handle(
            crate::scheduler::Millis(0),
            crate::scheduler::SchedulerEvent::Hello(&hello),
        );
        assert!(
            matches!(reply, Some(LeaseReply::Refused { .. })),
            "{reply:?}"
        );
    }

    /// Each run committed under docs/ can be carried on with this build:
    /// the planner still plans every job its log holds as it was logged,
    /// in every segment and with the arms planned after the affinity (e2e
    /// `committed_runs_plan_today_the_jobs_they_logged` checks the first
    /// segment's plan through `ata plan --json`).
    #[test]
    fn every_committed_run_is_planned_as_its_log_says() {
        let docs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs");
        let mut runs = 0;
        for entry in std::fs::read_dir(&docs).unwrap() {
            let dir = entry.unwrap().path();
            if !dir.join("log-000.mcap").exists() {
                continue;
            }
            let stopped = StoppedRun::read(&dir).unwrap();
            let mut s = scheduler(&stopped.experiment);
            restore(&mut s, &stopped.experiment, &stopped.resume)
                .unwrap_or_else(|err| panic!("{}: {err:#}", dir.display()));
            runs += 1;
        }
        assert!(
            runs >= 10,
            "only {runs} committed runs under {}",
            docs.display()
        );
    }

    #[test]
    fn a_logged_job_this_build_does_not_plan_is_refused() {
        let experiment = synthetic();
        let mut planned = logged_plan(&experiment);
        let gone = JobId::from_parts(&["pretrain", "s9"]).unwrap();
        let mut old = planned[&JobId::from_parts(&["pretrain", "s1"]).unwrap()].clone();
        old.job = gone.clone();
        planned.insert(gone, old);
        let err = restore(&mut scheduler(&experiment), &experiment, &resume(planned))
            .unwrap_err()
            .to_string();
        assert!(err.contains("pretrain.s9, which it does not plan"), "{err}");
    }

    /// A log's training and affinity jobs are planned again with the
    /// numerics they were logged with: a run started by a build that
    /// planned numerics 1 resumes as it was (every committed run under
    /// docs/ is one: `every_committed_run_is_planned_as_its_log_says`), a
    /// new run plans this build's newest; a log of two, or of numerics this
    /// build does not compute, is refused.
    #[test]
    fn a_resume_plans_the_numerics_its_log_planned() {
        let text = "name = \"p\"\nseed = 1\n[scale]\ntasks = [\"milk\", \"butter\"]\nsource_demos = 2\ntarget_demos = 1\npretrain_epochs = 1\nfinetune_epochs = 1\nepoch_eval_trials = 0\neval_trials = 2\n[transfer_matrix]\n[affinity_matrix]\nstep_size = 1e-6\n";
        let fresh = Experiment::parse(text).unwrap();
        assert_eq!(fresh.numerics, Numerics::CURRENT);
        let mut old = fresh.clone();
        old.numerics = Numerics::FIRST;
        let logged = logged_plan(&old);
        assert_eq!(logged_numerics(&logged).unwrap(), Numerics::FIRST);
        // The fresh build's plan differs from that log in every training
        // job, so only the adopted numerics resume it.
        assert!(!plan_changes(&scheduler(&fresh), &logged).is_empty());
        restore(&mut scheduler(&old), &old, &resume(logged.clone())).unwrap();
        assert_eq!(
            logged_numerics(&logged_plan(&fresh)).unwrap(),
            Numerics::CURRENT
        );
        assert_eq!(
            logged_numerics(&logged_plan(&synthetic())).unwrap(),
            Numerics::CURRENT,
            "a log without training jobs resumes with the newest"
        );
        let mut mixed = logged.clone();
        let newer = logged_plan(&fresh);
        let (id, job) = newer
            .iter()
            .find(|(_, j)| j.spec.numerics().is_some())
            .unwrap();
        mixed.insert(id.clone(), job.clone());
        let err = logged_numerics(&mixed).unwrap_err().to_string();
        assert!(err.contains("which no run mixes"), "{err}");
        let mut unknown = fresh.clone();
        unknown.numerics = Numerics(Numerics::CURRENT.0 + 1);
        let err = logged_numerics(&logged_plan(&unknown))
            .unwrap_err()
            .to_string();
        assert!(err.contains("resume it with a newer build"), "{err}");
    }
}
