//! Training: the papers' losses, SGD with Nesterov momentum and a step schedule, on-line
//! augmentation every epoch, seeded and resumable.
//!
//! Determinism: weights start from `seed`; each epoch's order, each sample's augmentation, each
//! batch's choice of ground truths and the dropout masks come from generators keyed by
//! (seed, epoch, position), so a run resumed from a checkpoint takes the same next step as one that
//! never stopped. burn's generator belongs to the device, so this holds while one run at a time
//! trains on it.
//!
//! An output folder holds `checkpoint.bpk` (the bundle after the last finished epoch),
//! `optimizer.bpk` (momentum buffers), `state.json` (epochs done and the curves), `curves.csv`, and
//! `curves.png` (where a system font is found), and `model.bpk` once training ends. Every file is
//! written atomically.

pub mod cv;
pub mod loss;
pub mod plot;

use crate::data::{DataError, GraspDataset};
use crate::detector::{Detector, DetectorConfig};
use crate::files::write_atomic;
use crate::frame::RgbdFrame;
use crate::geometry::{GraspRect, RectangleMetric};
use crate::models::{
    GraspModel, ModelBundle, ModelConfig, ModelConfigError, ModelError, ModelTensors,
    INPUT_CHANNELS,
};
use crate::preprocess::{
    blank_depth_channels, channel, AugmentConfig, AugmentError, Augmenter, ChannelStats, CropWarp,
    PlanarImage, PreparedFrame, StatsAccumulator,
};
use crate::proposals::{propose, Proposal, ProposalConfig, ProposalMode};
use crate::tta::TtaConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{decay::WeightDecayConfig, GradientsParams, ModuleOptimizer, SgdConfig};
use burn::prelude::*;
use burn::tensor::Bytes;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum TrainError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("bad training config: {0}")]
    Config(String),
    #[error("bad training config: {0}")]
    Invalid(#[from] TrainConfigError),
    #[error("training diverged: the loss became {loss} at epoch {epoch}, batch {batch}; lower learning_rate (now {lr})")]
    Diverged {
        epoch: usize,
        batch: usize,
        loss: f64,
        lr: f64,
    },
    #[error("cannot resume from {path}: {reason}")]
    Resume { path: PathBuf, reason: String },
}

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

/// Labelled frames held in memory for training or validation, each prepared once (depth holes
/// filled) so that epochs only warp them.
#[derive(Default)]
pub struct Frames {
    names: Vec<String>,
    frames: Vec<RgbdFrame>,
    prepared: Vec<PreparedFrame<'static>>,
    positives: Vec<Vec<GraspRect>>,
    /// How each frame is viewed (its data set's [`GraspDataset::view`]).
    views: Vec<ProposalMode>,
}

impl Frames {
    /// No frames yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one labelled camera frame (seen through its centre crop), preparing it.
    pub fn push(&mut self, name: String, frame: RgbdFrame, positives: Vec<GraspRect>) {
        self.push_viewed(name, frame, positives, ProposalMode::Center);
    }

    /// Adds one labelled frame seen through `view`, preparing it.
    pub fn push_viewed(
        &mut self,
        name: String,
        frame: RgbdFrame,
        positives: Vec<GraspRect>,
        view: ProposalMode,
    ) {
        self.prepared.push(PreparedFrame::new(&frame).into_owned());
        self.names.push(name);
        self.frames.push(frame);
        self.positives.push(positives);
        self.views.push(view);
    }

    /// Loads images `indices` of a data set; images without a positive rectangle are left out.
    pub fn load(data: &dyn GraspDataset, indices: &[usize]) -> Result<Self, DataError> {
        let mut out = Self::new();
        for &i in indices {
            let s = data.load(i)?;
            if s.positives.is_empty() {
                tracing::warn!("{}: no positive rectangle, left out", s.name);
                continue;
            }
            out.push_viewed(s.name, s.frame, s.positives, data.view());
        }
        Ok(out)
    }

    /// Moves every frame of `other` to the end of these.
    pub fn append(&mut self, mut other: Frames) {
        self.names.append(&mut other.names);
        self.frames.append(&mut other.frames);
        self.prepared.append(&mut other.prepared);
        self.positives.append(&mut other.positives);
        self.views.append(&mut other.views);
    }

