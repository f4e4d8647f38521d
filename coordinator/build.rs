//! Records the git revision the coordinator was built from, for the run
//! manifest (`ATA_GIT_REVISION`; absent outside a git checkout).

use std::process::Command;

fn main() {
    println!("cargo::rerun-if-changed=../.git/HEAD");
    println!("cargo::rerun-if-changed=../.git/index");
    let revision = Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned());
    let dirty = Command::new("git")
        .args(["status", "--porcelain", "--untracked-files=no"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .is_some_and(|o| !o.stdout.is_empty());
    if let Some(rev) = revision {
        let suffix = if dirty { "-dirty" } else { "" };
        println!("cargo::rustc-env=ATA_GIT_REVISION={rev}{suffix}");
    }
}
