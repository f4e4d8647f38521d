//! `ata-worker` serving a run: announce, pull jobs, run them, stream
//! progress, return results and artifacts (DESIGN.md, "Bus protocol").

mod agent;
pub mod cache;
pub mod jobs;

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use ata_common::bus::BusArgs;
use ata_common::protocol::{Backend, PROTOCOL_VERSION};

use crate::policy::device;
use cache::ArtifactCache;

/// How a worker joins a run.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Compute backend for training and evaluation jobs.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    /// Jobs run at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub slots: u32,
    /// The run to join (default: the only run whose coordinator is on the
    /// bus).
    #[arg(long)]
    pub run: Option<String>,
    /// This worker's name on the bus (default: HOST-PID).
    #[arg(long)]
    pub id: Option<String>,
    /// Artifact cache directory (default: ~/.cache/ata/artifacts).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Speak this protocol version instead of this build's (tests of the
    /// refusal path).
    #[arg(long, hide = true, default_value_t = PROTOCOL_VERSION)]
    pub protocol_version: u32,
}

impl ServeArgs {
    /// Whether any option differs from its default.
    pub fn is_given(&self) -> bool {
        !self.bus.connect.is_empty()
            || !self.bus.listen.is_empty()
            || self.bus.zenoh_config.is_some()
            || self.backend != Backend::Cpu
            || self.slots != 1
            || self.run.is_some()
            || self.id.is_some()
            || self.cache.is_some()
            || self.protocol_version != PROTOCOL_VERSION
    }
}

/// Serves until the run is over, or SIGTERM.
pub fn serve(args: &ServeArgs, pool: Arc<rayon::ThreadPool>) -> anyhow::Result<()> {
    // A missing backend is said before joining anything.
    let dev = device::device(args.backend)?;
    let described = device::describe(&dev);
    tracing::info!(device = %described, "backend ready");
    let dir = args
        .cache
        .clone()
        .unwrap_or_else(ArtifactCache::default_dir);
    let cache = Arc::new(ArtifactCache::open(&dir)?);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("while starting the async runtime")?;
    let arithmetic = device::arithmetic(&dev);
    runtime.block_on(agent::run(args.clone(), described, arithmetic, cache, pool))
}
