//! The scheduler: which job goes to which worker, and what happens when
//! workers fail or vanish.
//!
//! Pure: events in (a worker's hello, progress, a report, a lost worker, the
//! clock), decisions and run-log effects out, no I/O and no clock of its
//! own, so every rule is unit-tested with fake workers and a fake clock
//! (`tests.rs`), and random event sequences are checked against its
//! invariants (`random_tests.rs`).

#[cfg(test)]
mod random_tests;
mod state;
#[cfg(test)]
mod tests;

pub use state::{
    Effect, JobState, Millis, Needs, PlanError, PlannedJob, ReportDecision, Scheduler,
    SchedulerConfig, SchedulerEvent, StateCounts,
};
