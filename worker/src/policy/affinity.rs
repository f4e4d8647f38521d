//! Task affinity between a source and target tasks, from a checkpoint
//! theta, by one of the methods of the protocol ([`AffinityMethod`]):
//!
//! - the paper's look-ahead (Algorithm 1): a fresh copy of theta takes
//!   `steps` optimiser steps of size `step_size` on windows of the source's
//!   demonstrations (`k` sampled trajectories, or all of them); each
//!   target's mean loss is measured before and after. Scores: the paper's
//!   `1 - L_after / L_before` and the sign-safe `(L_before - L_after) /
//!   |L_before|` (the GMM NLL is often negative, which flips the paper's
//!   ratio);
//! - TAG's form: one SGD step along the source's full-data gradient, the
//!   scores divided by the step, with the drop at half the step as a
//!   linearity check (`dL(a) / (2 dL(a/2))` is 1 in the linear regime);
//! - the first-order gradient cosine between source and target.
//!
//! Each can step (or compare) every parameter or only the trunk's weight
//! matrices, and use the NLL, a floored-sigma NLL or the mode's squared
//! error. Everything runs without dropout: it measures the gradient's
//! effect, and a dropout mask per step would only add noise to that.

use ata_common::protocol::jobs::{
    AffinityKind, AffinityLoss, AffinityMethod, LookaheadData, LookaheadOptimizer, Numerics,
    ParamSubset,
};
use burn::module::{ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamConfig, GradientsParams, SgdConfig};
use burn::prelude::*;

use super::features::TrainingSet;
use super::gmm::GmmOutput;
use super::model::BcTransformer;
use super::training::batch_input;
use super::{Checkpoint, PolicyError};
use ata_common::rng::Rng;
use ata_common::seed::derive_seed;

/// Windows per forward pass when measuring a loss or a full-data gradient
/// (memory, not results).
const EVAL_CHUNK: usize = 64;

/// One cell of the affinity matrix for one method: source -> `target`.
#[derive(Debug, Clone, PartialEq)]
pub struct AffinityCell {
    pub target: String,
    pub loss_before: f64,
    /// After the step(s); none for the cosine.
    pub loss_after: Option<f64>,
    pub paper: f64,
    pub sign_safe: f64,
    pub linearity: Option<f64>,
}

/// The paper's `1 - L_after / L_before`.
pub fn paper_score(before: f64, after: f64) -> f64 {
    1.0 - after / before
}

/// `(L_before - L_after) / |L_before|`: positive when the source helps,
/// whatever the sign of the loss.
pub fn sign_safe_score(before: f64, after: f64) -> f64 {
    (before - after) / before.abs()
}

/// The mean loss of a batch under `loss`: [1].
pub fn loss_of(out: GmmOutput, actions: Tensor<3>, loss: AffinityLoss) -> Tensor<1> {
    match loss {
        AffinityLoss::Nll => out.nll(actions),
        AffinityLoss::FlooredNll { min_std } => GmmOutput {
            stds: out.stds.clamp_min(min_std),
            ..out
        }
        .nll(actions),
        AffinityLoss::ModeMse => out.mode_squared_error(actions),
    }
}

/// Mean `loss` of `model` over every window of `set` (each window weighs
/// the same): [`EVAL_CHUNK`] windows per forward.
pub fn mean_loss(
    model: &BcTransformer,
    window: usize,
    set: &TrainingSet,
    loss: AffinityLoss,
    device: &Device,
) -> Result<f64, PolicyError> {
    let windows = set.windows();
    let mut sum = 0.0;
    for chunk in windows.chunks(EVAL_CHUNK) {
        let (input, actions) = batch_input(set, chunk, window, model.chunk(), device);
        let value = loss_of(model.forward(input), actions, loss);
        sum += f64::from(super::to_vec(value)?[0]) * chunk.len() as f64;
    }
    Ok(sum / windows.len().max(1) as f64)
}

/// Mean NLL of `model` over every window of `set`.
pub fn mean_nll(
    model: &BcTransformer,
    window: usize,
    set: &TrainingSet,
    device: &Device,
) -> Result<f64, PolicyError> {
    mean_loss(model, window, set, AffinityLoss::Nll, device)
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

/// The source data a method uses: `k` trajectories drawn by `seed`, or all.
fn source_pool(source: &TrainingSet, data: LookaheadData, seed: u64) -> TrainingSet {
    match data {
        LookaheadData::Sampled { trajectories } => sample_demos(
            source,
            trajectories as usize,
            derive_seed(seed, &["trajectories"]),
        ),
        LookaheadData::Full => source.clone(),
    }
}

/// Collects the ids of the parameters in a subset, by their module path:
/// the trunk's weight matrices are the `weight` of every layer outside the
/// action head (LayerNorm's are `gamma` and `beta`, biases `bias`).
struct Select {
    subset: ParamSubset,
    path: Vec<String>,
    ids: Vec<ParamId>,
}

impl ModuleVisitor for Select {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let keep = match self.subset {
            ParamSubset::All => true,
            ParamSubset::TrunkWeights => {
                D >= 2
                    && self.path.last().is_some_and(|n| n == "weight")
                    && self.path.first().is_some_and(|n| n != "head")
            }
        };
        if keep {
            self.ids.push(param.id);
        }
    }
}

