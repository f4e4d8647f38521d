//! The coordinator's artifact store: content-addressed files in the run
//! directory, filled by chunked uploads and served in chunks.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use ata_common::ids::ArtifactHash;
use ata_common::protocol::{CHUNK_BYTES, FetchReply, Upload, UploadAck};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cannot write artifact {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read artifact {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// What [`ArtifactStore::holds_intact`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Holding {
    Intact,
    Missing,
    /// The bytes hash to `got`; the file is now at `moved_to`.
    Damaged {
        got: ArtifactHash,
        moved_to: PathBuf,
    },
}

#[derive(Debug)]
struct Partial {
    count: u32,
    total_len: u64,
    next: u32,
    bytes: Vec<u8>,
}

#[derive(Debug)]
pub struct ArtifactStore {
    dir: PathBuf,
    partial: BTreeMap<ArtifactHash, Partial>,
}

impl ArtifactStore {
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Write {
            path: dir.to_owned(),
            source,
        })?;
        Ok(Self {
            dir: dir.to_owned(),
            partial: BTreeMap::new(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn path(&self, hash: &ArtifactHash) -> PathBuf {
        self.dir.join(hash.as_str())
    }

    pub fn contains(&self, hash: &ArtifactHash) -> bool {
        self.path(hash).exists()
    }

    /// Whether the store holds `hash` whole. A file whose bytes hash to
    /// something else is moved aside into `damaged/` beside the artifacts
    /// (kept for a post-mortem, never served) and counts as missing, so the
    /// job that made it runs again.
    pub fn holds_intact(&self, hash: &ArtifactHash) -> Result<Holding, StoreError> {
        let path = self.path(hash);
        let bytes = match std::fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Holding::Missing),
            Err(source) => return Err(StoreError::Read { path, source }),
        };
        let got = ArtifactHash::of(&bytes);
        if &got == hash {
            return Ok(Holding::Intact);
        }
        let aside = self.dir.join("damaged");
        std::fs::create_dir_all(&aside).map_err(|source| StoreError::Write {
            path: aside.clone(),
            source,
        })?;
        let mut moved_to = aside.join(hash.as_str());
        let mut n = 1;
        while moved_to.exists() {
            moved_to = aside.join(format!("{}.{n}", hash.as_str()));
            n += 1;
        }
        std::fs::rename(&path, &moved_to).map_err(|source| StoreError::Write {
            path: moved_to.clone(),
            source,
        })?;
        Ok(Holding::Damaged { got, moved_to })
    }

    /// Takes one chunk of an upload. The artifact lands in the store only
    /// whole and hash-checked; a restarted upload (chunk 0 again) starts
    /// over.
    pub fn put_chunk(&mut self, upload: &Upload, chunk: &[u8]) -> Result<UploadAck, StoreError> {
        if self.contains(&upload.hash) {
            self.partial.remove(&upload.hash);
            return Ok(if upload.index + 1 == upload.count {
                UploadAck::Stored
            } else {
                UploadAck::Chunk
            });
        }
        if upload.count == 0 || upload.index >= upload.count {
            return Ok(UploadAck::Rejected {
                reason: format!("chunk {} of {}", upload.index, upload.count),
            });
        }
        if upload.index == 0 {
            self.partial.insert(
                upload.hash.clone(),
                Partial {
                    count: upload.count,
                    total_len: upload.total_len,
                    next: 0,
                    bytes: Vec::with_capacity(upload.total_len.min(1 << 30) as usize),
                },
            );
        }
        let Some(partial) = self.partial.get_mut(&upload.hash) else {
            return Ok(UploadAck::Rejected {
                reason: format!("chunk {} of an upload that never started", upload.index),
            });
        };
        if partial.count != upload.count || partial.total_len != upload.total_len {
            return Ok(UploadAck::Rejected {
                reason: "chunk sizes disagree with the upload's first chunk".into(),
            });
        }
        if upload.index + 1 == partial.next {
            // A retried chunk whose acknowledgement was lost.
            return Ok(UploadAck::Chunk);
        }
        if upload.index != partial.next {
            return Ok(UploadAck::Rejected {
                reason: format!("expected chunk {}, got {}", partial.next, upload.index),
            });
        }
        partial.bytes.extend_from_slice(chunk);
        partial.next += 1;
        if partial.next < partial.count {
            return Ok(UploadAck::Chunk);
        }
        let Some(partial) = self.partial.remove(&upload.hash) else {
            return Ok(UploadAck::Rejected {
                reason: "upload vanished".into(),
            });
        };
        let got = ArtifactHash::of(&partial.bytes);
        if got != upload.hash {
            return Ok(UploadAck::Mismatch { got });
        }
        self.write(&upload.hash, &partial.bytes)?;
        Ok(UploadAck::Stored)
    }

    fn write(&self, hash: &ArtifactHash, bytes: &[u8]) -> Result<(), StoreError> {
        let path = self.path(hash);
        let tmp = self.dir.join(format!(".{}.partial", hash.as_str()));
        let err = |source| StoreError::Write {
            path: path.clone(),
            source,
        };
        std::fs::write(&tmp, bytes).map_err(err)?;
        std::fs::rename(&tmp, &path).map_err(err)?;
        Ok(())
    }
}

/// Reads chunk `index` of an artifact in `dir` (used off the main loop).
pub fn read_chunk(
    dir: &Path,
    hash: &ArtifactHash,
    index: u32,
) -> Result<(FetchReply, Vec<u8>), StoreError> {
    let path = dir.join(hash.as_str());
    let read_err = |source| StoreError::Read {
        path: path.clone(),
        source,
    };
    let mut file = match std::fs::File::open(&path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok((FetchReply::Missing, Vec::new()));
        }
        Err(e) => return Err(read_err(e)),
    };
    let total_len = file.metadata().map_err(read_err)?.len();
    let count = total_len.div_ceil(CHUNK_BYTES as u64).max(1) as u32;
    if index >= count {
        return Ok((FetchReply::Missing, Vec::new()));
    }
    let start = u64::from(index) * CHUNK_BYTES as u64;
    let len = (total_len - start).min(CHUNK_BYTES as u64) as usize;
    file.seek(SeekFrom::Start(start)).map_err(read_err)?;
    let mut bytes = vec![0; len];
    file.read_exact(&mut bytes).map_err(read_err)?;
    Ok((
        FetchReply::Chunk {
            index,
            count,
            total_len,
        },
        bytes,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ata_common::ids::WorkerId;

    fn upload(hash: &ArtifactHash, index: u32, count: u32, total: u64) -> Upload {
        Upload {
            worker: WorkerId::new("w").unwrap(),
            hash: hash.clone(),
            index,
            count,
            total_len: total,
        }
    }

    #[test]
    fn chunked_upload_then_chunked_fetch() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = ArtifactStore::open(dir.path()).unwrap();
        let bytes: Vec<u8> = (0..(CHUNK_BYTES * 2 + 10))
            .map(|i| (i % 251) as u8)
            .collect();
        let hash = ArtifactHash::of(&bytes);
        let chunks: Vec<&[u8]> = bytes.chunks(CHUNK_BYTES).collect();
        let n = chunks.len() as u32;
        assert_eq!(n, 3);
        let total = bytes.len() as u64;
        assert_eq!(
            store
                .put_chunk(&upload(&hash, 0, n, total), chunks[0])
                .unwrap(),
            UploadAck::Chunk
        );
        // A retried chunk is acknowledged again, not appended twice.
        assert_eq!(
            store
                .put_chunk(&upload(&hash, 0, n, total), chunks[0])
                .unwrap(),
            UploadAck::Chunk
        );
        assert_eq!(
            store
                .put_chunk(&upload(&hash, 1, n, total), chunks[1])
                .unwrap(),
            UploadAck::Chunk
        );
        assert!(!store.contains(&hash));
        assert_eq!(
            store
                .put_chunk(&upload(&hash, 2, n, total), chunks[2])
                .unwrap(),
            UploadAck::Stored
        );
        assert!(store.contains(&hash));
        let mut back = Vec::new();
        for i in 0..n {
            let (reply, chunk) = read_chunk(dir.path(), &hash, i).unwrap();
            assert_eq!(
                reply,
                FetchReply::Chunk {
                    index: i,
                    count: n,
                    total_len: total
                }
            );
            back.extend(chunk);
        }
        assert_eq!(back, bytes);
        assert_eq!(
            read_chunk(dir.path(), &hash, n).unwrap().0,
            FetchReply::Missing
        );
        assert_eq!(
            read_chunk(dir.path(), &ArtifactHash::of(b"x"), 0)
                .unwrap()
                .0,
            FetchReply::Missing
        );
    }

    #[test]
    fn wrong_bytes_are_never_stored() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = ArtifactStore::open(dir.path()).unwrap();
        let hash = ArtifactHash::of(b"right");
        let ack = store.put_chunk(&upload(&hash, 0, 1, 5), b"wrong").unwrap();
        assert!(matches!(ack, UploadAck::Mismatch { .. }));
        assert!(!store.contains(&hash));
        let ack = store.put_chunk(&upload(&hash, 1, 2, 5), b"ht").unwrap();
        assert!(matches!(ack, UploadAck::Rejected { .. }));
    }
}
