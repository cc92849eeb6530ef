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
//!
//! This file holds the epoch loop ([`Trainer::run`]), the batch it feeds ([`prepare_batch`]) and the
//! step it takes ([`train_step`], which `grasp bench --train` times too); the config is in
//! `config.rs`, the frames and their unaugmented views in `frames.rs`, per-epoch scoring in
//! `score.rs`, the folder's files and resuming in `checkpoint.rs`, the optimiser's update in
//! `sgd.rs`, the losses in [`loss`], the curves' picture in [`plot`], cross-validation in [`cv`]
//! and averaged bundles in [`average`].

pub mod average;
mod checkpoint;
mod config;
pub mod cv;
mod device;
mod frames;
pub mod loss;
pub mod plot;
mod score;
mod sgd;

pub use config::{TrainConfig, TrainConfigError};
pub use device::{DeviceError, TrainDevice};
pub use frames::{centre_proposals, input_statistics, view_proposal, Frames};
pub use score::score;

use crate::data::DataError;
use crate::geometry::GraspRect;
use crate::models::{GraspModel, ModelBundle, ModelError, ModelTensors, INPUT_CHANNELS};
use crate::preprocess::{blank_depth_channels, Augmenter};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use checkpoint::TrainState;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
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
    #[error(transparent)]
    Device(#[from] DeviceError),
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

/// The optimiser `grasp train` steps with: SGD with the config's (Nesterov) momentum, weight decay
/// and per-tensor gradient clipping.
pub fn optimizer(config: &TrainConfig) -> ModuleOptimizer {
    let sgd = sgd::FusedSgd {
        momentum: (config.momentum > 0.0).then_some(config.momentum as f32),
        nesterov: config.nesterov,
        weight_decay: (config.weight_decay > 0.0).then_some(config.weight_decay),
    };
    let optim = ModuleOptimizer::from(sgd);
    match config.gradient_clip_norm {
        Some(norm) => {
            optim.with_grad_clipping(burn::grad_clipping::GradientClippingConfig::Norm(norm).init())
        }
        None => optim,
    }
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

/// One batch as the network is fed it: standardised seven-channel inputs and the loss's targets.
pub struct Batch {
    /// `[len, 7, side, side]`, row-major.
    pub input: Vec<f32>,
    pub len: usize,
    pub side: usize,
    pub targets: loss::Targets,
}

/// A random batch: inputs uniform in [-1, 1] and targets built by `loss::targets_with` from one
/// to five random rectangles per image, as `grasp train` builds them from labels (the training
/// benchmark and the device parity test).
pub fn random_batch(config: &TrainConfig, seed: u64) -> Batch {
    let side = config.model.input_size();
    let n = config.batch_size;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let input: Vec<f32> = (0..n * INPUT_CHANNELS * side * side)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let s = side as f64;
    let rects: Vec<Vec<GraspRect>> = (0..n)
        .map(|_| {
            (0..rng.random_range(1..=5))
                .map(|_| {
                    GraspRect::new(
                        rng.random_range(0.25 * s..0.75 * s),
                        rng.random_range(0.25 * s..0.75 * s),
                        rng.random_range(0.1 * s..0.35 * s),
                        rng.random_range(0.05 * s..0.15 * s),
                        rng.random_range(-1.5..1.5),
                    )
                })
                .collect()
        })
        .collect();
    let targets = loss::targets_with(&config.model, &rects, config.regression_truths, &mut rng);
    Batch {
        input,
        len: n,
        side,
        targets,
    }
}

/// Batch `b` of `epoch`, built from `frames` at `chunk` as every epoch builds it: each frame
/// augmented (rotation, crop, resize, colour, standardisation, lighting), depth dropped at the
/// config's rate, and the targets drawn; seeded by (seed, epoch, frame or batch).
pub fn prepare_batch(
    config: &TrainConfig,
    augmenter: &Augmenter,
    frames: &Frames,
    chunk: &[usize],
    epoch: usize,
    b: usize,
) -> Batch {
    let side = config.model.input_size();
    let mut input = Vec::with_capacity(chunk.len() * INPUT_CHANNELS * side * side);
    let mut rects = Vec::with_capacity(chunk.len());
    for &i in chunk {
        let mut rng = ChaCha8Rng::seed_from_u64(key(config.seed, &[3, epoch as u64, i as u64]));
        let view = frames
            .view(i, &config.augment)
            .warp(config.augment.output_size);
        let mut a =
            augmenter.augment_in(&frames.prepared(i), &frames.positives[i], &view, &mut rng);
        // Depth dropout: an RGB-D sample shown as colour only, so that one network serves
        // frames with and without depth.
        let mut dropout_rng =
            ChaCha8Rng::seed_from_u64(key(config.seed, &[5, epoch as u64, i as u64]));
        if config.depth_dropout > 0.0
            && rand::Rng::random_bool(&mut dropout_rng, config.depth_dropout)
        {
            blank_depth_channels(&mut a.input);
        }
        input.extend_from_slice(&a.input.data);
        rects.push(a.rects);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(key(config.seed, &[4, epoch as u64, b as u64]));
    let targets = loss::targets_with(&config.model, &rects, config.regression_truths, &mut rng);
    Batch {
        input,
        len: chunk.len(),
        side,
        targets,
    }
}

/// The loss of a step was not finite; no update was made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NonFiniteLoss(pub f64);

/// One training step, the one `grasp train` takes per batch: the forward pass on the autodiff
/// device `device` (batch norm and dropout in training mode), the papers' loss, backward, and
/// the optimiser's update at `lr`. Returns the updated model and the batch's loss.
pub fn train_step(
    model: GraspModel,
    optim: &mut ModuleOptimizer,
    lr: f64,
    batch: Batch,
    device: &Device,
) -> Result<(GraspModel, f64), NonFiniteLoss> {
    let shape = [batch.len, INPUT_CHANNELS, batch.side, batch.side];
    let x = Tensor::<4>::from_data(TensorData::new(batch.input, shape), device);
    let outputs: ModelTensors = model.forward_tensor(x);
    let l = loss::loss(outputs, &batch.targets, device);
    let value = f64::from(l.clone().into_scalar::<f32>());
    if !value.is_finite() {
        return Err(NonFiniteLoss(value));
    }
    Ok((step(model, optim, lr, l), value))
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
    /// Where the steps run (validation scoring stays on the CPU).
    pub device: TrainDevice,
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
        for frames in std::iter::once(self.train).chain(self.val) {
            if frames.camera_view != config.frame_proposals {
                return Err(TrainError::Config(format!(
                    "frame_proposals is {}, but the frames are seen through {} \
                     (Frames::look_at_objects sees them through depth_segment)",
                    config.frame_proposals.name(),
                    frames.camera_view.name()
                )));
            }
        }
        if self.train.is_empty() {
            return Err(TrainError::Config(
                "no training image has a positive rectangle".into(),
            ));
        }
        std::fs::create_dir_all(&self.out).map_err(|e| io_err(&self.out, e))?;
        let device = self.device.burn_device()?.autodiff();
        let (mut bundle, mut optim, mut state) = if resume {
            self.resume_from(&device)?
        } else {
            device.seed(config.seed);
            let mut b = match &config.init_from {
                Some(path) => {
                    let mut b = ModelBundle::load(path, Some(config.model.kind()), &device)?;
                    if !b.header.config.same_network(&config.model) {
                        b = b.deepened(&config.model, &device).ok_or_else(|| {
                            TrainError::Config(format!(
                                "init_from {}: its network's config differs from the model's \
                                 (only resnet_grid may differ, by more blocks in a stage)",
                                path.display()
                            ))
                        })?;
                    }
                    // The recipe's decoding settings (GraspNet's blob -> rectangle) apply.
                    b.header.config = config.model.clone();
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
            // The next batch is prepared on a thread of its own while this one's step runs (a
            // batch depends only on its epoch and index, so the order of work changes nothing).
            let train = self.train;
            let mut model = Some(bundle.model);
            std::thread::scope(|scope| -> Result<(), TrainError> {
                let (ready, next) = std::sync::mpsc::sync_channel(1);
                let (augmenter, batches) = (&augmenter, &batches);
                scope.spawn(move || {
                    for (b, chunk) in batches.iter().enumerate() {
                        let batch = prepare_batch(config, augmenter, train, chunk, epoch, b);
                        if ready.send(batch).is_err() {
                            break; // the epoch stopped
                        }
                    }
                });
                for (b, chunk) in batches.iter().enumerate() {
                    let batch = next.recv().expect("the batch thread sends every batch");
                    let before = model.take().expect("the model is back after every step");
                    let (after, value) = match train_step(before, &mut optim, lr, batch, &device) {
                        Ok(done) => done,
                        // Stopped before a non-finite step ruins the weights; the last
                        // checkpoint stays.
                        Err(NonFiniteLoss(loss)) => {
                            return Err(TrainError::Diverged {
                                epoch,
                                batch: b,
                                loss,
                                lr,
                            })
                        }
                    };
                    model = Some(after);
                    loss_sum += value * chunk.len() as f64;
                    progress(Progress::Batch {
                        epoch,
                        batch: b,
                        batches: batches.len(),
                        loss: value,
                    });
                }
                Ok(())
            })?;
            bundle.model = model.expect("the model is back after the epoch");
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
}
