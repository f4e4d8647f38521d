//! The shipped deployment scripts, run for real against a local run: the
//! ssh launcher with `ssh`/`scp` stand-ins that run on this machine.
//!
//! Past 500 lines on purpose: tests, each one scenario read top to bottom
//! beside the helpers they share.

use std::os::unix::fs::PermissionsExt;
use std::process::Command;

use crate::harness::{binary, run, text, workspace_root};
use crate::runs::{
    LIMIT, coordinator, exactly_once, make_secure_files, read_log, write_experiment,
};

#[test]
fn the_ssh_launcher_starts_workers_per_host_and_collects_their_logs() {
    let dir = tempfile::tempdir().unwrap();
    // `ssh -n HOST CMD` runs CMD here; `scp -q HOST:PATTERN DIR` copies.
    let bin = dir.path().join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    for (name, body) in [
        (
            "ssh",
            "#!/usr/bin/env bash\n[ \"$1\" = -n ] && shift\nshift\nexec bash -c \"$*\"\n",
        ),
        (
            "scp",
            "#!/usr/bin/env bash\n[ \"$1\" = -q ] && shift\nsrc=\"${1#*:}\"\neval cp $src \"$2\"\n",
        ),
    ] {
        let p = bin.join(name);
        std::fs::write(&p, body).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    // The "remote" checkout: the worker binary where a release build puts it.
    let remote = dir.path().join("remote");
    std::fs::create_dir_all(remote.join("target/release")).unwrap();
    std::os::unix::fs::symlink(
        binary("ata-worker"),
        remote.join("target/release/ata-worker"),
    )
    .unwrap();
    let hosts = dir.path().join("hosts");
    std::fs::write(&hosts, "# two workers on one host\nnode-a 2\n").unwrap();

    let exp = write_experiment(
        dir.path(),
        "name = \"ssh\"\nseed = 0\n[synthetic]\nsources = 4\ntargets = 0\npretrain_ms = 300\nfinetune_ms = 0\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "s");
    let launcher = workspace_root().join("deploy/launch-ssh.sh");
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let launch = |args: &[&str]| {
        let out = run(
            Command::new("bash")
                .arg(&launcher)
                .arg(&hosts)
                .args(args)
                .env("PATH", &path)
                .env("ATA_REMOTE_DIR", &remote),
            LIMIT,
        );
        assert!(out.status.success(), "{}", text(&out.stderr));
        text(&out.stdout)
    };
    let said = launch(&[&endpoint, "--", "--threads", "1", "--run", "s"]);
    assert!(
        said.contains("node-a: started worker node-a-1") && said.contains("node-a-2"),
        "{said}"
    );
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    let results = exactly_once(&read_log(&dir.path().join("runs/s/log-000.mcap")));
    let workers: std::collections::BTreeSet<&str> =
        results.values().map(|r| r.worker.as_str()).collect();
    assert!(
        workers.iter().all(|w| w.starts_with("node-a-")),
        "{workers:?}"
    );
    // Workers exit when the run is done; their logs come back per host,
    // collected again until both say they exited.
    let collected = dir.path().join("collected");
    let start = std::time::Instant::now();
    loop {
        launch(&["--collect", collected.to_str().unwrap()]);
        let logs: Vec<String> = ["node-a-1", "node-a-2"]
            .iter()
            .map(|id| {
                std::fs::read_to_string(collected.join(format!("node-a/{id}.log")))
                    .unwrap_or_default()
            })
            .collect();
        if logs.iter().all(|l| l.contains("exiting")) {
            for log in &logs {
                assert!(log.contains("joined"), "{log}");
            }
            break;
        }
        assert!(start.elapsed() < LIMIT, "workers did not exit: {logs:?}");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

/// A command run inside network namespace `ns`, from `dir`.
fn in_namespace(dir: &std::path::Path, ns: &str) -> Command {
    let mut cmd = Command::new("ip");
    cmd.current_dir(dir).args(["netns", "exec", ns]);
    cmd
}

/// Network namespaces joined by veth pairs, removed when dropped.
struct Hosts {
    names: Vec<String>,
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), text(&out.stderr)))
    }
}

