//! The coordinator and its workers as real processes on loopback: a graph
//! completes, every result is logged exactly once, and faults do not lose
//! or duplicate anything.
//!
//! Past 500 lines on purpose: tests, each one scenario read top to bottom
//! beside the helpers they share.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use ata_common::protocol::PROTOCOL_VERSION;
use ata_common::runlog::{self, JobEvent, JobEventKind, WorkerEvent};

use crate::harness::{Proc, binary, run, text, wait_for_file, workspace_root};
use crate::runs::{
    LIMIT, ata, coordinator, exactly_once, make_secure_files, python_check, read_log, run_locally,
    worker, write_experiment,
};

#[test]
fn local_run_logs_every_result_exactly_once_with_retries_and_big_artifacts() {
    let dir = tempfile::tempdir().unwrap();
    // Artifacts of 5 MiB travel in two chunks each; every pre-training fails
    // on its first attempt and succeeds on its second.
    let exp = write_experiment(
        dir.path(),
        "name = \"graph\"\nseed = 3\n[synthetic]\nsources = 3\ntargets = 2\npretrain_ms = 100\nfinetune_ms = 50\nartifact_bytes = 5242880\nflaky_attempts = 1\n",
    );
    let out = run(
        ata()
            .arg("run")
            .arg(&exp)
            .args(["--local", "2", "--run-id", "r1", "--out"])
            .arg(dir.path().join("runs")),
        LIMIT,
    );
    assert!(
        out.status.success(),
        "{}\n{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    assert!(
        text(&out.stdout).contains("9/9 jobs done, 0 failed"),
        "{}",
        text(&out.stdout)
    );
    let run_dir = dir.path().join("runs/r1");
    let log = read_log(&run_dir.join("log-000.mcap"));
    let results = exactly_once(&log);
    for s in 0..3 {
        let job = format!("pretrain.s{s}");
        assert_eq!(
            results[&job].attempt.0, 2,
            "{job} succeeded on its second attempt"
        );
        let failed = log
            .events
            .iter()
            .any(|e| e.job.as_str() == job && e.event == JobEventKind::Failed && e.attempt.0 == 1);
        assert!(failed, "{job}'s first attempt is logged as failed");
        for attempt in [1, 2] {
            let path = run_dir.join(format!("jobs/{job}.{attempt}.log"));
            assert!(path.exists(), "{} missing", path.display());
        }
    }
    // The store holds each pre-training's artifact, whole, under its hash.
    let mut stored = 0;
    for entry in std::fs::read_dir(run_dir.join("artifacts")).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), 5 * 1024 * 1024);
        assert_eq!(
            ata_common::ids::ArtifactHash::of(&bytes).as_str(),
            path.file_name().unwrap().to_str().unwrap()
        );
        stored += 1;
    }
    assert_eq!(stored, 3);
    python_check(&run_dir.join("log-000.mcap"), &[]);
}

#[test]
fn one_worker_finishes_each_chain_before_it_starts_the_next() {
    // The worker frees its slot before it uploads a pre-training's 5 MiB
    // and reports, so its next hello comes before the report: the
    // coordinator waits for that report, which readies the fine-tune that
    // goes before the next pre-training.
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"chains\"\nseed = 3\n[synthetic]\nsources = 3\ntargets = 1\npretrain_ms = 50\nfinetune_ms = 20\nartifact_bytes = 5242880\n",
    );
    let out = run(
        ata()
            .arg("run")
            .arg(&exp)
            .args(["--local", "1", "--run-id", "r1", "--out"])
            .arg(dir.path().join("runs")),
        LIMIT,
    );
    assert!(
        out.status.success(),
        "{}\n{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    let log = read_log(&dir.path().join("runs/r1/log-000.mcap"));
    let leased: Vec<&str> = log
        .events
        .iter()
        .filter(|e| e.event == JobEventKind::Leased)
        .map(|e| e.job.as_str())
        .collect();
    assert_eq!(
        leased,
        [
            "pretrain.s0",
            "finetune.s0.t0",
            "pretrain.s1",
            "finetune.s1.t0",
            "pretrain.s2",
            "finetune.s2.t0"
        ]
    );
}

