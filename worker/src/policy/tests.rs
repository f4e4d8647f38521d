//! Tests of the policy: shapes, the mixture likelihood, the mask, training,
//! checkpoints, determinism.
//!
//! Past 500 lines on purpose: tests, each one scenario read top to bottom
//! beside the helpers they share.

use burn::prelude::*;

use super::checkpoint::{Checkpoint, CheckpointError};
use super::config::{ModelConfig, TrainConfig};
use super::features::{ACTION_DIM, DemoFeatures, PROPRIO_DIM, StepFeatures, TrainingSet};
use super::gmm::GmmOutput;
use super::model::{PolicyInput, block_causal_mask};
use super::to_vec;
use super::training::{batch_input, init_model, train};
use ata_common::protocol::jobs::Numerics;
use ata_common::rng::Rng;

pub(super) fn tiny() -> ModelConfig {
    ModelConfig {
        embed: 16,
        layers: 1,
        heads: 2,
        head_dim: 8,
        mlp: 32,
        dropout: 0.0,
        window: 4,
        gmm_modes: 2,
        gmm_trunk: 16,
        instruction_dim: 8,
        object_dim: 16,
        images: crate::sim::ImageObs::Off,
        chunk: 1,
        relative_objects: false,
        pad_start: false,
        gripper_head: false,
        min_std: super::config::DEFAULT_MIN_STD,
        instructions: Default::default(),
    }
}

/// A small synthetic set: the action is a function of the proprioception.
pub(super) fn synthetic_set(demos: usize, len: usize) -> TrainingSet {
    let mut out = Vec::new();
    for d in 0..demos {
        let steps: Vec<StepFeatures> = (0..len)
            .map(|t| {
                let x = (t as f32 / len as f32) - 0.5 + 0.1 * d as f32;
                StepFeatures {
                    proprio: [x, -x, 0.5 * x, 1.0, 0.0, 0.0, 0.0, 0.5, 0.5],
                    objects: vec![x; 16],
                    images: Vec::new(),
                }
            })
            .collect();
        let actions = steps
            .iter()
            .map(|s| {
                std::array::from_fn(|i| (0.8 * s.proprio[0] + 0.1 * i as f32).clamp(-1.0, 1.0))
            })
            .collect();
        out.push(DemoFeatures {
            task: 0,
            steps,
            actions,
        });
    }
    TrainingSet {
        instructions: vec![vec![0.25; 8]],
        tasks: vec!["synthetic".to_owned()],
        demos: out,
        object_dim: 16,
        pad_start: 0,
    }
}

/// [`synthetic_set`] with zero object features of `cfg`'s width, for a
/// model that also rolls out in the suite (its ten object slots).
fn rollout_sized_set(cfg: &ModelConfig) -> TrainingSet {
    let mut set = synthetic_set(4, 12);
    set.object_dim = cfg.object_dim;
    for demo in &mut set.demos {
        for step in &mut demo.steps {
            step.objects = vec![0.0; cfg.object_dim];
        }
    }
    set
}

/// Episode lengths of two rollouts of `model` on `task` cut at `horizon`
/// steps: only the plumbing from live observations to actions runs.
fn short_rollouts(
    model: &super::model::BcTransformer,
    cfg: &ModelConfig,
    task: &str,
    horizon: u32,
) -> Vec<u32> {
    use crate::policy::rollout::{EvalSpec, evaluate};
    use crate::sim::{SuiteConfig, SuiteModel, Task};
    let suite = SuiteModel::new().unwrap();
    let suite_config = SuiteConfig {
        horizon,
        ..SuiteConfig::default()
    };
    let spec = EvalSpec {
        trials: 2,
        ..EvalSpec::default()
    };
    let task = Task::from_name(task).unwrap();
    evaluate(
        model,
        cfg,
        &Device::flex(),
        &suite,
        &suite_config,
        task,
        &spec,
    )
    .unwrap()
    .lengths
}

#[test]
fn forward_shapes() {
    let cfg = tiny();
    let device = Device::flex();
    let model = init_model(&cfg, 0, &device);
    let set = synthetic_set(2, 6);
    let (input, actions) = batch_input(
        &set,
        &[(0, 0), (1, 3), (0, 5)],
        cfg.window,
        cfg.chunk,
        &device,
    );
    assert_eq!(actions.dims(), [3, 4, ACTION_DIM]);
    assert_eq!(input.proprio.dims(), [3, 4, PROPRIO_DIM]);
    let out = model.forward(input);
    assert_eq!(out.means.dims(), [3, 4, 2, ACTION_DIM]);
    assert_eq!(out.stds.dims(), [3, 4, 2, ACTION_DIM]);
    assert_eq!(out.logits.dims(), [3, 4, 2]);
    let means = to_vec(out.means).unwrap();
    assert!(means.iter().all(|m| m.abs() <= 1.0), "tanh means");
    assert!(to_vec(out.stds).unwrap().iter().all(|&s| s >= 1e-4_f32));
}