/// A coordinator "host" and two worker "hosts", each its own network
/// namespace, worker i reaching the coordinator at 10.77.i.1.
fn make_hosts(tag: &str) -> Result<Hosts, String> {
    let c = format!("ata-{tag}-c");
    let mut hosts = Hosts {
        names: vec![c.clone()],
    };
    ip(&["netns", "add", &c])?;
    ip(&["-n", &c, "link", "set", "lo", "up"])?;
    for i in 1..=2 {
        let w = format!("ata-{tag}-w{i}");
        ip(&["netns", "add", &w])?;
        hosts.names.push(w.clone());
        let (a, b) = (format!("ata{tag}c{i}"), format!("ata{tag}w{i}"));
        ip(&[
            "link", "add", &a, "netns", &c, "type", "veth", "peer", "name", &b, "netns", &w,
        ])?;
        ip(&[
            "-n",
            &c,
            "addr",
            "add",
            &format!("10.77.{i}.1/24"),
            "dev",
            &a,
        ])?;
        ip(&[
            "-n",
            &w,
            "addr",
            "add",
            &format!("10.77.{i}.2/24"),
            "dev",
            &b,
        ])?;
        for (ns, dev) in [(&c, &a), (&w, &b)] {
            ip(&["-n", ns, "link", "set", dev, "up"])?;
        }
        ip(&["-n", &w, "link", "set", "lo", "up"])?;
    }
    Ok(hosts)
}

/// [`make_hosts`], or `None` after saying why the test is skipped.
fn hosts_or_skip(tag: &str) -> Option<Hosts> {
    match make_hosts(tag) {
        Ok(h) => Some(h),
        Err(why) => {
            eprintln!(
                "skipped: cannot make network namespaces here ({why}); needs root and iproute2"
            );
            None
        }
    }
}

#[test]
fn a_run_across_three_network_namespaces_over_the_secure_config() {
    use crate::harness::{Proc, wait_for_file};
    let tag = format!("{}", std::process::id() % 100_000);
    let Some(hosts) = hosts_or_skip(&tag) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let root = workspace_root();
    let certs = make_secure_files(dir.path(), &["10.77.1.1", "10.77.2.1"], &["worker"]);
    let exp = write_experiment(
        dir.path(),
        "name = \"hosts\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 3\npretrain_ms = 200\nfinetune_ms = 100\nartifact_bytes = 200000\n",
    );
    let in_ns = |ns: &str| in_namespace(dir.path(), ns);
    let mut coord = Proc::spawn(
        in_ns(&hosts.names[0])
            .arg(binary("ata"))
            .arg("run")
            .arg(&exp)
            .arg("--zenoh-config")
            .arg(root.join("deploy/secure/coordinator.json5"))
            .args([
                "--listen",
                "tls/0.0.0.0:7447",
                "--run-id",
                "hosts",
                "--out",
                "runs",
            ]),
        dir.path().join("coordinator.log"),
    );
    wait_for_file(&dir.path().join("runs/hosts/bus.json"), LIMIT);
    coord.wait_for_output("coordinator listening", LIMIT);
    let mut workers: Vec<Proc> = (1..=2)
        .map(|i| {
            Proc::spawn(
                in_ns(&hosts.names[i])
                    .arg(binary("ata-worker"))
                    .args(["--threads", "1", "--id", &format!("host{i}")])
                    .args(["--connect", &format!("tls/10.77.{i}.1:7447")])
                    .arg("--zenoh-config")
                    .arg(root.join("deploy/secure/worker.json5"))
                    .arg("--credentials")
                    .arg(certs.join("worker.credentials"))
                    .arg("--cache")
                    .arg(dir.path().join(format!("cache-{i}"))),
                dir.path().join(format!("host{i}.log")),
            )
        })
        .collect();
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    for w in &mut workers {
        assert!(w.wait(LIMIT).success(), "{}", w.output());
    }
    let results = exactly_once(&read_log(&dir.path().join("runs/hosts/log-000.mcap")));
    assert_eq!(results.len(), 8);
    let by: std::collections::BTreeSet<&str> =
        results.values().map(|r| r.worker.as_str()).collect();
    assert_eq!(by.len(), 2, "both hosts worked: {by:?}");
    drop(hosts);
}

