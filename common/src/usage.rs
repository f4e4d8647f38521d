//! How busy a run kept its cores: workers report the CPU time their process
//! has used, the coordinator divides the sum by cores x makespan.

use std::collections::BTreeMap;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::ids::{Incarnation, WorkerId};

/// CPU time (user + system, every thread) this process has used, where
/// the platform tells (Linux's `/proc/self/stat`).
pub fn process_cpu() -> Option<Duration> {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|stat| cpu_of_stat(&stat))
}

/// Clock ticks per second of `/proc`'s times: `USER_HZ`, 100 on every
/// Linux architecture.
const USER_HZ: u64 = 100;

/// utime + stime of a `/proc/PID/stat` line. The command name (field 2)
/// is in parentheses and may hold spaces, so fields count from its `)`.
fn cpu_of_stat(stat: &str) -> Option<Duration> {
    let rest = &stat[stat.rfind(')')? + 1..];
    // After the name: state is field 3; utime and stime are fields 14, 15.
    let mut fields = rest.split_whitespace().skip(11);
    let utime: u64 = fields.next()?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some(Duration::from_millis((utime + stime) * 1000 / USER_HZ))
}

/// Cores of this machine.
pub fn cores() -> u32 {
    std::thread::available_parallelism().map_or(1, |n| n.get() as u32)
}

/// Core utilisation of a run (or a segment of one): the `/run/usage` record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoreUsage {
    /// CPU seconds the workers' processes used.
    pub busy_core_s: f64,
    /// Cores of the machines the workers ran on.
    pub cores: u32,
    /// First lease to last result, seconds.
    pub makespan_s: f64,
    /// busy_core_s / (cores x makespan_s).
    pub utilisation: f64,
}

/// What the coordinator gathers: the latest CPU time of every worker
/// process, and the cores of every host.
#[derive(Debug, Default)]
pub struct UsageTally {
    cpu: BTreeMap<(WorkerId, Incarnation), Duration>,
    cores: BTreeMap<String, u32>,
}

impl UsageTally {
    /// A worker on `host` with `cores` cores (0: it did not say).
    pub fn host(&mut self, host: &str, cores: u32) {
        if cores > 0 {
            self.cores.insert(host.to_owned(), cores);
        }
    }

    /// A worker process's CPU time so far.
    pub fn cpu(&mut self, worker: &WorkerId, incarnation: Incarnation, cpu: Duration) {
        let seen = self.cpu.entry((worker.clone(), incarnation)).or_default();
        *seen = (*seen).max(cpu);
    }

    /// The utilisation over `makespan`, once any worker told its cores and
    /// CPU time.
    pub fn usage(&self, makespan: Duration) -> Option<CoreUsage> {
        let cores: u32 = self.cores.values().sum();
        if cores == 0 || self.cpu.is_empty() || makespan.is_zero() {
            return None;
        }
        let busy = self.cpu.values().sum::<Duration>().as_secs_f64();
        let makespan_s = makespan.as_secs_f64();
        Some(CoreUsage {
            busy_core_s: busy,
            cores,
            makespan_s,
            utilisation: busy / (f64::from(cores) * makespan_s),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_is_read_past_a_name_with_spaces_and_parentheses() {
        let stat =
            "4242 (ata (worker) 1) S 1 4242 4242 0 -1 4194560 100 0 0 0 250 50 0 0 20 0 3 0 7 0";
        assert_eq!(cpu_of_stat(stat), Some(Duration::from_secs(3)));
        assert_eq!(cpu_of_stat("garbage"), None);
        // This process has used some.
        let mine = process_cpu().expect("Linux has /proc");
        let spin = std::time::Instant::now();
        while spin.elapsed() < Duration::from_millis(60) {}
        assert!(process_cpu().unwrap() > mine);
    }

    #[test]
    fn utilisation_is_busy_time_over_cores_and_makespan_per_process_and_host() {
        let mut tally = UsageTally::default();
        assert_eq!(tally.usage(Duration::from_secs(10)), None);
        let (a, b) = (WorkerId::new("a").unwrap(), WorkerId::new("b").unwrap());
        // Two workers on one host of 2 cores count its cores once; a
        // worker's later, larger CPU time replaces its earlier one; a
        // restarted process is a process of its own.
        tally.host("h", 2);
        tally.host("h", 2);
        tally.host("g", 0);
        tally.cpu(&a, Incarnation(1), Duration::from_secs(4));
        tally.cpu(&a, Incarnation(1), Duration::from_secs(6));
        tally.cpu(&a, Incarnation(1), Duration::from_secs(5));
        tally.cpu(&b, Incarnation(1), Duration::from_secs(7));
        tally.cpu(&b, Incarnation(2), Duration::from_secs(3));
        let u = tally.usage(Duration::from_secs(10)).unwrap();
        assert_eq!(u.cores, 2);
        assert!((u.busy_core_s - 16.0).abs() < 1e-9);
        assert!((u.utilisation - 0.8).abs() < 1e-9);
    }
}