#[test]
fn the_last_step_alone_is_the_last_step_of_the_whole_window() {
    let cfg = ModelConfig {
        chunk: 2,
        gripper_head: true,
        ..tiny()
    };
    let device = Device::flex();
    let model = init_model(&cfg, 5, &device);
    let set = synthetic_set(2, 6);
    let (input, _) = batch_input(&set, &[(0, 0), (1, 3), (0, 5)], 4, 2, &device);
    let whole = model.forward(input.clone());
    let last = model.forward_last(input);
    // Rows 6..8 of the window's 4 x 2 predictions are its last step's.
    let [b, _, k, a] = whole.means.dims();
    assert_eq!(last.means.dims(), [b, 2, k, a]);
    let tail4 = |x: Tensor<4>| to_vec(x.slice([0..b, 6..8, 0..k, 0..a])).unwrap();
    assert_eq!(to_vec(last.means).unwrap(), tail4(whole.means));
    assert_eq!(to_vec(last.stds).unwrap(), tail4(whole.stds));
    assert_eq!(
        to_vec(last.logits).unwrap(),
        to_vec(whole.logits.slice([0..b, 6..8, 0..k])).unwrap()
    );
    let (Some(whole_g), Some(last_g)) = (whole.gripper, last.gripper) else {
        panic!("a gripper head");
    };
    assert_eq!(
        to_vec(last_g).unwrap(),
        to_vec(whole_g.slice([0..b, 6..8])).unwrap()
    );
}

#[test]
fn a_chunked_model_predicts_the_next_actions_of_every_step() {
    let cfg = ModelConfig { chunk: 3, ..tiny() };
    let device = Device::flex();
    let model = init_model(&cfg, 0, &device);
    let set = synthetic_set(2, 6);
    // Window 4 from step 1 of a 6-step demo: steps 1..=4, each followed by
    // its next three actions, the last one repeating past the end.
    let (input, actions) = batch_input(&set, &[(1, 1)], cfg.window, cfg.chunk, &device);
    assert_eq!(actions.dims(), [1, 12, ACTION_DIM]);
    let got = to_vec(actions).unwrap();
    let demo = &set.demos[1];
    for p in 0..4 {
        for c in 0..3 {
            let want = demo.actions[(1 + p + c).min(5)];
            let row = &got[(p * 3 + c) * ACTION_DIM..(p * 3 + c + 1) * ACTION_DIM];
            assert_eq!(row, want.as_slice(), "step {p}, chunk entry {c}");
        }
    }
    let out = model.forward(input);
    assert_eq!(out.means.dims(), [1, 12, 2, ACTION_DIM]);
    assert_eq!(out.logits.dims(), [1, 12, 2]);
    assert_eq!(model.chunk(), 3);
}