    /// How many frames have depth.
    pub fn with_depth(&self) -> usize {
        self.prepared.iter().filter(|p| p.has_depth()).count()
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn frames(&self) -> &[RgbdFrame] {
        &self.frames
    }

    pub fn positives(&self) -> &[Vec<GraspRect>] {
        &self.positives
    }

    /// The frames at `indices`, sharing nothing with `self` (copies).
    pub fn subset(&self, indices: &[usize]) -> Self {
        let mut out = Self::new();
        for &i in indices {
            out.names.push(self.names[i].clone());
            out.frames.push(self.frames[i].clone());
            out.prepared.push(self.prepared[i].clone());
            out.positives.push(self.positives[i].clone());
            out.views.push(self.views[i]);
        }
        out
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// The proposals training scores and standardises with: the centre crop the augmentation is built
/// around, taken exactly as the detector takes it at inference.
pub fn centre_proposals(augment: &AugmentConfig) -> ProposalConfig {
    ProposalConfig {
        mode: ProposalMode::Center,
        crop_size: augment.crop_size,
        ..ProposalConfig::default()
    }
}

/// The square a frame is seen through unaugmented, as the detector takes it at inference.
pub fn view_proposal(frame: &RgbdFrame, view: ProposalMode, augment: &AugmentConfig) -> Proposal {
    let config = ProposalConfig {
        mode: view,
        ..centre_proposals(augment)
    };
    propose(frame, &config)[0]
}

fn view_warp(frame: &RgbdFrame, view: ProposalMode, augment: &AugmentConfig) -> CropWarp {
    view_proposal(frame, view, augment).warp(augment.output_size)
}

/// Per-channel statistics of the training frames as the network sees them (unaugmented views):
/// every channel over the frames with depth, colour over all of them; with no frame of depth,
/// the depth channels pass unscaled (they are blanked for colour-only frames anyway).
pub fn input_statistics(frames: &Frames, augment: &AugmentConfig) -> ChannelStats {
    let mut all = StatsAccumulator::new(channel::COUNT);
    let mut colour = StatsAccumulator::new(3);
    let mut seen_depth = false;
    for ((f, p), &view) in frames
        .frames
        .iter()
        .zip(&frames.prepared)
        .zip(&frames.views)
    {
        let input = p.warp(&view_warp(f, view, augment));
        let n = input.width * input.height;
        colour.add(&PlanarImage {
            channels: 3,
            width: input.width,
            height: input.height,
            data: input.data[..3 * n].to_vec(),
        });
        if p.has_depth() {
            all.add(&input);
            seen_depth = true;
        }
    }
    let rgb = colour.finish();
    let mut stats = if seen_depth {
        all.finish()
    } else {
        ChannelStats::identity(channel::COUNT)
    };
    stats.mean[..3].copy_from_slice(&rgb.mean);
    stats.std[..3].copy_from_slice(&rgb.std);
    if !seen_depth {
        stats.pca_eigenvalues = rgb.pca_eigenvalues.clone();
        stats.pca_eigenvectors = rgb
            .pca_eigenvectors
            .iter()
            .map(|v| {
                let mut row = v.clone();
                row.resize(channel::COUNT, 0.0);
                row
            })
            .collect();
        stats.pca_eigenvalues.resize(channel::COUNT, 0.0);
        stats
            .pca_eigenvectors
            .resize(channel::COUNT, vec![0.0; channel::COUNT]);
    }
    stats
}

/// One epoch's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    pub learning_rate: f64,
    pub train_loss: f64,
    pub train_accuracy: f64,
    pub val_loss: Option<f64>,
    pub val_accuracy: Option<f64>,
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainState {
    epochs_done: usize,
    history: Vec<EpochRecord>,
    config: TrainConfig,
}

/// Reported after every batch and epoch.
#[derive(Debug, Clone, Copy)]
pub enum Progress {
    Batch {
        epoch: usize,
        batch: usize,
        batches: usize,
        loss: f64,
    },
    Epoch(usize),
}

fn key(seed: u64, parts: &[u64]) -> u64 {
    // SplitMix64 over the parts: independent streams per (seed, epoch, position).
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for &p in parts {
        h = h.wrapping_add(p).wrapping_add(0x9E37_79B9_7F4A_7C15);
        h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 31;
    }
    h
}

fn optimizer(config: &TrainConfig) -> ModuleOptimizer {
    let momentum = (config.momentum > 0.0).then_some(MomentumConfig {
        momentum: config.momentum,
        dampening: 0.0,
        nesterov: config.nesterov,
    });
    let decay = (config.weight_decay > 0.0).then_some(WeightDecayConfig::new(config.weight_decay));
    let clip = config
        .gradient_clip_norm
        .map(burn::grad_clipping::GradientClippingConfig::Norm);
    SgdConfig::new()
        .with_momentum(momentum)
        .with_weight_decay(decay)
        .with_gradient_clipping(clip)
        .init()
}

fn step(model: GraspModel, optim: &mut ModuleOptimizer, lr: f64, loss: Tensor<1>) -> GraspModel {
    let grads = loss.backward();
    match model {
        GraspModel::ResnetGrid(m) => {
            let g = GradientsParams::from_grads(grads, &m);
            GraspModel::ResnetGrid(optim.step(lr, m, g))
        }
        GraspModel::ResnetUnimodal(m, i) => {
            let g = GradientsParams::from_grads(grads, &m);
            GraspModel::ResnetUnimodal(optim.step(lr, m, g), i)
        }
        GraspModel::ResnetMultimodal(m) => {
            let g = GradientsParams::from_grads(grads, &m);
            GraspModel::ResnetMultimodal(optim.step(lr, m, g))
        }
        GraspModel::Graspnet(m) => {
            let g = GradientsParams::from_grads(grads, &m);
            GraspModel::Graspnet(optim.step(lr, m, g))
        }
    }
}

/// Rectangle-metric accuracy and mean loss of `bundle` on `frames` (centre crops, no augmentation).
pub fn score(
    bundle: ModelBundle,
    frames: &Frames,
    augment: &AugmentConfig,
    seed: u64,
) -> (f64, f64) {
    let device = burn::tensor::Device::flex();
    let config = bundle.header.config.clone();
    let stats = bundle.header.stats.clone();
    let detector = Detector::new(
        bundle,
        device.clone(),
        DetectorConfig {
            proposals: centre_proposals(augment),
            top_k: 1,
            // One view: validation every epoch stays cheap.
            tta: TtaConfig {
                enabled: false,
                ..TtaConfig::default()
            },
            ..DetectorConfig::default()
        },
    )
    .expect("valid detector config");
    let mut metric = RectangleMetric::default();
    let mut loss_sum = 0.0;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for (((frame, prepared), truths), &view) in frames
        .frames
        .iter()
        .zip(&frames.prepared)
        .zip(&frames.positives)
        .zip(&frames.views)
    {
        let proposal = view_proposal(frame, view, augment);
        let d = detector.detect_prepared(frame, prepared, Some(proposal));
        metric.add(d.grasps.first().map(|g| &g.rect), truths);
        let warp = proposal.warp(augment.output_size);
        let input = prepared.standardised_input(&warp, &stats);
        let side = config.input_size();
        let rects: Vec<GraspRect> = truths
            .iter()
            .map(|r| warp.rect_to_output(r))
            .filter(|r| (0.0..side as f64).contains(&r.x) && (0.0..side as f64).contains(&r.y))
            .collect();
        let t = loss::targets(&config, &[rects], &mut rng);
        let x = Tensor::<4>::from_data(
            TensorData::new(input.data, [1, INPUT_CHANNELS, side, side]),
            &device,
        );
        let l = loss::loss(detector.bundle().model.forward_tensor(x), &t, &device);
        loss_sum += f64::from(l.into_scalar::<f32>());
    }
    let acc = metric.report().thresholds[0].accuracy;
    (acc, loss_sum / frames.len().max(1) as f64)
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Io {
        path: path.into(),
        reason: e.to_string(),
    }
}

/// How many training images the per-epoch training accuracy is scored on.
pub const TRAIN_SCORE_IMAGES: usize = 64;

/// A training run writing into one folder.
pub struct Trainer<'a> {
    pub config: TrainConfig,
    pub out: PathBuf,
    pub train: &'a Frames,
    pub val: Option<&'a Frames>,
    /// Stop after this many epochs in this call (the run can be resumed later).
    pub stop_after: Option<usize>,
}

/// Where a run ended.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    pub epochs_done: usize,
    pub history: Vec<EpochRecord>,
    pub model: Option<PathBuf>,
}

impl Trainer<'_> {
    fn file(&self, name: &str) -> PathBuf {
        self.out.join(name)
    }

