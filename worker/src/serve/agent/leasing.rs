//! The lease loop's rules as a state machine, apart from the bus and the
//! tasks that carry them out: when to ask for a lease and for how many
//! slots, what a reply or a freed slot changes, when to stop asking, and
//! when to exit. The agent feeds it the time and what happened, and does
//! what it answers; so the rules are tested here with a fake clock, as the
//! coordinator's scheduler is.

use std::time::{Duration, Instant};

use ata_common::protocol::LeaseReply;
use ata_common::protocol::coordinator_to_worker::Lease;

/// While all slots are busy, re-announce the held jobs this often.
pub const BUSY_HELLO: Duration = Duration::from_secs(2);
/// After a lease query that no coordinator answered, or that the bus lost.
pub const RETRY: Duration = Duration::from_millis(500);

#[derive(Debug)]
pub struct LeaseLoop {
    slots: u32,
    /// Jobs whose work is not done yet (their slots are taken).
    running: u32,
    /// The free slots the lease query in flight announced.
    asked: Option<u32>,
    /// Stopped: no more leases; exit once every job ran and was delivered.
    draining: bool,
    next_hello: Instant,
    unreachable_since: Option<Instant>,
}

/// What the agent does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// Stopped, and every job ran and was delivered: exit.
    Exit,
    /// Send a lease query announcing this many free slots, then wait for
    /// its reply or another event.
    Ask { free: u32 },
    /// Wait for an event, or until this time when there is one.
    Wait { until: Option<Instant> },
}

/// What a stop signal (SIGTERM, Ctrl-C) does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The first: finish the running jobs, deliver them, then exit.
    Drain { running: u32 },
    /// The second: hand the running jobs back now and exit.
    HandBack,
}

/// What a lease reply asks of the agent.
#[derive(Debug, PartialEq)]
pub enum Answer {
    Start(Box<Lease>),
    Continue,
    /// The run is over.
    Exit,
    /// This worker may not take part.
    Refused(String),
}

impl LeaseLoop {
    /// A worker with `slots` job slots, asking at once.
    pub fn new(slots: u32, now: Instant) -> Self {
        Self {
            slots,
            running: 0,
            asked: None,
            draining: false,
            next_hello: now,
            unreachable_since: None,
        }
    }

    /// What to do at `now`; `nothing_held`: every report is acknowledged.
    /// While stopping it never wakes by the clock: only a job's end or a
    /// reply changes anything then.
    pub fn next(&mut self, now: Instant, nothing_held: bool) -> Next {
        if self.draining {
            // A query still out may bring a lease: it is run, not lost.
            return if self.running == 0 && nothing_held && self.asked.is_none() {
                Next::Exit
            } else {
                Next::Wait { until: None }
            };
        }
        if self.asked.is_some() {
            return Next::Wait { until: None };
        }
        if now >= self.next_hello {
            let free = self.slots.saturating_sub(self.running);
            self.asked = Some(free);
            return Next::Ask { free };
        }
        Next::Wait {
            until: Some(self.next_hello),
        }
    }

    pub fn on_stop(&mut self) -> Stop {
        if self.draining {
            Stop::HandBack
        } else {
            self.draining = true;
            Stop::Drain {
                running: self.running,
            }
        }
    }

    /// A job's work is done: its slot is free, ask again at once.
    pub fn on_ran(&mut self, now: Instant) {
        self.running = self.running.saturating_sub(1);
        self.next_hello = now;
    }