#[test]
fn temporal_ensembling_averages_every_prediction_for_the_step() {
    use super::rollout::ensemble;
    let a = |x: f64| [x, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut plans = std::collections::VecDeque::new();
    // Step 0: only its own chunk.
    assert_eq!(ensemble(&mut plans, vec![a(1.0), a(2.0), a(3.0)]), a(1.0));
    // Step 1: entry 1 of the chunk of step 0 and entry 0 of its own.
    assert_eq!(
        ensemble(&mut plans, vec![a(10.0), a(20.0), a(30.0)]),
        a(6.0)
    );
    // Step 2: 3.0, 20.0 and 100.0.
    assert_eq!(
        ensemble(&mut plans, vec![a(100.0), a(0.0), a(0.0)]),
        a(41.0)
    );
    // Step 3: the chunk of step 0 has run out.
    assert_eq!(
        ensemble(&mut plans, vec![a(-1.0), a(0.0), a(0.0)]),
        a(29.0 / 3.0)
    );
    assert_eq!(plans.len(), 3);
    // A chunk of one is the prediction itself.
    let mut one = std::collections::VecDeque::new();
    assert_eq!(ensemble(&mut one, vec![a(0.5)]), a(0.5));
    assert_eq!(ensemble(&mut one, vec![a(0.7)]), a(0.7));
}

#[test]
fn a_chunked_policy_trains_rolls_out_and_keeps_its_chunk_in_the_checkpoint() {
    let cfg = ModelConfig {
        chunk: 4,
        object_dim: 10 * super::features::OBJECT_DIM,
        ..tiny()
    };
    let set = rollout_sized_set(&cfg);
    let config = TrainConfig {
        budget: super::training::Budget::Epochs(20),
        batch_size: 8,
        lr: 3e-3,
        lr_min: 3e-4,
        ..TrainConfig::default()
    };
    let out = train(&set, &cfg, &config, None, &Device::flex(), None, |_| {}).unwrap();
    let (first, last) = (out.curve[0].loss, out.curve.last().unwrap().loss);
    assert!(last < first - 1.0, "loss went from {first} to {last}");
    let bytes = out.checkpoint.to_bytes();
    let back = Checkpoint::from_bytes(&bytes).unwrap();
    assert_eq!(back.model.chunk, 4);
    let device = Device::flex();
    let model = back.build(&device).unwrap();
    // Six steps: the ensemble fills past one chunk of four.
    assert_eq!(short_rollouts(&model, &back.model, "milk", 6), [6, 6]);
    // A checkpoint of one action per step does not name the chunk: its
    // bytes are what they were before chunks existed.
    let plain = Checkpoint::from_model(&init_model(&tiny(), 0, &device), &tiny()).unwrap();
    let text = String::from_utf8_lossy(&plain.to_bytes()).into_owned();
    assert!(!text.contains("\"chunk\""));
}

#[test]
fn a_model_of_relative_object_features_rolls_out_on_live_observations() {
    let cfg = tiny().with_relative_objects(true);
    assert_eq!(cfg.object_dim, 10 * super::features::RELATIVE_OBJECT_DIM);
    let model = init_model(&cfg, 1, &Device::flex());
    assert_eq!(short_rollouts(&model, &cfg, "butter", 3), [3, 3]);
    let ckpt = Checkpoint::from_model(&model, &cfg).unwrap();
    assert!(
        Checkpoint::from_bytes(&ckpt.to_bytes())
            .unwrap()
            .model
            .relative_objects
    );
}

#[test]
fn padded_windows_start_before_the_demo_with_its_first_step_repeated() {
    let device = Device::flex();
    let mut set = synthetic_set(1, 6);
    let plain = set.windows();
    set.pad_start = 3;
    let padded = set.windows();
    assert_eq!((plain.len(), padded.len()), (6, 9));
    // Window 1 with three padded steps begins two steps before the demo:
    // steps 0, 0, 0, 1.
    let (input, actions) = batch_input(&set, &[(0, 1)], 4, 1, &device);
    let proprio = to_vec(input.proprio).unwrap();
    let demo = &set.demos[0];
    for (p, step) in [0, 0, 0, 1].into_iter().enumerate() {
        assert_eq!(
            proprio[p * PROPRIO_DIM..(p + 1) * PROPRIO_DIM],
            demo.steps[step].proprio,
            "position {p}"
        );
    }
    let acts = to_vec(actions).unwrap();
    assert_eq!(acts[3 * ACTION_DIM..4 * ACTION_DIM], demo.actions[1]);
    // The window size follows the model: a window of 4 pads 3.
    let cfg = ModelConfig {
        pad_start: true,
        ..tiny()
    };
    assert_eq!(cfg.start_padding(), 3);
    assert_eq!(tiny().start_padding(), 0);
}

#[test]
fn mixture_log_likelihood_matches_a_hand_computation() {
    let device = Device::flex();
    // Two modes, weights softmax([0, ln 3]) = (0.25, 0.75).
    let means: Vec<f32> = (0..14).map(|i| if i < 7 { 0.0 } else { 0.5 }).collect();
    let stds: Vec<f32> = (0..14).map(|i| if i < 7 { 1.0 } else { 0.5 }).collect();
    let out = GmmOutput {
        means: Tensor::from_data(TensorData::new(means, [1, 1, 2, 7]), &device),
        stds: Tensor::from_data(TensorData::new(stds, [1, 1, 2, 7]), &device),
        logits: Tensor::from_data(TensorData::new(vec![0.0f32, 3f32.ln()], [1, 1, 2]), &device),
        gripper: None,
    };
    let a = 0.2f64;
    let actions = Tensor::from_data(TensorData::new(vec![a as f32; 7], [1, 1, 7]), &device);
    let got = f64::from(to_vec(out.log_prob(actions)).unwrap()[0]);
    let log_n = |x: f64, m: f64, s: f64| {
        -0.5 * ((x - m) / s).powi(2) - s.ln() - 0.5 * std::f64::consts::TAU.ln()
    };
    let l1 = 7.0 * log_n(a, 0.0, 1.0) + 0.25f64.ln();
    let l2 = 7.0 * log_n(a, 0.5, 0.5) + 0.75f64.ln();
    let max = l1.max(l2);
    let want = max + ((l1 - max).exp() + (l2 - max).exp()).ln();
    assert!((got - want).abs() < 1e-4, "got {got}, want {want}");
}

#[test]
fn the_mask_blocks_the_future_and_only_the_future() {
    let device = Device::flex();
    let mask = to_bool(block_causal_mask(3, 2, &device));
    // Token 0 (step 0) sees tokens 0-1, not 2-5; token 3 (step 1) sees 0-3.
    assert_eq!(&mask[0..6], &[false, false, true, true, true, true]);
    assert_eq!(
        &mask[3 * 6..4 * 6],
        &[false, false, false, false, true, true]
    );

    // Changing a later step never changes an earlier step's output.
    let cfg = tiny();
    let model = init_model(&cfg, 1, &device);
    let set = synthetic_set(1, 8);
    let (input, _) = batch_input(&set, &[(0, 0)], cfg.window, cfg.chunk, &device);
    let before = model.forward(input.clone()).means;
    let mut proprio = to_vec(input.proprio.clone()).unwrap();
    for v in &mut proprio[2 * PROPRIO_DIM..3 * PROPRIO_DIM] {
        *v += 1.0; // step 2 of 4
    }
    let changed = PolicyInput {
        proprio: Tensor::from_data(TensorData::new(proprio, [1, 4, PROPRIO_DIM]), &device),
        ..input
    };
    let after = model.forward(changed).means;
    let per_step = 2 * ACTION_DIM;
    let (b, a) = (to_vec(before).unwrap(), to_vec(after).unwrap());
    assert_eq!(
        &b[..2 * per_step],
        &a[..2 * per_step],
        "steps 0 and 1 must not see step 2"
    );
    assert_ne!(
        &b[2 * per_step..],
        &a[2 * per_step..],
        "steps 2 and 3 must see step 2"
    );
}

fn to_bool(t: Tensor<2, Bool>) -> Vec<bool> {
    t.into_data()
        .convert::<bool>()
        .try_into_vec::<bool>()
        .unwrap()
}

/// The tiny model's training config: batch 8, lr 3e-3 to 3e-4.
pub(super) fn quick_config(seed: u64, budget: super::training::Budget) -> TrainConfig {
    TrainConfig {
        budget,
        batch_size: 8,
        lr: 3e-3,
        lr_min: 3e-4,
        seed,
        ..TrainConfig::default()
    }
}

/// Trains the tiny model on the synthetic set under `config`.
fn train_tiny(config: &TrainConfig) -> super::training::TrainOutcome {
    train(
        &synthetic_set(4, 12),
        &tiny(),
        config,
        None,
        &Device::flex(),
        None,
        |_| {},
    )
    .unwrap()
}

fn quick_train(seed: u64, epochs: usize) -> super::training::TrainOutcome {
    train_tiny(&quick_config(
        seed,
        super::training::Budget::Epochs(epochs as u32),
    ))
}

#[test]
fn loss_decreases_on_a_tiny_dataset() {
    let out = quick_train(0, 30);
    let first = out.curve[0].loss;
    let last = out.curve.last().unwrap().loss;
    assert!(last < first - 1.0, "loss went from {first} to {last}");
}

#[test]
fn same_seed_same_curve_and_bytes_other_seed_other_bytes() {
    let a = quick_train(5, 3);
    let b = quick_train(5, 3);
    let losses =
        |o: &super::training::TrainOutcome| o.curve.iter().map(|e| e.loss).collect::<Vec<_>>();
    assert_eq!(losses(&a), losses(&b));
    assert_eq!(a.checkpoint.to_bytes(), b.checkpoint.to_bytes());
    let c = quick_train(6, 3);
    assert_ne!(a.checkpoint.to_bytes(), c.checkpoint.to_bytes());
}

/// Every later numerics computes the model of numerics 1 in another order
/// (and numerics 3 with another erf and exp, equal to a few units in the
/// last place): the same training under each gives losses equal to float
/// rounding and other checkpoint bytes (that numerics 1 gives the bytes of the builds before
/// numerics versions is checked against such a build: docs/policy.md),
/// except where a numerics changes only what evaluations compute (6): the
/// bytes of the one before.
#[test]
fn the_numerics_change_the_order_of_the_arithmetic_not_the_model() {
    let run = |numerics| {
        train_tiny(&TrainConfig {
            numerics,
            ..quick_config(5, super::training::Budget::Epochs(3))
        })
    };
    let first = run(Numerics::FIRST);
    let mut bytes = vec![first.checkpoint.to_bytes()];
    for numerics in (2..=Numerics::CURRENT.0).map(Numerics) {
        let later = run(numerics);
        for (a, b) in first.curve.iter().zip(&later.curve) {
            assert!(
                (a.loss - b.loss).abs() < 1e-4 * a.loss.abs().max(1.0),
                "numerics {numerics}, epoch {}: {} against {}",
                a.epoch,
                a.loss,
                b.loss
            );
        }
        let later = later.checkpoint.to_bytes();
        if numerics.changes_training() {
            assert!(
                !bytes.contains(&later),
                "numerics {numerics}: the bytes of an earlier one"
            );
        } else {
            assert_eq!(bytes.last(), Some(&later), "numerics {numerics}");
        }
        bytes.push(later);
    }
    assert_eq!(
        first.checkpoint.to_bytes(),
        run(Numerics::FIRST).checkpoint.to_bytes()
    );
}

#[test]
fn checkpoints_round_trip_and_refuse_what_does_not_fit() {
    let device = Device::flex();
    let cfg = tiny();
    let model = init_model(&cfg, 2, &device);
    let ckpt = Checkpoint::from_model(&model, &cfg).unwrap();
    let bytes = ckpt.to_bytes();
    let back = Checkpoint::from_bytes(&bytes).unwrap();
    assert_eq!(back, ckpt);
    // The rebuilt model computes exactly what the original did.
    let rebuilt = back.build(&device).unwrap();
    let set = synthetic_set(1, 5);
    let (input, _) = batch_input(&set, &[(0, 1)], cfg.window, cfg.chunk, &device);
    assert_eq!(
        to_vec(model.forward(input.clone()).means).unwrap(),
        to_vec(rebuilt.forward(input).means).unwrap()
    );
    assert_eq!(
        Checkpoint::from_model(&rebuilt, &cfg).unwrap().to_bytes(),
        bytes
    );

    // Into another config: a clear error naming both.
    let other = ModelConfig {
        embed: 32,
        ..cfg.clone()
    };
    let err = back
        .load_into(init_model(&other, 0, &device), &other)
        .unwrap_err();
    assert!(
        matches!(err, CheckpointError::ConfigMismatch { .. }),
        "{err}"
    );
    // Damaged bytes.
    assert!(matches!(
        Checkpoint::from_bytes(b"garbage"),
        Err(CheckpointError::Magic)
    ));
    assert!(matches!(
        Checkpoint::from_bytes(&bytes[..bytes.len() - 3]),
        Err(CheckpointError::Truncated(_))
    ));
    let mut wrong_version = bytes.clone();
    wrong_version[8] = 99;
    assert!(matches!(
        Checkpoint::from_bytes(&wrong_version),
        Err(CheckpointError::Version { found: 99, .. })
    ));
}

fn with_images(mut set: TrainingSet, side: usize) -> TrainingSet {
    let mut rng = ata_common::rng::Rng::new(9);
    for demo in &mut set.demos {
        for step in &mut demo.steps {
            step.images = (0..2)
                .map(|_| {
                    (0..side * side * 3)
                        .map(|_| (rng.next_u64() & 0xFF) as u8)
                        .collect()
                })
                .collect();
        }
    }
    set
}

#[test]
fn camera_tokens_join_the_window_and_respect_the_mask() {
    let cfg = ModelConfig {
        images: crate::sim::ImageObs::Rgb,
        ..tiny()
    };
    let device = Device::flex();
    let model = init_model(&cfg, 3, &device);
    let set = with_images(synthetic_set(1, 6), 8);
    let (input, _) = batch_input(&set, &[(0, 0)], cfg.window, cfg.chunk, &device);
    assert_eq!(input.images.len(), 2);
    assert_eq!(input.images[0].dims(), [4, 3, 8, 8]);
    let before = to_vec(model.forward(input.clone()).means).unwrap();
    // Change step 2's agentview image only.
    let mut pixels = to_vec(input.images[0].clone()).unwrap();
    for v in &mut pixels[2 * 3 * 64..3 * 3 * 64] {
        *v = 1.0 - *v;
    }
    let mut images = input.images.clone();
    images[0] = Tensor::from_data(TensorData::new(pixels, [4, 3, 8, 8]), &device);
    let after = to_vec(model.forward(PolicyInput { images, ..input }).means).unwrap();
    let per_step = 2 * ACTION_DIM;
    assert_eq!(&before[..2 * per_step], &after[..2 * per_step]);
    assert_ne!(
        &before[2 * per_step..3 * per_step],
        &after[2 * per_step..3 * per_step]
    );

    // It trains, and a model without cameras refuses image data.
    let config = TrainConfig {
        budget: super::training::Budget::Epochs(2),
        batch_size: 4,
        ..TrainConfig::default()
    };
    let out = train(&set, &cfg, &config, None, &device, None, |_| {}).unwrap();
    assert!(out.curve.iter().all(|e| e.loss.is_finite()));
    let err = train(&set, &tiny(), &config, None, &device, None, |_| {}).unwrap_err();
    assert!(err.to_string().contains("camera images"), "{err}");
}

#[test]
fn rollouts_render_what_an_image_model_reads() {
    let cfg = ModelConfig {
        images: crate::sim::ImageObs::Rgb,
        object_dim: 10 * super::features::OBJECT_DIM,
        instruction_dim: 8,
        ..tiny()
    };
    let model = init_model(&cfg, 4, &Device::flex());
    assert_eq!(short_rollouts(&model, &cfg, "milk", 3), [3, 3]);
}

/// Sum over parameters of the element-wise product of two gradients.
struct GradDot<'a> {
    a: &'a burn::optim::GradientsParams,
    b: &'a burn::optim::GradientsParams,
    total: f64,
}