/// The ids of `model`'s parameters in `subset`, in traversal order.
pub fn subset_ids(model: &BcTransformer, subset: ParamSubset) -> Vec<ParamId> {
    let mut select = Select {
        subset,
        path: Vec::new(),
        ids: Vec::new(),
    };
    model.visit(&mut select);
    select.ids
}

/// The gradient of one batch's loss, for the parameters in `ids` only.
fn batch_gradient(
    model: &BcTransformer,
    (set, windows, window): (&TrainingSet, &[(u32, u32)], usize),
    loss: AffinityLoss,
    ids: &[ParamId],
    ad: &Device,
) -> GradientsParams {
    let (input, actions) = batch_input(set, windows, window, model.chunk(), ad);
    let value = loss_of(model.forward(input), actions, loss);
    GradientsParams::from_params(&mut value.backward(), model, ids)
}

/// Adds `weight * new` into `acc`, parameter by parameter.
struct Accumulate<'a> {
    acc: &'a mut GradientsParams,
    new: &'a mut GradientsParams,
    weight: f64,
}

impl ModuleVisitor for Accumulate<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.new.remove::<D>(param.id) {
            let g = g * self.weight;
            let sum = match self.acc.remove::<D>(param.id) {
                Some(a) => a + g,
                None => g,
            };
            self.acc.register::<D>(param.id, sum);
        }
    }
}

/// The gradient of the mean loss over every window of `set` (chunked, each
/// window weighing the same), for the parameters in `ids`.
fn full_gradient(
    model: &BcTransformer,
    (set, window): (&TrainingSet, usize),
    loss: AffinityLoss,
    ids: &[ParamId],
    ad: &Device,
) -> GradientsParams {
    let windows = set.windows();
    let total = windows.len().max(1) as f64;
    let mut acc = GradientsParams::new();
    for chunk in windows.chunks(EVAL_CHUNK) {
        let mut g = batch_gradient(model, (set, chunk, window), loss, ids, ad);
        model.visit(&mut Accumulate {
            acc: &mut acc,
            new: &mut g,
            weight: chunk.len() as f64 / total,
        });
    }
    acc
}

/// Sum over parameters of the element-wise product of two gradients.
struct Dot<'a> {
    a: &'a GradientsParams,
    b: &'a GradientsParams,
    terms: Vec<Tensor<1>>,
}

impl ModuleVisitor for Dot<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let (Some(x), Some(y)) = (self.a.get::<D>(param.id), self.b.get::<D>(param.id)) {
            self.terms.push((x * y).sum());
        }
    }
}

/// `a . b` over the parameters both hold.
pub fn grad_dot(
    model: &BcTransformer,
    a: &GradientsParams,
    b: &GradientsParams,
) -> Result<f64, PolicyError> {
    let mut dot = Dot {
        a,
        b,
        terms: Vec::new(),
    };
    model.visit(&mut dot);
    let mut total = 0.0;
    for t in dot.terms {
        total += f64::from(super::to_vec(t)?[0]);
    }
    Ok(total)
}

/// `theta - step * g` for every parameter `g` holds.
struct Descend<'a> {
    grads: &'a GradientsParams,
    step: f64,
}

impl ModuleMapper for Descend<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        match self.grads.get::<D>(param.id) {
            Some(g) => {
                let step = self.step;
                param.map(move |t| t - g * step)
            }
            None => param,
        }
    }
}

/// theta without dropout, on the autodiff wrapper of `device`, computing
/// with `numerics`.
fn theta(
    checkpoint: &Checkpoint,
    numerics: Numerics,
    device: &Device,
) -> Result<BcTransformer, PolicyError> {
    let mut no_dropout = checkpoint.clone();
    no_dropout.model.dropout = 0.0;
    Ok(no_dropout
        .build(&device.clone().autodiff())?
        .with_numerics(numerics))
}

