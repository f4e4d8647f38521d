//! The whole pipeline of the paper at its smallest: every part planned,
//! the ATA arms planned after the affinity, a report written by the live
//! run, the same report from `ata replay` of the MCAP log alone and from a
//! second run of the same seed; rollouts in the log as Foxglove scenes.
//!
//! Past 500 lines on purpose: tests, each one scenario read top to bottom
//! beside the helpers they share.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use crate::harness::{Proc, run, test_tool, text};
use crate::runs::{
    LIMIT, ata, python_check, read_log, run_locally, run_locally_with, write_experiment,
};

/// Two tasks, every part, one epoch, two rollouts.
pub const TINY: &str = r#"name = "tiny"
seed = 5
[scale]
tasks = ["milk", "butter"]
source_demos = 3
target_demos = 2
pretrain_epochs = 1
finetune_epochs = 1
epoch_eval_trials = 1
eval_trials = 2
record_rollouts = 1
[transfer_matrix]
[affinity_matrix]
steps = 2
step_size = 0.000001
optimizer = "adam"
[ata]
k = 1
top = [1]
random = 1
[lfs_demos]
demos = [2]
[multitask_complement]
"#;

/// `got` holds the files of `want`, each byte for byte (`what` names `got`).
fn same_files(got: &Path, want: &Path, what: &str) {
    let (got, want_files) = (files_of(got), files_of(want));
    let names = |f: &[(String, Vec<u8>)]| f.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(&got), names(&want_files), "{what}");
    for ((file, got), (_, want_bytes)) in got.iter().zip(&want_files) {
        assert!(
            got == want_bytes,
            "{what}: {file} is not {}/{file}",
            want.display()
        );
    }
}

pub fn files_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

