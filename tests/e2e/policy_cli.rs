//! `ata-worker train` and `ata-worker eval` on the command line.

use std::process::Command;
use std::time::Duration;

use crate::harness::{binary, run, text};

const LIMIT: Duration = Duration::from_secs(300);

fn worker() -> Command {
    let mut c = Command::new(binary("ata-worker"));
    c.args(["--threads", "1"]);
    c
}

/// `train` on the first 2 demos of `demos` for 2 epochs, into `out`.
fn train_two_epochs(demos: &std::path::Path, out: &std::path::Path) -> Command {
    let mut c = worker();
    c.arg("train")
        .arg("--demos")
        .arg(format!("{}:2", demos.display()))
        .args(["--epochs", "2", "--out"])
        .arg(out);
    c
}

#[test]
fn train_then_eval_writes_a_checkpoint_a_curve_and_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("milk.mcap");
    let out = run(
        worker()
            .args(["demos", "--task", "milk", "--count", "3", "--out"])
            .arg(&demos),
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));

    let ckpt = dir.path().join("milk.ckpt");
    let curve = dir.path().join("curve.json");
    let out = run(
        train_two_epochs(&demos, &ckpt).arg("--curve").arg(&curve),
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("epoch   2"),
        "{}",
        text(&out.stdout)
    );
    assert!(
        text(&out.stderr).contains("device=cpu (burn flex; SIMD "),
        "the worker says which device it got: {}",
        text(&out.stderr)
    );
    let curve: serde_json::Value = serde_json::from_slice(&std::fs::read(&curve).unwrap()).unwrap();
    assert_eq!(curve.as_array().unwrap().len(), 2);
    assert!(curve[1]["loss"].as_f64().unwrap().is_finite());

    let report = dir.path().join("report.json");
    let scene = dir.path().join("rollouts.mcap");
    let out = run(
        worker()
            .args([
                "eval",
                "--task",
                "milk",
                "--trials",
                "2",
                "--record",
                "1",
                "--checkpoint",
            ])
            .arg(&ckpt)
            .arg("--json")
            .arg(&report)
            .arg("--record-out")
            .arg(&scene),
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(report["trials"], 2);
    assert_eq!(report["lengths"].as_array().unwrap().len(), 2);
    let rate = report["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&rate));
    let messages = ata_common::mcap_io::read_all(&scene).unwrap();
    assert!(!messages.is_empty() && messages.iter().all(|m| m.topic == "/scene"));

    // The same training twice gives the same checkpoint bytes.
    let again = dir.path().join("again.ckpt");
    let out = run(&mut train_two_epochs(&demos, &again), LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(std::fs::read(&ckpt).unwrap() == std::fs::read(&again).unwrap());
}

#[test]
fn bad_policy_input_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.ckpt");
    std::fs::write(&junk, b"not a checkpoint").unwrap();
    let out = run(
        worker()
            .args(["eval", "--task", "milk", "--checkpoint"])
            .arg(&junk),
        LIMIT,
    );
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("junk.ckpt") && err.contains("not an ata checkpoint"),
        "{err}"
    );

    let z = dir.path().join("z.ckpt");
    let z = z.to_str().unwrap();
    for (args, expected) in [
        (
            &[
                "train", "--size", "huge", "--demos", "x.mcap", "--out", "y.ckpt",
            ][..],
            "known sizes: small, paper",
        ),
        (
            &[
                "train", "--window", "0", "--demos", "x.mcap", "--out", "y.ckpt",
            ],
            "--window must be at least 1",
        ),
        (
            &[
                "train",
                "--min-std",
                "0",
                "--demos",
                "x.mcap",
                "--out",
                "y.ckpt",
            ],
            "--min-std must be above 0 and below 1",
        ),
        (
            &["demos", "--task", "milk", "--perturb", "1.5", "--out", z],
            "--perturb must be between 0 and 1",
        ),
        (
            &["train", "--demos", "missing.mcap", "--out", z],
            "missing.mcap",
        ),
    ] {
        let out = run(worker().args(args), LIMIT);
        assert!(!out.status.success(), "{args:?}");
        let err = text(&out.stderr);
        assert!(err.contains(expected), "{args:?}: {err}");
    }
}

#[test]
#[cfg(feature = "wgpu")]
fn a_gpu_that_is_not_there_is_refused_naming_the_ones_that_are() {
    let dir = tempfile::tempdir().unwrap();
    let out = run(
        worker()
            .args([
                "--device",
                "no-such-adapter",
                "eval",
                "--task",
                "milk",
                "--backend",
                "wgpu",
            ])
            .arg("--checkpoint")
            .arg(dir.path().join("none.ckpt")),
        LIMIT,
    );
    assert!(!out.status.success());
    // The device is opened before anything is read.
    let err = text(&out.stderr);
    assert!(
        err.contains("no-such-adapter") && err.contains("this machine has"),
        "{err}"
    );
}

/// A worker built without the wgpu feature (scripts/test.sh builds it
/// with, so this runs in a plain `cargo test`).
#[test]
#[cfg(not(feature = "wgpu"))]
fn wgpu_without_the_feature_says_how_to_get_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = run(
        worker()
            .args([
                "eval",
                "--task",
                "milk",
                "--backend",
                "wgpu",
                "--checkpoint",
            ])
            .arg(dir.path().join("none.ckpt")),
        LIMIT,
    );
    assert!(!out.status.success());
    // The backend is checked before anything is read.
    let err = text(&out.stderr);
    assert!(err.contains("--features wgpu"), "{err}");
}

#[test]
fn an_image_model_trains_on_image_datasets_and_refuses_others() {
    let dir = tempfile::tempdir().unwrap();
    let (with, without) = (
        dir.path().join("with.mcap"),
        dir.path().join("without.mcap"),
    );
    for (path, images) in [(&with, "rgb"), (&without, "off")] {
        let out = run(
            worker()
                .args([
                    "demos", "--task", "butter", "--count", "1", "--images", images, "--out",
                ])
                .arg(path),
            LIMIT,
        );
        assert!(out.status.success(), "{}", text(&out.stderr));
    }
    // One epoch of an image model on `demos`, into `out`.
    let train_images = |demos: &std::path::Path, out: &std::path::Path| {
        let mut c = worker();
        c.arg("train")
            .arg("--demos")
            .arg(demos)
            .args(["--images", "rgb", "--epochs", "1", "--out"])
            .arg(out);
        run(&mut c, LIMIT)
    };
    let ckpt = dir.path().join("img.ckpt");
    let out = train_images(&with, &ckpt);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(ckpt.exists());
    let out = train_images(&without, &dir.path().join("no.ckpt"));
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("--images rgb"),
        "{}",
        text(&out.stderr)
    );
}
