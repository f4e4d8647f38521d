//! Running `ata` and its workers from tests, and reading what they logged.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use ata_common::mcap_io::read_all;
use ata_common::runlog::{self, JobEvent, JobPlanned, JobResult, WorkerEvent};

use crate::harness::{
    Proc, binary, eventually, run, test_tool, text, wait_for_file, workspace_root,
};

pub const LIMIT: Duration = Duration::from_secs(120);

pub fn write_experiment(dir: &Path, body: &str) -> PathBuf {
    let path = dir.join("experiment.toml");
    std::fs::write(&path, body).unwrap();
    path
}

pub fn ata() -> Command {
    Command::new(binary("ata"))
}

/// A coordinator that waits for workers, listening on an OS-chosen port.
pub fn coordinator(dir: &Path, experiment: &Path, run_id: &str) -> (Proc, String) {
    let mut proc = Proc::spawn(
        ata()
            .arg("run")
            .arg(experiment)
            .args(["--listen", "tcp/127.0.0.1:0", "--run-id", run_id, "--out"])
            .arg(dir.join("runs")),
        dir.join(format!("{run_id}.coordinator.log")),
    );
    let bus = dir.join("runs").join(run_id).join("bus.json");
    wait_for_file(&bus, LIMIT);
    // The file is written whole in one call; read until it parses.
    let endpoint = eventually(
        LIMIT,
        || format!("{} to parse", bus.display()),
        || {
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&bus).unwrap_or_default()).ok()?;
            Some(v["endpoints"][0].as_str().unwrap().to_owned())
        },
    );
    proc.wait_for_output("coordinator listening", LIMIT);
    (proc, endpoint)
}

pub fn worker(dir: &Path, endpoint: &str, id: &str, extra: &[&str]) -> Proc {
    Proc::spawn(
        Command::new(binary("ata-worker"))
            .args([
                "--threads",
                "1",
                "--connect",
                endpoint,
                "--id",
                id,
                "--cache",
            ])
            .arg(dir.join(format!("cache-{id}")))
            .args(extra),
        dir.join(format!("{id}.log")),
    )
}

/// Resident memory of process `pid` in kB (0 once it is gone).
pub fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// What a run log holds, decoded.
pub struct Log {
    pub planned: Vec<JobPlanned>,
    pub results: Vec<JobResult>,
    pub events: Vec<JobEvent>,
    pub workers: Vec<WorkerEvent>,
    pub usage: Vec<ata_common::usage::CoreUsage>,
}

pub fn read_log(path: &Path) -> Log {
    let mut log = Log {
        planned: Vec::new(),
        results: Vec::new(),
        events: Vec::new(),
        workers: Vec::new(),
        usage: Vec::new(),
    };
    for m in read_all(path).unwrap() {
        match m.topic.as_str() {
            t if t == runlog::PLAN.name => log.planned.push(m.decode(&runlog::PLAN).unwrap()),
            t if t == runlog::JOB_RESULT.name => {
                log.results.push(m.decode(&runlog::JOB_RESULT).unwrap())
            }
            t if t == runlog::JOB_EVENT.name => {
                log.events.push(m.decode(&runlog::JOB_EVENT).unwrap())
            }
            t if t == runlog::WORKER_EVENT.name => {
                log.workers.push(m.decode(&runlog::WORKER_EVENT).unwrap())
            }
            t if t == runlog::CORE_USAGE.name => {
                log.usage.push(m.decode(&runlog::CORE_USAGE).unwrap())
            }
            _ => {}
        }
    }
    log
}

/// Every planned job has exactly one result; returns them by job.
pub fn exactly_once(log: &Log) -> BTreeMap<String, JobResult> {
    let mut by_job = BTreeMap::new();
    for r in &log.results {
        assert!(
            by_job.insert(r.job.to_string(), r.clone()).is_none(),
            "two results for {}",
            r.job
        );
    }
    let planned: Vec<String> = log.planned.iter().map(|p| p.job.to_string()).collect();
    let got: Vec<String> = by_job.keys().cloned().collect();
    let mut planned_sorted = planned.clone();
    planned_sorted.sort();
    assert_eq!(got, planned_sorted, "results for exactly the planned jobs");
    by_job
}

