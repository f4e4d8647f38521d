//! Finding the binaries and running them with a deadline.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The workspace root (this package lives in `tests/`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_owned()
}

/// A binary of the workspace, next to this test's own target directory
/// (`target/debug/deps/e2e-*` -> `target/debug/NAME`). Built by
/// `scripts/test.sh` (`cargo build --workspace --bins`) before the tests.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test binary lives in target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not found: build the binaries first (scripts/test.sh does: cargo build --workspace --bins)",
        path.display()
    );
    path
}

/// A test tool installed by `scripts/test-tools.sh` under `.deps/`.
pub fn test_tool(relative: &str) -> PathBuf {
    let path = workspace_root().join(".deps").join(relative);
    assert!(
        path.exists(),
        "{} not found: run scripts/test-tools.sh (scripts/test.sh does)",
        path.display()
    );
    path
}

/// Kills the child when dropped, so a failing test leaves no process behind.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `cmd` to completion, failing the test if it takes longer than `limit`.
/// Its pipes are drained while it runs: a child that writes more than a
/// pipe holds (64 KiB: chromium's `--dump-dom` of a report) would otherwise
/// wait on the test forever.
pub fn run(cmd: &mut Command, limit: Duration) -> Output {
    use std::io::Read;
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot spawn {cmd:?}: {e}"));
    let mut guard = KillOnDrop(child);
    let drain = |pipe: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            if let Some(mut pipe) = pipe {
                let _ = pipe.read_to_end(&mut bytes);
            }
            bytes
        })
    };
    let stdout = drain(
        guard
            .0
            .stdout
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let stderr = drain(
        guard
            .0
            .stderr
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let start = Instant::now();
    let status = loop {
        match guard.0.try_wait().expect("try_wait") {
            Some(status) => break status,
            None if start.elapsed() > limit => panic!("{cmd:?} ran past {limit:?}"),
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    Output {
        status,
        stdout: stdout.join().expect("stdout reader"),
        stderr: stderr.join().expect("stderr reader"),
    }
}

pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// A long-running child (a coordinator or a worker) whose output goes to a
/// file, killed on drop.
pub struct Proc {
    child: Child,
    pub log: PathBuf,
    name: String,
}

impl Proc {
    pub fn spawn(cmd: &mut Command, log: PathBuf) -> Self {
        let out = std::fs::File::create(&log).expect("create log");
        let err = out.try_clone().expect("clone log");
        let child = cmd
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot spawn {cmd:?}: {e}"));
        Self {
            child,
            name: format!("{cmd:?}"),
            log,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether the process has exited (without waiting).
    pub fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    pub fn output(&self) -> String {
        read_or_empty(&self.log)
    }

    /// Waits until the output contains `needle`.
    pub fn wait_for_output(&mut self, needle: &str, limit: Duration) {
        let (name, log) = (self.name.clone(), self.log.clone());
        let child = &mut self.child;
        eventually(
            limit,
            || format!("{name} to print {needle:?}:\n{}", read_or_empty(&log)),
            || {
                let output = read_or_empty(&log);
                if output.contains(needle) {
                    return Some(());
                }
                if let Some(status) = child.try_wait().expect("try_wait") {
                    panic!("{name} exited ({status}) before printing {needle:?}:\n{output}");
                }
                None
            },
        );
    }

    /// Waits for the exit, failing the test after `limit`.
    pub fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let (name, log) = (self.name.clone(), self.log.clone());
        let child = &mut self.child;
        eventually(
            limit,
            || format!("{name} to exit:\n{}", read_or_empty(&log)),
            || child.try_wait().expect("try_wait"),
        )
    }

    /// `kill -SIGNAL pid`.
    pub fn signal(&self, signal: &str) {
        let status = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(self.pid().to_string())
            .status()
            .expect("kill");
        assert!(status.success(), "kill -{signal} {} failed", self.pid());
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A process's log so far (empty before it wrote one).
fn read_or_empty(log: &Path) -> String {
    std::fs::read_to_string(log).unwrap_or_default()
}

/// Asks `probe` every 20 ms until it gives a value, and returns it; past
/// `limit` the test fails with `what` (said then, so it can show the state
/// it waited on). Every wait of the end-to-end tests is one of these.
pub fn eventually<T>(
    limit: Duration,
    what: impl Fn() -> String,
    mut probe: impl FnMut() -> Option<T>,
) -> T {
    let start = Instant::now();
    loop {
        if let Some(value) = probe() {
            return value;
        }
        assert!(start.elapsed() < limit, "not within {limit:?}: {}", what());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits for a file to appear.
pub fn wait_for_file(path: &Path, limit: Duration) {
    eventually(
        limit,
        || format!("{} to appear", path.display()),
        || path.exists().then_some(()),
    );
}
