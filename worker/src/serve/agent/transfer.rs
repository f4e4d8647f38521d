//! Artifacts between this worker and the coordinator's store, in chunks:
//! fetching a job's inputs into the cache (each checked against its hash)
//! and uploading what a job made, the worker's side of
//! `coordinator/src/store.rs` and `coordinator/src/fetch.rs`.

use super::*;

impl Agent {
    pub(super) async fn fetch_inputs(&self, lease: &Lease) -> Result<(), JobFailure> {
        for input in lease.spec.inputs() {
            let Some(hash) = input.hash() else {
                return Err(JobFailure::job(
                    format!("input {input:?} was not resolved by the coordinator"),
                    false,
                ));
            };
            if !self.cache.contains(hash) {
                self.fetch(hash).await?;
            }
        }
        Ok(())
    }

    pub(super) async fn fetch(&self, hash: &ArtifactHash) -> Result<(), JobFailure> {
        let infra = JobFailure::infrastructure;
        let version = self.args.protocol_version;
        let key = keys::fetch(&self.run, hash);
        let mut bytes = Vec::new();
        let (mut index, mut count) = (0u32, 1u32);
        while index < count {
            let request = Fetch {
                hash: hash.clone(),
                index,
            };
            let reply = self
                .must_query(&key, encode_as(version, &request, &[]))
                .await;
            let (reply, tail): (FetchReply, _) = decode_as(version, &reply)
                .map_err(|e| infra(format!("bad fetch reply for {}: {e}", hash.short())))?;
            match reply {
                FetchReply::Chunk {
                    index: got,
                    count: total,
                    ..
                } if got == index => {
                    bytes.extend_from_slice(tail);
                    count = total;
                    index += 1;
                }
                FetchReply::Chunk { index: got, .. } => {
                    return Err(infra(format!(
                        "asked for chunk {index} of {}, got chunk {got}",
                        hash.short()
                    )));
                }
                FetchReply::Missing => {
                    return Err(infra(format!(
                        "the coordinator has no artifact {}",
                        hash.short()
                    )));
                }
            }
        }
        let got = ArtifactHash::of(&bytes);
        if &got != hash {
            return Err(infra(format!(
                "artifact {} arrived with hash {}: not used",
                hash.short(),
                got.short()
            )));
        }
        self.cache
            .insert(&bytes)
            .map_err(|e| infra(format!("{:#}", anyhow::Error::from(e))))?;
        tracing::info!(artifact = hash.short(), bytes = bytes.len(), "fetched");
        Ok(())
    }

    pub(super) async fn upload_all(&self, artifacts: &[ArtifactHash]) -> Result<(), JobFailure> {
        for hash in artifacts {
            self.upload(hash).await?;
        }
        Ok(())
    }

    pub(super) async fn upload(&self, hash: &ArtifactHash) -> Result<(), JobFailure> {
        let infra = JobFailure::infrastructure;
        let bytes = match self.cache.read(hash) {
            Ok(Some(bytes)) => bytes,
            Ok(None) => return Err(infra(format!("artifact {} left the cache", hash.short()))),
            Err(e) => return Err(infra(format!("{:#}", anyhow::Error::from(e)))),
        };
        let version = self.args.protocol_version;
        let chunks: Vec<&[u8]> = if bytes.is_empty() {
            vec![&[]]
        } else {
            bytes.chunks(CHUNK_BYTES).collect()
        };
        let count = chunks.len() as u32;
        for (index, chunk) in chunks.into_iter().enumerate() {
            let upload = Upload {
                worker: self.me.clone(),
                hash: hash.clone(),
                index: index as u32,
                count,
                total_len: bytes.len() as u64,
            };
            let reply = self
                .must_query(&keys::upload(&self.run), encode_as(version, &upload, chunk))
                .await;
            let (ack, _): (UploadAck, _) =
                decode_as(version, &reply).map_err(|e| infra(format!("bad upload reply: {e}")))?;
            match ack {
                UploadAck::Chunk | UploadAck::Stored => {}
                UploadAck::Mismatch { got } => {
                    return Err(infra(format!(
                        "the coordinator received {} as {}",
                        hash.short(),
                        got.short()
                    )));
                }
                UploadAck::Rejected { reason } => {
                    return Err(infra(format!(
                        "upload of {} refused: {reason}",
                        hash.short()
                    )));
                }
            }
        }
        Ok(())
    }
}
