//! Worker liveness: a lost worker's leases wait out the grace period, a
//! lease without progress times out, and either goes back to the queue
//! (an infrastructure failure, which does not count against the job).

use super::*;

impl Scheduler {
    /// A worker process's liveliness token vanished. Its leases wait out
    /// the grace period (see [`SchedulerConfig::grace_ms`]). The token of a
    /// process that no longer holds the id changes nothing.
    pub(in crate::scheduler) fn worker_lost(
        &mut self,
        now: Millis,
        (worker, incarnation): (&WorkerId, Incarnation),
    ) {
        if let Some(w) = self.workers.get_mut(worker)
            && w.incarnation == incarnation
            && w.liveness == Liveness::Alive
        {
            w.liveness = Liveness::Lost { since: now };
            self.effects.push(Effect::Worker(WorkerEvent {
                worker: worker.clone(),
                event: WorkerEventKind::Lost,
                host: Some(w.host.clone()),
                backend: Some(w.backend),
                device: w.device.clone(),
                arithmetic: w.arithmetic.clone(),
                reason: None,
            }));
        }
    }

    /// The clock moved: expire leases of workers lost for longer than the
    /// grace period, and leases without progress.
    pub(in crate::scheduler) fn tick(&mut self, now: Millis) {
        let grace = self.config.grace_ms;
        let expired: Vec<WorkerId> = self
            .workers
            .iter()
            .filter(|(_, w)| matches!(w.liveness, Liveness::Lost { since } if now.since(since) >= grace))
            .map(|(id, _)| id.clone())
            .collect();
        for worker in expired {
            let Some(w) = self.workers.remove(&worker) else {
                continue;
            };
            for job in self.leases_of(&worker, w.incarnation) {
                self.requeue_infra(&job, format!("worker {worker} was lost"));
            }
        }
        let timeout = self.config.progress_timeout_ms;
        let silent: Vec<JobId> = self
            .leased
            .iter()
            .filter(|id| matches!(self.jobs.get(*id).map(|j| &j.state), Some(JobState::Leased(l)) if now.since(l.last_heard) >= timeout))
            .cloned()
            .collect();
        for job in silent {
            self.requeue_infra(&job, format!("no progress for {} s", timeout / 1000));
        }
    }

    /// The jobs leased to one process of `worker`.
    pub(super) fn leases_of(&self, worker: &WorkerId, incarnation: Incarnation) -> Vec<JobId> {
        self.leased
            .iter()
            .filter(|id| {
                matches!(self.jobs.get(*id).map(|j| &j.state),
                    Some(JobState::Leased(l)) if &l.worker == worker && l.incarnation == incarnation)
            })
            .cloned()
            .collect()
    }

    pub(super) fn requeue_infra(&mut self, id: &JobId, reason: String) {
        let max = self.config.max_infra_requeues;
        let Some(job) = self.jobs.get_mut(id) else {
            return;
        };
        let attempt = match &job.state {
            JobState::Leased(l) => l.attempt,
            _ => return,
        };
        job.infra_requeues += 1;
        if job.infra_requeues > max {
            self.set_state(
                id,
                JobState::Failed {
                    reason: format!("given up after {max} infrastructure failures, last: {reason}"),
                },
            );
            self.effects.push(Effect::Job(JobEvent {
                job: id.clone(),
                attempt,
                event: JobEventKind::Failed,
                worker: None,
                reason: Some(reason),
                log: None,
            }));
            self.skip_dependents(id);
            return;
        }
        self.enqueue(id, attempt, JobEventKind::Requeued, Some(reason));
    }
}
