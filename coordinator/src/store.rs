//! The coordinator's artifact store: content-addressed files in the run
//! directory, filled by chunked uploads and served in chunks.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use ata_common::ids::ArtifactHash;
use ata_common::protocol::{CHUNK_BYTES, FetchReply, Upload, UploadAck};

/// The file name ending of an upload under way.
const UPLOAD_SUFFIX: &str = ".upload";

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

/// An upload under way: its chunks so far are in a file beside the
/// artifacts (so memory holds a hash state, not the bytes).
#[derive(Debug)]
struct Partial {
    count: u32,
    total_len: u64,
    next: u32,
    written: u64,
    hasher: sha2::Sha256,
    /// When a chunk last arrived, in [`ArtifactStore::clock`]'s ticks.
    touched: u64,
}

/// Uploads under way at once: past this, the one idle longest is dropped
/// (its worker's next chunk is refused and the job runs again).
pub const MAX_PARTIAL_UPLOADS: usize = 1024;

/// Bytes of unfinished uploads on disk at once, bounded the same way.
pub const MAX_PARTIAL_BYTES: u64 = 8 << 30;

#[derive(Debug)]
pub struct ArtifactStore {
    dir: PathBuf,
    partial: BTreeMap<ArtifactHash, Partial>,
    clock: u64,
}

