//! The live status line of `ata run`.

use std::collections::BTreeMap;
use std::time::Duration;

use ata_common::protocol::JobSpec;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::scheduler::{JobState, Millis, Scheduler};

/// How long finished jobs took, by the kind of work they are (a
/// pre-training and its evaluation differ a hundredfold), for the ETA.
#[derive(Debug, Default)]
pub struct Pace {
    by_work: BTreeMap<String, (f64, u32)>,
    all: (f64, u32),
}

impl Pace {
    /// A job of this spec finished in `elapsed_ms`, here or in the log a
    /// run was resumed or reused from.
    pub fn record(&mut self, spec: &JobSpec, elapsed_ms: u64) {
        let ms = elapsed_ms as f64;
        let entry = self.by_work.entry(work(spec)).or_default();
        *entry = (entry.0 + ms, entry.1 + 1);
        self.all = (self.all.0 + ms, self.all.1 + 1);
    }

    /// The mean time of finished jobs of the same work, else of all of
    /// them; none before the first.
    fn expected_ms(&self, spec: &JobSpec) -> Option<f64> {
        let mean = |(sum, n): (f64, u32)| (n > 0).then(|| sum / f64::from(n));
        self.by_work
            .get(&work(spec))
            .copied()
            .and_then(mean)
            .or_else(|| mean(self.all))
    }
}

/// What a job's time depends on: its kind and, for training, whether it
/// starts from a checkpoint, how much data it reads and its budget (a
/// synthetic job's, its length).
fn work(spec: &JobSpec) -> String {
    match spec {
        JobSpec::Train(t) => format!(
            "train from {} on {} datasets, {:?}, {:?}",
            if t.init.is_some() {
                "a checkpoint"
            } else {
                "scratch"
            },
            t.data.len(),
            t.budget,
            t.model
        ),
        JobSpec::Sleep(sleep) => format!("sleep {} ms", sleep.ms),
        other => other.kind().to_owned(),
    }
}

/// Seconds left: every open job's expected time (what finished jobs of the
/// same work took, less what a running one has run), shared by the live
/// workers. Rough while few jobs of a kind have finished.
pub fn eta(s: &Scheduler, pace: &Pace, now: Millis) -> Option<f64> {
    let mut left_ms = 0.0;
    for job in s.planned() {
        let ran_ms = match s.state(job.id()) {
            Some(JobState::Blocked | JobState::Ready) => 0.0,
            Some(JobState::Leased(l)) => now.0.saturating_sub(l.since.0) as f64,
            _ => continue,
        };
        left_ms += (pace.expected_ms(job.spec())? - ran_ms).max(0.0);
    }
    let workers = s.workers().iter().filter(|w| w.2).count().max(1);
    Some(left_ms / 1000.0 / workers as f64)
}

/// One line: jobs by state, workers, ETA, failures.
pub fn line(s: &Scheduler, pace: &Pace, now: Millis) -> String {
    let c = s.counts();
    let workers = s.workers();
    let alive = workers.iter().filter(|w| w.2).count();
    let eta = eta(s, pace, now)
        .map(|e| format!(" · eta {}", fmt_secs(e)))
        .unwrap_or_default();
    let mut text = format!(
        "{} done · {} running · {} ready · {} waiting · {} failed · {alive} worker{}{eta}",
        c.done,
        c.leased,
        c.ready,
        c.blocked,
        c.failed + c.skipped,
        if alive == 1 { "" } else { "s" },
    );
    let failures = s.failures();
    if let Some((job, attempt, _)) = failures.last() {
        text.push_str(&format!(
            " · last failure {}",
            crate::runlog::job_log_path(job, *attempt)
        ));
    }
    text
}

