//! `--local W`: worker processes started by the coordinator itself, on
//! loopback, with their output in the run directory.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, bail};
use ata_common::ids::{RunId, WorkerId};
use ata_common::protocol::Backend;
use tokio::process::{Child, Command};
use tokio::sync::mpsc;

#[derive(Debug, Clone)]
pub struct WorkerParams {
    pub count: u32,
    pub binary: PathBuf,
    pub backend: Backend,
    /// CPU threads per worker.
    pub threads: usize,
    /// Jobs per worker at once.
    pub slots: u32,
    /// Extra arguments for every worker (tests: `--protocol-version`).
    pub extra_args: Vec<String>,
}

impl WorkerParams {
    /// `ata-worker` beside this executable, as `cargo build` and an
    /// install put them.
    pub fn default_binary() -> anyhow::Result<PathBuf> {
        let exe = std::env::current_exe().context("while locating this executable")?;
        let dir = exe.parent().context("this executable has no directory")?;
        // Test binaries live one level down, in `deps/`.
        for candidate in [dir.join("ata-worker"), dir.join("../ata-worker")] {
            if candidate.exists() {
                return Ok(candidate);
            }
        }
        bail!(
            "ata-worker not found beside {}; build it (`cargo build --release -p ata-worker`) or pass --worker-bin",
            exe.display()
        )
    }

    /// Cores per worker, at least one.
    pub fn threads_for(count: u32) -> usize {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        (cores / count.max(1) as usize).max(1)
    }
}

#[derive(Debug)]
pub struct LocalWorkers {
    children: Vec<(WorkerId, Option<Child>)>,
    stoppers: Vec<mpsc::Sender<()>>,
    monitors: Vec<tokio::task::JoinHandle<()>>,
}

impl LocalWorkers {
    /// Starts the workers of segment `segment` of the run: `local-I` for a
    /// new run, `local-sN-I` for the coordinator of segment N after a
    /// resume, so they never share an id (or a cache) with the workers of
    /// a crashed coordinator that may still be running and reconnect.
    pub fn spawn(
        params: &WorkerParams,
        endpoint: &str,
        run: &RunId,
        run_dir: &Path,
        segment: u32,
    ) -> anyhow::Result<Self> {
        let mut children = Vec::new();
        let logs = run_dir.join("workers");
        std::fs::create_dir_all(&logs)
            .with_context(|| format!("while creating {}", logs.display()))?;
        for i in 0..params.count {
            let name = match segment {
                0 => format!("local-{i}"),
                n => format!("local-s{n}-{i}"),
            };
            let id = WorkerId::new(name).unwrap_or_else(|| unreachable!("a valid literal id"));
            let log_path = logs.join(format!("{id}.log"));
            let log = std::fs::File::create(&log_path)
                .with_context(|| format!("while creating {}", log_path.display()))?;
            let err = log
                .try_clone()
                .with_context(|| format!("while opening {}", log_path.display()))?;
            let cache = run_dir.join("cache").join(id.as_str());
            let child = Command::new(&params.binary)
                .arg("--connect")
                .arg(endpoint)
                .arg("--run")
                .arg(run.as_str())
                .arg("--id")
                .arg(id.as_str())
                .arg("--cache")
                .arg(&cache)
                .arg("--backend")
                .arg(params.backend.to_string())
                .arg("--threads")
                .arg(params.threads.to_string())
                .arg("--slots")
                .arg(params.slots.to_string())
                .args(&params.extra_args)
                .stdin(Stdio::null())
                .stdout(log)
                .stderr(err)
                .kill_on_drop(true)
                .spawn()
                .with_context(|| format!("while starting {}", params.binary.display()))?;
            tracing::info!(worker = %id, pid = child.id().unwrap_or(0), log = %log_path.display(), "started local worker");
            children.push((id, Some(child)));
        }
        Ok(Self {
            children,
            stoppers: Vec::new(),
            monitors: Vec::new(),
        })
    }

    pub fn len(&self) -> usize {
        self.children.len()
    }

    pub fn is_empty(&self) -> bool {
        self.children.is_empty()
    }

    /// Reports each worker's exit on `tx`.
    pub fn watch(&mut self, tx: mpsc::UnboundedSender<(WorkerId, String)>) {
        for (id, child) in &mut self.children {
            let Some(mut child) = child.take() else {
                continue;
            };
            let tx = tx.clone();
            let id = id.clone();
            let (stop_tx, mut stop_rx) = mpsc::channel::<()>(1);
            self.stoppers.push(stop_tx);
            self.monitors.push(tokio::spawn(async move {
                let status = tokio::select! {
                    status = child.wait() => status,
                    _ = stop_rx.recv() => {
                        // Ask nicely (the worker hands its jobs back), then
                        // make sure.
                        if let Some(pid) = child.id() {
                            let _ = std::process::Command::new("kill")
                                .arg("-TERM")
                                .arg(pid.to_string())
                                .status();
                        }
                        match tokio::time::timeout(STOP_GRACE, child.wait()).await {
                            Ok(status) => status,
                            Err(_) => {
                                let _ = child.kill().await;
                                child.wait().await
                            }
                        }
                    }
                };
                let text = match status {
                    Ok(s) => s.to_string(),
                    Err(e) => format!("unknown ({e})"),
                };
                let _ = tx.send((id, text));
            }));
        }
    }

    /// Stops the workers still running and waits for them.
    pub async fn stop(&mut self) {
        for stop in self.stoppers.drain(..) {
            let _ = stop.try_send(());
        }
        for monitor in self.monitors.drain(..) {
            let _ = monitor.await;
        }
    }
}

/// How long a stopped worker gets to exit before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(3);