impl burn::module::ModuleVisitor for GradDot<'_> {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        if let (Some(x), Some(y)) = (self.a.get::<D>(param.id), self.b.get::<D>(param.id)) {
            self.total += f64::from(to_vec((x * y).sum()).unwrap()[0]);
        }
    }
}

fn all_window_grads(
    model: &super::model::BcTransformer,
    set: &TrainingSet,
    window: usize,
    device: &Device,
) -> burn::optim::GradientsParams {
    let (input, actions) = batch_input(set, &set.windows(), window, 1, device);
    let loss = model.forward(input).nll(actions);
    burn::optim::GradientsParams::from_grads(loss.backward(), model)
}

/// A method of `kind` on every parameter, with the NLL.
fn method(
    kind: ata_common::protocol::jobs::AffinityKind,
) -> ata_common::protocol::jobs::AffinityMethod {
    ata_common::protocol::jobs::AffinityMethod {
        name: "m".into(),
        kind,
        params: ata_common::protocol::jobs::ParamSubset::All,
        loss: ata_common::protocol::jobs::AffinityLoss::Nll,
    }
}

#[test]
fn lookahead_matches_the_hand_computed_first_order_step() {
    use super::affinity::{affinity_row, mean_nll};
    use ata_common::protocol::jobs::{AffinityKind, LookaheadData, LookaheadOptimizer};
    // One SGD step of size alpha on the source moves the target's loss by
    // -alpha * (g_source . g_target) to first order: computed here by hand
    // from the two gradients, and compared with the look-ahead's L_after.
    let cfg = tiny();
    let device = Device::flex();
    let ad = device.clone().autodiff();
    let ckpt = Checkpoint::from_model(&init_model(&cfg, 3, &ad), &cfg).unwrap();
    let source = synthetic_set(2, 6);
    let target = synthetic_set(3, 5);
    let model = ckpt.build(&ad).unwrap();
    let g_source = all_window_grads(&model, &source, cfg.window, &ad);
    let g_target = all_window_grads(&model, &target, cfg.window, &ad);
    let mut dot = GradDot {
        a: &g_source,
        b: &g_target,
        total: 0.0,
    };
    model.visit(&mut dot);
    assert!(
        dot.total.abs() > 1e-6,
        "gradients are not orthogonal: {}",
        dot.total
    );
    // A step that moves the loss by about 0.01.
    let alpha = 0.01 / dot.total.abs();
    let one_step = method(AffinityKind::Lookahead {
        data: LookaheadData::Full,
        steps: 1,
        step_size: alpha,
        optimizer: LookaheadOptimizer::Sgd,
    });
    let targets = std::slice::from_ref(&target);
    let row = affinity_row(
        &ckpt,
        &source,
        targets,
        &one_step,
        10_000,
        0,
        Numerics::CURRENT,
        &device,
    )
    .unwrap();
    let cell = &row[0];
    let before = mean_nll(&ckpt.build(&device).unwrap(), cfg.window, &target, &device).unwrap();
    assert!((cell.loss_before - before).abs() < 1e-6);
    let after = cell.loss_after.unwrap();
    let moved = cell.loss_before - after;
    let expected = alpha * dot.total;
    assert!(
        (moved - expected).abs() < 0.1 * expected.abs(),
        "look-ahead moved the loss by {moved}, the first-order prediction is {expected} (L_after {after})"
    );

    // TAG's form takes the same step along the full-data gradient: its
    // score is the drop divided by the step, and in this linear regime the
    // drop at half the step is half the drop.
    let tag = method(AffinityKind::Tag {
        data: LookaheadData::Full,
        step_size: alpha,
    });
    let t = &affinity_row(
        &ckpt,
        &source,
        targets,
        &tag,
        10_000,
        0,
        Numerics::CURRENT,
        &device,
    )
    .unwrap()[0];
    let by_hand = dot.total / before.abs();
    assert!(
        (t.sign_safe - by_hand).abs() < 0.1 * by_hand.abs(),
        "TAG {} vs g_s . g_t / |L| = {by_hand}",
        t.sign_safe
    );
    let linearity = t.linearity.unwrap();
    assert!((linearity - 1.0).abs() < 0.05, "linearity {linearity}");

    // The cosine is the two gradients' cosine.
    let norm = |g| {
        let mut d = GradDot {
            a: g,
            b: g,
            total: 0.0,
        };
        model.visit(&mut d);
        d.total.sqrt()
    };
    let cos_by_hand = dot.total / (norm(&g_source) * norm(&g_target));
    let cosine = method(AffinityKind::Cosine {
        data: LookaheadData::Full,
    });
    let c = &affinity_row(
        &ckpt,
        &source,
        targets,
        &cosine,
        10_000,
        0,
        Numerics::CURRENT,
        &device,
    )
    .unwrap()[0];
    assert!(
        (c.sign_safe - cos_by_hand).abs() < 1e-4,
        "{} vs {cos_by_hand}",
        c.sign_safe
    );
    assert_eq!(c.loss_after, None);

    // Same inputs, same row; sampled trajectories follow the seed.
    let again = affinity_row(
        &ckpt,
        &source,
        targets,
        &one_step,
        10_000,
        0,
        Numerics::CURRENT,
        &device,
    )
    .unwrap();
    assert_eq!(row, again);
    let sampled = method(AffinityKind::Lookahead {
        data: LookaheadData::Sampled { trajectories: 1 },
        optimizer: LookaheadOptimizer::Adam,
        step_size: 1e-3,
        steps: 2,
    });
    let a = affinity_row(
        &ckpt,
        &source,
        targets,
        &sampled,
        10_000,
        0,
        Numerics::CURRENT,
        &device,
    )
    .unwrap();
    let b = affinity_row(
        &ckpt,
        &source,
        targets,
        &sampled,
        10_000,
        0,
        Numerics::CURRENT,
        &device,
    )
    .unwrap();
    assert_eq!(a, b);
    assert!(a[0].loss_after.is_some_and(f64::is_finite));
}

