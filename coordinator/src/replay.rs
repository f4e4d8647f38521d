//! `ata replay --publish` and `--foxglove`: the logged messages of a run
//! re-emitted in log-time order, spaced as they were logged (or faster),
//! on the bus or to Foxglove, as `rosbag play` does.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use ata_common::bus::{self, BusArgs, Role};
use ata_common::ids::RunId;
use ata_common::mcap_io;
use ata_common::protocol::keys;
use ata_common::runlog::{MANIFEST, RunManifest};

/// The messages of `logs` in log-time order, and the run's manifest.
fn read_sorted(logs: &[PathBuf]) -> anyhow::Result<(Vec<mcap_io::RawMessage>, RunManifest)> {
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
    Ok((messages, manifest))
}

fn check_speed(speed: f64) -> anyhow::Result<()> {
    if !(speed >= 0.0 && speed.is_finite()) {
        anyhow::bail!("--speed {speed}: give a factor of 0 (no waiting) or more");
    }
    Ok(())
}

/// Hands every message to `send` in order, each when its log time comes
/// round on a clock started now, at `speed` (0: no waiting).
async fn play(
    messages: &[mcap_io::RawMessage],
    speed: f64,
    mut send: impl AsyncFnMut(&mcap_io::RawMessage) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let start = tokio::time::Instant::now();
    let first = messages.first().map(|m| m.log_time_ns).unwrap_or(0);
    for m in messages {
        if speed > 0.0 {
            let offset = Duration::from_nanos(((m.log_time_ns - first) as f64 / speed) as u64);
            tokio::time::sleep_until(start + offset).await;
        }
        send(m).await?;
    }
    Ok(())
}

/// How long `ata replay --foxglove` waits for a client to subscribe.
const FOXGLOVE_WAIT: Duration = Duration::from_secs(600);

/// Plays every message of `logs` to Foxglove clients of a WebSocket
/// server on `addr`, once a client has subscribed; returns how many.
pub async fn to_foxglove(logs: &[PathBuf], speed: f64, addr: &str) -> anyhow::Result<usize> {
    check_speed(speed)?;
    let (messages, manifest) = read_sorted(logs)?;
    let view = crate::live::LiveView::start(addr, &format!("ata replay {}", manifest.run)).await?;
    eprintln!(
        "Foxglove: open a connection to {} to replay {} messages of run {}",
        view.url(),
        messages.len(),
        manifest.run
    );
    if !view.wait_for_subscriber(FOXGLOVE_WAIT).await {
        anyhow::bail!(
            "no Foxglove client subscribed to {} within {} s",
            view.url(),
            FOXGLOVE_WAIT.as_secs()
        );
    }
    play(&messages, speed, async |m| {
        view.publish(&m.topic, m.log_time_ns, &m.data);
        Ok(())
    })
    .await?;
    // The server sends from per-client queues: give them time to drain.
    tokio::time::sleep(Duration::from_millis(500)).await;
    eprintln!("replayed {} messages to Foxglove", messages.len());
    Ok(messages.len())
}

/// Publishes every message of `logs` on `ata/RUN/replay/TOPIC`; returns
/// how many. `speed` 2 plays twice as fast, 0 as fast as possible.
pub async fn publish(logs: &[PathBuf], speed: f64, bus_args: &BusArgs) -> anyhow::Result<usize> {
    check_speed(speed)?;
    let (messages, manifest) = read_sorted(logs)?;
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
    play(&messages, speed, async |m| {
        let key = keys::replay(&run, &m.topic);
        session
            .put(key.clone(), m.data.clone())
            .await
            .map_err(|source| bus::BusError::Zenoh {
                what: "put",
                key,
                source,
            })?;
        Ok(())
    })
    .await?;
    let _ = session.close().await;
    eprintln!("replayed {} messages", messages.len());
    Ok(messages.len())
}
