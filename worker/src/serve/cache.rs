//! The worker's on-disk artifact cache: content-addressed files, so two
//! workers sharing a directory, or a crash mid-write, cannot corrupt it.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ata_common::ids::ArtifactHash;

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("cannot use artifact cache {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cached artifact {path} does not hash to its name (it hashes to {got}); removed")]
    Corrupt { path: PathBuf, got: ArtifactHash },
}

#[derive(Debug)]
pub struct ArtifactCache {
    dir: PathBuf,
    known: Mutex<BTreeSet<ArtifactHash>>,
}

impl ArtifactCache {
    /// Opens (creating) `dir` and lists what it holds.
    pub fn open(dir: &Path) -> Result<Self, CacheError> {
        let io = |source| CacheError::Io {
            path: dir.to_owned(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut known = BTreeSet::new();
        for entry in std::fs::read_dir(dir).map_err(io)? {
            let entry = entry.map_err(io)?;
            if let Some(hash) = entry.file_name().to_str().and_then(ArtifactHash::parse) {
                known.insert(hash);
            }
        }
        Ok(Self {
            dir: dir.to_owned(),
            known: Mutex::new(known),
        })
    }

    /// The default place: `$XDG_CACHE_HOME/ata/artifacts` or
    /// `~/.cache/ata/artifacts`.
    pub fn default_dir() -> PathBuf {
        let base = std::env::var_os("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
            .unwrap_or_else(std::env::temp_dir);
        base.join("ata").join("artifacts")
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Hashes of everything cached, sorted.
    pub fn list(&self) -> Vec<ArtifactHash> {
        self.known
            .lock()
            .map(|k| k.iter().cloned().collect())
            .unwrap_or_default()
    }

    pub fn contains(&self, hash: &ArtifactHash) -> bool {
        self.known.lock().is_ok_and(|k| k.contains(hash)) && self.path(hash).exists()
    }

    pub fn path(&self, hash: &ArtifactHash) -> PathBuf {
        self.dir.join(hash.as_str())
    }

    /// Stores `bytes` under their hash.
    pub fn insert(&self, bytes: &[u8]) -> Result<ArtifactHash, CacheError> {
        let hash = ArtifactHash::of(bytes);
        let path = self.path(&hash);
        if !path.exists() {
            let tmp = self
                .dir
                .join(format!(".{}.{}.tmp", hash.short(), std::process::id()));
            let io = |source| CacheError::Io {
                path: path.clone(),
                source,
            };
            std::fs::write(&tmp, bytes).map_err(io)?;
            std::fs::rename(&tmp, &path).map_err(io)?;
        }
        if let Ok(mut known) = self.known.lock() {
            known.insert(hash.clone());
        }
        Ok(hash)
    }

    /// Reads a cached artifact and checks its hash; a corrupt file is
    /// removed and reported, never used.
    pub fn read(&self, hash: &ArtifactHash) -> Result<Option<Vec<u8>>, CacheError> {
        let path = self.path(hash);
        let bytes = match std::fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(CacheError::Io { path, source }),
        };
        let got = ArtifactHash::of(&bytes);
        if &got != hash {
            // Best effort: the error below is what matters.
            let _ = std::fs::remove_file(&path);
            if let Ok(mut known) = self.known.lock() {
                known.remove(hash);
            }
            return Err(CacheError::Corrupt { path, got });
        }
        Ok(Some(bytes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn insert_read_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let cache = ArtifactCache::open(dir.path()).unwrap();
        let h = cache.insert(b"hello").unwrap();
        assert!(cache.contains(&h));
        assert_eq!(cache.read(&h).unwrap().as_deref(), Some(&b"hello"[..]));
        // Reopening lists it.
        assert_eq!(
            ArtifactCache::open(dir.path()).unwrap().list(),
            vec![h.clone()]
        );
        std::fs::write(cache.path(&h), b"tampered").unwrap();
        assert!(matches!(cache.read(&h), Err(CacheError::Corrupt { .. })));
        assert!(!cache.contains(&h));
        assert_eq!(cache.read(&ArtifactHash::of(b"none")).unwrap(), None);
    }
}