    /// The coordinator answered the lease query.
    pub fn on_reply(&mut self, now: Instant, reply: LeaseReply) -> Answer {
        let asked = self.asked.take().unwrap_or(0);
        if let Some(since) = self.unreachable_since.take() {
            tracing::info!(
                after_s = now.duration_since(since).as_secs_f64(),
                "coordinator reachable again"
            );
        }
        match reply {
            LeaseReply::Job(lease) => {
                self.running += 1;
                // Busy: only re-announce now and then.
                self.next_hello = if self.running < self.slots {
                    now
                } else {
                    now + BUSY_HELLO
                };
                Answer::Start(lease)
            }
            LeaseReply::Wait { retry_ms } => {
                let free = self.slots.saturating_sub(self.running);
                self.next_hello = if free > asked {
                    // A slot freed while the query was out.
                    now
                } else if free == 0 {
                    now + BUSY_HELLO
                } else {
                    now + Duration::from_millis(retry_ms)
                };
                Answer::Continue
            }
            LeaseReply::Done => Answer::Exit,
            LeaseReply::Refused { reason } => Answer::Refused(reason),
        }
    }

    /// No coordinator answered the query; true the first time since one
    /// last did (say so once, not every half second).
    pub fn on_no_reply(&mut self, now: Instant) -> bool {
        self.asked = None;
        self.next_hello = now + RETRY;
        if self.unreachable_since.is_some() {
            return false;
        }
        self.unreachable_since = Some(now);
        true
    }

