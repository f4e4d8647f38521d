//! `ata-worker` on the command line: listing, datasets, bad input.

use std::process::Command;
use std::time::Duration;

use crate::harness::{binary, run, test_tool, text, workspace_root};

const LIMIT: Duration = Duration::from_secs(120);

fn worker() -> Command {
    Command::new(binary("ata-worker"))
}

fn demos(task: &str, count: u32, seed: u64, out: &std::path::Path) -> std::process::Output {
    run(
        worker()
            .args([
                "demos",
                "--task",
                task,
                "--count",
                &count.to_string(),
                "--seed",
                &seed.to_string(),
                "--scene",
                "1",
                "--out",
            ])
            .arg(out),
        LIMIT,
    )
}

/// `tests/python/check_mcap.py` on `path`, with Foxglove's official schemas.
fn python_check(path: &std::path::Path, extra: &[&str]) -> std::process::Output {
    run(
        Command::new(test_tool("venv/bin/python"))
            .arg(workspace_root().join("tests/python/check_mcap.py"))
            .arg(path)
            .arg("--foxglove-schemas")
            .arg(test_tool("foxglove-schemas"))
            .args(extra),
        LIMIT,
    )
}

#[test]
fn suite_list_prints_ten_instructions() {
    let out = run(worker().args(["suite", "list"]), LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 10, "{stdout}");
    assert!(stdout.contains("pick up the alphabet soup and place it in the basket"));
    assert!(stdout.contains("pick up the salad dressing and place it in the basket"));
}

#[test]
fn same_task_and_seed_give_the_same_bytes_in_two_processes() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a.mcap"),
        dir.path().join("b.mcap"),
        dir.path().join("c.mcap"),
    );
    for (path, seed) in [(&a, 4), (&b, 4), (&c, 5)] {
        let out = demos("cream_cheese", 3, seed, path);
        assert!(out.status.success(), "{}", text(&out.stderr));
    }
    let (a, b, c) = (
        std::fs::read(a).unwrap(),
        std::fs::read(b).unwrap(),
        std::fs::read(c).unwrap(),
    );
    assert!(
        a == b,
        "two processes wrote different datasets for the same (task, count, seed)"
    );
    assert!(a != c, "a different seed wrote the same dataset");
}

#[test]
fn datasets_read_back_with_the_mcap_python_package_and_foxglove_schema() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bbq.mcap");
    let out = demos("bbq_sauce", 2, 0, &path);
    assert!(out.status.success(), "{}", text(&out.stderr));

    let inspect = run(worker().arg("inspect").arg(&path), LIMIT);
    assert!(inspect.status.success(), "{}", text(&inspect.stderr));
    assert!(
        text(&inspect.stdout).contains("demos        2 (2 successful)"),
        "{}",
        text(&inspect.stdout)
    );

    let check = python_check(&path, &["--expect-demos", "2"]);
    assert!(
        check.status.success(),
        "python check failed:\n{}{}",
        text(&check.stdout),
        text(&check.stderr)
    );
    let stdout = text(&check.stdout);
    assert!(
        stdout.starts_with("ok") && stdout.contains("\"/scene\""),
        "{stdout}"
    );
}

#[test]
fn image_datasets_carry_png_frames_foxglove_accepts() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ketchup.mcap");
    let out = run(
        worker()
            .args([
                "demos", "--task", "ketchup", "--count", "1", "--images", "rgb", "--out",
            ])
            .arg(&path),
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let check = python_check(&path, &["--expect-demos", "1", "--expect-images"]);
    assert!(
        check.status.success(),
        "python check failed:\n{}{}",
        text(&check.stdout),
        text(&check.stderr)
    );
    assert!(text(&check.stdout).contains("\"/camera/eye_in_hand\""));
}

