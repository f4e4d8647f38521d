//! One coordinator per run directory: `RUN_DIR/coordinator.lock`, an OS
//! file lock (`flock`, through `std::fs::File::try_lock`) held for the
//! coordinator's whole life and taken before anything else in the directory
//! is read or written. The file also says who holds it (pid, host, since
//! when) so the one refused can name the holder. The OS drops the lock when
//! its holder dies, however it dies, so the next coordinator takes it
//! without ceremony: that is the crash case `ata resume` is for.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The lock's file name in a run directory.
pub const LOCK_FILE: &str = "coordinator.lock";

/// Who holds a run directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Holder {
    pub pid: u32,
    pub host: String,
    /// Seconds since the Unix epoch when it took the lock.
    pub since_unix_s: u64,
    /// `run` or `resume`.
    pub command: String,
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "`ata {}` pid {} on {} since {} UTC",
            self.command,
            self.pid,
            self.host,
            crate::cli::timestamp(self.since_unix_s)
        )
    }
}

/// A run directory someone else holds.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error(
        "{dir} is held by another coordinator: {}; nothing in it was touched. Stop that one first (one SIGTERM drains it), or wait for it to finish",
        holder.as_ref().map_or_else(|| "one that has not said who it is yet".to_string(), |h| h.to_string())
    )]
    Held { dir: String, holder: Option<Holder> },
    #[error("cannot open the lock file {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The held lock; dropping it releases the directory. A directory the
/// lock created that holds nothing else when it is dropped (a run refused
/// before it wrote anything) is removed with it.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    path: PathBuf,
    created: Option<PathBuf>,
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let Some(dir) = &self.created else {
            return;
        };
        let only_the_lock = std::fs::read_dir(dir).is_ok_and(|entries| {
            entries
                .filter_map(Result::ok)
                .all(|e| e.file_name() == LOCK_FILE)
        });
        if only_the_lock {
            // Best effort: a leftover empty directory is harmless.
            let _ = std::fs::remove_file(&self.path);
            let _ = std::fs::remove_dir(dir);
        }
    }
}

impl RunLock {
    /// Takes `run_dir` for this process (creating the directory if need
    /// be), or says who has it.
    pub fn acquire(run_dir: &Path, command: &str) -> Result<Self, LockError> {
        let path = run_dir.join(LOCK_FILE);
        let io = |source| LockError::Io {
            path: path.clone(),
            source,
        };
        let created = (!run_dir.exists()).then(|| run_dir.to_path_buf());
        std::fs::create_dir_all(run_dir).map_err(io)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                return Err(LockError::Held {
                    dir: run_dir.display().to_string(),
                    holder: live_holder(&mut file),
                });
            }
            Err(TryLockError::Error(source)) => return Err(io(source)),
        }
        let holder = Holder {
            pid: std::process::id(),
            host: hostname(),
            since_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            command: command.to_owned(),
        };
        let text = serde_json::to_string(&holder).unwrap_or_default();
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(format!("{text}\n").as_bytes())
            .and_then(|()| file.flush())
            .map_err(io)?;
        Ok(Self {
            _file: file,
            path,
            created,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Who holds `run_dir` now, if anyone: a lock file whose lock can be taken
/// has no live holder, whatever it says.
pub fn holder(run_dir: &Path) -> Option<Holder> {
    let mut file = File::open(run_dir.join(LOCK_FILE)).ok()?;
    match file.try_lock_shared() {
        Ok(()) => {
            let _ = file.unlock();
            None
        }
        Err(TryLockError::WouldBlock) => read_holder(&mut file),
        Err(TryLockError::Error(_)) => None,
    }
}

/// The holder the file names, once it names a live process: a coordinator
/// that has just taken the lock writes its line a moment later, so a line
/// naming a process of this host that has exited is read again for up to a
/// second before it is given up as not said yet.
fn live_holder(file: &mut File) -> Option<Holder> {
    let host = hostname();
    for _ in 0..20 {
        match read_holder(file) {
            Some(h) if h.host != host || Path::new(&format!("/proc/{}", h.pid)).exists() => {
                return Some(h);
            }
            _ => std::thread::sleep(std::time::Duration::from_millis(50)),
        }
    }
    None
}

fn read_holder(file: &mut File) -> Option<Holder> {
    let mut text = String::new();
    file.seek(SeekFrom::Start(0)).ok()?;
    file.read_to_string(&mut text).ok()?;
    serde_json::from_str(text.trim()).ok()
}

/// This machine's name, as `hostname` prints it.
fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "an unnamed host".to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_taker_is_refused_naming_the_first_and_the_lock_frees_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let first = RunLock::acquire(dir.path(), "run").unwrap();
        assert!(first.path().ends_with(LOCK_FILE));
        let held = holder(dir.path()).expect("a live holder");
        assert_eq!(held.pid, std::process::id());
        assert_eq!(held.command, "run");
        // flock locks belong to the open file, so a second open in this
        // process is refused as another process would be.
        let err = RunLock::acquire(dir.path(), "resume").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("held by another coordinator")
                && text.contains(&format!("pid {}", std::process::id()))
                && text.contains("`ata run`"),
            "{text}"
        );
        drop(first);
        assert_eq!(holder(dir.path()), None);
        let second = RunLock::acquire(dir.path(), "resume").unwrap();
        assert_eq!(holder(dir.path()).unwrap().command, "resume");
        drop(second);
        // It did not create the directory: the lock file stays.
        assert!(dir.path().join(LOCK_FILE).exists());
    }

    #[test]
    fn a_directory_the_lock_made_goes_with_it_when_nothing_else_was_written() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("runs/r");
        drop(RunLock::acquire(&run, "run").unwrap());
        assert!(!run.exists());
        let lock = RunLock::acquire(&run, "run").unwrap();
        std::fs::write(run.join("log-000.mcap"), b"x").unwrap();
        drop(lock);
        assert!(run.join("log-000.mcap").exists() && run.join(LOCK_FILE).exists());
    }
}