#[test]
fn the_trunk_subset_steps_only_trunk_weight_matrices() {
    use super::affinity::{affinity_row, subset_ids};
    use ata_common::protocol::jobs::{
        AffinityKind, LookaheadData, LookaheadOptimizer, ParamSubset,
    };
    let cfg = tiny();
    let device = Device::flex();
    let model = init_model(&cfg, 3, &device);
    let all = subset_ids(&model, ParamSubset::All);
    let trunk = subset_ids(&model, ParamSubset::TrunkWeights);
    // Every parameter tensor is in `all`; the trunk's are the 2-D weights
    // of the input projections and the blocks: 3 inputs + 4 per block.
    assert!(trunk.len() < all.len());
    assert_eq!(trunk.len(), 3 + 4 * cfg.layers, "{trunk:?}");
    // A look-ahead on the trunk leaves the action head as it was: with a
    // huge step, a different loss after than a look-ahead on everything.
    let ckpt =
        Checkpoint::from_model(&init_model(&cfg, 3, &device.clone().autodiff()), &cfg).unwrap();
    let source = synthetic_set(2, 6);
    let target = synthetic_set(3, 5);
    let kind = AffinityKind::Lookahead {
        data: LookaheadData::Full,
        steps: 1,
        step_size: 0.1,
        optimizer: LookaheadOptimizer::Sgd,
    };
    let on = |params| {
        let m = ata_common::protocol::jobs::AffinityMethod {
            params,
            ..method(kind.clone())
        };
        affinity_row(
            &ckpt,
            &source,
            std::slice::from_ref(&target),
            &m,
            10_000,
            0,
            Numerics::CURRENT,
            &device,
        )
        .unwrap()[0]
            .loss_after
            .unwrap()
    };
    assert_ne!(on(ParamSubset::All), on(ParamSubset::TrunkWeights));
}