pub fn fmt_secs(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

#[derive(Debug)]
pub struct Display {
    bar: ProgressBar,
    /// Without a terminal, a plain log line this often.
    last_plain: Duration,
    live: bool,
}

impl Display {
    pub fn new(total: u32, live: bool) -> Self {
        let bar = ProgressBar::with_draw_target(
            Some(u64::from(total)),
            if live {
                ProgressDrawTarget::stderr_with_hz(4)
            } else {
                ProgressDrawTarget::hidden()
            },
        );
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:24}] {pos}/{len} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        Self {
            bar,
            last_plain: Duration::ZERO,
            live,
        }
    }

    /// Called at every tick of the loop; the line (an ETA over every open
    /// job) is made only when it is shown.
    pub fn update(&mut self, s: &Scheduler, pace: &Pace, now: Millis, elapsed: Duration) {
        if self.live && !self.bar.is_hidden() {
            let c = s.counts();
            // The plan grows when the arms that follow the affinity come in.
            self.bar.set_length(u64::from(c.total));
            self.bar.set_position(u64::from(c.done));
            self.bar.set_message(line(s, pace, now));
        } else if elapsed >= self.last_plain + Duration::from_secs(10) {
            self.last_plain = elapsed;
            let c = s.counts();
            tracing::info!("{}/{} · {}", c.done, c.total, line(s, pace, now));
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ata_common::ids::{Incarnation, JobId, TaskId, WorkerId};
    use ata_common::protocol::jobs::{DemosSpec, SleepSpec};
    use ata_common::protocol::{ArtifactRef, Backend, Hello};

    use crate::scheduler::{Needs, PlannedJob, SchedulerConfig, SchedulerEvent};

    fn sleep(name: &str, inputs: &[&str]) -> PlannedJob {
        let spec = JobSpec::Sleep(SleepSpec {
            ms: 0,
            inputs: inputs
                .iter()
                .map(|i| ArtifactRef::Output(JobId::from_parts(&[i]).unwrap()))
                .collect(),
            output_bytes: 0,
            fail_attempts: 0,
            seed: 0,
        });
        PlannedJob::new(JobId::from_parts(&[name]).unwrap(), spec, Needs::default())
    }

    #[test]
    fn the_eta_adds_what_each_open_job_is_expected_to_take_shared_by_the_workers() {
        let mut s = Scheduler::new(
            SchedulerConfig::default(),
            vec![sleep("a", &[]), sleep("b", &["a"])],
        )
        .unwrap();
        let mut pace = Pace::default();
        assert_eq!(eta(&s, &pace, Millis(0)), None);
        // Only another kind of work has finished: its mean stands in.
        let demos = JobSpec::Demos(DemosSpec {
            task: TaskId::parse("milk").unwrap(),
            count: 1,
            seed: 0,
            grasp: Default::default(),
            switches: Default::default(),
            perturb: 0.0,
            suite: Default::default(),
        });
        pace.record(&demos, 1000);
        assert_eq!(eta(&s, &pace, Millis(0)), Some(2.0));
        // Sleeps of 4 s and 2 s finished: 3 s each, no worker yet (one is
        // assumed).
        pace.record(s.planned()[0].spec(), 4000);
        pace.record(s.planned()[0].spec(), 2000);
        assert_eq!(eta(&s, &pace, Millis(0)), Some(6.0));
        // a leased at 1 s; at 2.5 s it has 1.5 s to go, b all of its 3.
        let hello = Hello {
            worker: WorkerId::new("w").unwrap(),
            incarnation: Incarnation(1),
            host: "h".into(),
            cores: 1,
            pid: 1,
            backend: Backend::Cpu,
            device: None,
            arithmetic: None,
            free_slots: 1,
            cached: Vec::new(),
            holding: Vec::new(),
        };
        s.handle(Millis(1000), SchedulerEvent::Hello(&hello));
        assert_eq!(eta(&s, &pace, Millis(2500)), Some(4.5));
        // Past its expected time a running job counts nothing.
        assert_eq!(eta(&s, &pace, Millis(9000)), Some(3.0));
    }

    #[test]
    fn times() {
        assert_eq!(fmt_secs(59.4), "59s");
        assert_eq!(fmt_secs(61.0), "1m01s");
        assert_eq!(fmt_secs(3700.0), "1h01m");
    }
}
