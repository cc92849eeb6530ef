//! The shipped models in `weights/`: each one, run as the detector runs it (centre proposal, and
//! objects segmented in the depth; no labels), finds a grasp on both real Cornell frames that
//! passes the rectangle metric against the hand labels. This is the check that the committed weights work on real data; a known failure
//! would be listed here and in the README (there is none).

/// (network, frame) pairs whose top grasp is known to miss, as the README states.
const KNOWN_FAILURES: [(&str, &str); 0] = [];

mod common;

use common::real_cornell_dir;
use grasp_detector::data::{open_dataset, GraspDataset};
use grasp_detector::detector::{frame_crop_depth, Detector, DetectorConfig};
use grasp_detector::eval::{evaluate, EvalOptions, EvalReport};
use grasp_detector::models::{shipped_bundle_path, ModelBundle, ModelKind};
use grasp_detector::proposals::{ProposalConfig, ProposalMode};

/// The shipped bundle of `kind` on burn-flex with the default settings and proposals `mode`.
fn shipped_detector(kind: ModelKind, mode: ProposalMode) -> Detector {
    let device = burn::tensor::Device::flex();
    let bundle =
        ModelBundle::load_for_inference(&shipped_bundle_path(kind), Some(kind), &device).unwrap();
    let config = DetectorConfig {
        proposals: ProposalConfig {
            mode,
            crop_size: 320.0,
            crop_depth: frame_crop_depth(kind),
            ..ProposalConfig::default()
        },
        ..DetectorConfig::default()
    };
    Detector::new(bundle, device, config).unwrap()
}

/// The shipped model of `kind` scored on `indices` of `data` with proposals `mode`.
fn shipped_report(
    kind: ModelKind,
    mode: ProposalMode,
    data: &dyn GraspDataset,
    indices: &[usize],
) -> EvalReport {
    let detector = shipped_detector(kind, mode);
    evaluate(&detector, data, indices, &EvalOptions::default(), |_| {}).unwrap()
}

#[test]
fn shipped_models_grasp_the_real_frames() {
    let data = open_dataset(&real_cornell_dir()).unwrap();
    assert_eq!(data.len(), 2);
    let indices: Vec<usize> = (0..data.len()).collect();
    let mut failures = Vec::new();
    let mut total_bytes = 0;
    for kind in ModelKind::ALL {
        let path = shipped_bundle_path(kind);
        total_bytes += std::fs::metadata(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .len();
        // The centre proposal the models were trained with, and the object found in the real
        // sensor's depth (how `grasp detect` runs the regressors by default).
        for mode in [ProposalMode::Center, ProposalMode::DepthSegment] {
            let report = shipped_report(kind, mode, data.as_ref(), &indices);
            for image in &report.images {
                let known = KNOWN_FAILURES.contains(&(kind.name(), image.name.as_str()));
                assert!(
                    image.prediction.is_some(),
                    "{kind} ({}): no grasp on {}",
                    mode.name(),
                    image.name
                );
                if !image.success && !known {
                    failures.push(format!(
                        "{kind} ({}): {} top grasp {:?}, best IoU {:.3}",
                        mode.name(),
                        image.name,
                        image.prediction,
                        image.best_iou
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
    assert!(
        total_bytes < 30_000_000,
        "weights/ holds {total_bytes} bytes"
    );
}

/// Every shipped model on the real Cornell crops of `../shared/data/cornell-crops` (colour only,
/// the whole crop as the proposal): training objects, so a check that the committed weights learnt
/// real images (60 % or better; the synthetic-only models before them got under 5 %), not an
/// accuracy figure (README: the test objects).
#[test]
fn shipped_models_grasp_real_colour_only_crops() {
    let data = open_dataset(&real_cornell_dir().join("../cornell-crops")).unwrap();
    let indices: Vec<usize> = (0..data.len()).collect();
    for kind in ModelKind::ALL {
        let report = shipped_report(kind, ProposalMode::Full, data.as_ref(), &indices);
        let accuracy = report.metric.thresholds[0].accuracy;
        assert!(
            accuracy >= 0.6,
            "{kind}: {:.1} % of 32 crops",
            accuracy * 100.0
        );
    }
}

/// On colour-only crops the colour check moves openings only: the same grasps in the same order
/// with the same scores and angles, each centre moved along its opening and each opening within
/// 0.7-2x the network's; on some crops of the sample it does change them. GraspNet's openings
/// (its mask's extent) are left alone.
#[test]
fn the_colour_check_moves_only_openings_and_not_graspnets() {
    let data = open_dataset(&real_cornell_dir().join("../cornell-crops")).unwrap();
    for kind in [ModelKind::ResnetGrid, ModelKind::Graspnet] {
        let mut detector = shipped_detector(kind, ProposalMode::Full);
        let on = detector.config().clone();
        let mut off = on.clone();
        off.refine.enabled = false;
        let mut changed = 0;
        for i in 0..data.len() {
            let frame = data.load(i).unwrap().frame;
            detector.set_config(off.clone()).unwrap();
            let a = detector.detect(&frame, None);
            detector.set_config(on.clone()).unwrap();
            let b = detector.detect(&frame, None);
            assert_eq!(a.grasps.len(), b.grasps.len());
            for (p, q) in a.grasps.iter().zip(&b.grasps) {
                assert_eq!(
                    (p.score, p.rect.angle, p.rect.height),
                    (q.score, q.rect.angle, q.rect.height)
                );
                if kind == ModelKind::Graspnet {
                    assert_eq!(p.rect, q.rect);
                    continue;
                }
                let ratio = q.rect.width / p.rect.width;
                assert!((0.7 - 1e-9..=2.0 + 1e-9).contains(&ratio), "{ratio}");
                let (dx, dy) = (q.rect.x - p.rect.x, q.rect.y - p.rect.y);
                let across = -dx * p.rect.angle.sin() + dy * p.rect.angle.cos();
                assert!(
                    across.abs() < 1e-6,
                    "moved across its opening: {p:?} -> {q:?}"
                );
                changed += usize::from(p.rect != q.rect);
            }
        }
        if kind == ModelKind::ResnetGrid {
            assert!(changed > 0, "the colour check changed no opening");
        }
    }
}