#[test]
fn the_pipeline_reports_the_same_live_replayed_and_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), TINY);
    // 2 datasets, 2 thetas + 4 look-aheads, the 2 x 2 transfer matrix
    // (Multi, Random-1 and Top-1 are its cells with two tasks) and its
    // sources' own-task evaluations, LFS-2, and the complement (LFS-3 and
    // the fine-tune on 3 demos).
    let results = run_locally(dir.path(), &exp, "a", &["32/32 jobs done", "report: "]);
    assert_eq!(results.len(), 32);
    let live = dir.path().join("runs/a/report");
    let report = std::fs::read_to_string(live.join("report.md")).unwrap();
    for section in [
        "## Table 1",
        "## Table 2",
        "## Table 3",
        "## Table 4",
        "## Transfer matrix",
        "## Affinity matrix",
        "### Sources before fine-tuning",
        "### The learner's gates",
        "## Success against affinity rank",
        "## Does affinity predict transfer, within targets?",
        "## Pooled over every pair",
        "## Training curves",
    ] {
        assert!(report.contains(section), "{section} missing:\n{report}");
    }
    assert!(report.contains("Jobs with a result: 32 of 32 planned."));
    for figure in [
        "transfer.svg",
        "affinity_lookahead_sign_safe.svg",
        "affinity_lookahead_paper.svg",
        "rank_lookahead_sign_safe.svg",
        "rank_lookahead_paper.svg",
        "curves_pretrain.svg",
        "curves_finetune.svg",
    ] {
        let svg = std::fs::read_to_string(live.join(figure)).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.ends_with("</svg>\n"),
            "{figure}"
        );
    }

    // The log alone, copied away from the run directory, gives the same
    // files.
    let alone = dir.path().join("alone");
    std::fs::create_dir_all(&alone).unwrap();
    std::fs::copy(
        dir.path().join("runs/a/log-000.mcap"),
        alone.join("log.mcap"),
    )
    .unwrap();
    let out = run(ata().arg("replay").arg(alone.join("log.mcap")), LIMIT);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(
        files_of(&live),
        files_of(&alone.join("replay")),
        "replay equals live"
    );

    // Every evaluation recorded one rollout into the log as Foxglove
    // scenes, which validate against Foxglove's own schema.
    let log = dir.path().join("runs/a/log-000.mcap");
    let evaluations = results.keys().filter(|j| j.starts_with("eval.")).count();
    let schemas = test_tool("foxglove-schemas");
    let expect = evaluations.to_string();
    python_check(
        &log,
        &[
            "--foxglove-schemas".as_ref(),
            schemas.as_os_str(),
            "--expect-rollouts".as_ref(),
            expect.as_ref(),
        ],
    );

    // The same seed again: the same report, byte for byte.
    run_locally(dir.path(), &exp, "b", &["32/32 jobs done"]);
    assert_eq!(files_of(&live), files_of(&dir.path().join("runs/b/report")));
    // The ATA arms were planned after the affinity, in the log too.
    let planned = read_log(&log).planned.len();
    assert_eq!(planned, 32);

    // Three rollouts per evaluation instead of two, reusing run a: every
    // evaluation runs again, nothing else does, and what is taken is run
    // a's result unchanged, its artifacts in the new run's store.
    let more = dir.path().join("more");
    std::fs::create_dir_all(&more).unwrap();
    let exp3 = write_experiment(&more, &TINY.replace("eval_trials = 2", "eval_trials = 3"));
    let earlier = dir.path().join("runs/a");
    // `ata plan --reuse` says beforehand what the run will take.
    let planned = run(
        ata().arg("plan").arg(&exp3).arg("--reuse").arg(&earlier),
        LIMIT,
    );
    assert!(planned.status.success(), "{}", text(&planned.stderr));
    let said = text(&planned.stdout);
    assert!(
        said.contains("  evaluate  12 (0 reused)")
            && said.contains("20 of 32 jobs would be taken from run a, 12 run"),
        "{said}"
    );
    let again = run_locally_with(
        dir.path(),
        &exp3,
        "c",
        &["--reuse".as_ref(), earlier.as_os_str()],
        &["32/32 jobs done"],
    );
    let log_c = read_log(&dir.path().join("runs/c/log-000.mcap"));
    let leased: std::collections::BTreeSet<String> = log_c
        .events
        .iter()
        .filter(|e| e.event == ata_common::runlog::JobEventKind::Leased)
        .map(|e| e.job.to_string())
        .collect();
    let evals: std::collections::BTreeSet<String> = results
        .keys()
        .filter(|j| j.starts_with("eval."))
        .cloned()
        .collect();
    assert_eq!(leased, evals, "only the evaluations ran again");
    for (job, r) in &again {
        if evals.contains(job) {
            let ata_common::protocol::JobOutput::Evaluate { trials, .. } = &r.output else {
                panic!("{r:?}")
            };
            assert_eq!(*trials, 3, "{job}");
        } else {
            assert_eq!(
                serde_json::to_string(r).unwrap(),
                serde_json::to_string(&results[job]).unwrap()
            );
            if let Some(hash) = r.output.artifact() {
                let bytes = std::fs::read(dir.path().join("runs/c/artifacts").join(hash.as_str()));
                assert_eq!(ata_common::ids::ArtifactHash::of(&bytes.unwrap()), *hash);
            }
        }
    }
    let report_c = std::fs::read_to_string(dir.path().join("runs/c/report/report.md")).unwrap();
    let taken = 32 - evals.len();
    let line = format!("{taken} of them were taken from the earlier run a (`ata run --reuse`)");
    assert!(report_c.contains(&line), "{report_c}");
    let manifest: ata_common::runlog::RunManifest =
        ata_common::mcap_io::read_all(&dir.path().join("runs/c/log-000.mcap"))
            .unwrap()
            .into_iter()
            .find(|m| m.topic == ata_common::runlog::MANIFEST.name)
            .unwrap()
            .decode(&ata_common::runlog::MANIFEST)
            .unwrap();
    assert_eq!(
        manifest.reused,
        Some(ata_common::runlog::Reused {
            run: "a".into(),
            jobs: taken as u32
        })
    );
}

#[test]
fn a_libero_object_run_completes_with_its_report() {
    use ata_common::ids::SuiteName;
    use ata_common::protocol::JobSpec;
    // TINY on LIBERO-Object itself: datasets from drawn placements, every
    // evaluation from LIBERO's initial states (no Foxglove recording yet).
    let tiny = TINY
        .replace("[scale]\n", "[scale]\nsuite = \"libero_object\"\n")
        .replace("record_rollouts = 1\n", "record_rollouts = 0\n");
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(dir.path(), &tiny);
    let results = run_locally(dir.path(), &exp, "a", &["32/32 jobs done", "report: "]);
    assert_eq!(results.len(), 32);
    let log = read_log(&dir.path().join("runs/a/log-000.mcap"));
    let mut suites = log.planned.iter().filter_map(|p| match &p.spec {
        JobSpec::Demos(d) => Some(d.suite),
        JobSpec::Evaluate(e) => Some(e.suite),
        JobSpec::Train(t) => t.epoch_eval.as_ref().map(|e| e.suite),
        _ => None,
    });
    assert!(suites.all(|s| s == SuiteName::LiberoObject));
    let report = std::fs::read_to_string(dir.path().join("runs/a/report/report.md")).unwrap();
    assert!(
        report.contains("Jobs with a result: 32 of 32 planned."),
        "{report}"
    );
    assert!(
        report.contains("LIBERO-Object"),
        "the report does not name the suite:\n{report}"
    );
    // The demonstrations are the Panda expert's: LIBERO's 7-D actions,
    // episodes of about a hundred actions.
    for (job, r) in &results {
        if let ata_common::protocol::JobOutput::Demos { mean_steps, .. } = r.output {
            assert!((60.0..280.0).contains(&mean_steps), "{job}: {mean_steps}");
        }
    }
}

