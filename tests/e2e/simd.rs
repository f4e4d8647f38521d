//! The same bytes on any CPU of one arithmetic class, at any thread count;
//! and a run that never mixes two classes. The worker picks its kernels'
//! instruction set at run time (macerator's level: here AVX-512 natively),
//! so the other levels are forced by running the same binary under qemu's
//! user-mode emulator as an older CPU: a Haswell (AVX2 with FMA, level V3)
//! and a Sandy Bridge (AVX without FMA, level V2; MuJoCo needs AVX).

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use ata_common::runlog::WorkerEventKind;

use crate::harness::{Proc, binary, run, text};
use crate::runs::{coordinator, exactly_once, read_log, worker, write_experiment};

/// Emulated, a training runs about thirty times slower than natively.
const LIMIT: Duration = Duration::from_secs(600);

fn qemu() -> String {
    let found = Command::new("qemu-x86_64").arg("--version").output();
    assert!(
        found.is_ok_and(|o| o.status.success()),
        "qemu-x86_64 is missing: scripts/test-tools.sh installs it (Debian's qemu-user)"
    );
    "qemu-x86_64".into()
}

/// `ata-worker ARGS` natively (`cpu` None) or under qemu as `cpu`.
fn ata_worker(cpu: Option<&str>, threads: &str) -> Command {
    let mut c = match cpu {
        None => Command::new(binary("ata-worker")),
        Some(cpu) => {
            let mut c = Command::new(qemu());
            c.args(["-cpu", cpu]).arg(binary("ata-worker"));
            c
        }
    };
    c.args(["--threads", threads]);
    c
}

/// Runs `c`, asserts it succeeded, and returns its stderr.
fn ok(c: &mut Command) -> String {
    let out = run(c, LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    text(&out.stderr)
}

/// The class the worker's log line names (`arithmetic x86-64-v3`).
fn arithmetic_of(log: &str) -> &str {
    let at = log
        .find("arithmetic ")
        .unwrap_or_else(|| panic!("no arithmetic named in:\n{log}"));
    log[at + "arithmetic ".len()..]
        .split(|c: char| c == ')' || c.is_whitespace())
        .next()
        .unwrap()
}

fn bytes(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap()
}

#[test]
fn one_arithmetic_class_gives_the_same_bytes_at_every_level_and_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let at = |name: &str| dir.path().join(name);
    // Demonstrations: natively at one and two threads, and as a Haswell.
    for (cpu, threads, name) in [
        (None, "1", "native-1.mcap"),
        (None, "2", "native-2.mcap"),
        (Some("Haswell"), "1", "haswell-1.mcap"),
    ] {
        ok(ata_worker(cpu, threads)
            .args(["demos", "--task", "milk", "--count", "3", "--out"])
            .arg(at(name)));
    }
    let demos = bytes(&at("native-1.mcap"));
    assert!(
        demos == bytes(&at("native-2.mcap")),
        "demos at 2 threads differ"
    );
    assert!(
        demos == bytes(&at("haswell-1.mcap")),
        "demos as a Haswell differ"
    );

    // A training of two epochs on two of them, the same three ways.
    let mut classes = Vec::new();
    for (cpu, threads, name) in [
        (None, "1", "native-1.ckpt"),
        (None, "2", "native-2.ckpt"),
        (Some("Haswell"), "2", "haswell-2.ckpt"),
    ] {
        let log = ok(ata_worker(cpu, threads)
            .arg("train")
            .arg("--demos")
            .arg(format!("{}:2", at("native-1.mcap").display()))
            .args(["--epochs", "2", "--out"])
            .arg(at(name)));
        classes.push((cpu, arithmetic_of(&log).to_owned(), log));
    }
    let (_, haswell, log) = &classes[2];
    assert!(
        log.contains("SIMD V3"),
        "qemu did not force level V3:\n{log}"
    );
    assert_eq!(haswell, "x86-64-v3");
    let (_, native, log) = &classes[0];
    assert_eq!(
        native, "x86-64-v3",
        "this test compares AVX-512 or AVX2 natively with a Haswell:\n{log}"
    );
    let ckpt = bytes(&at("native-1.ckpt"));
    assert!(
        ckpt == bytes(&at("native-2.ckpt")),
        "training at 2 threads differs"
    );
    assert!(
        ckpt == bytes(&at("haswell-2.ckpt")),
        "training as a Haswell differs"
    );
}

#[test]
fn a_run_refuses_a_worker_of_another_arithmetic_and_serves_one_of_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"simd\"\nseed = 0\n[synthetic]\nsources = 6\ntargets = 0\npretrain_ms = 3000\nfinetune_ms = 0\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "simd");
    let mut native = worker(dir.path(), &endpoint, "native", &["--run", "simd"]);
    native.wait_for_output("leased", LIMIT);
    let emulated = |cpu: &str, id: &str| {
        Proc::spawn(
            Command::new(qemu())
                .args(["-cpu", cpu])
                .arg(binary("ata-worker"))
                .args(["--threads", "1", "--connect", &endpoint, "--id", id])
                .arg("--cache")
                .arg(dir.path().join(format!("cache-{id}")))
                .args(["--run", "simd"]),
            dir.path().join(format!("{id}.log")),
        )
    };
    // A Sandy Bridge computes in another class: refused, and says why. A
    // Haswell computes in the run's class: it joins and works.
    let mut old = emulated("SandyBridge", "sandy");
    let mut haswell = emulated("Haswell", "haswell");
    assert!(!old.wait(LIMIT).success(), "{}", old.output());
    assert!(
        old.output().contains("the coordinator refused this worker")
            && old
                .output()
                .contains("x86-64-v2 arithmetic and this run in x86-64-v3"),
        "{}",
        old.output()
    );
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    assert!(native.wait(LIMIT).success(), "{}", native.output());
    assert!(haswell.wait(LIMIT).success(), "{}", haswell.output());

    let log = read_log(&dir.path().join("runs/simd/log-000.mcap"));
    let results = exactly_once(&log);
    assert!(results.values().all(|r| r.worker.as_str() != "sandy"));
    let events = |id: &str| -> Vec<_> {
        log.workers
            .iter()
            .filter(|e| e.worker.as_str() == id)
            .map(|e| (e.event, e.arithmetic.clone()))
            .collect()
    };
    let v2 = Some("x86-64-v2".to_owned());
    let v3 = Some("x86-64-v3".to_owned());
    assert_eq!(events("sandy"), [(WorkerEventKind::Refused, v2)]);
    assert_eq!(events("native")[0], (WorkerEventKind::Joined, v3.clone()));
    assert_eq!(events("haswell")[0], (WorkerEventKind::Joined, v3));
}