#[test]
fn a_hand_started_worker_finds_the_run_status_answers_and_sigterm_drains() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"drain\"\nseed = 0\n[synthetic]\nsources = 3\ntargets = 0\npretrain_ms = 1500\nfinetune_ms = 0\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "r2");
    let run_dir = dir.path().join("runs/r2");
    let out = run(ata().arg("status").arg(&run_dir), LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stdout).contains("run r2 (drain): 3 jobs: 3 ready"),
        "{}",
        text(&out.stdout)
    );

    // No --run: the worker finds the only run on the bus.
    let mut first = worker(dir.path(), &endpoint, "first", &[]);
    first.wait_for_output("leased", LIMIT);
    first.signal("TERM");
    let status = first.wait(LIMIT);
    assert!(status.success(), "{}", first.output());
    assert!(
        first.output().contains("all jobs delivered"),
        "{}",
        first.output()
    );

    let mut second = worker(dir.path(), &endpoint, "second", &[]);
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    assert!(second.wait(LIMIT).success(), "{}", second.output());
    let log = read_log(&run_dir.join("log-000.mcap"));
    let results = exactly_once(&log);
    // The drained worker's job counted: it was finished, not run again.
    assert_eq!(
        results
            .values()
            .filter(|r| r.worker.as_str() == "first")
            .count(),
        1
    );
    assert!(results.values().all(|r| r.attempt.0 == 1));
}

#[test]
fn kill_9_of_a_worker_mid_job_re_leases_the_job_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"kill\"\nseed = 0\n[scheduler]\ngrace_ms = 300\n[synthetic]\nsources = 4\ntargets = 0\npretrain_ms = 1000\nfinetune_ms = 0\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "r3");
    let mut victim = worker(dir.path(), &endpoint, "victim", &[]);
    victim.wait_for_output("leased", LIMIT);
    let mut survivor = worker(dir.path(), &endpoint, "survivor", &[]);
    survivor.wait_for_output("joined", LIMIT);
    victim.signal("KILL");
    victim.wait(LIMIT);
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());

    let log = read_log(&dir.path().join("runs/r3/log-000.mcap"));
    let results = exactly_once(&log);
    // The victim's job went back to the queue and was finished elsewhere.
    let requeued: Vec<&JobEvent> = log
        .events
        .iter()
        .filter(|e| e.event == JobEventKind::Requeued)
        .collect();
    assert_eq!(requeued.len(), 1, "{requeued:?}");
    assert!(
        requeued[0]
            .reason
            .as_deref()
            .unwrap_or("")
            .contains("victim"),
        "{requeued:?}"
    );
    let job = requeued[0].job.to_string();
    assert_eq!(results[&job].worker.as_str(), "survivor");
    assert_eq!(results[&job].attempt.0, 2);
}

#[test]
fn a_worker_of_another_protocol_version_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"version\"\nseed = 0\n[synthetic]\nsources = 1\ntargets = 0\npretrain_ms = 0\nfinetune_ms = 0\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "r4");
    let mut old = worker(dir.path(), &endpoint, "old", &["--protocol-version", "99"]);
    let status = old.wait(LIMIT);
    assert!(!status.success());
    let said = old.output();
    assert!(
        said.contains(&format!(
            "protocol version {PROTOCOL_VERSION}, this worker 99"
        )),
        "the worker names both versions:\n{said}"
    );
    coord.wait_for_output("refused a worker", LIMIT);
    // The run goes on with a worker of the right version.
    let _good = worker(dir.path(), &endpoint, "good", &[]);
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    let log = read_log(&dir.path().join("runs/r4/log-000.mcap"));
    exactly_once(&log);
    let refused: Vec<&WorkerEvent> = log
        .workers
        .iter()
        .filter(|w| w.event == runlog::WorkerEventKind::Refused)
        .collect();
    assert_eq!(refused.len(), 1);
    assert_eq!(refused[0].worker.as_str(), "old");
    assert!(refused[0].reason.as_deref().unwrap_or("").contains("99"));
}