/// Runs `experiment` with two local workers as run `run_id`, checks that
/// stdout says each of `expect`, and returns its log's results by job.
pub fn run_locally(
    dir: &Path,
    experiment: &Path,
    run_id: &str,
    expect: &[&str],
) -> BTreeMap<String, JobResult> {
    run_locally_with(dir, experiment, run_id, &[], expect)
}

/// `ata run EXPERIMENT --local 2 --worker-threads 1 --run-id RUN_ID --out
/// DIR/runs`, to be run or spawned.
pub fn local_run(dir: &Path, experiment: &Path, run_id: &str) -> Command {
    let mut command = ata();
    command
        .arg("run")
        .arg(experiment)
        .args([
            "--local",
            "2",
            "--worker-threads",
            "1",
            "--run-id",
            run_id,
            "--out",
        ])
        .arg(dir.join("runs"));
    command
}

/// [`run_locally`] with more arguments to `ata run`.
pub fn run_locally_with(
    dir: &Path,
    experiment: &Path,
    run_id: &str,
    extra: &[&std::ffi::OsStr],
    expect: &[&str],
) -> BTreeMap<String, JobResult> {
    let out = run(local_run(dir, experiment, run_id).args(extra), LIMIT * 3);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    for e in expect {
        assert!(stdout.contains(e), "{e:?} not in:\n{stdout}");
    }
    let log = read_log(&dir.join(format!("runs/{run_id}/log-000.mcap")));
    // The segment's core utilisation: said and logged, once, of this
    // machine's cores, and what the workers' CPU time makes of them.
    assert!(stdout.contains("core utilisation"), "{stdout}");
    let [usage] = log.usage.as_slice() else {
        panic!("{} usage records", log.usage.len());
    };
    let cores = std::thread::available_parallelism().unwrap().get() as u32;
    assert_eq!(usage.cores, cores);
    assert!((0.0..=1.2).contains(&usage.utilisation), "{usage:?}");
    // CPU time counts in 10 ms ticks: a run of a fraction of a second may
    // show none; one of seconds of training must.
    if usage.makespan_s > 2.0 {
        assert!(usage.busy_core_s > 0.0, "{usage:?}");
    }
    let ratio = usage.busy_core_s / (f64::from(usage.cores) * usage.makespan_s);
    assert!((ratio - usage.utilisation).abs() < 1e-9);
    exactly_once(&log)
}

/// `tests/python/check_mcap.py PATH ARGS...` must pass.
pub fn python_check(path: &Path, args: &[&std::ffi::OsStr]) {
    python(|cmd| {
        cmd.arg(workspace_root().join("tests/python/check_mcap.py"))
            .arg(path)
            .args(args);
    });
}

/// Runs the test venv's Python with the arguments `args` adds, and fails
/// the test with its output unless it succeeds.
pub fn python(args: impl FnOnce(&mut Command)) {
    let mut cmd = Command::new(test_tool("venv/bin/python"));
    args(&mut cmd);
    let out = run(&mut cmd, LIMIT);
    assert!(
        out.status.success(),
        "{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
}

/// The secure config's files under `dir/deploy/certs`, made by the shipped
/// scripts: certificates naming `hosts` too, and credentials for `users`.
pub fn make_secure_files(dir: &Path, hosts: &[&str], users: &[&str]) -> PathBuf {
    let certs = dir.join("deploy/certs");
    for (script, args) in [
        ("deploy/make-certs.sh", hosts),
        ("deploy/make-credentials.sh", users),
    ] {
        let out = run(
            Command::new("bash")
                .arg(workspace_root().join(script))
                .arg(&certs)
                .args(args),
            LIMIT,
        );
        assert!(out.status.success(), "{}", text(&out.stderr));
    }
    certs
}
