//! The training config: every setting that decides a run, its checks and its JSON file.

use super::TrainError;
use crate::models::{ModelConfig, ModelConfigError};
use crate::preprocess::{AugmentConfig, AugmentError};
use crate::proposals::ProposalMode;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A training config that cannot be used; the message names the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrainConfigError {
    #[error(transparent)]
    Model(#[from] ModelConfigError),
    #[error(transparent)]
    Augment(#[from] AugmentError),
    #[error("augment.output_size {output_size} must equal the model's input_size {input_size}")]
    OutputSize { output_size: u32, input_size: usize },
    #[error("epochs, batch_size and regression_truths must be at least 1")]
    Counts,
    #[error("learning_rate and lr_divisor must be positive")]
    Rates,
    #[error("gradient_clip_norm must be positive")]
    GradientClip,
    #[error("frame_proposals must be center or depth_segment")]
    FrameProposals,
    #[error("frame_crop_depth must be 0 (off) or a positive number of metres, not {0}")]
    FrameCropDepth(f64),
    #[error("depth_dropout must be in [0, 1], not {0}")]
    DepthDropout(f64),
    #[error("momentum must be in [0, 1) and weight_decay >= 0")]
    Momentum,
}

/// Everything that decides a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub model: ModelConfig,
    pub epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Epochs at whose start the learning rate is divided by `lr_divisor`.
    #[serde(default)]
    pub lr_steps: Vec<usize>,
    #[serde(default = "default_divisor")]
    pub lr_divisor: f64,
    #[serde(default = "default_momentum")]
    pub momentum: f64,
    #[serde(default = "default_true")]
    pub nesterov: bool,
    #[serde(default)]
    pub weight_decay: f32,
    /// Largest gradient norm per parameter tensor (none: no clipping, as in the papers).
    #[serde(default)]
    pub gradient_clip_norm: Option<f32>,
    /// On-line augmentation; its output size must be the model's input size.
    pub augment: AugmentConfig,
    #[serde(default)]
    pub seed: u64,
    /// Share of the training samples with depth shown without it (depth and normals blanked),
    /// so that the network also serves colour-only frames.
    #[serde(default)]
    pub depth_dropout: f64,
    /// A bundle whose weights and input statistics the run starts from (fine-tuning), instead
    /// of random weights; its network must have this config's kind and shape.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
    /// Regressors: ground truths drawn per image, the loss taken against the closest (1: the
    /// papers' one random truth).
    #[serde(default = "default_one")]
    pub regression_truths: usize,
    /// How camera frames (not already-cropped images) are seen: `center` (their centre crop), or
    /// `depth_segment` (the object found in each frame's depth, as the detector runs the
    /// regressors; see [`super::Frames::look_at_objects`]).
    #[serde(default, skip_serializing_if = "is_center")]
    pub frame_proposals: ProposalMode,
    /// With `frame_proposals: depth_segment`: the depth beyond which each object's crop shrinks,
    /// as the detector's `crop_depth` (0: never; [`crate::detector::frame_crop_depth`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub frame_crop_depth: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_center(mode: &ProposalMode) -> bool {
    *mode == ProposalMode::Center
}

fn default_divisor() -> f64 {
    5.0
}
fn default_momentum() -> f64 {
    0.9
}
fn default_true() -> bool {
    true
}
fn default_one() -> usize {
    1
}

impl TrainConfig {
    /// The first paper's schedule: lr 0.1 divided by 5 at epochs 60, 120 and 160 of 200, batch 64,
    /// Nesterov momentum 0.9, on-line augmentation as published.
    pub fn paper(model: ModelConfig) -> Self {
        let augment = AugmentConfig {
            output_size: model.input_size() as u32,
            ..AugmentConfig::default()
        };
        Self {
            model,
            epochs: 200,
            batch_size: 64,
            learning_rate: 0.1,
            lr_steps: vec![60, 120, 160],
            lr_divisor: 5.0,
            momentum: 0.9,
            nesterov: true,
            weight_decay: 1e-4,
            gradient_clip_norm: None,
            augment,
            seed: 0,
            depth_dropout: 0.0,
            init_from: None,
            regression_truths: 1,
            frame_proposals: ProposalMode::Center,
            frame_crop_depth: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), TrainConfigError> {
        self.model.validate()?;
        self.augment.validate()?;
        if self.augment.output_size as usize != self.model.input_size() {
            return Err(TrainConfigError::OutputSize {
                output_size: self.augment.output_size,
                input_size: self.model.input_size(),
            });
        }
        if self.epochs == 0 || self.batch_size == 0 || self.regression_truths == 0 {
            return Err(TrainConfigError::Counts);
        }
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.learning_rate) || !ok(self.lr_divisor) {
            return Err(TrainConfigError::Rates);
        }
        if self
            .gradient_clip_norm
            .is_some_and(|c| !(c.is_finite() && c > 0.0))
        {
            return Err(TrainConfigError::GradientClip);
        }
        if self.frame_proposals == ProposalMode::Full {
            return Err(TrainConfigError::FrameProposals);
        }
        if !(self.frame_crop_depth.is_finite() && self.frame_crop_depth >= 0.0) {
            return Err(TrainConfigError::FrameCropDepth(self.frame_crop_depth));
        }
        if !(0.0..=1.0).contains(&self.depth_dropout) {
            return Err(TrainConfigError::DepthDropout(self.depth_dropout));
        }
        if !(0.0..1.0).contains(&self.momentum)
            || self.weight_decay.is_nan()
            || self.weight_decay < 0.0
        {
            return Err(TrainConfigError::Momentum);
        }
        Ok(())
    }

    /// Learning rate during `epoch` (0-based).
    pub fn learning_rate_at(&self, epoch: usize) -> f64 {
        let drops = self.lr_steps.iter().filter(|&&s| epoch >= s).count();
        self.learning_rate / self.lr_divisor.powi(drops as i32)
    }

    /// Reads a JSON config file.
    pub fn read(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::Io {
            path: path.into(),
            reason: e.to_string(),
        })?;
        let config: Self = serde_json::from_str(&text).map_err(|e| TrainError::Io {
            path: path.into(),
            reason: format!("not a training config: {e}"),
        })?;
        config.validate()?;
        Ok(config)
    }
}