#[test]
fn replay_publishes_the_log_on_the_bus() {
    use ata_common::bus::{self, BusArgs, Role};
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"pub\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 1\npretrain_ms = 50\nfinetune_ms = 50\n",
    );
    run_locally(dir.path(), &exp, "p", &["4/4 jobs done"]);
    let log = dir.path().join("runs/p/log-000.mcap");
    let total = ata_common::mcap_io::read_all(&log).unwrap().len();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let received = runtime.block_on(async {
        // A live consumer: a router on a free port that the replay joins.
        let args = BusArgs {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..BusArgs::default()
        };
        let session = bus::open(bus::config(&args, Role::Coordinator).unwrap())
            .await
            .unwrap();
        let endpoint = session.info().locators().await[0].to_string();
        let sub = session.declare_subscriber("ata/p/replay/**").await.unwrap();
        let mut replay = Proc::spawn(
            ata().arg("replay").arg(&log).args([
                "--publish",
                "--speed",
                "0",
                "--connect",
                &endpoint,
            ]),
            dir.path().join("replay.log"),
        );
        let mut topics = std::collections::BTreeMap::<String, usize>::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        while topics.values().sum::<usize>() < total {
            match tokio::time::timeout_at(deadline, sub.recv_async()).await {
                Ok(Ok(sample)) => {
                    let json: serde_json::Value =
                        serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                    assert!(json.is_object());
                    *topics
                        .entry(sample.key_expr().as_str().to_owned())
                        .or_default() += 1;
                }
                _ => break,
            }
        }
        assert!(replay.wait(LIMIT).success(), "{}", replay.output());
        topics
    });
    assert_eq!(received.values().sum::<usize>(), total, "{received:?}");
    assert_eq!(received["ata/p/replay/job/result"], 4);
    assert_eq!(received["ata/p/replay/run/manifest"], 1);
}

#[test]
fn export_writes_one_row_per_recorded_result_and_curve_point() {
    use ata_common::protocol::jobs::JobOutput;
    // The README's main job, as committed: a real run's log.
    let log_path = crate::harness::workspace_root().join("docs/quick/log-000.mcap");
    let log = read_log(&log_path);
    let dir = tempfile::tempdir().unwrap();
    let out = run(
        ata()
            .arg("export")
            .arg(&log_path)
            .arg("--csv")
            .arg(dir.path()),
        LIMIT,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let read = |name: &str| std::fs::read_to_string(dir.path().join(name)).unwrap();
    let results = read("results.csv");
    let mut lines = results.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[..5], ["job", "seed", "kind", "group", "target"]);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == header.len()), "{results}");
    // One row per recorded result (the first of each job), each job once.
    let mut recorded: Vec<String> = log.results.iter().map(|r| r.job.to_string()).collect();
    recorded.sort();
    recorded.dedup();
    let mut exported: Vec<String> = rows.iter().map(|r| r[0].to_owned()).collect();
    exported.sort();
    assert_eq!(exported, recorded);
    // Every evaluation's counts and rate, as logged.
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for r in &log.results {
        if let JobOutput::Evaluate {
            successes, trials, ..
        } = &r.output
        {
            let row = rows.iter().find(|row| row[0] == r.job.as_str()).unwrap();
            assert_eq!(row[col("successes")], successes.to_string());
            assert_eq!(row[col("trials")], trials.to_string());
            let rate: f64 = row[col("rate")].parse().unwrap();
            assert!((rate - f64::from(*successes) / f64::from(*trials)).abs() < 1e-12);
        }
    }
    let points: usize = log
        .results
        .iter()
        .map(|r| match &r.output {
            JobOutput::Train { curve, .. } => curve.len(),
            _ => 0,
        })
        .sum();
    assert!(points > 0);
    assert_eq!(read("curves.csv").lines().count(), points + 1);
    let rows_of_affinity: usize = log
        .results
        .iter()
        .map(|r| match &r.output {
            JobOutput::Affinity { row, .. } => row.len(),
            _ => 0,
        })
        .sum();
    assert!(rows_of_affinity > 0);
    assert_eq!(read("affinity.csv").lines().count(), rows_of_affinity + 1);
    // The same log, the same bytes.
    let again = tempfile::tempdir().unwrap();
    let out = run(
        ata()
            .arg("export")
            .arg(&log_path)
            .arg("--csv")
            .arg(again.path()),
        LIMIT,
    );
    assert!(out.status.success());
    assert_eq!(
        std::fs::read(again.path().join("results.csv")).unwrap(),
        results.as_bytes()
    );
}

