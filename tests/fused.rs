//! Parity of the fused inference path with burn-flex: every network, tiny and small presets
//! plus bottleneck ResNets (only the full presets use them otherwise) and the other options, random weights, a batch
//! of two, and the shipped trained bundles (real batch-norm statistics, folded by the fused
//! path itself) on the real Cornell frames, through the whole detector.

mod common;

use burn::tensor::Device;
use common::{model_input, output_values, real_cornell_dir};
use grasp_detector::data::open_dataset;
use grasp_detector::detector::{Detector, DetectorConfig};
use grasp_detector::models::blocks::{BackboneConfig, BlockKind};
use grasp_detector::models::fused::FusedModel;
use grasp_detector::models::{
    shipped_bundle_path, BackendKind, ModelBundle, ModelConfig, ModelKind, ModelOutput, Preset,
};

/// Largest difference of every output, relative to the largest reference magnitude (at least 1).
fn relative_error(reference: &ModelOutput, fused: &ModelOutput) -> f32 {
    let pairs: Vec<(&[f32], &[f32])> = match (reference, fused) {
        (
            ModelOutput::Grid {
                confidence: a,
                rects: r,
                grid: g,
                batch: b,
            },
            ModelOutput::Grid {
                confidence: c,
                rects: s,
                grid: h,
                batch: d,
            },
        ) => {
            assert_eq!((g, b), (h, d));
            vec![(a, c), (r, s)]
        }
        (
            ModelOutput::Affordance {
                side: a, batch: b, ..
            },
            ModelOutput::Affordance {
                side: c, batch: d, ..
            },
        ) => {
            assert_eq!((a, b), (c, d), "affordance map size");
            vec![(output_values(reference), output_values(fused))]
        }
        (ModelOutput::Regression { .. }, ModelOutput::Regression { .. }) => {
            vec![(output_values(reference), output_values(fused))]
        }
        _ => panic!("different output kinds"),
    };
    let mut worst = 0.0f32;
    for (a, b) in pairs {
        assert_eq!(a.len(), b.len(), "output lengths");
        let scale = a.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        for (x, y) in a.iter().zip(b) {
            assert!(y.is_finite(), "fused output not finite");
            worst = worst.max((x - y).abs() / scale);
        }
    }
    worst
}

fn check(config: &ModelConfig, what: &str) {
    let device = Device::flex();
    device.seed(7);
    let model = config.init(&device);
    let side = config.input_size();
    let x = model_input(2, side, 3);
    let reference = model.forward(&x, 2, side, &device);
    let fused = FusedModel::compile(&model).forward(&x, 2, side);
    let err = relative_error(&reference, &fused);
    assert!(err < 1e-4, "{what}: fused differs from burn-flex by {err}");
}

#[test]
fn every_network_matches_burn_flex_tiny_and_small() {
    for kind in ModelKind::ALL {
        for preset in [Preset::Tiny, Preset::Small] {
            let mut config = ModelConfig::preset(kind, preset);
            // 96 px keeps the small presets quick while every stage keeps a map of 2 px or more.
            if preset == Preset::Small {
                config.set_input_size(96);
            }
            check(&config, &format!("{kind} {}", preset.name()));
        }
    }
}

#[test]
fn winograd_layers_match_burn_flex() {
    // Stages of 28 x 28 x 64 and 14 x 14 x 256 at 112 px: 3x3 layers that the fused path runs
    // as Winograd F(2x2, 3x3), in chunks of blocks and in whole-map steps.
    let mut config = ModelConfig::preset(ModelKind::ResnetUnimodal, Preset::Tiny);
    if let ModelConfig::ResnetUnimodal(c) = &mut config {
        c.backbone = BackboneConfig {
            block: BlockKind::Basic,
            layers: [1, 1, 1, 1],
            widths: [64, 256, 16, 16],
            stem: 64,
        };
    }
    config.set_input_size(112);
    check(&config, "resnet_unimodal with Winograd layers");
}

