//! Policy and training configuration (serde; burn's optimizer config embeds).

use ata_common::protocol::jobs::{Instructions, Numerics};
use burn::optim::AdamWConfig;
use serde::{Deserialize, Serialize};

use super::features::{ACTION_DIM, OBJECT_DIM, PROPRIO_DIM};
use crate::sim::ImageObs;

/// Shape of the BC-Transformer. Two named sizes: [`ModelConfig::small`]
/// (the default, trains in minutes on two cores) and [`ModelConfig::paper`]
/// (LIBERO's BC-Transformer defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Token width (LIBERO's `embed_size`).
    pub embed: usize,
    pub layers: usize,
    pub heads: usize,
    /// Width of each attention head (LIBERO sets it apart from `embed`).
    pub head_dim: usize,
    /// Hidden width of each block's MLP.
    pub mlp: usize,
    pub dropout: f64,
    /// Time steps the transformer sees (the window).
    pub window: usize,
    /// Mixture components of the action head.
    pub gmm_modes: usize,
    /// Hidden width of the action head's two-layer trunk.
    pub gmm_trunk: usize,
    /// Size of the instruction embedding.
    pub instruction_dim: usize,
    /// Object-state features per step: `OBJECT_DIM` per slot.
    pub object_dim: usize,
    /// With `rgb`, each camera image of a step is one more token, from a
    /// small conv encoder per camera.
    #[serde(default)]
    pub images: ImageObs,
    /// Actions predicted per step: the head gives a mixture for each of
    /// the next `chunk` actions, and a rollout acts the average of every
    /// prediction made for the current step (temporal ensembling, as in
    /// ACT). 1: the next action only (LIBERO's). Not written when 1, so
    /// such checkpoints stay what they were.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub chunk: usize,
    /// Object features also relative to the end effector
    /// (`RELATIVE_OBJECT_DIM` per slot, and `object_dim` to match). Not
    /// written when off.
    #[serde(default, skip_serializing_if = "is_false")]
    pub relative_objects: bool,
    /// Train on windows that start before a demo (its first step repeated)
    /// and roll out from a window filled with the first observation, so
    /// the first steps are learnt as often as any other (robomimic's
    /// `pad_frame_stack`). Not written when off.
    #[serde(default, skip_serializing_if = "is_false")]
    pub pad_start: bool,
    /// The gripper as its own binary head: the mixture models the six
    /// motion dimensions, a logistic output whether the gripper closes
    /// (trained by its log-likelihood beside the mixture's), and a
    /// rollout closes when it says so more likely than not. Off: the
    /// gripper is the mixture's seventh dimension (LIBERO's). Not written
    /// when off.
    #[serde(default, skip_serializing_if = "is_false")]
    pub gripper_head: bool,
    /// Smallest standard deviation of a mixture mode, in action units
    /// (1.0 = 5 cm a step). LIBERO's 1e-4 lets a mode fit the gripper's
    /// two exact values (-1, +1) with a spike worth about 8 nats a step;
    /// a floor near the demos' own noise (0.1 in translation) keeps any
    /// dimension from dominating the loss. Not written when 1e-4.
    #[serde(
        default = "default_min_std",
        skip_serializing_if = "is_default_min_std"
    )]
    pub min_std: f64,
    /// How the instruction is embedded (`instruction_dim` wide): hashed
    /// words, or the shipped all-MiniLM-L6-v2 table
    /// ([`super::language::encoder`]). Not written when hashed.
    #[serde(default, skip_serializing_if = "Instructions::is_hashed")]
    pub instructions: Instructions,
}

/// LIBERO's floor under a mode's standard deviation.
pub const DEFAULT_MIN_STD: f64 = 1e-4;

fn default_min_std() -> f64 {
    DEFAULT_MIN_STD
}

fn is_default_min_std(x: &f64) -> bool {
    *x == DEFAULT_MIN_STD
}