/// Every run committed under docs/ with its log segments (the pilots, the
/// main run, the main job) rebuilds its committed report, every file byte
/// for byte, from its logs alone: the numbers the write-ups quote stay
/// traceable to a run log whatever the report code becomes.
#[test]
fn committed_runs_rebuild_their_committed_reports() {
    let docs = crate::harness::workspace_root().join("docs");
    let mut checked = Vec::new();
    for entry in std::fs::read_dir(&docs).unwrap() {
        let run_dir = entry.unwrap().path();
        if !run_dir.join("log-000.mcap").exists() {
            continue;
        }
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("report");
        let made = run(
            ata().arg("report").arg(&run_dir).arg("--out").arg(&out),
            LIMIT,
        );
        assert!(made.status.success(), "{}", text(&made.stderr));
        let name = run_dir.file_name().unwrap().to_string_lossy().into_owned();
        same_files(
            &out,
            &run_dir.join("report"),
            &format!("what docs/{name}'s logs give"),
        );
        checked.push(name);
    }
    // Not vacuous: the main job's run and the main run are among them.
    assert!(
        ["quick", "main-run"]
            .iter()
            .all(|n| checked.iter().any(|c| c == n)),
        "{checked:?}"
    );
}

/// The README's main job as a newcomer meets it: a fresh run of the
/// committed `experiments/quick.toml` (two seeds, 138 jobs, two local
/// workers) writes the committed report, every file byte for byte, so the
/// numbers the README quotes are what `scripts/main.sh` prints on this kind
/// of machine. The longest test: the whole main job, about 12 minutes on
/// two quiet cores.
#[test]
fn the_main_job_reproduces_its_committed_report() {
    let root = crate::harness::workspace_root();
    let dir = tempfile::tempdir().unwrap();
    let out = run(
        ata()
            .arg("run")
            .arg(root.join("experiments/quick.toml"))
            .args(["--local", "2", "--run-id", "quick", "--out"])
            .arg(dir.path()),
        Duration::from_secs(3600),
    );
    assert!(
        out.status.success(),
        "{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    same_files(
        &dir.path().join("quick/report"),
        &root.join("docs/quick/report"),
        "a fresh main job's report",
    );
}

/// A reader that shares no code with the report (experiments/recompute.py,
/// Python on the raw log messages) finds every headline number of the
/// committed runs of issue 40's protocol where their reports print them:
/// jobs, the primary analysis per seed and over seeds, tables 2 to 4.
#[test]
fn an_independent_reader_recomputes_the_committed_reports() {
    let root = crate::harness::workspace_root();
    let python = test_tool("venv/bin/python");
    for name in [
        "main-fewshot",
        "libero-lfs",
        "libero-transfer",
        "libero-transfer-lr",
        "quick",
    ] {
        let out = run(
            Command::new(&python)
                .arg(root.join("experiments/recompute.py"))
                .arg(root.join("docs").join(name)),
            LIMIT,
        );
        let said = text(&out.stdout);
        assert!(
            out.status.success() && said.contains(" numbers match") && !said.contains("MISMATCH"),
            "docs/{name}:\n{said}\n{}",
            text(&out.stderr)
        );
    }
}