#[test]
fn a_bad_experiment_is_refused_naming_the_field_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"bad\"\nseed = 0\n[scale]\ntasks = [\"milk\", \"buter\"]\nsource_demos = 5\ntarget_demos = 2\npretrain_epochs = 1\nfinetune_epochs = 1\nepoch_eval_trials = 0\neval_trials = 2\n[transfer_matrix]\n",
    );
    let out = run(
        ata()
            .arg("run")
            .arg(&exp)
            .args(["--local", "1", "--out"])
            .arg(dir.path().join("runs")),
        LIMIT,
    );
    assert!(!out.status.success());
    let err = text(&out.stderr);
    // An unknown task is refused as it is read: the file, its line, and
    // the suite's names.
    assert!(
        err.contains("line 4")
            && err.contains("tasks = [\"milk\", \"buter\"]")
            && err.contains("unknown task `buter`")
            && err.contains("ketchup"),
        "{err}"
    );
    assert!(
        !dir.path().join("runs").exists(),
        "no run directory for a refused file"
    );
}

/// Listening on every interface without TLS and a login is refused (no
/// run directory left behind) unless `--insecure` says so; then the run
/// goes ahead, warns, and its manifest names the open endpoint.
#[test]
fn listening_openly_needs_insecure_and_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"open\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 0\npretrain_ms = 10\nfinetune_ms = 0\n",
    );
    let open = |extra: &[&str]| {
        run(
            ata()
                .arg("run")
                .arg(&exp)
                .args(["--local", "1", "--listen", "tcp/0.0.0.0:0", "--run-id"])
                .args(extra)
                .arg("--out")
                .arg(dir.path().join("runs")),
            LIMIT,
        )
    };
    let out = open(&["refused"]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("refusing to listen on tcp/0.0.0.0:0 without TLS and a login")
            && err.contains("--insecure"),
        "{err}"
    );
    assert!(
        !dir.path().join("runs/refused").exists(),
        "nothing left behind"
    );
    let out = open(&["allowed", "--insecure"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("--insecure: listening beyond this machine"));
    let manifest: ata_common::runlog::RunManifest =
        ata_common::mcap_io::read_all(&dir.path().join("runs/allowed/log-000.mcap"))
            .unwrap()
            .into_iter()
            .find(|m| m.topic == ata_common::runlog::MANIFEST.name)
            .unwrap()
            .decode(&ata_common::runlog::MANIFEST)
            .unwrap();
    assert_eq!(manifest.insecure_listen, ["tcp/0.0.0.0:0"]);
}

#[test]
fn a_worker_reconnects_after_the_coordinator_restarts() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"restart\"\nseed = 0\n[synthetic]\nsources = 3\ntargets = 0\npretrain_ms = 500\nfinetune_ms = 0\n",
    );
    let first_dir = dir.path().join("first");
    std::fs::create_dir_all(&first_dir).unwrap();
    let (mut first, endpoint) = coordinator(&first_dir, &exp, "r6");
    let mut w = worker(dir.path(), &endpoint, "steady", &["--run", "r6"]);
    w.wait_for_output("leased", LIMIT);
    first.signal("KILL");
    first.wait(LIMIT);
    // A new coordinator of the same run on the same endpoint: the worker's
    // session reconnects by itself and it goes on working.
    let second_dir = dir.path().join("second");
    let mut second = Proc::spawn(
        ata()
            .arg("run")
            .arg(&exp)
            .args(["--listen", &endpoint, "--run-id", "r6", "--out"])
            .arg(second_dir.join("runs")),
        dir.path().join("second.log"),
    );
    assert!(
        second.wait(LIMIT).success(),
        "{}\n{}",
        second.output(),
        w.output()
    );
    assert!(w.wait(LIMIT).success(), "{}", w.output());
    let log = read_log(&second_dir.join("runs/r6/log-000.mcap"));
    let results = exactly_once(&log);
    assert!(results.values().all(|r| r.worker.as_str() == "steady"));
}

