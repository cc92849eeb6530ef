//! Argument groups shared by several commands.

use anyhow::{bail, Result};
use clap::Args;
use grasp_detector::data::{Part, SplitKind};
use grasp_detector::detector::{frame_crop_depth, frame_proposals, Detector, DetectorConfig};
use grasp_detector::eval::FoldChoice;
use grasp_detector::models::{
    shipped_bundle_path, BackendKind, ModelBundle, ModelConfig, ModelKind, Preset, DEFAULT_MODEL,
};
use grasp_detector::proposals::{ProposalConfig, ProposalMode};
use grasp_detector::refine::RefineConfig;
use grasp_detector::train::TrainConfig;
use grasp_detector::tta::TtaConfig;
use std::path::PathBuf;

/// A model bundle and how to run it on frames.
#[derive(Args)]
pub struct DetectorArgs {
    /// Model bundle (`.bpk`); without it, the shipped bundle of `--kind` in `weights/`
    /// (`GRASP_WEIGHTS_DIR` overrides the folder).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Which shipped model to run when `--model` is left out.
    #[arg(long, default_value_t = DEFAULT_MODEL)]
    pub kind: ModelKind,
    /// Proposal mode: center, full or depth_segment [default: the model's own on camera frames,
    /// depth_segment for the regressors and center for the others; `eval`: full on Cornell crops].
    #[arg(long)]
    pub proposals: Option<ProposalMode>,
    /// Side of the centre crop, pixels of a 640-wide frame.
    #[arg(long, default_value_t = 320.0)]
    pub crop_size: f64,
    /// depth_segment: an object's least crop (`--crop-size`) shrinks by `crop-depth / depth`
    /// where the depth around it is farther than this (metres), so a far object fills its crop
    /// as a near one does; 0 never shrinks [default: the model's own, 1.2 for the regressors, 0
    /// for the others].
    #[arg(long)]
    pub crop_depth: Option<f64>,
    /// Leave the openings as the network gave them (not fitted to the object in depth or colour,
    /// no demotion of grasps whose centre is off the object).
    #[arg(long)]
    pub no_refine: bool,
    /// Test-time augmentation (on by default): each proposal also seen mirrored, turned 90
    /// degrees (and mirrored) and at 0.9 scale, candidates re-scored by the views that agree;
    /// `--tta off` runs one view.
    #[arg(long, default_value = "on", value_parser = ["on", "off"])]
    pub tta: String,
    /// The turned views' angles, degrees, comma separated (with `--tta on`).
    #[arg(long, value_delimiter = ',', default_values_t = TtaConfig::default().rotations_deg)]
    pub tta_rotations: Vec<f64>,
    /// The rescaled views' factors of the crop's side, comma separated (with `--tta on`).
    #[arg(long, value_delimiter = ',', default_values_t = TtaConfig::default().scales)]
    pub tta_scales: Vec<f64>,
    /// Backend to run the network on: fused (our kernels), flex or ndarray (burn).
    #[arg(long, default_value = "fused")]
    pub backend: BackendKind,
}

impl DetectorArgs {
    /// The bundle file: `--model`, or the shipped bundle of `--kind`.
    pub fn model_path(&self) -> PathBuf {
        self.model
            .clone()
            .unwrap_or_else(|| shipped_bundle_path(self.kind))
    }

    /// Loads the bundle for inference and builds the detector, keeping at most `top_k` grasps,
    /// with `--proposals` or the model's own way of looking at camera frames.
    pub fn detector(&self, top_k: usize) -> Result<Detector> {
        self.detector_viewing(top_k, ProposalMode::Center)
    }

    /// [`DetectorArgs::detector`] on images seen as `view` (a data set's): camera frames
    /// (`center`) get the model's own proposals, cropped images their own view.
    pub fn detector_viewing(&self, top_k: usize, view: ProposalMode) -> Result<Detector> {
        let device = self.backend.device();
        let path = self.model_path();
        let kind = self.model.is_none().then_some(self.kind);
        let bundle = ModelBundle::load_for_inference(&path, kind, &device)?;
        let mode = self.proposals.unwrap_or(match view {
            ProposalMode::Center => frame_proposals(bundle.kind()),
            cropped => cropped,
        });
        let config = DetectorConfig {
            proposals: ProposalConfig {
                mode,
                crop_size: self.crop_size,
                crop_depth: self
                    .crop_depth
                    .unwrap_or_else(|| frame_crop_depth(bundle.kind())),
                ..ProposalConfig::default()
            },
            top_k,
            refine: RefineConfig {
                enabled: !self.no_refine,
                ..RefineConfig::default()
            },
            tta: TtaConfig {
                enabled: self.tta == "on",
                rotations_deg: self.tta_rotations.clone(),
                scales: self.tta_scales.clone(),
                ..TtaConfig::default()
            },
            ..DetectorConfig::default()
        };
        Ok(Detector::with_backend(bundle, self.backend, config)?)
    }
}

