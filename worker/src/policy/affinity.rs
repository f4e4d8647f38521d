//! The TAG look-ahead affinity (the paper's Algorithm 1): how much a few
//! gradient steps on a source task's demonstrations lower each target
//! task's loss.
//!
//! From a checkpoint theta: `L_before[j]` is target j's mean NLL over all
//! its windows (eval mode); a fresh copy of theta takes `steps` optimiser
//! steps of size `step_size` on windows of the source's demonstrations
//! (`k` sampled trajectories, or all of them); `L_after[j]` is measured on
//! that copy. Two scores: the paper's `1 - L_after / L_before`, and the
//! sign-safe `(L_before - L_after) / |L_before|` (the GMM NLL is often
//! negative, which flips the paper's ratio).
//!
//! The look-ahead runs without dropout: it measures the gradient's effect,
//! and a dropout mask per step would only add noise to that measurement.

use burn::optim::{AdamConfig, GradientsParams, SgdConfig};
use burn::prelude::*;

use super::features::TrainingSet;
use super::model::BcTransformer;
use super::training::batch_input;
use super::{Checkpoint, PolicyError};
use ata_common::rng::Rng;
use ata_common::seed::derive_seed;

/// Windows per forward pass when measuring a loss (memory, not results).
const EVAL_CHUNK: usize = 64;

/// Which source data the look-ahead steps on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LookaheadData {
    /// `k` trajectories drawn by the seed (the paper: k = 2).
    Sampled(usize),
    /// Every demonstration of the source.
    Full,
}

/// The optimiser of the look-ahead steps; fresh state for every source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LookaheadOptimizer {
    Sgd,
    Adam,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LookaheadParams {
    pub data: LookaheadData,
    /// Optimiser steps (the paper: n = 5).
    pub steps: usize,
    /// Step size alpha.
    pub step_size: f64,
    pub optimizer: LookaheadOptimizer,
    /// Windows per step: a step takes the next `batch` windows of the
    /// shuffled pool (all of them when the pool is smaller).
    pub batch: usize,
    pub seed: u64,
}

/// One cell of the affinity matrix: source -> `target`.
#[derive(Debug, Clone, PartialEq)]
pub struct AffinityCell {
    pub target: String,
    pub loss_before: f64,
    pub loss_after: f64,
}

impl AffinityCell {
    /// The paper's `1 - L_after / L_before`.
    pub fn paper(&self) -> f64 {
        1.0 - self.loss_after / self.loss_before
    }

    /// `(L_before - L_after) / |L_before|`: positive when the source helps,
    /// whatever the sign of the loss.
    pub fn sign_safe(&self) -> f64 {
        (self.loss_before - self.loss_after) / self.loss_before.abs()
    }
}

/// Mean NLL of `model` over every window of `set` (each window weighs the
/// same): [`EVAL_CHUNK`] windows per forward.
pub fn mean_nll(
    model: &BcTransformer,
    window: usize,
    set: &TrainingSet,
    device: &Device,
) -> Result<f64, PolicyError> {
    let windows = set.windows();
    let mut sum = 0.0;
    for chunk in windows.chunks(EVAL_CHUNK) {
        let (input, actions) = batch_input(set, chunk, window, device);
        let loss = model.forward(input).nll(actions);
        sum += f64::from(super::to_vec(loss)?[0]) * chunk.len() as f64;
    }
    Ok(sum / windows.len().max(1) as f64)
}

/// `set` with `k` of its demos, drawn without replacement by `seed`.
pub fn sample_demos(set: &TrainingSet, k: usize, seed: u64) -> TrainingSet {
    let mut order: Vec<usize> = (0..set.demos.len()).collect();
    Rng::new(seed).shuffle(&mut order);
    order.truncate(k.clamp(1, set.demos.len().max(1)));
    order.sort_unstable();
    TrainingSet {
        demos: order.iter().map(|&i| set.demos[i].clone()).collect(),
        ..set.clone()
    }
}

/// The look-ahead copy of `checkpoint` after `params.steps` steps on
/// `source` (on the autodiff wrapper of `device`), in eval mode.
pub fn lookahead(
    checkpoint: &Checkpoint,
    source: &TrainingSet,
    params: &LookaheadParams,
    device: &Device,
) -> Result<BcTransformer, PolicyError> {
    let mut no_dropout = checkpoint.clone();
    no_dropout.model.dropout = 0.0;
    let window = no_dropout.model.window;
    let ad = device.clone().autodiff();
    let mut model = no_dropout.build(&ad)?;
    let pool = match params.data {
        LookaheadData::Sampled(k) => {
            sample_demos(source, k, derive_seed(params.seed, &["trajectories"]))
        }
        LookaheadData::Full => source.clone(),
    };
    let mut windows = pool.windows();
    Rng::new(derive_seed(params.seed, &["windows"])).shuffle(&mut windows);
    let batch = params.batch.clamp(1, windows.len().max(1));
    let mut optim = match params.optimizer {
        LookaheadOptimizer::Sgd => SgdConfig::new().init(),
        LookaheadOptimizer::Adam => AdamConfig::new().init(),
    };
    let mut next = 0;
    for _ in 0..params.steps {
        let chunk: Vec<(u32, u32)> = (0..batch)
            .map(|i| windows[(next + i) % windows.len()])
            .collect();
        next = (next + batch) % windows.len().max(1);
        let (input, actions) = batch_input(&pool, &chunk, window, &ad);
        let loss = model.forward(input).nll(actions);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(params.step_size, model, grads);
    }
    Ok(model.valid())
}

/// One row of the affinity matrix: `source` against every target.
pub fn affinity_row(
    checkpoint: &Checkpoint,
    source: &TrainingSet,
    targets: &[TrainingSet],
    params: &LookaheadParams,
    device: &Device,
) -> Result<Vec<AffinityCell>, PolicyError> {
    let window = checkpoint.model.window;
    let before_model = checkpoint.build(device)?;
    let after_model = lookahead(checkpoint, source, params, device)?;
    let mut row = Vec::with_capacity(targets.len());
    for target in targets {
        row.push(AffinityCell {
            target: target.tasks.first().cloned().unwrap_or_default(),
            loss_before: mean_nll(&before_model, window, target, device)?,
            loss_after: mean_nll(&after_model, window, target, device)?,
        });
    }
    Ok(row)
}