#[test]
fn an_affinity_experiment_gives_a_row_per_source_and_the_same_rows_twice() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        r#"
name = "aff"
seed = 2
[scale]
tasks = ["milk", "butter"]
source_demos = 3
target_demos = 2
pretrain_epochs = 2
finetune_epochs = 1
epoch_eval_trials = 0
eval_trials = 1
record_rollouts = 0
[affinity_matrix]
few_shot_target = false
# theta's snapshot half-way and theta itself: every score a mean of two.
checkpoints = [0.5, 1.0]
[[affinity_matrix.methods]]
name = "lookahead"
kind = "lookahead"
trajectories = 2
steps = 2
step_size = 0.001
[[affinity_matrix.methods]]
name = "tag"
kind = "tag"
trajectories = 0
step_size = 0.0001
params = "trunk_weights"
[[affinity_matrix.methods]]
name = "cosine"
kind = "cosine"
trajectories = 0
params = "trunk_weights"
loss = "floored_nll"
min_std = 0.05
"#,
    );
    let mut rows = Vec::new();
    for run_id in ["a", "b"] {
        let results = run_locally(dir.path(), &exp, run_id, &["5/5 jobs done", "report: "]);
        let mut by_source = BTreeMap::new();
        for source in ["milk", "butter"] {
            let output = &results[&format!("affinity.{source}")].output;
            let ata_common::protocol::JobOutput::Affinity { source: s, row } = output else {
                panic!("{output:?}")
            };
            assert_eq!(s.as_str(), source);
            let cells: Vec<(&str, &str)> = row
                .iter()
                .map(|e| (e.method.as_str(), e.target.as_str()))
                .collect();
            assert_eq!(
                cells,
                [
                    ("lookahead", "milk"),
                    ("lookahead", "butter"),
                    ("tag", "milk"),
                    ("tag", "butter"),
                    ("cosine", "milk"),
                    ("cosine", "butter")
                ]
            );
            for e in row {
                assert!(e.loss_before.is_finite(), "{e:?}");
                match e.method.as_str() {
                    "cosine" => {
                        assert_eq!(e.loss_after, None);
                        assert!((-1.0..=1.0).contains(&e.sign_safe), "{e:?}");
                    }
                    method => {
                        let after = e.loss_after.unwrap();
                        assert!(after.is_finite(), "{e:?}");
                        // Both checkpoints' scores are averaged, so the
                        // mean losses do not give the score exactly.
                        assert!(e.sign_safe.is_finite() && e.paper.is_finite(), "{e:?}");
                        assert_eq!(e.linearity.is_some(), method == "tag", "{e:?}");
                    }
                }
            }
            by_source.insert(source, serde_json::to_string(row).unwrap());
        }
        rows.push(by_source);
    }
    assert_eq!(rows[0], rows[1]);
}

