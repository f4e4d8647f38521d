//! The artifact download server: workers fetch datasets and checkpoints
//! from the coordinator's store in chunks. Served off the main loop, on
//! its own tasks: it only reads immutable, content-addressed files.

use std::path::PathBuf;
use std::sync::Arc;

use ata_common::bus;
use ata_common::ids::RunId;
use ata_common::protocol::{Fetch, decode, encode, keys};
use zenoh::Session;

use crate::store::read_chunk;

/// Answers the run's fetch queries until the returned task is aborted.
pub async fn spawn(
    session: &Session,
    run: &RunId,
    dir: PathBuf,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let key = keys::all_fetches(run);
    let queryable = bus::queryable(session, &key).await?;
    let dir = Arc::new(dir);
    Ok(tokio::spawn(async move {
        let mut dropped = crate::server::Dropped::default();
        while let Ok(query) = queryable.recv_async().await {
            let payload = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            let fetch = match decode::<Fetch>(&payload) {
                Ok((fetch, _)) => fetch,
                Err(err) => {
                    dropped.note("fetch", &err);
                    continue;
                }
            };
            let dir = dir.clone();
            tokio::spawn(async move {
                let read =
                    tokio::task::spawn_blocking(move || read_chunk(&dir, &fetch.hash, fetch.index))
                        .await;
                let reply = match read {
                    Ok(Ok((reply, bytes))) => encode(&reply, &bytes),
                    Ok(Err(err)) => {
                        tracing::error!(error = %format!("{:#}", anyhow::Error::from(err)), "artifact read failed");
                        encode(&ata_common::protocol::FetchReply::Missing, &[])
                    }
                    Err(err) => {
                        tracing::error!(error = %err, "artifact read task failed");
                        encode(&ata_common::protocol::FetchReply::Missing, &[])
                    }
                };
                if let Err(err) = query.reply(query.key_expr().clone(), reply).await {
                    tracing::debug!(error = %err, "fetch reply not sent");
                }
            });
        }
    }))
}