impl ArtifactStore {
    /// Opens (creating) the store in `dir`; unfinished uploads of an
    /// earlier coordinator are removed, since nothing resumes them.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Write {
            path: dir.to_owned(),
            source,
        })?;
        let entries = std::fs::read_dir(dir).map_err(|source| StoreError::Read {
            path: dir.to_owned(),
            source,
        })?;
        for entry in entries.flatten() {
            let name = entry.file_name();
            if name.to_string_lossy().ends_with(UPLOAD_SUFFIX) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        Ok(Self {
            dir: dir.to_owned(),
            partial: BTreeMap::new(),
            clock: 0,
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
    /// over. A chunk that cannot be part of an upload (past
    /// [`CHUNK_BYTES`], a count that does not fit the length, bytes past the
    /// length) is refused and ends its upload.
    pub fn put_chunk(&mut self, upload: &Upload, chunk: &[u8]) -> Result<UploadAck, StoreError> {
        use sha2::Digest;
        if self.contains(&upload.hash) {
            self.forget(&upload.hash);
            return Ok(if upload.index + 1 == upload.count {
                UploadAck::Stored
            } else {
                UploadAck::Chunk
            });
        }
        let chunks = upload.total_len.div_ceil(CHUNK_BYTES as u64).max(1);
        if upload.count == 0 || upload.index >= upload.count || u64::from(upload.count) != chunks {
            return Ok(UploadAck::Rejected {
                reason: format!(
                    "chunk {} of {} for {} bytes",
                    upload.index, upload.count, upload.total_len
                ),
            });
        }
        if chunk.len() > CHUNK_BYTES {
            self.forget(&upload.hash);
            return Ok(UploadAck::Rejected {
                reason: format!("a chunk of {} bytes, past {CHUNK_BYTES}", chunk.len()),
            });
        }
        self.clock += 1;
        if upload.index == 0 {
            self.forget(&upload.hash);
            self.make_room();
            self.partial.insert(
                upload.hash.clone(),
                Partial {
                    count: upload.count,
                    total_len: upload.total_len,
                    next: 0,
                    written: 0,
                    hasher: sha2::Sha256::new(),
                    touched: self.clock,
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
        let written = partial.written + chunk.len() as u64;
        if written > partial.total_len {
            self.forget(&upload.hash);
            return Ok(UploadAck::Rejected {
                reason: format!("more bytes than the {} announced", upload.total_len),
            });
        }
        partial.hasher.update(chunk);
        partial.written = written;
        partial.next += 1;
        partial.touched = self.clock;
        let done = partial.next == partial.count;
        // The first chunk starts the file afresh (a restarted upload too).
        self.write_part(&upload.hash, chunk, upload.index != 0)?;
        if !done {
            return Ok(UploadAck::Chunk);
        }
        let Some(partial) = self.partial.remove(&upload.hash) else {
            return Ok(UploadAck::Rejected {
                reason: "upload vanished".into(),
            });
        };
        let part = self.part_path(&upload.hash);
        let got = ArtifactHash::from_digest(partial.hasher.finalize().as_slice());
        if got != upload.hash || partial.written != partial.total_len {
            let _ = std::fs::remove_file(&part);
            return Ok(UploadAck::Mismatch { got });
        }
        let path = self.path(&upload.hash);
        std::fs::rename(&part, &path).map_err(|source| StoreError::Write { path, source })?;
        Ok(UploadAck::Stored)
    }

    fn part_path(&self, hash: &ArtifactHash) -> PathBuf {
        self.dir.join(format!(".{}{UPLOAD_SUFFIX}", hash.as_str()))
    }

    /// Appends `chunk` to the upload's file (`append`), or starts the file
    /// with it.
    fn write_part(
        &self,
        hash: &ArtifactHash,
        chunk: &[u8],
        append: bool,
    ) -> Result<(), StoreError> {
        use std::io::Write;
        let path = self.part_path(hash);
        let err = |source| StoreError::Write {
            path: path.clone(),
            source,
        };
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(&path)
            .map_err(err)?;
        file.write_all(chunk).map_err(err)
    }

    /// Drops an upload under way, and its file.
    fn forget(&mut self, hash: &ArtifactHash) {
        if self.partial.remove(hash).is_some() {
            let _ = std::fs::remove_file(self.part_path(hash));
        }
    }

    /// Room for one more upload under the bounds: the uploads idle longest
    /// go first.
    fn make_room(&mut self) {
        loop {
            let bytes: u64 = self.partial.values().map(|p| p.written).sum();
            if self.partial.len() < MAX_PARTIAL_UPLOADS && bytes < MAX_PARTIAL_BYTES {
                return;
            }
            let Some(oldest) = self
                .partial
                .iter()
                .min_by_key(|(_, p)| p.touched)
                .map(|(h, _)| h.clone())
            else {
                return;
            };
            tracing::warn!(artifact = %oldest.short(), "too many uploads under way: dropped the one idle longest");
            self.forget(&oldest);
        }
    }

    /// Drops every upload under way, and its file: at the end of a run,
    /// since no later coordinator resumes them.
    pub fn abandon_uploads(&mut self) {
        let hashes: Vec<ArtifactHash> = self.partial.keys().cloned().collect();
        for hash in hashes {
            self.forget(&hash);
        }
    }

    /// How many uploads are under way (for tests and status).
    pub fn uploads_under_way(&self) -> usize {
        self.partial.len()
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

    /// Chunks that cannot belong to an upload are refused, and an upload
    /// given more bytes than it announced is dropped with its file.
    #[test]
    fn impossible_chunks_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = ArtifactStore::open(dir.path()).unwrap();
        let hash = ArtifactHash::of(b"abc");
        let refused = |ack: UploadAck| matches!(ack, UploadAck::Rejected { .. });
        // Two chunks for three bytes; one chunk past CHUNK_BYTES.
        assert!(refused(
            store.put_chunk(&upload(&hash, 0, 2, 3), b"ab").unwrap()
        ));
        let big = vec![0; CHUNK_BYTES + 1];
        let total = big.len() as u64;
        assert!(refused(
            store.put_chunk(&upload(&hash, 0, 2, total), &big).unwrap()
        ));
        // Announced 3 bytes, sent 4.
        assert!(refused(
            store.put_chunk(&upload(&hash, 0, 1, 3), b"abcd").unwrap()
        ));
        assert_eq!(store.uploads_under_way(), 0);
        let files = std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(files, 0, "an abandoned upload left its file");
    }

    /// Uploads started and never finished stay within the bounds (the one
    /// idle longest goes), and a store opened again removes their files.
    #[test]
    fn abandoned_uploads_are_bounded_and_cleared_on_open() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = ArtifactStore::open(dir.path()).unwrap();
        let total = CHUNK_BYTES as u64 + 1;
        let first = ArtifactHash::of(b"0");
        for i in 0..MAX_PARTIAL_UPLOADS + 5 {
            let hash = ArtifactHash::of(i.to_string().as_bytes());
            let ack = store.put_chunk(&upload(&hash, 0, 2, total), b"x").unwrap();
            assert_eq!(ack, UploadAck::Chunk);
        }
        assert_eq!(store.uploads_under_way(), MAX_PARTIAL_UPLOADS);
        let files = || std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(files(), MAX_PARTIAL_UPLOADS);
        // The first one was dropped: its next chunk is refused.
        let ack = store.put_chunk(&upload(&first, 1, 2, total), b"y").unwrap();
        assert!(matches!(ack, UploadAck::Rejected { .. }), "{ack:?}");
        drop(store);
        let store = ArtifactStore::open(dir.path()).unwrap();
        assert_eq!(store.uploads_under_way(), 0);
        assert_eq!(files(), 0);
    }
}
