//! Metric runs: hand-made prediction sets with accuracies known by construction, and `grasp eval`
//! end to end on the real frames and on a synthetic set's object-wise fold.

mod common;

use common::{grasp_bin, init_tiny_bundle, real_cornell_dir};
use grasp_detector::data::{object_ids, open_dataset, Folds};
use grasp_detector::eval::{best_iou, score_predictions};
use grasp_detector::geometry::{iou, GraspRect, MetricReport, DEFAULT_IOU_THRESHOLDS};
use std::path::Path;
use std::process::Output;

fn max_angle() -> f64 {
    30f64.to_radians()
}

fn truth() -> GraspRect {
    GraspRect::new(320.0, 240.0, 60.0, 20.0, 0.0)
}

fn successes(r: &MetricReport) -> Vec<usize> {
    r.thresholds.iter().map(|t| t.successes).collect()
}

#[test]
fn hand_made_predictions_give_the_accuracy_known_by_construction() {
    let t = truth();
    // A 60 px opening shifted by dx along itself overlaps (60 - dx) / (60 + dx). The fourth image's
    // truth is near square, so that turning it keeps a large overlap: only the angle can fail it.
    let square = GraspRect::new(100.0, 100.0, 30.0, 26.0, 0.0);
    let turned = GraspRect::new(100.0, 100.0, 30.0, 26.0, 40f64.to_radians());
    let predictions = vec![
        Some(t),                       // IoU 1
        Some(t.translated(24.5, 0.0)), // IoU 0.420
        Some(t.translated(31.0, 0.0)), // IoU 0.319
        Some(turned),                  // right place, 40 degrees off
    ];
    assert!((iou(&predictions[1].unwrap(), &t) - 35.5 / 84.5).abs() < 1e-9);
    assert!((iou(&predictions[2].unwrap(), &t) - 29.0 / 91.0).abs() < 1e-9);
    assert!(iou(&turned, &square) > 0.45, "it fails on angle alone");
    let truths = vec![vec![t], vec![t], vec![t], vec![square]];
    let r = score_predictions(&predictions, &truths, max_angle(), &DEFAULT_IOU_THRESHOLDS);
    assert_eq!(r.frames, 4);
    assert_eq!(successes(&r), vec![3, 3, 2, 2, 1]);
    let acc: Vec<f64> = r.thresholds.iter().map(|t| t.accuracy).collect();
    assert_eq!(acc, vec![0.75, 0.75, 0.5, 0.5, 0.25]);
    let thresholds: Vec<f64> = r.thresholds.iter().map(|t| t.iou_threshold).collect();
    assert_eq!(thresholds, DEFAULT_IOU_THRESHOLDS.to_vec());
    assert_eq!(r.max_angle_deg.round(), 30.0);
    assert_eq!(best_iou(&turned, &[square], max_angle()), 0.0);

    // No prediction fails; a half turn is the same grasp; any one of several truths will do.
    let flipped = GraspRect::new(t.x, t.y, t.width, t.height, 180f64.to_radians());
    let far = t.translated(200.0, 0.0);
    let r = score_predictions(
        &[None, Some(flipped), Some(far)],
        &[vec![t], vec![t], vec![t, far]],
        max_angle(),
        &DEFAULT_IOU_THRESHOLDS,
    );
    assert_eq!(successes(&r), vec![2; 5]);
    // Turned 25 degrees at the same place stays within the angle limit.
    let slight = GraspRect::new(t.x, t.y, t.width, t.height, 25f64.to_radians());
    assert!(best_iou(&slight, &[t], max_angle()) > 0.25);
}

fn eval(bundle: &Path, data: &Path, extra: &[&str]) -> Output {
    grasp_bin()
        .arg("eval")
        .arg("--model")
        .arg(bundle)
        .arg("--data")
        .arg(data)
        .args(extra)
        .output()
        .unwrap()
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn eval_command_scores_the_real_frames() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = init_tiny_bundle(dir.path(), "resnet_unimodal");
    let v = json(&eval(&bundle, &real_cornell_dir(), &["--json"]));
    assert_eq!(v["frames"], 2);
    assert_eq!(v["model"], "resnet_unimodal");
    // A regressor sees each object found in the depth unless told otherwise.
    assert_eq!(v["proposals"], "depth_segment");
    let centred = json(&eval(
        &bundle,
        &real_cornell_dir(),
        &["--json", "--proposals", "center"],
    ));
    assert_eq!(centred["proposals"], "center");
    assert!(v["split"].is_null());
    let thresholds = v["thresholds"].as_array().unwrap();
    assert_eq!(thresholds.len(), 5);
    for t in thresholds {
        let a = t["accuracy"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&a), "{t}");
    }
    assert!(v["frames_per_second"].as_f64().unwrap() > 0.0);
    assert!(v["mean_ms"]["load"].as_f64().unwrap() > 0.0);
    let images = v["images"].as_array().unwrap();
    let names: Vec<&str> = images.iter().map(|i| i["name"].as_str().unwrap()).collect();
    assert_eq!(names, vec!["pcd0100", "pcd0101"]);
    // A regressor always proposes one grasp.
    assert!(images.iter().all(|i| i["prediction"].is_object()));

    let out = eval(&bundle, &real_cornell_dir(), &["--per-image"]);
    assert!(out.status.success());
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("accuracy (%)") && table.contains("0.45") && table.contains("fps"),
        "{table}"
    );
    assert!(table.contains("pcd0101"), "{table}");
}

#[test]
fn eval_command_scores_one_object_fold_and_refuses_bad_folds() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = init_tiny_bundle(dir.path(), "resnet_unimodal");
    let data = dir.path().join("synth");
    let status = grasp_bin()
        .args([
            "synth",
            "--images",
            "10",
            "--objects",
            "5",
            "--seed",
            "1",
            "--out",
        ])
        .arg(&data)
        .status()
        .unwrap();
    assert!(status.success());

    let set = open_dataset(&data).unwrap();
    let ids = object_ids(set.as_ref()).unwrap();
    let expected: Vec<&str> = Folds::object_wise(&ids, 5, 0)
        .unwrap()
        .test(0)
        .iter()
        .map(|&i| set.name(i))
        .collect();
    assert!(!expected.is_empty() && expected.len() < 10, "{expected:?}");
    let v = json(&eval(
        &bundle,
        &data,
        &["--split", "object", "--fold", "0", "--json"],
    ));
    let names: Vec<&str> = v["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, expected);
    assert_eq!(v["frames"], expected.len());
    assert_eq!(v["split"]["kind"], "object");

    for bad in [
        vec!["--split", "object", "--fold", "5"],
        vec!["--split", "image", "--fold", "3", "--folds", "3"],
    ] {
        let out = eval(&bundle, &data, &bad);
        assert_eq!(out.status.code(), Some(1), "{bad:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("does not exist") && !err.contains("panicked"),
            "{err}"
        );
    }
}

#[test]
fn object_split_without_an_object_map_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("cornell");
    std::fs::create_dir(&data).unwrap();
    for e in std::fs::read_dir(real_cornell_dir()).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().into_string().unwrap();
        if name.starts_with("pcd") {
            std::fs::copy(e.path(), data.join(&name)).unwrap();
        }
    }
    // The split is checked before the bundle is read, so any path will do for it here.
    let out = eval(&dir.path().join("none.bpk"), &data, &["--split", "object"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("object map") && !err.contains("panicked"),
        "{err}"
    );
}
