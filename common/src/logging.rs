//! The tracing set-up both binaries share: `RUST_LOG` if set, else the
//! given default, on stderr, coloured only on a terminal (the local workers'
//! output goes to files).

use std::io::IsTerminal;

/// Installs the global subscriber. `default` is an `EnvFilter` directive
/// list, e.g. `"info,zenoh=warn"`.
pub fn init(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}