#[test]
fn affinity_scores_and_the_sign_of_the_loss() {
    use super::affinity::{paper_score, sign_safe_score};
    // A helpful source lowers the loss: both scores positive for a positive loss.
    assert!((paper_score(2.0, 1.5) - 0.25).abs() < 1e-12);
    assert!((sign_safe_score(2.0, 1.5) - 0.25).abs() < 1e-12);
    // A negative NLL flips the paper's ratio; the sign-safe score does not flip.
    assert!(paper_score(-2.0, -2.5) < 0.0);
    assert!((sign_safe_score(-2.0, -2.5) - 0.25).abs() < 1e-12);
}

#[test]
fn sampled_demos_are_k_distinct_and_follow_the_seed() {
    use super::affinity::sample_demos;
    let set = synthetic_set(5, 3);
    let a = sample_demos(&set, 2, 7);
    assert_eq!(a.demos.len(), 2);
    assert_ne!(a.demos[0], a.demos[1]);
    assert_eq!(a, sample_demos(&set, 2, 7));
    assert_eq!(sample_demos(&set, 9, 7).demos.len(), 5);
}

#[test]
fn the_weight_average_is_the_hand_computed_average_of_every_step() {
    let run = |ema: Option<f32>| {
        train_tiny(&TrainConfig {
            snapshots: (1..=6).map(|k| f64::from(k) / 6.0).collect(),
            ema,
            ..quick_config(3, super::training::Budget::Steps(6))
        })
    };
    let plain = run(None);
    let averaged = run(Some(0.5));
    // The average does not change the training, only what is kept.
    let losses =
        |o: &super::training::TrainOutcome| o.curve.iter().map(|e| e.loss).collect::<Vec<_>>();
    assert_eq!(losses(&plain), losses(&averaged));
    assert_eq!(plain.snapshots.len(), 6);
    assert_eq!(plain.checkpoint.to_bytes(), plain.snapshots[5].to_bytes());
    // By hand: the first step's weights, then each step's blended in with
    // the warmed-up decay min(0.5, (1 + t) / (10 + t)).
    let mut expected = plain.snapshots[0].clone();
    for (t, weights) in plain.snapshots.iter().enumerate().skip(1) {
        let t = t as f32;
        expected
            .blend_towards(weights, 0.5_f32.min((1.0 + t) / (10.0 + t)))
            .unwrap();
    }
    assert_eq!(averaged.checkpoint.to_bytes(), expected.to_bytes());
    assert_ne!(averaged.checkpoint.to_bytes(), plain.checkpoint.to_bytes());
}

