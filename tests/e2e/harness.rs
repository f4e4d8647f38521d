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
pub fn run(cmd: &mut Command, limit: Duration) -> Output {
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot spawn {cmd:?}: {e}"));
    let mut guard = KillOnDrop(child);
    let start = Instant::now();
    loop {
        match guard.0.try_wait().expect("try_wait") {
            Some(_) => break,
            None if start.elapsed() > limit => panic!("{cmd:?} ran past {limit:?}"),
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    // The child has exited: collecting its pipes cannot block for long.
    let KillOnDrop(child) = &mut guard;
    let mut stdout = Vec::new();
    let mut stderr = Vec::new();
    use std::io::Read;
    if let Some(mut out) = child.stdout.take() {
        let _ = out.read_to_end(&mut stdout);
    }
    if let Some(mut err) = child.stderr.take() {
        let _ = err.read_to_end(&mut stderr);
    }
    let status = child.wait().expect("wait");
    Output {
        status,
        stdout,
        stderr,
    }
}

pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}
