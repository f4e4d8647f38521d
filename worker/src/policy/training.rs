//! Training: AdamW with a cosine schedule and global-norm clipping, batches
//! of windows over every time step of every demonstration, optional
//! per-epoch closed-loop evaluation with keep-the-best.

use std::time::Instant;

use ata_common::rng::Rng;
use ata_common::seed::derive_seed;
use burn::module::{ModuleVisitor, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::checkpoint::Checkpoint;
use super::config::{ModelConfig, TrainConfig};
use super::features::{ACTION_DIM, TrainingSet};
use super::model::{BcTransformer, PolicyInput};
use super::{EvalReport, PolicyError};
pub use ata_common::protocol::jobs::Budget;

/// One epoch of the loss curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochReport {
    pub epoch: usize,
    /// Mean training NLL over the epoch's batches.
    pub loss: f64,
    /// Learning rate at the epoch's last step.
    pub lr: f64,
    pub seconds: f64,
    /// Per-epoch closed-loop evaluation, when asked for.
    pub eval: Option<EvalReport>,
}

/// What a training run produced.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The final model, or with per-epoch evaluation the best candidate's.
    pub checkpoint: Checkpoint,
    /// One entry per epoch; from a checkpoint with evaluation, epoch 0 first
    /// (the unchanged weights).
    pub curve: Vec<EpochReport>,
    /// The epoch kept (1-based; 0 for the unchanged initial checkpoint),
    /// when per-epoch evaluation chose it.
    pub best_epoch: Option<usize>,
    /// The checkpoints at `TrainConfig::snapshots`, in their order.
    pub snapshots: Vec<Checkpoint>,
    /// Training samples (windows) per second, over all epochs.
    pub samples_per_second: f64,
}

/// Per-epoch evaluation: the eval-mode model and the epoch (1-based; 0 for
/// the initial checkpoint).
pub type EpochEval<'a> = dyn FnMut(&BcTransformer, usize) -> Result<EvalReport, PolicyError> + 'a;

/// Progress of a run, for a bar or a log.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub epoch: usize,
    pub epochs: usize,
    pub batch: usize,
    pub batches: usize,
    pub loss: f64,
}

/// Builds a batch of windows `(demo, start)`: the inputs [batch, window,
/// features] and the actions [batch, window * chunk, action], each window
/// step's next `chunk` actions in a row.
pub fn batch_input(
    set: &TrainingSet,
    windows: &[(u32, u32)],
    window: usize,
    chunk: usize,
    device: &Device,
) -> (PolicyInput, Tensor<3>) {
    let b = windows.len();
    // Past the end of a demo, its last step repeats (robomimic's padding);
    // before its start, with `pad_start`, its first step.
    let pad = set.pad_start;
    let steps = windows.iter().flat_map(move |&(d, start)| {
        let demo = &set.demos[d as usize];
        let last = demo.steps.len() - 1;
        (0..window).map(move |p| (demo, (start as usize + p).saturating_sub(pad).min(last)))
    });
    let rows = steps
        .clone()
        .map(|(demo, s)| (set.instructions[demo.task].as_slice(), &demo.steps[s]));
    let input = PolicyInput::from_rows(b, window, rows, device);
    let chunk = chunk.max(1);
    let acts: Vec<f32> = steps
        .flat_map(|(demo, s)| {
            let last = demo.actions.len() - 1;
            (0..chunk).flat_map(move |c| demo.actions[(s + c).min(last)])
        })
        .collect();
    let actions = Tensor::from_data(
        TensorData::new(acts, [b, window * chunk, ACTION_DIM]),
        device,
    );
    (input, actions)
}

/// The epochs (1-based, of `epochs`) evaluated for `points` evenly spaced
/// candidates: every epoch for 0 or more points than epochs; the last
/// epoch always.
pub fn eval_epochs(epochs: usize, points: usize) -> Vec<usize> {
    if points == 0 || points >= epochs {
        return (1..=epochs).collect();
    }
    let mut at: Vec<usize> = (1..=points)
        .map(|i| ((epochs * i) as f64 / points as f64).round() as usize)
        .map(|e| e.clamp(1, epochs))
        .collect();
    at.dedup();
    at
}

/// The learning rate at `step` of `total`: cosine from `lr` to `lr_min`.
pub fn cosine_lr(cfg: &TrainConfig, step: usize, total: usize) -> f64 {
    let frac = step as f64 / total.max(1) as f64;
    cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1.0 + (std::f64::consts::PI * frac).cos())
}

