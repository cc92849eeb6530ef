//! The Cornell-crops reader on the real sample in `../shared/data/cornell-crops`, the object-wise
//! protocol, and the tools on colour-only images: `dataset stats`, `eval --part`, `detect`
//! without depth, and a short `train` mixing crops with synthetic RGB-D scenes.

mod common;

use common::{grasp_bin, real_cornell_dir};
use grasp_detector::data::{open_dataset, part_indices, Part};
use grasp_detector::proposals::ProposalMode;
use std::path::PathBuf;

/// Runs a `grasp` command that must succeed and print JSON.
fn json_of(cmd: &mut std::process::Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn crops_dir() -> PathBuf {
    real_cornell_dir().join("../cornell-crops")
}

#[test]
fn the_sample_reads_as_colour_only_crops_of_training_objects() {
    let data = open_dataset(&crops_dir()).unwrap();
    assert_eq!(data.kind(), "cornell_crops");
    assert_eq!(data.len(), 32);
    assert_eq!(data.view(), ProposalMode::Full);
    // The sample holds training objects only (its README), so the other parts are empty.
    assert_eq!(part_indices(data.as_ref(), Part::Train).unwrap().len(), 32);
    assert!(part_indices(data.as_ref(), Part::Test).unwrap().is_empty());
    for i in 0..data.len() {
        let s = data.load(i).unwrap();
        assert!(!s.frame.has_depth(), "{}", s.name);
        assert_eq!(s.frame.rgb.dimensions(), (224, 224));
        assert!(!s.positives.is_empty(), "{}", s.name);
        for r in &s.positives {
            assert!(r.is_valid() && (0.0..224.0).contains(&r.x) && (0.0..224.0).contains(&r.y));
            // Openings are wider than the plates on Cornell's labels, mostly: never degenerate.
            assert!(r.width > 2.0 && r.height > 2.0, "{}: {r:?}", s.name);
        }
    }
}

#[test]
fn stats_eval_and_detect_run_on_colour_only_crops() {
    let v = json_of(
        grasp_bin()
            .args(["dataset", "stats", "--json"])
            .arg(crops_dir()),
    );
    assert_eq!(v["kind"], "cornell_crops");
    assert_eq!(v["without_depth"], 32);
    assert_eq!(v["protocol"][0]["part"], "train");
    assert_eq!(v["protocol"][0]["images"], 32);

    let v = json_of(
        grasp_bin()
            .args(["eval", "--json", "--part", "train", "--data"])
            .arg(crops_dir()),
    );
    assert_eq!(v["frames"], 32);
    assert_eq!(v["proposals"], "full");
    assert_eq!(v["part"], "train");
    let empty = grasp_bin()
        .args(["eval", "--part", "test", "--data"])
        .arg(crops_dir())
        .output()
        .unwrap();
    assert_eq!(empty.status.code(), Some(1));

    let crop = crops_dir().join("pcd0112r_preprocessed_1.png");
    let v = json_of(
        grasp_bin()
            .args([
                "detect",
                "--proposals",
                "full",
                "--json",
                "--intrinsics",
                "kinect",
                "--rgb",
            ])
            .arg(&crop),
    );
    assert_eq!(v["inputs"], "rgb");
    let grasps = v["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty());
    assert!(
        grasps.iter().all(|g| g["pose"].is_null()),
        "no depth, no pose"
    );

    // The same colour image with an all-hole depth file: colour only as well.
    let dir = tempfile::tempdir().unwrap();
    let holes = dir.path().join("holes.png");
    image::GrayImage::new(224, 224).save(&holes).unwrap();
    let w = json_of(
        grasp_bin()
            .args(["detect", "--proposals", "full", "--json", "--rgb"])
            .arg(&crop)
            .arg("--depth")
            .arg(&holes),
    );
    assert_eq!(w["inputs"], "rgb");
    assert_eq!(w["grasps"][0], v["grasps"][0]);
}

#[test]
fn the_real_frames_report_colour_and_depth() {
    let dir = real_cornell_dir();
    let v = json_of(
        grasp_bin()
            .args(["detect", "--json", "--intrinsics", "kinect", "--rgb"])
            .arg(dir.join("pcd0100r.png"))
            .arg("--depth")
            .arg(dir.join("pcd0100d.tiff")),
    );
    assert_eq!(v["inputs"], "rgbd");
    assert!(!v["grasps"][0]["pose"].is_null());
}

#[test]
fn train_mixes_crops_with_synthetic_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let synth = dir.path().join("synth");
    let ok = grasp_bin()
        .args([
            "synth",
            "--images",
            "4",
            "--objects",
            "2",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&synth)
        .status()
        .unwrap();
    assert!(ok.success());
    let out = dir.path().join("run");
    let run = grasp_bin()
        .args([
            "train",
            "--model",
            "resnet_grid",
            "--preset",
            "tiny",
            "--epochs",
            "1",
        ])
        .arg("--data")
        .arg(crops_dir())
        .arg("--data")
        .arg(&synth)
        .arg("--val-data")
        .arg(&synth)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(
        log.contains("training on 36 images (4 with depth), validating on 4"),
        "{log}"
    );
    assert!(out.join("model.bpk").is_file());
}
