//! Scoring a bundle on held frames the way it will run: rectangle-metric accuracy of the
//! detector's best grasp and the training loss, on centre crops without augmentation.

use super::frames::centre_proposals;
use super::{loss, Frames};
use crate::detector::{Detector, DetectorConfig};
use crate::geometry::{GraspRect, RectangleMetric};
use crate::models::{ModelBundle, INPUT_CHANNELS};
use crate::preprocess::AugmentConfig;
use crate::tta::TtaConfig;
use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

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
    for (i, (frame, truths)) in frames.frames.iter().zip(&frames.positives).enumerate() {
        let prepared = frames.prepared(i);
        let proposal = frames.view(i, augment);
        let d = detector.detect_prepared(frame, &prepared, Some(proposal));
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
