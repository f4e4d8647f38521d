//! The scheduler's inputs as one type: once the plan is loaded, everything
//! that changes its state arrives as a [`SchedulerEvent`] through
//! [`Scheduler::handle`], and what it decides leaves as effects
//! ([`Scheduler::drain_effects`]) and, for a hello, the reply. Reports keep
//! their two halves: [`Scheduler::classify_report`] decides before the run
//! log is written, and the `Reported` event applies a report the log
//! holds, so a crash between the two cannot lose a result.

use super::*;

/// One input of the scheduler, at a time on its clock.
#[derive(Debug, Clone)]
pub enum SchedulerEvent<'a> {
    /// A worker asks for work, or re-announces the jobs it holds.
    Hello(&'a Hello),
    /// A worker reports attempt `attempt` of a job this coordinator never
    /// leased (it restarted): the lease is the worker's again if the job
    /// waits for exactly that attempt.
    Adopt {
        worker: &'a WorkerId,
        incarnation: Incarnation,
        job: &'a JobId,
        attempt: Attempt,
    },
    /// A job's progress: its lease is alive.
    Progress {
        worker: &'a WorkerId,
        incarnation: Incarnation,
        job: &'a JobId,
        attempt: Attempt,
    },
    /// A report the run log now holds (classified `Record` before writing).
    Reported {
        job: &'a JobId,
        attempt: Attempt,
        outcome: Outcome,
    },
    /// A worker process's liveliness token vanished.
    WorkerLost {
        worker: &'a WorkerId,
        incarnation: Incarnation,
    },
    /// The clock moved.
    Tick,
    /// Stop: lease nothing more, so that the jobs running deliver and the
    /// run can stop without losing any ([`Scheduler::drained`] says when).
    Stop,
}

impl Scheduler {
    /// Applies one event at `now`. Returns the reply to a hello, `None` for
    /// every other event.
    pub fn handle(&mut self, now: Millis, event: SchedulerEvent<'_>) -> Option<LeaseReply> {
        match event {
            SchedulerEvent::Hello(hello) => return Some(self.hello(now, hello)),
            SchedulerEvent::Adopt {
                worker,
                incarnation,
                job,
                attempt,
            } => {
                self.adopt(now, worker, incarnation, job, attempt);
            }
            SchedulerEvent::Progress {
                worker,
                incarnation,
                job,
                attempt,
            } => self.progress(now, (worker, incarnation), job, attempt),
            SchedulerEvent::Reported {
                job,
                attempt,
                outcome,
            } => self.apply_report(job, attempt, outcome),
            SchedulerEvent::WorkerLost {
                worker,
                incarnation,
            } => self.worker_lost(now, (worker, incarnation)),
            SchedulerEvent::Tick => self.tick(now),
            SchedulerEvent::Stop => self.stopping = true,
        }
        None
    }
}
