//! Each job's own log: its thread's tracing goes to stderr as usual and
//! into a buffer the coordinator keeps as the job's log.

use std::sync::{Arc, Mutex};

/// Tracing for one job's thread: to stderr as usual, and into `log` so the
/// coordinator can keep the job's own log.
pub(super) fn job_subscriber(
    log: Arc<Mutex<Vec<u8>>>,
    filter: tracing_subscriber::filter::Targets,
) -> impl tracing::Subscriber + Send + Sync {
    use tracing_subscriber::Layer;
    use tracing_subscriber::layer::SubscriberExt;
    let to_log = tracing_subscriber::fmt::layer()
        .with_ansi(false)
        .with_writer(move || JobLog(log.clone()))
        .with_filter(tracing_subscriber::filter::LevelFilter::INFO);
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
                .with_filter(filter),
        )
        .with(to_log)
}

struct JobLog(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for JobLog {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut log) = self.0.lock() {
            log.extend_from_slice(buf);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}
