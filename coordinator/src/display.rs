//! The live status line of `ata run`.

use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::scheduler::{Scheduler, StateCounts};

/// Seconds left, from the pace so far (jobs of a run differ in length, so
/// this is rough until a good share is done). `carried` jobs were closed
/// before this coordinator started (resumed or reused): they say nothing of
/// its pace.
pub fn eta(counts: &StateCounts, elapsed_s: f64, carried: u32) -> Option<f64> {
    let closed = counts.closed();
    let here = closed.saturating_sub(carried);
    if here == 0 {
        return None;
    }
    let open = counts.total.saturating_sub(closed);
    Some(elapsed_s * f64::from(open) / f64::from(here))
}

/// One line: jobs by state, workers, ETA, failures.
pub fn line(s: &Scheduler, elapsed: Duration, carried: u32) -> String {
    let c = s.counts();
    let workers = s.workers();
    let alive = workers.iter().filter(|w| w.2).count();
    let eta = eta(&c, elapsed.as_secs_f64(), carried)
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
    /// Jobs closed before this coordinator started.
    carried: u32,
}

impl Display {
    pub fn new(total: u32, carried: u32, live: bool) -> Self {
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
            carried,
        }
    }

    pub fn update(&mut self, s: &Scheduler, elapsed: Duration) {
        let c = s.counts();
        let line = line(s, elapsed, self.carried);
        if self.live && !self.bar.is_hidden() {
            // The plan grows when the arms that follow the affinity come in.
            self.bar.set_length(u64::from(c.total));
            self.bar.set_position(u64::from(c.done));
            self.bar.set_message(line);
        } else if elapsed >= self.last_plain + Duration::from_secs(10) {
            self.last_plain = elapsed;
            tracing::info!("{}/{} · {line}", c.done, c.total);
        }
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_and_times() {
        let mut c = StateCounts {
            total: 10,
            ..StateCounts::default()
        };
        assert_eq!(eta(&c, 5.0, 0), None);
        c.done = 5;
        assert_eq!(eta(&c, 5.0, 0), Some(5.0));
        // Four of the five were done before (resumed or reused): one job
        // in 5 s here, five to go.
        assert_eq!(eta(&c, 5.0, 4), Some(25.0));
        assert_eq!(eta(&c, 5.0, 5), None);
        assert_eq!(fmt_secs(59.4), "59s");
        assert_eq!(fmt_secs(61.0), "1m01s");
        assert_eq!(fmt_secs(3700.0), "1h01m");
    }
}