/// LIBERO's two cameras, from its scene's meshes and textures, through the
/// pipeline: a dataset with their frames (checked by Python as Foxglove
/// images), a policy trained on them, and that policy evaluated from
/// LIBERO's initial state 0, its observations rendered as it acts.
#[test]
fn libero_camera_images_go_from_demos_through_training_to_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("milk.mcap");
    let slow = Duration::from_secs(600);
    let out = run(
        worker()
            .args([
                "demos",
                "--suite",
                "libero-object",
                "--task",
                "milk",
                "--count",
                "1",
                "--images",
                "rgb",
                "--out",
            ])
            .arg(&demos),
        slow,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let check = python_check(&demos, &["--expect-demos", "1", "--expect-images"]);
    assert!(
        check.status.success(),
        "python check failed:\n{}{}",
        text(&check.stdout),
        text(&check.stderr)
    );
    let ckpt = dir.path().join("milk.ckpt");
    let out = run(
        worker()
            .arg("train")
            .arg("--demos")
            .arg(format!("{}:1", demos.display()))
            .args(["--epochs", "1", "--images", "rgb", "--out"])
            .arg(&ckpt),
        slow,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let report = dir.path().join("eval.json");
    let out = run(
        worker()
            .args([
                "eval",
                "--suite",
                "libero-object",
                "--task",
                "milk",
                "--trials",
                "1",
                "--checkpoint",
            ])
            .arg(&ckpt)
            .arg("--json")
            .arg(&report),
        slow,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(report["trials"], 1);
    assert!(report["lengths"][0].as_u64().unwrap() > 0);
    // A LIBERO evaluation has 50 initial states to start from, no more.
    let out = run(
        worker()
            .args([
                "eval",
                "--suite",
                "libero-object",
                "--task",
                "milk",
                "--trials",
                "51",
                "--checkpoint",
            ])
            .arg(&ckpt),
        slow,
    );
    assert!(
        !out.status.success() && text(&out.stderr).contains("50"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn unknown_task_names_the_known_ones() {
    let dir = tempfile::tempdir().unwrap();
    let out = demos("banana", 1, 0, &dir.path().join("x.mcap"));
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("unknown task \"banana\"")
            && err.contains("alphabet_soup")
            && err.contains("salad_dressing"),
        "{err}"
    );
    assert!(!dir.path().join("x.mcap").exists());
}

#[test]
fn unwritable_output_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("no/such/dir/x.mcap");
    let out = demos("milk", 1, 0, &bad);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains(&bad.display().to_string()), "{err}");
}

#[test]
fn inspect_refuses_a_file_that_is_not_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let out = run(worker().arg("inspect").arg(&junk), LIMIT);
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("junk.mcap"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn suite_check_fails_below_the_success_floor() {
    // --min-success above 1 cannot be met: the exit code must say so.
    let out = run(
        worker().args([
            "suite",
            "check",
            "--episodes",
            "1",
            "--task",
            "milk",
            "--min-success",
            "1.01",
        ]),
        LIMIT,
    );
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("below --min-success"),
        "{}",
        text(&out.stderr)
    );
    let ok = run(
        worker().args([
            "suite",
            "check",
            "--episodes",
            "2",
            "--task",
            "milk",
            "--min-success",
            "1.0",
        ]),
        LIMIT,
    );
    assert!(ok.status.success(), "{}", text(&ok.stderr));
    assert!(text(&ok.stdout).contains("milk"), "{}", text(&ok.stdout));
}

#[test]
fn libero_demonstrations_are_the_same_bytes_in_two_processes_and_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, seed: &str| {
        let path = dir.path().join(name);
        let out = run(
            worker()
                .args([
                    "demos",
                    "--suite",
                    "libero-object",
                    "--task",
                    "milk",
                    "--count",
                    "2",
                    "--seed",
                    seed,
                    "--out",
                ])
                .arg(&path),
            LIMIT,
        );
        assert!(out.status.success(), "{}", text(&out.stderr));
        path
    };
    let (a, b, c) = (
        write("a.mcap", "1"),
        write("b.mcap", "1"),
        write("c.mcap", "2"),
    );
    let (a_bytes, b_bytes) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(
        a_bytes == b_bytes,
        "two processes wrote different LIBERO datasets"
    );
    assert!(
        a_bytes != std::fs::read(&c).unwrap(),
        "another seed drew the same placements"
    );
    let inspect = run(worker().arg("inspect").arg(&a), LIMIT);
    assert!(inspect.status.success(), "{}", text(&inspect.stderr));
    let said = text(&inspect.stdout);
    assert!(
        said.contains("demos        2 (2 successful)") && said.contains("libero_object"),
        "{said}"
    );
    let check = python_check(&a, &["--expect-demos", "2"]);
    assert!(
        check.status.success(),
        "{}{}",
        text(&check.stdout),
        text(&check.stderr)
    );
    // The look-alike's expert options are refused, not ignored.
    let out = run(
        worker()
            .args([
                "demos",
                "--suite",
                "libero-object",
                "--task",
                "milk",
                "--perturb",
                "0.2",
                "--out",
            ])
            .arg(dir.path().join("x.mcap")),
        LIMIT,
    );
    assert!(
        !out.status.success() && text(&out.stderr).contains("look-alike's"),
        "{}",
        text(&out.stderr)
    );
}