#[test]
fn the_secure_config_lets_certified_allowed_workers_in_and_keeps_others_out() {
    let dir = tempfile::tempdir().unwrap();
    let root = workspace_root();
    // The shipped configs name their files under deploy/certs, relative to
    // where the processes start: make them there with the shipped scripts.
    let certs = make_secure_files(dir.path(), &[], &["worker", "guest"]);
    let exp = write_experiment(
        dir.path(),
        "name = \"tls\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 2\npretrain_ms = 50\nfinetune_ms = 20\nartifact_bytes = 100000\n",
    );
    let mut coord = Proc::spawn(
        ata()
            .current_dir(dir.path())
            .arg("run")
            .arg(&exp)
            .arg("--zenoh-config")
            .arg(root.join("deploy/secure/coordinator.json5"))
            .args([
                "--listen",
                "tls/127.0.0.1:0",
                "--run-id",
                "tls",
                "--out",
                "runs",
            ]),
        dir.path().join("coordinator.log"),
    );
    let bus = dir.path().join("runs/tls/bus.json");
    wait_for_file(&bus, LIMIT);
    coord.wait_for_output("coordinator listening", LIMIT);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&bus).unwrap()).unwrap();
    let endpoint = v["endpoints"][0].as_str().unwrap().to_owned();
    assert!(endpoint.starts_with("tls/"), "{endpoint}");

    let shipped = root.join("deploy/secure/worker.json5");
    let secure_worker = |id: &str, config: &Path, credentials: Option<&str>| {
        let mut cmd = Command::new(binary("ata-worker"));
        cmd.current_dir(dir.path())
            .args([
                "--threads",
                "1",
                "--run",
                "tls",
                "--id",
                id,
                "--connect",
                &endpoint,
            ])
            .arg("--zenoh-config")
            .arg(config)
            .arg("--cache")
            .arg(dir.path().join(format!("cache-{id}")));
        if let Some(user) = credentials {
            cmd.arg("--credentials")
                .arg(certs.join(format!("{user}.credentials")));
        }
        Proc::spawn(&mut cmd, dir.path().join(format!("{id}.log")))
    };
    // Without a client certificate the TLS handshake is refused.
    let no_cert = dir.path().join("no-cert.json5");
    std::fs::write(
        &no_cert,
        std::fs::read_to_string(&shipped)
            .unwrap()
            .lines()
            .filter(|l| !l.contains("connect_private_key") && !l.contains("connect_certificate"))
            .collect::<Vec<_>>()
            .join("\n"),
    )
    .unwrap();
    let mut strangers = vec![
        secure_worker("no-cert", &no_cert, Some("worker")),
        // A certificate but no password: refused during the handshake.
        secure_worker("no-password", &shipped, None),
        // Logged in, but the access-control list allows `guest` nothing.
        secure_worker("guest", &shipped, Some("guest")),
    ];
    // Each refusal is logged in zenoh's words as it happens: the ACL's on
    // the coordinator, the refused login on the client that tried it.
    coord.wait_for_output("did not match any configured ACL subject", LIMIT);
    strangers[1].wait_for_output(
        "Received a close message (reason 0) in response to an InitSyn",
        LIMIT,
    );
    // The member does the whole run while the strangers go on trying: none
    // of them joins at any point of it.
    let member = secure_worker("member", &shipped, Some("worker"));
    assert!(
        coord.wait(LIMIT).success(),
        "{}\n{}",
        coord.output(),
        member.output()
    );
    for name in ["no-cert", "no-password", "guest"] {
        assert!(
            !coord.output().contains(&format!("worker={name}")),
            "{name} got in:\n{}",
            coord.output()
        );
    }
    for s in &mut strangers {
        s.signal("KILL");
        s.wait(LIMIT);
    }
    let log = read_log(&dir.path().join("runs/tls/log-000.mcap"));
    let results = exactly_once(&log);
    assert!(results.values().all(|r| r.worker.as_str() == "member"));
}

#[test]
fn a_bare_worker_says_where_it_connects_and_how_to_get_help() {
    // Where nothing runs, a bare `ata-worker` waits for a router: it must
    // say so at once rather than look hung.
    let dir = tempfile::tempdir().unwrap();
    let mut bare = Proc::spawn(
        Command::new(binary("ata-worker"))
            .args(["--threads", "1", "--cache"])
            .arg(dir.path().join("cache")),
        dir.path().join("bare.log"),
    );
    bare.wait_for_output(
        "connecting to tcp/127.0.0.1:7447, to join the run of the first coordinator there",
        LIMIT,
    );
    assert!(
        bare.output().contains("`ata-worker --help`"),
        "{}",
        bare.output()
    );
    assert!(
        bare.output().contains("device=cpu (burn flex; SIMD "),
        "{}",
        bare.output()
    );
    bare.signal("KILL");
    bare.wait(LIMIT);
}