#[test]
fn a_network_outage_shorter_than_the_grace_period_runs_nothing_twice() {
    use crate::harness::{Proc, wait_for_file};
    use ata_common::runlog::{JobEventKind, WorkerEventKind};
    let tag = format!("{}", (std::process::id() + 50_000) % 100_000);
    let Some(hosts) = hosts_or_skip(&tag) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // A 4 s outage: longer than the link lease (2.5 s), so the coordinator
    // sees the worker go, shorter than the 10 s grace period, so its job
    // is not re-queued and the worker, back, delivers it.
    let exp = write_experiment(
        dir.path(),
        "name = \"outage\"\nseed = 0\n[scheduler]\ngrace_ms = 10000\n[synthetic]\nsources = 2\ntargets = 0\npretrain_ms = 8000\nfinetune_ms = 0\n",
    );
    let in_ns = |ns: &str| in_namespace(dir.path(), ns);
    let mut coord = Proc::spawn(
        in_ns(&hosts.names[0])
            .arg(binary("ata"))
            .arg("run")
            .arg(&exp)
            .args([
                "--listen",
                "tcp/0.0.0.0:7447",
                // Plain TCP between the test's own namespaces.
                "--insecure",
                "--run-id",
                "o",
                "--out",
                "runs",
            ]),
        dir.path().join("coordinator.log"),
    );
    wait_for_file(&dir.path().join("runs/o/bus.json"), LIMIT);
    coord.wait_for_output("coordinator listening", LIMIT);
    let mut w = Proc::spawn(
        in_ns(&hosts.names[1])
            .arg(binary("ata-worker"))
            .args([
                "--threads",
                "1",
                "--id",
                "far",
                "--connect",
                "tcp/10.77.1.1:7447",
                "--cache",
            ])
            .arg(dir.path().join("cache")),
        dir.path().join("far.log"),
    );
    // Mid-job (the job lasts 8 s), the link goes down for 4 s: an outage
    // inside the 10 s grace period, not a synchronisation.
    w.wait_for_output("leased", LIMIT);
    let dev = format!("ata{tag}w1");
    ip(&["-n", &hosts.names[1], "link", "set", &dev, "down"]).unwrap();
    std::thread::sleep(std::time::Duration::from_secs(4));
    ip(&["-n", &hosts.names[1], "link", "set", &dev, "up"]).unwrap();
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    assert!(w.wait(LIMIT).success(), "{}", w.output());
    let log = read_log(&dir.path().join("runs/o/log-000.mcap"));
    exactly_once(&log);
    assert!(
        log.workers.iter().any(|e| e.event == WorkerEventKind::Lost),
        "the outage was noticed: {:?}",
        log.workers
    );
    let requeued: Vec<_> = log
        .events
        .iter()
        .filter(|e| e.event == JobEventKind::Requeued)
        .collect();
    assert!(requeued.is_empty(), "{requeued:?}");
    let leases = log
        .events
        .iter()
        .filter(|e| e.event == JobEventKind::Leased)
        .count();
    assert_eq!(leases, 2, "each job leased once");
    drop(hosts);
}

