//! The networks behind one contract: shapes, bundles on disk, batch-norm folding, backend parity,
//! and the detector on real frames.

mod common;

use common::{grasp_bin, init_tiny_bundle, model_input, output_values, real_cornell_dir};
use grasp_detector::data::cornell::CornellDataset;
use grasp_detector::data::GraspDataset;
use grasp_detector::detector::{Detector, DetectorConfig};
use grasp_detector::models::{
    BackendKind, ModelBundle, ModelConfig, ModelError, ModelKind, ModelOutput, Preset,
};
use grasp_detector::preprocess::{channel, ChannelStats};
use grasp_detector::proposals::Proposal;

fn tiny_bundle(kind: ModelKind, seed: u64) -> ModelBundle {
    let device = BackendKind::Flex.device();
    device.seed(seed);
    ModelBundle::new(
        ModelConfig::preset(kind, Preset::Tiny),
        ChannelStats::identity(channel::COUNT),
        &device,
    )
    .unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn every_network_gives_its_output_shape() {
    let device = BackendKind::Flex.device();
    for kind in ModelKind::ALL {
        let b = tiny_bundle(kind, 1);
        let side = b.header.config.input_size();
        let out = b.model.forward(&model_input(2, side, 0), 2, side, &device);
        match (kind, &out) {
            (
                ModelKind::ResnetGrid,
                ModelOutput::Grid {
                    grid,
                    confidence,
                    rects,
                    ..
                },
            ) => {
                assert_eq!((*grid, confidence.len(), rects.len()), (7, 98, 2 * 49 * 6));
            }
            (
                ModelKind::ResnetUnimodal | ModelKind::ResnetMultimodal,
                ModelOutput::Regression { values, .. },
            ) => {
                assert_eq!(values.len(), 12);
            }
            (
                ModelKind::Graspnet,
                ModelOutput::Affordance {
                    side: s,
                    probability,
                    ..
                },
            ) => {
                assert_eq!(*s, side);
                assert_eq!(probability.len(), 2 * side * side);
                assert!(probability.iter().all(|p| (0.0..=1.0).contains(p)));
            }
            _ => panic!("{kind}: unexpected output {out:?}"),
        }
        assert!(output_values(&out).iter().all(|v| v.is_finite()), "{kind}");
        assert!(b.model.num_params() > 1000, "{kind}");
    }
}

#[test]
fn bundles_round_trip_and_fold_without_changing_outputs() {
    let device = BackendKind::Flex.device();
    let dir = tempfile::tempdir().unwrap();
    for kind in ModelKind::ALL {
        let b = tiny_bundle(kind, 2);
        let side = b.header.config.input_size();
        let x = model_input(1, side, 5);
        let before = b.model.forward(&x, 1, side, &device);
        let path = dir.path().join(format!("{kind}.bpk"));
        b.save(&path).unwrap();
        let loaded = ModelBundle::load(&path, Some(kind), &device).unwrap();
        assert_eq!(loaded.header, b.header);
        let after = loaded.model.forward(&x, 1, side, &device);
        assert_eq!(
            output_values(&before),
            output_values(&after),
            "{kind}: reloaded weights differ"
        );
        let folded = ModelBundle::load_for_inference(&path, Some(kind), &device).unwrap();
        let f = folded.model.forward(&x, 1, side, &device);
        assert!(
            max_diff(output_values(&before), output_values(&f)) < 1e-4,
            "{kind}: folding changed the output"
        );
    }
}

#[test]
fn trained_batch_norm_statistics_survive_a_save() {
    let training = BackendKind::Flex.device().autodiff();
    let plain = BackendKind::Flex.device();
    for kind in ModelKind::ALL {
        let b = ModelBundle::new(
            ModelConfig::preset(kind, Preset::Tiny),
            ChannelStats::identity(channel::COUNT),
            &training,
        )
        .unwrap();
        let side = b.header.config.input_size();
        let x = model_input(2, side, 3);
        // A training-mode pass moves the running statistics away from their initial values.
        let t = burn::tensor::Tensor::<4>::from_data(
            burn::tensor::TensorData::new(x.clone(), [2, channel::COUNT, side, side]),
            &training,
        );
        let _ = b.model.forward_tensor(t);
        let bytes = b.to_bytes().unwrap();
        let in_memory = b.model.valid().forward(&x, 2, side, &plain);
        let reloaded = ModelBundle::from_bytes(&bytes, "mem", Some(kind), &plain).unwrap();
        let out = reloaded.model.forward(&x, 2, side, &plain);
        assert!(
            max_diff(output_values(&in_memory), output_values(&out)) < 1e-5,
            "{kind}"
        );
    }
}

#[test]
fn bad_bundles_are_refused_with_the_reason() {
    let device = BackendKind::Flex.device();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("grid.bpk");
    tiny_bundle(ModelKind::ResnetGrid, 3).save(&path).unwrap();

    let err = ModelBundle::load(&path, Some(ModelKind::Graspnet), &device).unwrap_err();
    assert!(matches!(err, ModelError::WrongKind { .. }), "{err}");
    assert!(err.to_string().contains("resnet_grid") && err.to_string().contains("graspnet"));

    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.bpk");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = ModelBundle::load(&cut, None, &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("cut.bpk"), "{err}");

    let junk = dir.path().join("junk.bpk");
    std::fs::write(&junk, b"not a bundle at all").unwrap();
    assert!(matches!(
        ModelBundle::load(&junk, None, &device),
        Err(ModelError::NotABundle { .. })
    ));
    assert!(matches!(
        ModelBundle::load(&dir.path().join("missing.bpk"), None, &device),
        Err(ModelError::Io { .. })
    ));

    // A newer format version, and a config whose shape disagrees with the weights.
    let mut b = tiny_bundle(ModelKind::ResnetGrid, 3);
    b.header.version = 99;
    let v99 = dir.path().join("v99.bpk");
    b.save(&v99).unwrap();
    assert!(matches!(
        ModelBundle::load(&v99, None, &device),
        Err(ModelError::Version { found: 99, .. })
    ));
    let mut b = tiny_bundle(ModelKind::ResnetGrid, 3);
    if let ModelConfig::ResnetGrid(c) = &mut b.header.config {
        c.widths[4] = 24;
    }
    let reshaped = dir.path().join("reshaped.bpk");
    b.save(&reshaped).unwrap();
    let err = ModelBundle::load(&reshaped, None, &device).unwrap_err();
    assert!(matches!(err, ModelError::Weights { .. }), "{err}");
}

#[test]
fn a_header_claiming_a_huge_network_is_refused_before_it_is_built() {
    // The header describes the network that is built before the weights are read: one claiming
    // a billion blocks, or channels beyond any model, must be refused, not built (the loader would
    // build every block, and a parameter change naming such a file would take the node down).
    let device = BackendKind::Flex.device();
    fn grid(c: &mut ModelConfig) -> &mut grasp_detector::models::ResnetGridConfig {
        match c {
            ModelConfig::ResnetGrid(g) => g,
            _ => unreachable!("a resnet_grid bundle"),
        }
    }
    type Edit = fn(&mut ModelConfig);
    let cases: [(&str, Edit); 4] = [
        ("blocks", |c| grid(c).blocks[2] = 1_000_000_000),
        ("width", |c| grid(c).widths[4] = 1 << 40),
        ("grid", |c| grid(c).grid = 1 << 20),
        ("input", |c| c.set_input_size(1 << 30)),
    ];
    for (what, edit) in cases {
        let mut b = tiny_bundle(ModelKind::ResnetGrid, 3);
        edit(&mut b.header.config);
        let bytes = b.to_bytes().unwrap();
        let err = ModelBundle::from_bytes(&bytes, "huge.bpk", None, &device).unwrap_err();
        assert!(
            matches!(err, ModelError::BadConfig { .. }) && err.to_string().contains("largest"),
            "{what}: {err}"
        );
    }
    // Every preset is within the bounds.
    for kind in ModelKind::ALL {
        for preset in Preset::ALL {
            ModelConfig::preset(kind, preset).validate().unwrap();
        }
    }
}

#[test]
fn flex_and_ndarray_agree() {
    let dir = tempfile::tempdir().unwrap();
    for kind in ModelKind::ALL {
        let path = dir.path().join(format!("{kind}.bpk"));
        tiny_bundle(kind, 4).save(&path).unwrap();
        let mut outs = Vec::new();
        for backend in [BackendKind::Flex, BackendKind::Ndarray] {
            let device = backend.device();
            let b = ModelBundle::load_for_inference(&path, Some(kind), &device).unwrap();
            let side = b.header.config.input_size();
            outs.push(b.model.forward(&model_input(1, side, 9), 1, side, &device));
        }
        let d = max_diff(output_values(&outs[0]), output_values(&outs[1]));
        assert!(d < 1e-3, "{kind}: flex and ndarray differ by {d}");
    }
}

#[test]
fn detector_maps_grasps_into_the_real_frame() {
    let data = CornellDataset::open(&real_cornell_dir()).unwrap();
    let frame = data.load(0).unwrap().frame;
    for kind in ModelKind::ALL {
        let device = BackendKind::Flex.device();
        let bundle = tiny_bundle(kind, 5);
        let detector = Detector::new(bundle, device, DetectorConfig::default()).unwrap();
        let d = detector.detect(&frame, None);
        assert_eq!(d.affordance.dimensions(), (640, 480), "{kind}");
        assert_eq!(d.proposals.len(), 1);
        // Scores are ranked and every grasp comes from the one centre crop.
        for pair in d.grasps.windows(2) {
            assert!(pair[0].score >= pair[1].score, "{kind}");
        }
        for g in &d.grasps {
            assert_eq!(g.proposal, 0);
            assert!(g.rect.is_valid(), "{kind}: {g:?}");
            // Cornell frames carry intrinsics: every grasp on valid depth has a pose (a random
            // tiny network may put one in a hole, which has none).
            match g.pose {
                Some(pose) => assert!(
                    pose.position[2] > 0.3 && pose.position[2] < 2.0,
                    "{kind}: {pose:?}"
                ),
                None => assert!(
                    frame.depth_near(g.rect.x, g.rect.y, 2).is_none(),
                    "{kind}: no pose for a grasp on valid depth: {g:?}"
                ),
            }
        }
        if kind == ModelKind::ResnetGrid {
            // (A random regressor's one grasp a view may fall off the frame, which gives none.)
            assert!(!d.grasps.is_empty(), "{kind}: the grid always proposes");
        }
    }
}

#[test]
fn a_crop_past_the_frame_edge_gives_no_grasp_off_the_frame() {
    let data = CornellDataset::open(&real_cornell_dir()).unwrap();
    let frame = data.load(0).unwrap().frame;
    // Centred on the top-left corner: three quarters of the crop are padding.
    let corner = Proposal {
        center: [0.0, 0.0],
        size: 240.0,
    };
    for kind in ModelKind::ALL {
        let device = BackendKind::Flex.device();
        let detector =
            Detector::new(tiny_bundle(kind, 5), device, DetectorConfig::default()).unwrap();
        let d = detector.detect(&frame, Some(corner));
        let (w, h) = (f64::from(frame.width()), f64::from(frame.height()));
        for g in &d.grasps {
            assert!(
                (0.0..w).contains(&g.rect.x) && (0.0..h).contains(&g.rect.y),
                "{kind}: {g:?}"
            );
        }
        if kind == ModelKind::ResnetGrid {
            // Its 7x7 cells cover the crop, the frame's quarter of it too.
            assert!(!d.grasps.is_empty(), "{kind}");
        }
    }
}

#[test]
fn detect_command_prints_json_and_writes_the_overlay() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = init_tiny_bundle(dir.path(), "resnet_unimodal");
    let cornell = real_cornell_dir();
    let overlay = dir.path().join("o.png");
    let out = grasp_bin()
        .arg("detect")
        .arg("--model")
        .arg(&bundle)
        .arg("--rgb")
        .arg(cornell.join("pcd0100r.png"))
        .arg("--depth")
        .arg(cornell.join("pcd0100d.tiff"))
        .args(["--intrinsics", "kinect", "--json", "--out"])
        .arg(&overlay)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["model"], "resnet_unimodal");
    // A regressor looks at each object found in the depth and places one grasp on each.
    let proposals = v["proposals"].as_array().unwrap().len();
    assert!(proposals >= 1, "{v}");
    assert_eq!(v["grasps"].as_array().unwrap().len(), proposals);
    assert_eq!(image::open(&overlay).unwrap().width(), 640);

    // A bad bundle is a clear error and a non-zero exit, not a panic.
    std::fs::write(&bundle, b"garbage").unwrap();
    let out = grasp_bin()
        .arg("detect")
        .arg("--model")
        .arg(&bundle)
        .arg("--rgb")
        .arg(cornell.join("pcd0100r.png"))
        .arg("--depth")
        .arg(cornell.join("pcd0100d.tiff"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not a model bundle") && !err.contains("panicked"),
        "{err}"
    );
}
