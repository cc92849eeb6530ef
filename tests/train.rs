//! Training on tiny synthetic sets: the loss falls, accuracy beats a trivial baseline, and a run
//! interrupted at a checkpoint and resumed takes the same next step as one that never stopped.

use grasp_detector::data::synth::{render_scene, SynthConfig};
use grasp_detector::geometry::{GraspRect, RectangleMetric};
use grasp_detector::models::{BackendKind, ModelBundle, ModelConfig, ModelKind, Preset};
use grasp_detector::preprocess::AugmentConfig;
use grasp_detector::proposals::ProposalMode;
use grasp_detector::train::{Frames, TrainConfig, Trainer};

/// burn's seeded generator belongs to the device, so runs that must repeat exactly take turns.
static DEVICE: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn synthetic_frames(images: usize, seed: u64) -> Frames {
    let config = SynthConfig {
        images,
        seed,
        catalogue_size: Some(images),
        ..SynthConfig::default()
    };
    let mut f = Frames::new();
    for i in 0..images {
        let s = render_scene(&config, i);
        f.push(format!("synth{i}"), s.frame, s.positives);
    }
    f
}

fn config(kind: ModelKind, epochs: usize) -> TrainConfig {
    let model = ModelConfig::preset(kind, Preset::Tiny);
    TrainConfig {
        epochs,
        batch_size: 4,
        learning_rate: 0.02,
        lr_steps: vec![epochs * 3 / 4],
        augment: AugmentConfig {
            max_rotation_deg: 5.0,
            max_shift: 10.0,
            jitter: [1.0, 1.0],
            pca_std: 0.0,
            output_size: model.input_size() as u32,
            ..AugmentConfig::default()
        },
        seed: 7,
        ..TrainConfig::paper(model)
    }
}

/// Accuracy of always answering a horizontal rectangle of the mean labelled size at the centre.
fn centre_baseline(frames: &Frames) -> f64 {
    let all: Vec<&GraspRect> = frames.positives().iter().flatten().collect();
    let w = all.iter().map(|r| r.width).sum::<f64>() / all.len() as f64;
    let h = all.iter().map(|r| r.height).sum::<f64>() / all.len() as f64;
    let mut m = RectangleMetric::default();
    for (f, truths) in frames.frames().iter().zip(frames.positives()) {
        let c = GraspRect::new(
            (f64::from(f.width()) - 1.0) / 2.0,
            (f64::from(f.height()) - 1.0) / 2.0,
            w,
            h,
            0.0,
        );
        m.add(Some(&c), truths);
    }
    m.report().thresholds[0].accuracy
}

#[test]
fn tiny_run_learns_its_training_set() {
    let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
    let frames = synthetic_frames(8, 3);
    let dir = tempfile::tempdir().unwrap();
    let trainer = Trainer {
        config: config(ModelKind::ResnetUnimodal, 40),
        out: dir.path().to_path_buf(),
        train: &frames,
        val: None,
        stop_after: None,
        device: Default::default(),
    };
    let outcome = trainer.run(false, |_| {}).unwrap();
    let h = &outcome.history;
    assert_eq!(h.len(), 40);
    let first = h[..3].iter().map(|r| r.train_loss).sum::<f64>() / 3.0;
    let last = h[h.len() - 3..].iter().map(|r| r.train_loss).sum::<f64>() / 3.0;
    assert!(
        last < 0.5 * first,
        "loss fell only from {first:.4} to {last:.4}"
    );
    let baseline = centre_baseline(&frames);
    let accuracy = h.last().unwrap().train_accuracy;
    assert!(
        accuracy > baseline,
        "accuracy {accuracy} not above the centre baseline {baseline}"
    );
    // The final bundle loads for inference; the curves are on disk.
    let model = outcome.model.expect("a finished run writes model.bpk");
    ModelBundle::load_for_inference(
        &model,
        Some(ModelKind::ResnetUnimodal),
        &BackendKind::Flex.device(),
    )
    .unwrap();
    let csv = std::fs::read_to_string(dir.path().join("curves.csv")).unwrap();
    assert_eq!(csv.lines().count(), 41);
    if std::path::Path::new("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf").is_file() {
        let plot = image::open(dir.path().join("curves.png")).unwrap();
        assert_eq!((plot.width(), plot.height()), (1200, 450));
    }
}