/// Squared L2 norm of all gradients, for global-norm clipping.
struct GradNorm<'a> {
    grads: &'a GradientsParams,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for GradNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.square().sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + s,
                None => s,
            });
        }
    }
}

struct ScaleGrads<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl ModuleVisitor for ScaleGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, g * self.factor);
        }
    }
}

/// Scales `grads` so that their global norm is at most `max_norm`.
fn clip_global_norm(
    model: &BcTransformer,
    grads: &mut GradientsParams,
    max_norm: f64,
) -> Result<(), PolicyError> {
    let mut norm = GradNorm { grads, total: None };
    model.visit(&mut norm);
    let Some(total) = norm.total else {
        return Ok(());
    };
    let n = f64::from(super::to_vec(total)?[0]).sqrt();
    if n > max_norm {
        model.visit(&mut ScaleGrads {
            grads,
            factor: max_norm / (n + 1e-6),
        });
    }
    Ok(())
}

/// One optimiser step on one batch: NLL, backward, global-norm clipping,
/// AdamW. Returns the updated model and the batch's loss.
pub fn train_step(
    model: BcTransformer,
    optim: &mut ModuleOptimizer,
    input: PolicyInput,
    actions: Tensor<3>,
    lr: f64,
    grad_clip_norm: f64,
) -> Result<(BcTransformer, f64), PolicyError> {
    let loss = model.forward(input).nll(actions);
    let loss_value = f64::from(super::to_vec(loss.clone())?[0]);
    let mut grads = GradientsParams::from_grads(loss.backward(), &model);
    clip_global_norm(&model, &mut grads, grad_clip_norm)?;
    Ok((optim.step(lr, model, grads), loss_value))
}

/// A fresh model on `device` (autodiff for training), seeded so the same
/// config and seed give the same initial weights.
pub fn init_model(config: &ModelConfig, seed: u64, device: &Device) -> BcTransformer {
    // The backend's generator is one per process: two models initialised
    // at once (a worker's slots, the tests' threads) would interleave their
    // draws, so the seed and every draw after it happen under one lock.
    static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _init = INIT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    device.seed(derive_seed(seed, &["init"]));
    let model = BcTransformer::new(config, device);
    // Parameters initialise lazily, on first access: touch them all now so
    // their random draws happen here, in traversal order.
    struct Touch;
    impl ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    model.visit(&mut Touch);
    model
}

