//! `ata replay --publish`: the logged messages of a run re-emitted on the
//! bus in log-time order, spaced as they were logged (or faster), for live
//! consumers, as `rosbag play` does.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use ata_common::bus::{self, BusArgs, Role};
use ata_common::ids::RunId;
use ata_common::mcap_io;
use ata_common::protocol::keys;
use ata_common::runlog::{MANIFEST, RunManifest};

/// Publishes every message of `logs` on `ata/RUN/replay/TOPIC`; returns
/// how many. `speed` 2 plays twice as fast, 0 as fast as possible.
pub async fn publish(logs: &[PathBuf], speed: f64, bus_args: &BusArgs) -> anyhow::Result<usize> {
    if !(speed >= 0.0 && speed.is_finite()) {
        anyhow::bail!("--speed {speed}: give a factor of 0 (no waiting) or more");
    }
    let mut messages = Vec::new();
    for path in logs {
        messages.extend(
            mcap_io::read_all(path).with_context(|| format!("while reading {}", path.display()))?,
        );
    }
    messages.sort_by_key(|m| m.log_time_ns);
    let manifest = messages
        .iter()
        .find(|m| m.topic == MANIFEST.name)
        .context("the logs hold no run manifest")?;
    let manifest: RunManifest = manifest.decode(&MANIFEST)?;
    let run = RunId::new(manifest.run.as_str()).context("the manifest's run id is not a key")?;
    let session = bus::open(bus::config(bus_args, Role::Coordinator)?).await?;
    let endpoints = bus::endpoints(&session).await;
    eprintln!(
        "replaying {} messages of run {run} on {} at speed {speed}",
        messages.len(),
        endpoints.join(", ")
    );
    // Give subscribers that connect at start-up a moment to match.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let start = tokio::time::Instant::now();
    let first = messages.first().map(|m| m.log_time_ns).unwrap_or(0);
    for m in &messages {
        if speed > 0.0 {
            let offset = Duration::from_nanos(((m.log_time_ns - first) as f64 / speed) as u64);
            tokio::time::sleep_until(start + offset).await;
        }
        session
            .put(keys::replay(&run, &m.topic), m.data.clone())
            .await
            .map_err(|source| bus::BusError::Zenoh {
                what: "put",
                key: keys::replay(&run, &m.topic),
                source,
            })?;
    }
    let _ = session.close().await;
    eprintln!("replayed {} messages", messages.len());
    Ok(messages.len())
}