/// One fold of a cross-validation split.
#[derive(Args)]
pub struct SplitArgs {
    /// Split the images image-wise or object-wise (without it: every image).
    #[arg(long)]
    pub split: Option<SplitKind>,
    /// The fold, 0 to folds - 1 (with --split).
    #[arg(long, default_value_t = 0)]
    pub fold: usize,
    /// Number of cross-validation folds (with --split); train and evaluate with the same.
    #[arg(long, default_value_t = 5)]
    pub folds: usize,
    /// Seed of the fold shuffle (with --split); train and evaluate with the same.
    #[arg(long, default_value_t = 0)]
    pub split_seed: u64,
}

/// One part of the fixed object-wise protocol (object id % 5: 0 test, 1 validation, else train).
#[derive(Args)]
pub struct PartArgs {
    /// Score only this part of the protocol: train, val or test (needs numeric object ids).
    #[arg(long, conflicts_with = "split")]
    pub part: Option<Part>,
}

impl SplitArgs {
    pub fn choice(&self) -> Result<Option<FoldChoice>> {
        if self.split.is_none() && self.fold != 0 {
            bail!("--fold {} needs --split image|object", self.fold);
        }
        Ok(self.split.map(|kind| FoldChoice {
            kind,
            fold: self.fold,
            folds: self.folds,
            seed: self.split_seed,
        }))
    }
}

/// What to train: a JSON training config, or a network name with a preset and the first paper's
/// schedule.
#[derive(Args)]
pub struct TrainConfigArgs {
    /// A training config (JSON, `TrainConfig`) or a network name.
    #[arg(long, default_value = "resnet_grid")]
    pub model: String,
    /// Size preset when `--model` names a network.
    #[arg(long, default_value = "small")]
    pub preset: Preset,
    /// Override the number of epochs.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Override the batch size.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Override the initial learning rate.
    #[arg(long)]
    pub learning_rate: Option<f64>,
    /// Clip each gradient tensor to this norm.
    #[arg(long)]
    pub gradient_clip_norm: Option<f32>,
    /// Override the network's input side (and the augmentation's output size).
    #[arg(long)]
    pub input_size: Option<usize>,
    /// Override the epochs at which the learning rate is divided (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub lr_steps: Option<Vec<usize>>,
    /// Override the seed of the weights, order and augmentation.
    #[arg(long)]
    pub seed: Option<u64>,
}

impl TrainConfigArgs {
    pub fn config(&self) -> Result<TrainConfig> {
        let mut config = match self.model.parse::<ModelKind>() {
            Ok(kind) => TrainConfig::paper(ModelConfig::preset(kind, self.preset)),
            Err(_) => TrainConfig::read(std::path::Path::new(&self.model))?,
        };
        if let Some(e) = self.epochs {
            config.epochs = e;
        }
        if let Some(b) = self.batch_size {
            config.batch_size = b;
        }
        if let Some(lr) = self.learning_rate {
            config.learning_rate = lr;
        }
        if self.gradient_clip_norm.is_some() {
            config.gradient_clip_norm = self.gradient_clip_norm;
        }
        if let Some(n) = self.input_size {
            config.model.set_input_size(n);
            config.augment.output_size = n as u32;
        }
        if let Some(steps) = &self.lr_steps {
            config.lr_steps = steps.clone();
        }
        if let Some(s) = self.seed {
            config.seed = s;
        }
        config.validate()?;
        Ok(config)
    }
}

/// `--device NAME` of `grasp train` and `grasp bench --train`.
pub fn parse_device(s: &str) -> Result<grasp_detector::train::TrainDevice, String> {
    s.parse()
}