    /// The bus lost the query; ask again shortly.
    pub fn on_query_failed(&mut self, now: Instant) {
        self.asked = None;
        self.next_hello = now + RETRY;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ata_common::ids::{Attempt, JobId};
    use ata_common::protocol::JobSpec;
    use ata_common::protocol::jobs::SleepSpec;

    fn lease(name: &str) -> LeaseReply {
        LeaseReply::Job(Box::new(Lease {
            job: JobId::from_parts(&[name]).unwrap(),
            attempt: Attempt(1),
            spec: JobSpec::Sleep(SleepSpec {
                ms: 0,
                inputs: Vec::new(),
                output_bytes: 0,
                fail_attempts: 0,
                seed: 0,
            }),
            heartbeat_ms: 1000,
        }))
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn a_fresh_worker_asks_for_every_slot_and_fills_them_one_lease_at_a_time() {
        let t0 = Instant::now();
        let mut l = LeaseLoop::new(2, t0);
        assert_eq!(l.next(t0, true), Next::Ask { free: 2 });
        // One query at a time.
        assert_eq!(l.next(t0 + ms(10), true), Next::Wait { until: None });
        assert!(matches!(
            l.on_reply(t0 + ms(20), lease("a")),
            Answer::Start(_)
        ));
        // A slot is still free: ask again at once, for one.
        assert_eq!(l.next(t0 + ms(20), false), Next::Ask { free: 1 });
        assert!(matches!(
            l.on_reply(t0 + ms(30), lease("b")),
            Answer::Start(_)
        ));
        // Full: re-announce the held jobs only every BUSY_HELLO.
        assert_eq!(
            l.next(t0 + ms(31), false),
            Next::Wait {
                until: Some(t0 + ms(30) + BUSY_HELLO)
            }
        );
        assert_eq!(
            l.next(t0 + ms(30) + BUSY_HELLO, false),
            Next::Ask { free: 0 }
        );
        l.on_reply(t0 + ms(2040), LeaseReply::Wait { retry_ms: 300 });
        assert_eq!(
            l.next(t0 + ms(2041), false),
            Next::Wait {
                until: Some(t0 + ms(2040) + BUSY_HELLO)
            }
        );
        // A job's work done frees its slot: ask at once.
        l.on_ran(t0 + ms(2500));
        assert_eq!(l.next(t0 + ms(2500), false), Next::Ask { free: 1 });
    }

    #[test]
    fn a_wait_reply_is_retried_after_the_coordinators_delay_unless_a_slot_freed_meanwhile() {
        let t0 = Instant::now();
        let mut l = LeaseLoop::new(2, t0);
        l.next(t0, true);
        assert_eq!(
            l.on_reply(t0 + ms(5), LeaseReply::Wait { retry_ms: 300 }),
            Answer::Continue
        );
        assert_eq!(
            l.next(t0 + ms(6), true),
            Next::Wait {
                until: Some(t0 + ms(305))
            }
        );
        assert_eq!(l.next(t0 + ms(305), true), Next::Ask { free: 2 });
        l.on_reply(t0 + ms(306), lease("a"));
        assert_eq!(l.next(t0 + ms(306), false), Next::Ask { free: 1 });
        // While that query is out, the job ends: the reply's wait is for a
        // worker with one free slot, this one has two now.
        l.on_ran(t0 + ms(400));
        l.on_reply(t0 + ms(401), LeaseReply::Wait { retry_ms: 300 });
        assert_eq!(l.next(t0 + ms(401), true), Next::Ask { free: 2 });
    }

    #[test]
    fn an_unreachable_coordinator_is_asked_every_half_second_and_said_once() {
        let t0 = Instant::now();
        let mut l = LeaseLoop::new(1, t0);
        l.next(t0, true);
        assert!(l.on_no_reply(t0 + ms(10)), "the first silence is said");
        assert_eq!(
            l.next(t0 + ms(11), true),
            Next::Wait {
                until: Some(t0 + ms(10) + RETRY)
            }
        );
        assert_eq!(l.next(t0 + ms(510), true), Next::Ask { free: 1 });
        assert!(!l.on_no_reply(t0 + ms(520)), "not again");
        l.next(t0 + ms(1020), true);
        l.on_query_failed(t0 + ms(1030));
        assert_eq!(l.next(t0 + ms(1530), true), Next::Ask { free: 1 });
        assert!(matches!(
            l.on_reply(t0 + ms(1540), lease("a")),
            Answer::Start(_)
        ));
        l.on_ran(t0 + ms(2000));
        l.next(t0 + ms(2000), true);
        // Reachable again, then silent again: said again.
        assert!(l.on_no_reply(t0 + ms(2010)));
    }

    #[test]
    fn a_stop_drains_without_waking_by_the_clock_and_a_second_hands_back() {
        let t0 = Instant::now();
        let mut l = LeaseLoop::new(1, t0);
        l.next(t0, true);
        l.on_reply(t0 + ms(5), lease("a"));
        assert_eq!(l.on_stop(), Stop::Drain { running: 1 });
        // No more queries, and no timer: long after BUSY_HELLO it still
        // only waits for the job (a timer in the past would spin).
        for late in [ms(10), BUSY_HELLO * 3, BUSY_HELLO * 100] {
            assert_eq!(l.next(t0 + late, false), Next::Wait { until: None });
        }
        l.on_ran(t0 + ms(9000));
        // Ran but not yet delivered: still held.
        assert_eq!(l.next(t0 + ms(9000), false), Next::Wait { until: None });
        assert_eq!(l.next(t0 + ms(9100), true), Next::Exit);
        assert_eq!(l.on_stop(), Stop::HandBack);
    }

    #[test]
    fn a_stop_with_a_query_out_runs_the_lease_it_brings_before_exiting() {
        let t0 = Instant::now();
        let mut l = LeaseLoop::new(1, t0);
        assert_eq!(l.next(t0, true), Next::Ask { free: 1 });
        l.on_stop();
        assert_eq!(l.next(t0 + ms(1), true), Next::Wait { until: None });
        assert!(matches!(
            l.on_reply(t0 + ms(2), lease("a")),
            Answer::Start(_)
        ));
        assert_eq!(l.next(t0 + ms(3), false), Next::Wait { until: None });
        l.on_ran(t0 + ms(50));
        assert_eq!(l.next(t0 + ms(60), true), Next::Exit);
    }

    #[test]
    fn the_end_of_the_run_and_a_refusal_are_passed_on() {
        let t0 = Instant::now();
        let mut l = LeaseLoop::new(1, t0);
        l.next(t0, true);
        assert_eq!(l.on_reply(t0, LeaseReply::Done), Answer::Exit);
        l.next(t0, true);
        assert_eq!(
            l.on_reply(
                t0,
                LeaseReply::Refused {
                    reason: "no".into()
                }
            ),
            Answer::Refused("no".into())
        );
    }
}