#[test]
fn blending_checkpoints_moves_each_weight_by_the_decay() {
    let mut a = quick_train(1, 1).checkpoint;
    let b = quick_train(2, 1).checkpoint;
    let (a0, b0) = (a.clone(), b.clone());
    a.blend_towards(&b, 0.25).unwrap();
    let values = |c: &super::checkpoint::Checkpoint| c.weights().to_vec();
    for ((x, x0), y0) in values(&a).iter().zip(values(&a0)).zip(values(&b0)) {
        assert!((x - (0.25 * x0 + 0.75 * y0)).abs() < 1e-6);
    }
}

#[test]
fn a_gripper_head_adds_the_log_likelihood_of_closing_to_the_motions() {
    let device = Device::flex();
    let cfg = ModelConfig {
        gripper_head: true,
        ..tiny()
    };
    assert_eq!(cfg.mixture_dim(), ACTION_DIM - 1);
    // One mode of the six motion dims, and gripper logits ln 3 (closing
    // with probability 0.75) at step 0 and -ln 3 at step 1.
    let out = GmmOutput {
        means: Tensor::from_data(TensorData::new(vec![0.1f32; 12], [1, 2, 1, 6]), &device),
        stds: Tensor::from_data(TensorData::new(vec![0.5f32; 12], [1, 2, 1, 6]), &device),
        logits: Tensor::from_data(TensorData::new(vec![0.0f32; 2], [1, 2, 1]), &device),
        gripper: Some(Tensor::from_data(
            TensorData::new(vec![3f32.ln(), -(3f32.ln())], [1, 2]),
            &device,
        )),
    };
    // Both steps close the gripper (1.0): likelihoods 0.75 and 0.25.
    let mut acts = vec![0.3f32; 14];
    acts[6] = 1.0;
    acts[13] = 1.0;
    let actions = Tensor::from_data(TensorData::new(acts, [1, 2, 7]), &device);
    let got = to_vec(out.log_prob(actions.clone())).unwrap();
    let log_n = |x: f64, m: f64, s: f64| {
        -0.5 * ((x - m) / s).powi(2) - s.ln() - 0.5 * std::f64::consts::TAU.ln()
    };
    let motion = 6.0 * log_n(0.3, 0.1, 0.5);
    for (g, p) in got.iter().zip([0.75f64, 0.25]) {
        let want = motion + p.ln();
        assert!((f64::from(*g) - want).abs() < 1e-4, "got {g}, want {want}");
    }
    // The bounded loss: the motion's squared error plus that of the
    // expected gripper action, 2 * 0.75 - 1 = 0.5 (and -0.5), from 1.
    let mse = f64::from(to_vec(out.mode_squared_error(actions)).unwrap()[0]);
    let want = 6.0 * 0.2f64.powi(2) + (0.25 + 2.25) / 2.0;
    assert!((mse - want).abs() < 1e-5, "got {mse}, want {want}");
}

