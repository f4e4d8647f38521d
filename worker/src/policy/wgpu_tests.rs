//! The wgpu backend against the CPU one, on whatever Vulkan driver the
//! machine has (Mesa's software lavapipe in CI, installed by
//! scripts/test-tools.sh): the same training gives the same losses, a
//! checkpoint of either backend computes the same actions on the other,
//! and rollouts run on it. Built only with the `wgpu` feature.

use burn::prelude::*;

use super::checkpoint::Checkpoint;
use super::device::{Backend, describe, device};
use super::features::TrainingSet;
use super::model::BcTransformer;
use super::tests::{quick_config, synthetic_set, tiny};
use super::to_vec;
use super::training::{Budget, TrainOutcome, batch_input, init_model, train};

/// The wgpu device; a machine without a Vulkan driver fails here, saying
/// so, rather than passing without running anything.
fn gpu() -> Device {
    let d = device(Backend::Wgpu).unwrap_or_else(|e| {
        panic!("{e}: install a Vulkan driver (Debian: mesa-vulkan-drivers) or build without --features wgpu")
    });
    eprintln!("wgpu tests on {}", describe(&d));
    d
}

/// The tiny model's weights from seed 3, made on the CPU: both backends
/// start from the same bytes (each backend draws its own random numbers).
fn start() -> Checkpoint {
    Checkpoint::from_model(&init_model(&tiny(), 3, &Device::flex()), &tiny()).unwrap()
}

fn train_on(device: &Device, set: &TrainingSet, steps: u32) -> TrainOutcome {
    train(
        set,
        &tiny(),
        &quick_config(3, Budget::Steps(steps)),
        Some(&start()),
        device,
        None,
        |_| {},
    )
    .unwrap()
}

/// The mixture's means for every window of `set`.
fn means(model: &BcTransformer, set: &TrainingSet, device: &Device) -> Vec<f32> {
    let (input, _) = batch_input(set, &set.windows(), tiny().window, 1, device);
    to_vec(model.forward(input).means).unwrap()
}

fn largest_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn training_on_wgpu_gives_the_cpus_losses() {
    let set = synthetic_set(4, 12);
    let cpu = train_on(&Device::flex(), &set, 30);
    let gpu = train_on(&gpu(), &set, 30);
    let losses = |o: &TrainOutcome| o.curve.iter().map(|e| e.loss).collect::<Vec<_>>();
    let (a, b) = (losses(&cpu), losses(&gpu));
    eprintln!("cpu {a:?}\nwgpu {b:?}");
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(
            (x - y).abs() <= TOLERANCE * x.abs().max(1.0),
            "cpu {a:?} wgpu {b:?}"
        );
    }
}

/// How far the two backends' losses may differ, relative (absolute below
/// a loss of 1): the kernels sum in other orders, so f32 rounding differs
/// from the first step, and Adam's steps carry it on. Measured on lavapipe:
/// at most 3.4e-5 over 60 steps, so 1e-3 leaves room for other drivers
/// and still catches a wrong kernel (one step's change is about 1).
const TOLERANCE: f64 = 1e-3;

#[test]
fn a_checkpoint_of_either_backend_acts_the_same_on_the_other() {
    let set = synthetic_set(2, 8);
    let (cpu, gpu) = (Device::flex(), gpu());
    for trained_on in [&cpu, &gpu] {
        let ckpt =
            Checkpoint::from_bytes(&train_on(trained_on, &set, 5).checkpoint.to_bytes()).unwrap();
        let on_cpu = means(&ckpt.build(&cpu).unwrap(), &set, &cpu);
        let on_gpu = means(&ckpt.build(&gpu).unwrap(), &set, &gpu);
        let diff = largest_difference(&on_cpu, &on_gpu);
        assert!(diff < 1e-4, "{} checkpoint: {diff}", describe(trained_on));
    }
}

/// Every number of a JSON value, in order.
fn numbers(v: &serde_json::Value, out: &mut Vec<f64>) {
    match v {
        serde_json::Value::Number(n) => out.push(n.as_f64().unwrap()),
        serde_json::Value::Array(a) => a.iter().for_each(|x| numbers(x, out)),
        serde_json::Value::Object(o) => o.values().for_each(|x| numbers(x, out)),
        _ => {}
    }
}

#[test]
fn rollouts_on_wgpu_move_the_scene_as_on_the_cpu() {
    use crate::policy::rollout::{EvalSpec, evaluate_recorded};
    use crate::sim::{SuiteConfig, SuiteModel, Task};
    let cfg = super::config::ModelConfig {
        object_dim: 10 * super::features::OBJECT_DIM,
        ..tiny()
    };
    let ckpt = Checkpoint::from_model(&init_model(&cfg, 4, &Device::flex()), &cfg).unwrap();
    let suite = SuiteModel::new().unwrap();
    let suite_config = SuiteConfig {
        horizon: 8,
        ..SuiteConfig::default()
    };
    let spec = EvalSpec {
        trials: 2,
        record: 2,
        ..EvalSpec::default()
    };
    let task = Task::from_name("milk").unwrap();
    let run = |device: &Device| {
        let model = ckpt.build(device).unwrap();
        let (report, recorded) =
            evaluate_recorded(&model, &cfg, device, &suite, &suite_config, task, &spec).unwrap();
        let mut scene = Vec::new();
        for r in &recorded {
            numbers(&serde_json::to_value(&r.scene).unwrap(), &mut scene);
        }
        (report, scene)
    };
    let ((cpu, cpu_scene), (gpu, gpu_scene)) = (run(&Device::flex()), run(&gpu()));
    assert_eq!((cpu.trials, cpu.lengths), (gpu.trials, gpu.lengths));
    // Every pose of every body at every step, within a tenth of a
    // millimetre: the untrained policy moves the gripper, and both
    // backends move it alike.
    assert!(cpu_scene.len() > 500, "{}", cpu_scene.len());
    let diff = cpu_scene
        .iter()
        .zip(&gpu_scene)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(diff < 1e-4, "{diff}");
}

#[test]
fn an_adapter_is_found_by_its_name_and_a_wrong_name_lists_the_ones_there() {
    use super::device::open_wgpu;
    let name = gpu().identity().unwrap().name;
    // Part of its name, in any case, finds the same adapter.
    let part: String = name.chars().take(5).collect::<String>().to_uppercase();
    let found = open_wgpu(&part).unwrap();
    assert_eq!(found.identity().unwrap().name, name);
    let err = open_wgpu("no-such-adapter").unwrap_err().to_string();
    assert!(
        err.contains("no-such-adapter") && err.contains(&name),
        "{err}"
    );
}