/// The look-ahead copy of `theta` after `steps` optimiser steps of
/// `step_size` on batches of `batch` windows of `pool` (in eval mode, on
/// `device`).
fn lookahead(
    mut model: BcTransformer,
    (pool, window): (&TrainingSet, usize),
    (steps, step_size, optimizer): (u32, f64, LookaheadOptimizer),
    method: &AffinityMethod,
    batch: usize,
    seed: u64,
    device: &Device,
) -> Result<BcTransformer, PolicyError> {
    let ad = device.clone().autodiff();
    let ids = subset_ids(&model, method.params);
    let mut windows = pool.windows();
    Rng::new(derive_seed(seed, &["windows"])).shuffle(&mut windows);
    let batch = batch.clamp(1, windows.len().max(1));
    let mut optim = match optimizer {
        LookaheadOptimizer::Sgd => SgdConfig::new().init(),
        LookaheadOptimizer::Adam => AdamConfig::new().init(),
    };
    let mut next = 0;
    for _ in 0..steps {
        let chunk: Vec<(u32, u32)> = (0..batch)
            .map(|i| windows[(next + i) % windows.len()])
            .collect();
        next = (next + batch) % windows.len().max(1);
        let grads = batch_gradient(&model, (pool, &chunk, window), method.loss, &ids, &ad);
        model = optim.step(step_size, model, grads);
    }
    Ok(model.valid())
}

/// One row of the affinity matrix by `method`: `source` against every
/// target, from `checkpoint`. `batch` is the look-ahead's windows per step;
/// `seed` draws its trajectories and batches; every pass computes with
/// `numerics`.
#[allow(clippy::too_many_arguments)]
pub fn affinity_row(
    checkpoint: &Checkpoint,
    source: &TrainingSet,
    targets: &[TrainingSet],
    method: &AffinityMethod,
    batch: usize,
    seed: u64,
    numerics: Numerics,
    device: &Device,
) -> Result<Vec<AffinityCell>, PolicyError> {
    let window = checkpoint.model.window;
    let loss = method.loss;
    let name = |t: &TrainingSet| t.tasks.first().cloned().unwrap_or_default();
    let before_model = checkpoint.build(device)?.with_numerics(numerics);
    let befores = targets
        .iter()
        .map(|t| mean_loss(&before_model, window, t, loss, device))
        .collect::<Result<Vec<_>, _>>()?;
    let mut row = Vec::with_capacity(targets.len());
    match &method.kind {
        AffinityKind::Lookahead {
            data,
            steps,
            step_size,
            optimizer,
        } => {
            let pool = source_pool(source, *data, seed);
            let after_model = lookahead(
                theta(checkpoint, numerics, device)?,
                (&pool, window),
                (*steps, *step_size, *optimizer),
                method,
                batch,
                seed,
                device,
            )?;
            for (target, before) in targets.iter().zip(befores) {
                let after = mean_loss(&after_model, window, target, loss, device)?;
                row.push(AffinityCell {
                    target: name(target),
                    loss_before: before,
                    loss_after: Some(after),
                    paper: paper_score(before, after),
                    sign_safe: sign_safe_score(before, after),
                    linearity: None,
                });
            }
        }
        AffinityKind::Tag { data, step_size } => {
            let ad = device.clone().autodiff();
            let pool = source_pool(source, *data, seed);
            let model = theta(checkpoint, numerics, device)?;
            let ids = subset_ids(&model, method.params);
            let g = full_gradient(&model, (&pool, window), loss, &ids, &ad);
            let valid = model.valid();
            let stepped = |step: f64| valid.clone().map(&mut Descend { grads: &g, step });
            let (full, half) = (stepped(*step_size), stepped(step_size / 2.0));
            for (target, before) in targets.iter().zip(befores) {
                let after = mean_loss(&full, window, target, loss, device)?;
                let after_half = mean_loss(&half, window, target, loss, device)?;
                let (drop, drop_half) = (before - after, before - after_half);
                row.push(AffinityCell {
                    target: name(target),
                    loss_before: before,
                    loss_after: Some(after),
                    paper: paper_score(before, after) / step_size,
                    sign_safe: sign_safe_score(before, after) / step_size,
                    linearity: Some(drop / (2.0 * drop_half)),
                });
            }
        }
        AffinityKind::Cosine { data } => {
            let ad = device.clone().autodiff();
            let pool = source_pool(source, *data, seed);
            let model = theta(checkpoint, numerics, device)?;
            let ids = subset_ids(&model, method.params);
            let gs = full_gradient(&model, (&pool, window), loss, &ids, &ad);
            let ss = grad_dot(&model, &gs, &gs)?;
            for (target, before) in targets.iter().zip(befores) {
                let gt = full_gradient(&model, (target, window), loss, &ids, &ad);
                let cos = grad_dot(&model, &gs, &gt)? / (ss * grad_dot(&model, &gt, &gt)?).sqrt();
                row.push(AffinityCell {
                    target: name(target),
                    loss_before: before,
                    loss_after: None,
                    paper: cos,
                    sign_safe: cos,
                    linearity: None,
                });
            }
        }
    }
    Ok(row)
}