/// The experiment of every committed run, planned by this build (`ata plan
/// --json --numerics N`, N its log's), gives exactly the jobs its run
/// logged when it started: ids, dependencies and specs. A change to the planner or to a spec's fields
/// that would make an old experiment file run other jobs fails here.
#[test]
fn committed_runs_plan_today_the_jobs_they_logged() {
    let docs = crate::harness::workspace_root().join("docs");
    let mut checked = 0;
    for entry in std::fs::read_dir(&docs).unwrap() {
        let first = entry.unwrap().path().join("log-000.mcap");
        if !first.exists() {
            continue;
        }
        let mut manifest = None;
        let mut logged = std::collections::BTreeMap::new();
        for m in ata_common::mcap_io::read_all(&first).unwrap() {
            if m.topic == ata_common::runlog::MANIFEST.name {
                manifest = Some(m.decode(&ata_common::runlog::MANIFEST).unwrap());
            } else if m.topic == ata_common::runlog::PLAN.name {
                let p: ata_common::runlog::JobPlanned =
                    m.decode(&ata_common::runlog::PLAN).unwrap();
                logged.insert(p.job.clone(), p);
            }
        }
        let manifest: ata_common::runlog::RunManifest = manifest.expect("a manifest");
        let dir = tempfile::tempdir().unwrap();
        let exp = write_experiment(dir.path(), &manifest.experiment_toml);
        // Planned with the arithmetic its log's training jobs name, as
        // `ata resume` plans it.
        let numerics = logged
            .values()
            .find_map(|p| p.spec.numerics())
            .unwrap_or(ata_common::protocol::jobs::Numerics::CURRENT);
        let out = run(
            ata()
                .arg("plan")
                .arg("--json")
                .arg(format!("--numerics={numerics}"))
                .arg(&exp),
            LIMIT,
        );
        assert!(out.status.success(), "{}", text(&out.stderr));
        let planned: Vec<ata_common::runlog::JobPlanned> = text(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(planned.len(), manifest.jobs as usize, "{}", first.display());
        for job in &planned {
            assert_eq!(logged.get(&job.job), Some(job), "{}", first.display());
        }
        checked += 1;
    }
    assert!(checked >= 4, "{checked} committed runs");
}

/// `report.html` of the main job's committed run, opened in headless
/// Chromium (Debian's `chromium`, which `scripts/test-tools.sh` installs):
/// every figure is in the parsed page as an inline SVG, and its screenshot
/// is not blank.
#[test]
fn the_html_report_renders_in_chromium_with_every_figure() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let root = crate::harness::workspace_root();
    let made = run(
        ata()
            .arg("report")
            .arg(root.join("docs/quick"))
            .arg("--out")
            .arg(&out),
        LIMIT,
    );
    assert!(made.status.success(), "{}", text(&made.stderr));
    let page = out.join("report.html");
    let url = format!("file://{}", page.display());
    let chromium = |args: &[&str]| {
        let mut cmd = std::process::Command::new("chromium");
        // --no-sandbox: the tests may run as root (CI containers).
        cmd.args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
        ])
        .args(args)
        .arg(&url)
        .env("HOME", dir.path());
        let out = run(&mut cmd, LIMIT);
        assert!(out.status.success(), "{}", text(&out.stderr));
        out
    };
    let dom = text(&chromium(&["--dump-dom"]).stdout);
    let mut figures: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".svg"))
        .collect();
    figures.sort();
    assert!(figures.len() >= 5, "{figures:?}");
    for figure in &figures {
        assert!(
            dom.contains(&format!("<figure id=\"{figure}\"><svg")),
            "{figure} is not in the page"
        );
    }
    assert!(!dom.contains("<script"));
    let shot = dir.path().join("shot.png");
    chromium(&[
        // Tall enough to reach the heatmaps below the arm tables' bars.
        "--window-size=1280,4800",
        &format!("--screenshot={}", shot.display()),
    ]);
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&shot).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let pixels: Vec<&[u8]> = buf[..info.buffer_size()].chunks(channels).collect();
    assert_eq!(pixels.len(), 1280 * 4800);
    // Text, table shading and the heatmaps' blues: far from blank.
    let inked = pixels
        .iter()
        .filter(|p| p[..3].iter().any(|&c| c < 200))
        .count();
    let colours: std::collections::BTreeSet<[u8; 3]> =
        pixels.iter().map(|p| [p[0], p[1], p[2]]).collect();
    assert!(
        inked * 50 > pixels.len(),
        "{inked} of {} pixels inked",
        pixels.len()
    );
    assert!(colours.len() > 64, "{} colours", colours.len());
    let blue = pixels
        .iter()
        .filter(|p| p[2] > 120 && p[0] < 90 && p[1] < 140)
        .count();
    assert!(
        blue > 1000,
        "{blue} heatmap-blue pixels: the figures are not drawn"
    );
}