#[test]
fn bottleneck_resnets_match_burn_flex() {
    let backbone = BackboneConfig {
        block: BlockKind::Bottleneck,
        layers: [2, 1, 1, 1],
        widths: [4, 8, 8, 16],
        stem: 8,
    };
    for kind in [ModelKind::ResnetUnimodal, ModelKind::ResnetMultimodal] {
        let mut config = ModelConfig::preset(kind, Preset::Tiny);
        match &mut config {
            ModelConfig::ResnetUnimodal(c) => c.backbone = backbone.clone(),
            ModelConfig::ResnetMultimodal(c) => c.backbone = backbone.clone(),
            _ => unreachable!(),
        }
        check(&config, &format!("{kind} bottleneck"));
    }
    // RGB input of the unimodal network, and a GraspNet with the full preset's dilation.
    let mut config = ModelConfig::preset(ModelKind::ResnetUnimodal, Preset::Tiny);
    if let ModelConfig::ResnetUnimodal(c) = &mut config {
        c.input = grasp_detector::models::UnimodalInput::Rgb;
    }
    check(&config, "resnet_unimodal rgb");
    let mut config = ModelConfig::preset(ModelKind::Graspnet, Preset::Tiny);
    if let ModelConfig::Graspnet(c) = &mut config {
        c.dilation = 8;
    }
    check(&config, "graspnet dilation 8");
    let mut config = ModelConfig::preset(ModelKind::ResnetGrid, Preset::Tiny);
    if let ModelConfig::ResnetGrid(c) = &mut config {
        c.rectangles_from = grasp_detector::models::RectanglesFrom::Flat;
    }
    check(&config, "resnet_grid flat rectangle head");
}

#[test]
fn shipped_bundles_detect_the_same_grasps_fused_and_on_flex() {
    let data = open_dataset(&real_cornell_dir()).unwrap();
    for kind in ModelKind::ALL {
        let path = shipped_bundle_path(kind);
        let device = Device::flex();
        // The fused path folds the real batch-norm statistics itself from the unfolded network.
        let unfolded = ModelBundle::load(&path, Some(kind), &device).unwrap();
        let folded = ModelBundle::load_for_inference(&path, Some(kind), &device).unwrap();
        let side = folded.header.config.input_size();
        let x = model_input(1, side, 11);
        let reference = folded.model.forward(&x, 1, side, &device);
        let fused = FusedModel::compile(&unfolded.model).forward(&x, 1, side);
        let err = relative_error(&reference, &fused);
        assert!(err < 1e-4, "{kind} shipped: fused differs by {err}");

        let flex = Detector::new(folded, device, DetectorConfig::default()).unwrap();
        let fused = Detector::with_backend(unfolded, BackendKind::Fused, DetectorConfig::default())
            .unwrap();
        assert!(fused.is_fused() && !flex.is_fused());
        for i in 0..data.len() {
            let frame = data.load(i).unwrap().frame;
            let a = flex.detect(&frame, None);
            let b = fused.detect(&frame, None);
            assert_eq!(a.grasps.len(), b.grasps.len(), "{kind} frame {i}");
            for (g, h) in a.grasps.iter().zip(&b.grasps) {
                assert!((g.score - h.score).abs() < 1e-3, "{kind} frame {i} score");
                let (p, q) = (g.rect, h.rect);
                let d = (p.x - q.x).abs() + (p.y - q.y).abs() + (p.width - q.width).abs();
                assert!(d < 0.05, "{kind} frame {i}: {p:?} vs {q:?}");
            }
            let diff = a
                .affordance
                .pixels()
                .zip(b.affordance.pixels())
                .filter(|(p, q)| p.0[0].abs_diff(q.0[0]) > 1)
                .count();
            assert!(
                diff <= 16,
                "{kind} frame {i}: {diff} affordance pixels differ"
            );
        }
    }
}