/// Trains on `set` from `init` (or from scratch). `device` is the plain
/// device; training runs on its autodiff wrapper. `evaluate` (when given)
/// runs after each epoch on an eval-mode copy and decides the kept epoch.
pub fn train(
    set: &TrainingSet,
    model_config: &ModelConfig,
    config: &TrainConfig,
    init: Option<&Checkpoint>,
    device: &Device,
    mut evaluate: Option<&mut EpochEval<'_>>,
    mut progress: impl FnMut(Progress),
) -> Result<TrainOutcome, PolicyError> {
    if config.ema.is_some_and(|d| !(0.0..1.0).contains(&d)) {
        return Err(PolicyError::Config(
            "the weight average's decay must be in [0, 1)".to_owned(),
        ));
    }
    if config.batch_size == 0 {
        return Err(PolicyError::Config(
            "batch_size must be at least 1".to_owned(),
        ));
    }
    if set.object_dim != model_config.object_dim
        || set.instructions[0].len() != model_config.instruction_dim
    {
        return Err(PolicyError::Config(format!(
            "data has {} object and {} instruction features, the model expects {} and {}",
            set.object_dim,
            set.instructions[0].len(),
            model_config.object_dim,
            model_config.instruction_dim
        )));
    }
    let cameras = set.demos[0].steps.first().map_or(0, |s| s.images.len());
    if cameras != model_config.cameras() {
        return Err(PolicyError::Config(format!(
            "data has {cameras} camera images per step, the model reads {}",
            model_config.cameras()
        )));
    }
    let ad = device.clone().autodiff();
    let mut model = init_model(model_config, config.seed, &ad);
    if let Some(ckpt) = init {
        model = ckpt.load_into(model, model_config)?;
    }
    model = model.with_numerics(config.numerics);
    model.seed_dropout(derive_seed(config.seed, &["dropout"]));
    let mut optim = super::adamw::FusedAdamW::init(&config.optimizer);
    let mut windows = set.windows();
    let batches = windows.len().div_ceil(config.batch_size);
    let total_steps = match config.budget {
        Budget::Epochs(e) => batches * e as usize,
        Budget::Steps(s) => s as usize,
    };
    if total_steps == 0 {
        return Err(PolicyError::Config(
            "the budget must be at least one step".to_owned(),
        ));
    }
    let epochs = total_steps.div_ceil(batches);
    let evaluated = eval_epochs(epochs, config.eval_points);
    let snapshot_steps: Vec<usize> = config
        .snapshots
        .iter()
        .map(|f| ((f * total_steps as f64).round() as usize).clamp(1, total_steps))
        .collect();
    let mut snapshots: Vec<Option<Checkpoint>> = vec![None; snapshot_steps.len()];
    let mut step = 0;
    let mut curve = Vec::new();
    let mut best: Option<(f64, usize, Checkpoint)> = None;
    let start = Instant::now();
    // From a checkpoint, the unchanged weights are the first candidate: a
    // fine-tune that only forgets is never kept.
    if init.is_some()
        && let Some(f) = evaluate.as_mut()
    {
        let t = Instant::now();
        let valid = model.valid();
        let loss = super::affinity::mean_nll(&valid, model_config.window, set, device)?;
        let report = f(&valid, 0)?;
        best = Some((
            report.success_rate,
            0,
            Checkpoint::from_model(&model, model_config)?,
        ));
        curve.push(EpochReport {
            epoch: 0,
            loss,
            lr: 0.0,
            seconds: t.elapsed().as_secs_f64(),
            eval: Some(report),
        });
    }
    let mut samples = 0usize;
    // The moving average of the weights, with `config.ema`.
    let mut ema: Option<Checkpoint> = None;
    for epoch in 1..=epochs {
        let epoch_start = Instant::now();
        Rng::new(derive_seed(config.seed, &["shuffle", &epoch.to_string()])).shuffle(&mut windows);
        let mut loss_sum = 0.0;
        let mut lr = config.lr;
        // The last epoch of a step budget is cut short.
        let this_epoch = batches.min(total_steps - step);
        for (i, chunk) in windows
            .chunks(config.batch_size)
            .take(this_epoch)
            .enumerate()
        {
            let (input, actions) =
                batch_input(set, chunk, model_config.window, model_config.chunk, &ad);
            lr = cosine_lr(config, step, total_steps);
            let (next, loss_value) =
                train_step(model, &mut optim, input, actions, lr, config.grad_clip_norm)?;
            model = next;
            if let Some(decay) = config.ema {
                let now = Checkpoint::from_model(&model, model_config)?;
                match ema.as_mut() {
                    None => ema = Some(now),
                    Some(average) => {
                        let t = step as f32;
                        average.blend_towards(&now, decay.min((1.0 + t) / (10.0 + t)))?;
                    }
                }
            }
            step += 1;
            samples += chunk.len();
            loss_sum += loss_value;
            for (at, slot) in snapshot_steps.iter().zip(snapshots.iter_mut()) {
                if *at == step {
                    *slot = Some(Checkpoint::from_model(&model, model_config)?);
                }
            }
            progress(Progress {
                epoch,
                epochs,
                batch: i + 1,
                batches: this_epoch,
                loss: loss_value,
            });
        }
        let eval = match evaluate.as_mut() {
            Some(f) if evaluated.contains(&epoch) => Some(match &ema {
                Some(average) => f(&average.build(device)?, epoch)?,
                None => f(&model.valid(), epoch)?,
            }),
            _ => None,
        };
        if let Some(report) = &eval {
            // Keep the best; on a tie the later epoch, which trained longer.
            if best
                .as_ref()
                .is_none_or(|(rate, _, _)| report.success_rate >= *rate)
            {
                let kept = match &ema {
                    Some(average) => average.clone(),
                    None => Checkpoint::from_model(&model, model_config)?,
                };
                best = Some((report.success_rate, epoch, kept));
            }
        }
        curve.push(EpochReport {
            epoch,
            loss: loss_sum / this_epoch.max(1) as f64,
            lr,
            seconds: epoch_start.elapsed().as_secs_f64(),
            eval,
        });
    }
    let samples_per_second = samples as f64 / start.elapsed().as_secs_f64();
    let (checkpoint, best_epoch) = match (best, ema) {
        (Some((_, epoch, ckpt)), _) => (ckpt, Some(epoch)),
        (None, Some(average)) => (average, None),
        (None, None) => (Checkpoint::from_model(&model, model_config)?, None),
    };
    Ok(TrainOutcome {
        checkpoint,
        curve,
        best_epoch,
        snapshots: snapshots.into_iter().flatten().collect(),
        samples_per_second,
    })
}