fn is_false(b: &bool) -> bool {
    !*b
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

impl ModelConfig {
    /// The default: small enough to train in minutes on two CPU cores.
    pub fn small() -> Self {
        Self {
            embed: 64,
            layers: 2,
            heads: 4,
            head_dim: 16,
            mlp: 128,
            dropout: 0.1,
            window: 10,
            gmm_modes: 5,
            gmm_trunk: 256,
            instruction_dim: 32,
            object_dim: 10 * OBJECT_DIM,
            images: ImageObs::Off,
            chunk: 1,
            relative_objects: false,
            pad_start: false,
            gripper_head: false,
            min_std: DEFAULT_MIN_STD,
            instructions: Instructions::Hashed,
        }
    }

    /// With `instructions` as its encoder, `instruction_dim` its width.
    pub fn with_instructions(self, instructions: Instructions) -> Self {
        Self {
            instruction_dim: match instructions {
                Instructions::Hashed => self.instruction_dim,
                Instructions::Minilm => super::language::MINILM_DIM,
            },
            instructions,
            ..self
        }
    }

    /// LIBERO's BC-Transformer defaults: embed 64, 4 layers, 6 heads of 64,
    /// MLP 256, dropout 0.1, GMM trunk 1024.
    pub fn paper() -> Self {
        Self {
            layers: 4,
            heads: 6,
            head_dim: 64,
            mlp: 256,
            gmm_trunk: 1024,
            ..Self::small()
        }
    }

    pub fn named(name: &str) -> Option<Self> {
        match name {
            "small" => Some(Self::small()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }

    pub fn proprio_dim(&self) -> usize {
        PROPRIO_DIM
    }

    pub fn action_dim(&self) -> usize {
        ACTION_DIM
    }

    /// Action dimensions the mixture models: all of them, or the motion
    /// alone beside a gripper head.
    pub fn mixture_dim(&self) -> usize {
        ACTION_DIM - usize::from(self.gripper_head)
    }

    /// The object features the model reads.
    pub fn object_features(&self) -> super::features::ObjectFeatures {
        super::features::ObjectFeatures {
            relative: self.relative_objects,
        }
    }

    /// Turns relative object features on or off, resizing `object_dim`
    /// (the suite's ten slots).
    pub fn with_relative_objects(mut self, on: bool) -> Self {
        self.relative_objects = on;
        self.object_dim = 10 * self.object_features().per_slot();
        self
    }

    /// Padded steps before a demo's start in training windows.
    pub fn start_padding(&self) -> usize {
        if self.pad_start {
            self.window.saturating_sub(1)
        } else {
            0
        }
    }

    /// Cameras the model reads (0 or 2).
    pub fn cameras(&self) -> usize {
        match self.images {
            ImageObs::Off => 0,
            ImageObs::Rgb => crate::sim::render::CAMERAS.len(),
        }
    }
}

/// How training runs. `optimizer` is burn's own AdamW configuration (its
/// default epsilon is 1e-5, not PyTorch's 1e-8); the learning rate follows a
/// cosine from `lr` to `lr_min` over all steps.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub budget: super::training::Budget,
    pub batch_size: usize,
    pub lr: f64,
    pub lr_min: f64,
    pub optimizer: AdamWConfig,
    /// Clip the global gradient norm to this (as PyTorch's
    /// `clip_grad_norm_`; burn's own clipping is per tensor).
    pub grad_clip_norm: f64,
    pub seed: u64,
    /// With per-epoch evaluation: candidates at this many evenly spaced
    /// epochs (0: every epoch), besides the initial checkpoint.
    #[serde(default)]
    pub eval_points: usize,
    /// Fractions of the budget at which to keep extra checkpoints.
    #[serde(default)]
    pub snapshots: Vec<f64>,
    /// An exponential moving average of the weights with this decay per
    /// step (0.999: about the last thousand steps), warmed up as
    /// `min(decay, (1 + t) / (10 + t))`; the average, not the last
    /// weights, is what is evaluated and kept. None: the last weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema: Option<f32>,
    /// The arithmetic of the passes (`Numerics`); 1 is not written.
    #[serde(default, skip_serializing_if = "Numerics::is_first")]
    pub numerics: Numerics,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            budget: super::training::Budget::Epochs(50),
            batch_size: 32,
            // LIBERO trains at 1e-4; our demonstrations are about half as
            // long, so 50 epochs are half the steps: at 1e-4 the small model
            // had not learned to act (0/20 on milk), at 1e-3 it succeeds
            // (20/20), at 3e-3 it diverges (docs/fewshot-gap.md).
            lr: 1e-3,
            lr_min: 1e-4,
            optimizer: AdamWConfig::new().with_weight_decay(1e-4),
            grad_clip_norm: 100.0,
            seed: 0,
            eval_points: 0,
            snapshots: Vec::new(),
            ema: None,
            numerics: Numerics::CURRENT,
        }
    }
}