    /// Trains from scratch, or from the folder's checkpoint when `resume` is set.
    pub fn run(
        &self,
        resume: bool,
        mut progress: impl FnMut(Progress),
    ) -> Result<TrainOutcome, TrainError> {
        let config = &self.config;
        config.validate()?;
        if self.train.is_empty() {
            return Err(TrainError::Config(
                "no training image has a positive rectangle".into(),
            ));
        }
        std::fs::create_dir_all(&self.out).map_err(|e| io_err(&self.out, e))?;
        let device = burn::tensor::Device::flex().autodiff();
        let (mut bundle, mut optim, mut state) = if resume {
            self.resume_from(&device)?
        } else {
            device.seed(config.seed);
            let mut b = match &config.init_from {
                Some(path) => {
                    let b = ModelBundle::load(path, Some(config.model.kind()), &device)?;
                    if b.header.config != config.model {
                        return Err(TrainError::Config(format!(
                            "init_from {}: its network's config differs from the model's",
                            path.display()
                        )));
                    }
                    b
                }
                None => {
                    let stats = input_statistics(self.train, &config.augment);
                    ModelBundle::new(config.model.clone(), stats, &device)
                        .map_err(|e| TrainError::Config(e.to_string()))?
                }
            };
            b.header.description = match &config.init_from {
                Some(p) => format!(
                    "trained by `grasp train` from {}, seed {}",
                    p.display(),
                    config.seed
                ),
                None => format!("trained by `grasp train`, seed {}", config.seed),
            };
            let state = TrainState {
                epochs_done: 0,
                history: Vec::new(),
                config: config.clone(),
            };
            (b, optimizer(config), state)
        };
        let augmenter = Augmenter::new(config.augment.clone(), bundle.header.stats.clone())
            .map_err(|e| TrainError::Config(e.to_string()))?;
        let side = config.model.input_size();
        // Training accuracy is scored on a fixed, evenly spread subset: a curve, not a result.
        let n = self.train.len();
        let picked: Vec<usize> = if n <= TRAIN_SCORE_IMAGES {
            (0..n).collect()
        } else {
            (0..TRAIN_SCORE_IMAGES)
                .map(|k| k * n / TRAIN_SCORE_IMAGES)
                .collect()
        };
        let train_scored = self.train.subset(&picked);
        let mut run_epochs = 0;
        while state.epochs_done < config.epochs {
            if self.stop_after.is_some_and(|n| run_epochs >= n) {
                break;
            }
            let epoch = state.epochs_done;
            let started = std::time::Instant::now();
            let lr = config.learning_rate_at(epoch);
            device.seed(key(config.seed, &[1, epoch as u64]));
            let mut order: Vec<usize> = (0..self.train.len()).collect();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(key(
                config.seed,
                &[2, epoch as u64],
            )));
            let batches: Vec<&[usize]> = order.chunks(config.batch_size).collect();
            let mut loss_sum = 0.0;
            for (b, chunk) in batches.iter().enumerate() {
                let mut data = Vec::with_capacity(chunk.len() * INPUT_CHANNELS * side * side);
                let mut rects = Vec::with_capacity(chunk.len());
                for &i in chunk.iter() {
                    let mut rng =
                        ChaCha8Rng::seed_from_u64(key(config.seed, &[3, epoch as u64, i as u64]));
                    let view =
                        view_warp(&self.train.frames[i], self.train.views[i], &config.augment);
                    let mut a = augmenter.augment_in(
                        &self.train.prepared[i],
                        &self.train.positives[i],
                        &view,
                        &mut rng,
                    );
                    // Depth dropout: an RGB-D sample shown as colour only, so that one network
                    // serves frames with and without depth.
                    let mut dropout_rng =
                        ChaCha8Rng::seed_from_u64(key(config.seed, &[5, epoch as u64, i as u64]));
                    if config.depth_dropout > 0.0
                        && rand::Rng::random_bool(&mut dropout_rng, config.depth_dropout)
                    {
                        blank_depth_channels(&mut a.input);
                    }
                    data.extend_from_slice(&a.input.data);
                    rects.push(a.rects);
                }
                let mut rng =
                    ChaCha8Rng::seed_from_u64(key(config.seed, &[4, epoch as u64, b as u64]));
                let targets =
                    loss::targets_with(&config.model, &rects, config.regression_truths, &mut rng);
                let x = Tensor::<4>::from_data(
                    TensorData::new(data, [chunk.len(), INPUT_CHANNELS, side, side]),
                    &device,
                );
                let outputs: ModelTensors = bundle.model.forward_tensor(x);
                let l = loss::loss(outputs, &targets, &device);
                let value = f64::from(l.clone().into_scalar::<f32>());
                if !value.is_finite() {
                    // Stop before a non-finite step ruins the weights; the last checkpoint stays.
                    return Err(TrainError::Diverged {
                        epoch,
                        batch: b,
                        loss: value,
                        lr,
                    });
                }
                loss_sum += value * chunk.len() as f64;
                bundle.model = step(bundle.model, &mut optim, lr, l);
                progress(Progress::Batch {
                    epoch,
                    batch: b,
                    batches: batches.len(),
                    loss: value,
                });
            }
            let train_loss = loss_sum / self.train.len() as f64;
            let snapshot = |b: &ModelBundle| -> Result<ModelBundle, TrainError> {
                let bytes = b.to_bytes()?;
                Ok(ModelBundle::from_bytes(
                    &bytes,
                    "snapshot",
                    None,
                    &burn::tensor::Device::flex(),
                )?)
            };
            let (train_accuracy, _) = score(
                snapshot(&bundle)?,
                &train_scored,
                &config.augment,
                config.seed,
            );
            let (val_accuracy, val_loss) = match self.val {
                Some(v) if !v.is_empty() => {
                    let (a, l) = score(snapshot(&bundle)?, v, &config.augment, config.seed);
                    (Some(a), Some(l))
                }
                _ => (None, None),
            };
            state.history.push(EpochRecord {
                epoch,
                learning_rate: lr,
                train_loss,
                train_accuracy,
                val_loss,
                val_accuracy,
                seconds: started.elapsed().as_secs_f64(),
            });
            state.epochs_done += 1;
            run_epochs += 1;
            self.checkpoint(&bundle, &optim, &state)?;
            progress(Progress::Epoch(epoch));
        }
        let model = if state.epochs_done >= config.epochs {
            let path = self.file("model.bpk");
            bundle.save(&path)?;
            Some(path)
        } else {
            None
        };
        Ok(TrainOutcome {
            epochs_done: state.epochs_done,
            history: state.history,
            model,
        })
    }

    fn checkpoint(
        &self,
        bundle: &ModelBundle,
        optim: &ModuleOptimizer,
        state: &TrainState,
    ) -> Result<(), TrainError> {
        bundle.save(&self.file("checkpoint.bpk"))?;
        let bytes = optim
            .into_bytes()
            .map_err(|e| io_err(&self.file("optimizer.bpk"), format!("{e:?}")))?;
        let path = self.file("optimizer.bpk");
        write_atomic(&path, |w| w.write_all(&bytes)).map_err(|e| io_err(&path, e))?;
        let path = self.file("state.json");
        let json = serde_json::to_vec_pretty(state).map_err(|e| io_err(&path, e))?;
        write_atomic(&path, |w| w.write_all(&json)).map_err(|e| io_err(&path, e))?;
        let path = self.file("curves.csv");
        write_atomic(&path, |w| {
            writeln!(
                w,
                "epoch,learning_rate,train_loss,train_accuracy,val_loss,val_accuracy,seconds"
            )?;
            for r in &state.history {
                let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
                writeln!(
                    w,
                    "{},{},{:.6},{:.4},{},{},{:.1}",
                    r.epoch,
                    r.learning_rate,
                    r.train_loss,
                    r.train_accuracy,
                    opt(r.val_loss),
                    opt(r.val_accuracy),
                    r.seconds
                )?;
            }
            Ok(())
        })
        .map_err(|e| io_err(&path, e))?;
        let path = self.file("curves.png");
        match plot::plot_curves(&state.history, &path) {
            Ok(true) => {}
            Ok(false) => tracing::debug!("no font found: {} not drawn", path.display()),
            Err(e) => tracing::warn!("{}: {e}", path.display()),
        }
        Ok(())
    }

    fn resume_from(
        &self,
        device: &Device,
    ) -> Result<(ModelBundle, ModuleOptimizer, TrainState), TrainError> {
        let path = self.file("state.json");
        let err = |reason: String| TrainError::Resume {
            path: self.out.clone(),
            reason,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| err(format!("state.json: {e}")))?;
        let state: TrainState =
            serde_json::from_str(&text).map_err(|e| err(format!("state.json: {e}")))?;
        if state.config != self.config {
            return Err(err(
                "the checkpoint was made with another training config".into()
            ));
        }
        let bundle = ModelBundle::load(
            &self.file("checkpoint.bpk"),
            Some(self.config.model.kind()),
            device,
        )?;
        let bytes = std::fs::read(self.file("optimizer.bpk"))
            .map_err(|e| err(format!("optimizer.bpk: {e}")))?;
        let optim = optimizer(&self.config)
            .from_bytes(Bytes::from_bytes_vec(bytes))
            .map_err(|e| err(format!("optimizer.bpk: {e:?}")))?;
        Ok((bundle, optim, state))
    }
}
