//! Cross-validation as the first paper's Table I: for each repeat (a new fold shuffle), train on all
//! folds but one and score the held-out fold, for every fold; a repeat's score is the accuracy over
//! all its held-out images; the report gives the mean, median and best repeat.

use super::{Frames, TrainConfig, TrainError, Trainer};
use crate::data::{GraspDataset, SplitKind};
use crate::detector::{Detector, DetectorConfig};
use crate::eval::{evaluate, test_indices, EvalOptions, FoldChoice};
use crate::models::{BackendKind, ModelBundle};
use crate::proposals::{ProposalConfig, ProposalMode};
use serde::Serialize;
use std::path::Path;

/// One held-out fold's result.
#[derive(Debug, Clone, Serialize)]
pub struct FoldResult {
    pub repeat: usize,
    pub fold: usize,
    pub train_images: usize,
    pub test_images: usize,
    /// Successes at each IoU threshold of the metric (0.25 first).
    pub successes: Vec<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CvReport {
    pub split: SplitKind,
    pub folds: usize,
    pub iou_thresholds: Vec<f64>,
    pub results: Vec<FoldResult>,
    /// Accuracy at IoU 0.25 over every held-out image of each repeat.
    pub repeat_accuracy: Vec<f64>,
    pub mean: f64,
    pub median: f64,
    pub best: f64,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// Trains and scores every fold of `repeats` shuffles (fold seed = repeat number). Each run writes
/// into `out/repeat<R>/fold<K>`.
pub fn cross_validate(
    data: &dyn GraspDataset,
    config: &TrainConfig,
    split: SplitKind,
    folds: usize,
    repeats: usize,
    out: &Path,
    mut on_fold: impl FnMut(&FoldResult),
) -> Result<CvReport, TrainError> {
    if repeats == 0 {
        return Err(TrainError::Config("repeats must be at least 1".into()));
    }
    let options = EvalOptions::default();
    let mut results = Vec::new();
    let mut repeat_accuracy = Vec::new();
    for repeat in 0..repeats {
        let (mut hits, mut images) = (0usize, 0usize);
        for fold in 0..folds {
            let choice = FoldChoice {
                kind: split,
                fold,
                folds,
                seed: repeat as u64,
            };
            let test =
                test_indices(data, Some(&choice)).map_err(|e| TrainError::Config(e.to_string()))?;
            let train: Vec<usize> = (0..data.len()).filter(|i| !test.contains(i)).collect();
            let mut frames = Frames::load_for_training(data, &train)?;
            if config.frame_proposals == ProposalMode::DepthSegment {
                frames.look_at_objects(&config.augment, config.frame_crop_depth);
            }
            let dir = out
                .join(format!("repeat{repeat}"))
                .join(format!("fold{fold}"));
            let trainer = Trainer {
                config: config.clone(),
                out: dir.clone(),
                train: &frames,
                val: None,
                stop_after: None,
                device: Default::default(),
            };
            let outcome = trainer.run(false, |_| {})?;
            let model = outcome.model.expect("a finished run writes model.bpk");
            let device = BackendKind::Flex.device();
            let bundle =
                ModelBundle::load_for_inference(&model, Some(config.model.kind()), &device)?;
            let detector = Detector::new(
                bundle,
                device,
                DetectorConfig {
                    proposals: ProposalConfig {
                        mode: config.frame_proposals,
                        crop_depth: config.frame_crop_depth,
                        ..super::centre_proposals(&config.augment)
                    },
                    ..DetectorConfig::default()
                },
            )
            .map_err(|e| TrainError::Config(e.to_string()))?;
            let report = evaluate(&detector, data, &test, &options, |_| {})
                .map_err(|e| TrainError::Config(e.to_string()))?;
            let successes: Vec<usize> = report
                .metric
                .thresholds
                .iter()
                .map(|t| t.successes)
                .collect();
            hits += successes[0];
            images += test.len();
            let r = FoldResult {
                repeat,
                fold,
                train_images: frames.len(),
                test_images: test.len(),
                successes,
            };
            on_fold(&r);
            results.push(r);
        }
        repeat_accuracy.push(hits as f64 / images.max(1) as f64);
    }
    let mean = repeat_accuracy.iter().sum::<f64>() / repeat_accuracy.len() as f64;
    Ok(CvReport {
        split,
        folds,
        iou_thresholds: options.iou_thresholds.clone(),
        results,
        median: median(&repeat_accuracy),
        best: repeat_accuracy.iter().copied().fold(0.0, f64::max),
        repeat_accuracy,
        mean,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(super::median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(super::median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