#[test]
fn the_systemd_units_pass_systemd_analyze_verify() {
    let Ok(probe) = Command::new("systemd-analyze").arg("--version").output() else {
        eprintln!("skipped: no systemd-analyze on this machine; the units are unchecked");
        return;
    };
    assert!(probe.status.success());
    // Each unit as shipped, with its ExecStart pointed at the built binary
    // (verify checks that the command exists and is executable), installed
    // under its template name and verified as an instance.
    for (file, binary_name, instance) in [
        ("ata-worker.service", "ata-worker", "ata-worker@1.service"),
        (
            "ata-coordinator.service",
            "ata",
            "ata-coordinator@main.service",
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let unit = std::fs::read_to_string(workspace_root().join("deploy").join(file)).unwrap();
        let shipped = format!("ExecStart=/opt/ata/bin/{binary_name} ");
        assert!(unit.contains(&shipped), "{file}");
        let unit = unit.replace(
            &format!("/opt/ata/bin/{binary_name} "),
            &format!("{} ", binary(binary_name).display()),
        );
        let path = dir.path().join(instance);
        std::fs::write(&path, unit).unwrap();
        let out = run(
            Command::new("systemd-analyze").arg("verify").arg(&path),
            LIMIT,
        );
        // Unknown keys and bad values are warnings with exit status 0: any
        // output at all fails the test.
        assert!(
            out.status.success() && out.stderr.is_empty() && out.stdout.is_empty(),
            "{file}: {}{}",
            text(&out.stdout),
            text(&out.stderr)
        );
    }
}

/// A single-node Slurm cluster of the test's own (scripts/slurm-cluster.sh),
/// stopped when dropped.
struct Slurm {
    dir: std::path::PathBuf,
    conf: std::path::PathBuf,
}

impl Slurm {
    fn up(dir: &std::path::Path) -> Result<Self, String> {
        let script = workspace_root().join("scripts/slurm-cluster.sh");
        let out = Command::new(&script)
            .arg("up")
            .arg(dir)
            .output()
            .map_err(|e| e.to_string())?;
        if !out.status.success() {
            return Err(text(&out.stderr).trim().to_owned());
        }
        Ok(Self {
            dir: dir.to_owned(),
            conf: dir.join("slurm.conf"),
        })
    }

    fn cmd(&self, program: &str) -> Command {
        let mut cmd = Command::new(program);
        cmd.env("SLURM_CONF", &self.conf);
        cmd
    }

    /// `sbatch deploy/slurm-workers.sbatch ENDPOINT --run RUN` from `cwd`,
    /// one CPU a worker; returns the Slurm job id.
    fn workers(
        &self,
        cwd: &std::path::Path,
        options: &[&str],
        endpoint: &str,
        run: &str,
    ) -> String {
        let out = run_cmd(
            self.cmd("sbatch")
                .current_dir(cwd)
                .env("ATA_WORKER", binary("ata-worker"))
                .args(["--parsable", "--cpus-per-task=1"])
                .args(options)
                .arg(workspace_root().join("deploy/slurm-workers.sbatch"))
                .args([endpoint, "--run", run]),
        );
        out.trim().split(';').next().unwrap_or("").to_owned()
    }

    /// Waits until Slurm job `job` has left the queue.
    fn wait_gone(&self, job: &str, limit: std::time::Duration) {
        let start = std::time::Instant::now();
        loop {
            let out = self
                .cmd("squeue")
                .args(["--noheader", "--jobs", job, "--format=%T"])
                .output()
                .unwrap();
            if text(&out.stdout).trim().is_empty() {
                return;
            }
            assert!(
                start.elapsed() < limit,
                "Slurm job {job} still {}",
                text(&out.stdout)
            );
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new(workspace_root().join("scripts/slurm-cluster.sh"))
            .arg("down")
            .arg(&self.dir)
            .status();
    }
}

fn run_cmd(cmd: &mut Command) -> String {
    let out = run(cmd, LIMIT);
    assert!(
        out.status.success(),
        "{:?}: {}{}",
        cmd,
        text(&out.stdout),
        text(&out.stderr)
    );
    text(&out.stdout)
}

/// Waits until the file at `path` contains `needle`; returns its text.
fn wait_for_text(path: &std::path::Path, needle: &str, limit: std::time::Duration) -> String {
    let start = std::time::Instant::now();
    loop {
        let now = std::fs::read_to_string(path).unwrap_or_default();
        if now.contains(needle) {
            return now;
        }
        assert!(
            start.elapsed() < limit,
            "no {needle:?} in {}:\n{now}",
            path.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

#[test]
fn slurm_workers_complete_a_run_drain_on_scancel_and_hand_back_at_the_time_limit() {
    use ata_common::runlog::JobEventKind;
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let slurm = match Slurm::up(&dir.path().join("slurm")) {
        Ok(slurm) => slurm,
        Err(why) => {
            eprintln!("skipped: no Slurm cluster can start here: {why}");
            return;
        }
    };
    let worker_log = |cwd: &std::path::Path, job: &str| {
        cwd.join("logs").join(job).join(format!(
            "{}-0.log",
            ata_common::bus::hostname().split('.').next().unwrap_or("")
        ))
    };

    // A run whose workers Slurm starts. `scancel --signal=TERM` drains the
    // first: it finishes and delivers its job, takes no other, and exits,
    // which ends its allocation; a second allocation runs the rest.
    let exp = write_experiment(
        dir.path(),
        "name = \"slurm\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 1\npretrain_ms = 3000\nfinetune_ms = 200\n",
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "s");
    let first = slurm.workers(dir.path(), &["--time=5"], &endpoint, "s");
    wait_for_text(&worker_log(dir.path(), &first), "leased", LIMIT);
    run_cmd(slurm.cmd("scancel").args(["--signal=TERM", &first]));
    slurm.wait_gone(&first, LIMIT);
    let drained = wait_for_text(&worker_log(dir.path(), &first), "delivered", LIMIT);
    assert!(drained.contains("SIGTERM: finishing"), "{drained}");
    assert_eq!(drained.matches("leased job=").count(), 1, "{drained}");
    let second = slurm.workers(dir.path(), &["--time=5"], &endpoint, "s");
    assert!(coord.wait(LIMIT).success(), "{}", coord.output());
    slurm.wait_gone(&second, LIMIT);
    let log = read_log(&dir.path().join("runs/s/log-000.mcap"));
    exactly_once(&log);
    assert!(
        !log.events.iter().any(|e| e.event == JobEventKind::Requeued),
        "{:?}",
        log.events
    );

    // An allocation shorter than its job: Slurm's warning (TERM 5 s before
    // the limit) makes the worker stop taking jobs, the limit itself (TERM
    // again, SIGKILL after KillWait) makes it hand its job back, and the
    // coordinator re-queues it.
    let long = dir.path().join("long");
    std::fs::create_dir_all(&long).unwrap();
    let exp = write_experiment(
        &long,
        "name = \"limit\"\nseed = 0\n[scheduler]\ngrace_ms = 1000\n[synthetic]\nsources = 1\ntargets = 0\npretrain_ms = 600000\nfinetune_ms = 0\n",
    );
    let (mut coord, endpoint) = coordinator(&long, &exp, "t");
    let job = slurm.workers(&long, &["--time=1", "--signal=TERM@5"], &endpoint, "t");
    wait_for_text(&worker_log(&long, &job), "leased", LIMIT);
    slurm.wait_gone(&job, Duration::from_secs(240));
    let handed = wait_for_text(&worker_log(&long, &job), "handed back", LIMIT);
    assert!(handed.contains("leased job=pretrain.s0"), "{handed}");
    wait_for_text(
        &long.join("t.coordinator.log"),
        "re-queued job=pretrain.s0",
        LIMIT,
    );
    coord.signal("TERM");
    coord.wait(LIMIT);
    let log = read_log(&long.join("runs/t/log-000.mcap"));
    assert!(log.results.is_empty());
    assert!(
        log.events
            .iter()
            .any(|e| e.event == JobEventKind::Requeued && e.job.to_string() == "pretrain.s0"),
        "{:?}",
        log.events
    );
}