#[test]
fn resumed_run_takes_the_same_next_step() {
    let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
    let frames = synthetic_frames(4, 5);
    for kind in [ModelKind::ResnetGrid, ModelKind::Graspnet] {
        let straight = tempfile::tempdir().unwrap();
        let interrupted = tempfile::tempdir().unwrap();
        let run = |out: &std::path::Path, stop_after: Option<usize>, resume: bool| {
            Trainer {
                config: config(kind, 2),
                out: out.to_path_buf(),
                train: &frames,
                val: Some(&frames),
                stop_after,
                device: Default::default(),
            }
            .run(resume, |_| {})
            .unwrap()
        };
        let full = run(straight.path(), None, false);
        let first = run(interrupted.path(), Some(1), false);
        assert_eq!(first.epochs_done, 1);
        assert!(first.model.is_none());
        let resumed = run(interrupted.path(), None, true);
        assert_eq!(resumed.epochs_done, 2);
        assert_eq!(
            full.history[1].train_loss, resumed.history[1].train_loss,
            "{kind}"
        );
        // Same weights after the resumed epoch: same outputs on the same input.
        let device = BackendKind::Flex.device();
        let outputs = |dir: &std::path::Path| {
            let b = ModelBundle::load(&dir.join("model.bpk"), Some(kind), &device).unwrap();
            let side = b.header.config.input_size();
            let x: Vec<f32> = (0..7 * side * side)
                .map(|i| (i % 13) as f32 / 13.0)
                .collect();
            b.model.forward(&x, 1, side, &device)
        };
        assert_eq!(
            outputs(straight.path()),
            outputs(interrupted.path()),
            "{kind}"
        );
    }
}

#[test]
fn cross_validation_scores_every_held_out_image_once() {
    let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let data_dir = dir.path().join("synth");
    let synth = SynthConfig {
        images: 6,
        seed: 9,
        catalogue_size: Some(3),
        ..SynthConfig::default()
    };
    grasp_detector::data::synth::generate(&data_dir, &synth, |_| {}).unwrap();
    let data = grasp_detector::data::open_dataset(&data_dir).unwrap();
    let report = grasp_detector::train::cv::cross_validate(
        data.as_ref(),
        &config(ModelKind::ResnetUnimodal, 1),
        grasp_detector::data::SplitKind::Object,
        3,
        2,
        &dir.path().join("cv"),
        |_| {},
    )
    .unwrap();
    assert_eq!(report.results.len(), 6);
    for repeat in 0..2 {
        let folds: Vec<_> = report
            .results
            .iter()
            .filter(|r| r.repeat == repeat)
            .collect();
        assert_eq!(folds.iter().map(|r| r.test_images).sum::<usize>(), 6);
        for r in &folds {
            assert_eq!(r.train_images + r.test_images, 6);
        }
        let hits: usize = folds.iter().map(|r| r.successes[0]).sum();
        assert_eq!(report.repeat_accuracy[repeat], hits as f64 / 6.0);
    }
    assert!(report.best >= report.median && report.median >= 0.0);
    assert!(dir.path().join("cv/repeat1/fold2/model.bpk").is_file());
}

