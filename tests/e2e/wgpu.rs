//! A run with a CPU worker and a wgpu worker side by side (on Mesa's
//! software Vulkan driver in CI): the experiment asks for wgpu training,
//! so every training and look-ahead job goes to the wgpu worker, and the
//! run log records which backend ran what. Built with the `wgpu` feature
//! of this crate, which scripts/test.sh turns on together with the
//! worker's.

use std::time::Duration;

use ata_common::protocol::JobOutput;
use ata_common::runlog::WorkerEventKind;

use crate::runs::{LIMIT, coordinator, exactly_once, read_log, worker, write_experiment};

#[test]
fn a_cpu_and_a_wgpu_worker_share_a_run_and_the_log_says_which_ran_what() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        r#"
name = "mixed"
seed = 1
[scale]
tasks = ["milk", "butter"]
source_demos = 2
target_demos = 2
pretrain_epochs = 1
pretrain_steps = 4
finetune_epochs = 1
epoch_eval_trials = 0
eval_trials = 1
record_rollouts = 0
backend = "wgpu"
[affinity_matrix]
few_shot_target = false
checkpoints = [1.0]
[[affinity_matrix.methods]]
name = "lookahead"
kind = "lookahead"
trajectories = 1
steps = 1
step_size = 0.001
"#,
    );
    let (mut coord, endpoint) = coordinator(dir.path(), &exp, "mixed");
    let mut cpu = worker(dir.path(), &endpoint, "cpu", &[]);
    let mut gpu = worker(dir.path(), &endpoint, "gpu", &["--backend", "wgpu"]);
    // Software Vulkan compiles every kernel on first use, and Mesa keeps
    // them only in its disk cache (~/.cache/mesa_shader_cache): on a fresh
    // machine with the rest of the suite beside it the first 4-step
    // training took 5 min 32 s (the cold CI of 2026-12-21), so a limit of
    // 6 minutes failed the run there. Warm, the whole run takes seconds.
    let limit = Duration::from_secs(20 * 60);
    assert!(coord.wait(limit).success(), "{}", coord.output());
    assert!(cpu.wait(LIMIT).success(), "{}", cpu.output());
    assert!(gpu.wait(LIMIT).success(), "{}", gpu.output());

    let log = read_log(&dir.path().join("runs/mixed/log-000.mcap"));
    let joined = |id: &str| {
        log.workers
            .iter()
            .find(|w| w.worker.as_str() == id && w.event == WorkerEventKind::Joined)
            .unwrap_or_else(|| panic!("{id} never joined: {:?}", log.workers))
            .clone()
    };
    let backend_of = |id: &str| joined(id).backend;
    assert_eq!(backend_of("cpu"), Some(ata_common::protocol::Backend::Cpu));
    assert_eq!(backend_of("gpu"), Some(ata_common::protocol::Backend::Wgpu));
    // And the device each opened: the adapter, for wgpu.
    let device_of = |id: &str| joined(id).device.unwrap_or_default();
    assert!(
        device_of("cpu").starts_with("cpu (burn flex; SIMD "),
        "{}",
        device_of("cpu")
    );
    assert!(
        device_of("gpu").starts_with("wgpu ("),
        "{}",
        device_of("gpu")
    );
    let results = exactly_once(&log);
    let mut on_gpu = 0;
    for r in results.values() {
        let trains = matches!(
            r.output,
            JobOutput::Train { .. } | JobOutput::Affinity { .. }
        );
        if trains {
            assert_eq!(r.worker.as_str(), "gpu", "{} ran on {}", r.job, r.worker);
            on_gpu += 1;
        }
    }
    // One theta pre-trained on both tasks, and a look-ahead row per source.
    assert_eq!(on_gpu, 3, "{results:?}");
}