#[test]
fn a_gripper_head_trains_acts_its_decision_and_is_written_only_when_on() {
    use super::gmm::{ActionMixture, Sampling};
    let cfg = ModelConfig {
        gripper_head: true,
        object_dim: 10 * super::features::OBJECT_DIM,
        ..tiny()
    };
    let mut set = rollout_sized_set(&cfg);
    for demo in &mut set.demos {
        // The gripper closes in the second half of each demo.
        for (t, a) in demo.actions.iter_mut().enumerate() {
            a[6] = if t >= 6 { 1.0 } else { -1.0 };
        }
    }
    let out = train(
        &set,
        &cfg,
        &quick_config(0, super::training::Budget::Epochs(120)),
        None,
        &Device::flex(),
        None,
        |_| {},
    )
    .unwrap();
    let back = Checkpoint::from_bytes(&out.checkpoint.to_bytes()).unwrap();
    assert!(back.model.gripper_head);
    let device = Device::flex();
    let model = back.build(&device).unwrap();
    let (input, _) = batch_input(&set, &[(0, 0), (0, 8)], cfg.window, 1, &device);
    let pred = model.forward(input);
    assert_eq!(pred.means.dims(), [2, 4, 2, 6]);
    let logits = to_vec(pred.gripper.unwrap()).unwrap();
    // The last step of each window: open at step 3, closed at step 11.
    assert!(logits[3] < 0.0 && logits[7] > 0.0, "{logits:?}");
    assert_eq!(short_rollouts(&model, &back.model, "milk", 3), [3, 3]);
    // Acting it: the head's sign, whatever the modes' unused seventh dim.
    let mix = |gripper| ActionMixture {
        means: vec![[0.5; 7]],
        stds: vec![[0.1; 7]],
        logits: vec![0.0],
        gripper,
    };
    let mut rng = Rng::new(0);
    assert_eq!(mix(Some(-0.2)).sample(&mut rng, Sampling::Mode)[6], -1.0);
    assert_eq!(mix(Some(0.2)).sample(&mut rng, Sampling::Mean)[6], 1.0);
    assert_eq!(mix(None).sample(&mut rng, Sampling::Mode)[6], 0.5);
    let closed = (0..400)
        .filter(|_| mix(Some(3f32.ln())).sample(&mut rng, Sampling::Full)[6] > 0.0)
        .count();
    assert!(
        (260..340).contains(&closed),
        "{closed}/400 closed at p = 0.75"
    );
    let plain = Checkpoint::from_model(&init_model(&tiny(), 0, &device), &tiny()).unwrap();
    let text = String::from_utf8_lossy(&plain.to_bytes()).into_owned();
    assert!(!text.contains("gripper_head"));
}

#[test]
fn rollouts_stepped_on_many_threads_are_those_stepped_on_one() {
    use crate::policy::gmm::Sampling;
    use crate::policy::rollout::{EvalSpec, evaluate_recorded};
    use crate::sim::{SuiteConfig, SuiteModel, Task};
    let cfg = ModelConfig {
        object_dim: 10 * super::features::OBJECT_DIM,
        ..tiny()
    };
    let device = Device::flex();
    let model = init_model(&cfg, 3, &device);
    let suite = SuiteModel::new().unwrap();
    let suite_config = SuiteConfig {
        horizon: 25,
        ..SuiteConfig::default()
    };
    // Sampling the full mixture: every episode moves its own way. A batch
    // of 12 is two forwards (10 and 2 environments), run concurrently on
    // three threads, then one episode alone.
    let batch = crate::policy::rollout::ENVS_PER_FORWARD + 2;
    let spec = EvalSpec {
        trials: 13,
        batch: batch as u32,
        record: 13,
        sampling: Sampling::Full,
        seed: 9,
    };
    let task = Task::from_name("butter").unwrap();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            evaluate_recorded(&model, &cfg, &device, &suite, &suite_config, task, &spec).unwrap()
        })
    };
    let (one, one_scenes) = run(1);
    let (many, many_scenes) = run(3);
    assert_eq!(one, many);
    assert_eq!(one_scenes.len(), 13);
    for (a, b) in one_scenes.iter().zip(&many_scenes) {
        assert_eq!(a.scene.len(), b.scene.len());
        assert!(a.scene == b.scene, "trial {} moved otherwise", a.trial);
    }
    // The episodes differ from one another: the comparison sees motion.
    assert!(one_scenes[0].scene != one_scenes[1].scene);
}

#[test]
fn a_mode_is_never_narrower_than_its_floor_and_the_floor_is_written_only_when_set() {
    let device = Device::flex();
    let wide = ModelConfig {
        min_std: 0.05,
        ..tiny()
    };
    let ckpt = Checkpoint::from_model(&init_model(&wide, 0, &device), &wide).unwrap();
    let back = Checkpoint::from_bytes(&ckpt.to_bytes()).unwrap();
    assert_eq!(back.model.min_std, 0.05);
    let set = synthetic_set(2, 12);
    let (input, _) = batch_input(&set, &[(0, 0), (1, 2)], wide.window, 1, &device);
    let floor = |cfg: &ModelConfig| {
        let model = init_model(cfg, 0, &device);
        let stds = to_vec(model.forward(input.clone()).stds).unwrap();
        stds.iter().copied().fold(f32::INFINITY, f32::min)
    };
    // The same weights (seed 0): only the floor moves the scales.
    let (narrow, floored) = (floor(&tiny()), floor(&back.model));
    assert!(floored >= 0.05, "{floored}");
    assert!(
        (floored - narrow - (0.05 - 1e-4) as f32).abs() < 1e-5,
        "{narrow} {floored}"
    );
    let plain = Checkpoint::from_model(&init_model(&tiny(), 0, &device), &tiny()).unwrap();
    assert!(!String::from_utf8_lossy(&plain.to_bytes()).contains("min_std"));
}