#[test]
fn train_command_writes_a_model_that_eval_reads() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synth");
    let bin = || std::process::Command::new(env!("CARGO_BIN_EXE_grasp"));
    let ok = bin()
        .args([
            "synth",
            "--images",
            "6",
            "--objects",
            "3",
            "--seed",
            "4",
            "--out",
        ])
        .arg(&data)
        .status()
        .unwrap();
    assert!(ok.success());
    let out = dir.path().join("run");
    let run = bin()
        .args([
            "train",
            "--model",
            "resnet_unimodal",
            "--preset",
            "tiny",
            "--epochs",
            "2",
        ])
        .args(["--split", "object", "--folds", "3", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("model ->"));
    let eval = bin()
        .arg("eval")
        .arg("--model")
        .arg(out.join("model.bpk"))
        .arg("--data")
        .arg(&data)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    assert_eq!(v["frames"], 6);

    // A config file that is not one is refused with its name.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{\"epochs\": 3}").unwrap();
    let run = bin()
        .arg("train")
        .arg("--model")
        .arg(&bad)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("bad.json") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn a_diverging_run_stops_with_a_clear_error() {
    let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
    let frames = synthetic_frames(4, 8);
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(ModelKind::ResnetGrid, 3);
    c.learning_rate = 1e6;
    let err = Trainer {
        config: c,
        out: dir.path().to_path_buf(),
        train: &frames,
        val: None,
        stop_after: None,
        device: Default::default(),
    }
    .run(false, |_| {})
    .unwrap_err();
    assert!(err.to_string().contains("diverged"), "{err}");
    assert!(!dir.path().join("model.bpk").exists());
}

#[test]
fn a_grid_bundle_grows_into_a_deeper_recipe_and_nothing_else() {
    let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
    let frames = synthetic_frames(4, 9);
    let run = |c: TrainConfig, out: &std::path::Path| {
        Trainer {
            config: c,
            out: out.to_path_buf(),
            train: &frames,
            val: Some(&frames),
            stop_after: None,
            device: Default::default(),
        }
        .run(false, |_| {})
    };
    let shallow = tempfile::tempdir().unwrap();
    let trained = run(config(ModelKind::ResnetGrid, 2), shallow.path())
        .unwrap()
        .model
        .unwrap();
    let device = BackendKind::Flex.device();
    let grow = |model: ModelConfig| {
        let mut c = config(ModelKind::ResnetGrid, 1);
        c.model = model;
        c.init_from = Some(trained.clone());
        c
    };
    let ModelConfig::ResnetGrid(tiny) = ModelConfig::preset(ModelKind::ResnetGrid, Preset::Tiny)
    else {
        unreachable!()
    };
    let deeper = ModelConfig::ResnetGrid(grasp_detector::models::ResnetGridConfig {
        blocks: [1, 2, 1, 1, 2],
        ..tiny.clone()
    });
    // The grown network (its function kept: unit test of `ResnetGrid::deepened`) trains on.
    let grown_dir = tempfile::tempdir().unwrap();
    let grown = run(grow(deeper.clone()), grown_dir.path())
        .unwrap()
        .model
        .unwrap();
    let b = ModelBundle::load(&grown, Some(ModelKind::ResnetGrid), &device).unwrap();
    assert_eq!(b.header.config, deeper);
    let grasp_detector::models::GraspModel::ResnetGrid(net) = &b.model else {
        unreachable!()
    };
    assert_eq!(net.blocks.len(), 7);
    assert!(
        b.header.description.contains("from"),
        "{}",
        b.header.description
    );
    // Another width is not growing: a clear error naming the bundle.
    let wider =
        ModelConfig::ResnetGrid(grasp_detector::models::ResnetGridConfig { stem: 16, ..tiny });
    let err = run(grow(wider), tempfile::tempdir().unwrap().path())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("init_from") && err.contains("more blocks"),
        "{err}"
    );
}

/// A recipe that sees camera frames through their objects trains only on frames looked at so.
#[test]
fn frames_must_be_seen_as_the_recipe_sees_them() {
    let _turn = DEVICE.lock().unwrap_or_else(|e| e.into_inner());
    let mut frames = synthetic_frames(4, 9);
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(ModelKind::ResnetUnimodal, 1);
    c.frame_proposals = ProposalMode::DepthSegment;
    let run = |frames: &Frames| {
        Trainer {
            config: c.clone(),
            out: dir.path().to_path_buf(),
            train: frames,
            val: None,
            stop_after: None,
            device: Default::default(),
        }
        .run(false, |_| {})
    };
    let err = run(&frames).unwrap_err();
    assert!(err.to_string().contains("frame_proposals"), "{err}");
    let mut far = c.clone();
    far.frame_crop_depth = -1.0;
    let err = far.validate().unwrap_err().to_string();
    assert!(err.contains("frame_crop_depth"), "{err}");
    frames.look_at_objects(&c.augment, c.frame_crop_depth);
    assert!(run(&frames).unwrap().model.is_some());
}
