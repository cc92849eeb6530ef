//! `grasp synth` end to end: a seeded data set in Cornell's layout that every tool reads.

mod common;

use common::grasp_bin;
use std::path::Path;

fn synth(out: &Path, seed: &str, extra: &[&str]) {
    let status = grasp_bin()
        .args([
            "synth",
            "--images",
            "6",
            "--objects",
            "3",
            "--seed",
            seed,
            "--out",
        ])
        .arg(out)
        .args(extra)
        .status()
        .unwrap();
    assert!(status.success());
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = walkdir::WalkDir::new(dir)
        .into_iter()
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().is_file())
        .map(|e| {
            let name = e.path().strip_prefix(dir).unwrap().display().to_string();
            (name, std::fs::read(e.path()).unwrap())
        })
        .collect();
    v.sort();
    v
}

#[test]
fn same_seed_same_files_and_the_reader_takes_them() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    synth(&a, "11", &[]);
    synth(&b, "11", &["--threads", "1"]);
    synth(&c, "12", &[]);
    let fa = files(&a);
    assert!(fa.iter().any(|(n, _)| n == "01/pcd0100r.png"));
    assert!(fa.iter().any(|(n, _)| n == "01/pcd0105cneg.txt"));
    assert!(fa.iter().any(|(n, _)| n == "cgd_objects.txt"));
    assert_eq!(fa, files(&b), "same seed must give byte-identical files");
    assert_ne!(fa, files(&c));

    let out = grasp_bin()
        .args(["dataset", "stats", "--folds", "3", "--json"])
        .arg(&a)
        .output()
        .unwrap();
    assert!(out.status.success());
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(stats["kind"], "cornell");
    assert_eq!(stats["images"], 6);
    assert_eq!(stats["objects"], 3);
    assert!(stats["positives"].as_u64().unwrap() >= 6);
    assert_eq!(stats["object_folds"].as_array().unwrap().len(), 3);

    let bad = grasp_bin()
        .args(["synth", "--images", "0", "--out"])
        .arg(dir.path().join("d"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
}

/// The presets and the flags on top of them are as deterministic as the defaults, and each changes
/// the files; the held-out preset draws other files than the training one.
#[test]
fn variety_presets_are_deterministic_and_readable() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        synth(&out, "11", extra);
        files(&out)
    };
    let plain = run("plain", &[]);
    let wide = run("wide", &["--variety", "wide"]);
    assert_eq!(
        wide,
        run("wide1", &["--variety", "wide", "--threads", "1"]),
        "same seed and preset must give byte-identical files"
    );
    assert_ne!(wide, plain);
    let outside = run("outside", &["--variety", "outside"]);
    assert_ne!(outside, wide);
    assert_ne!(outside, plain);
    // A flag given with a preset wins over the preset.
    let kinect = run("kinect", &["--variety", "wide", "--depth-models", "kinect"]);
    assert_ne!(kinect, wide);
    // Naming the default preset changes nothing.
    assert_eq!(run("cornell", &["--variety", "cornell"]), plain);
    let mixed = run(
        "mixed",
        &[
            "--object-scale",
            "0.5",
            "1.5",
            "--distractors",
            "1",
            "2",
            "--backgrounds",
            "wide",
            "--light-tint",
            "-0.2",
            "0.1",
            "--depth-models",
            "gaussian,stereo",
        ],
    );
    assert_ne!(mixed, plain);

    for set in ["wide", "outside"] {
        let out = grasp_bin()
            .args(["dataset", "stats", "--json"])
            .arg(dir.path().join(set))
            .output()
            .unwrap();
        assert!(out.status.success(), "{set}");
        let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(stats["images"], 6, "{set}");
        assert!(stats["positives"].as_u64().unwrap() >= 6, "{set}");
    }
}

#[test]
fn bad_variety_flags_name_the_setting() {
    let dir = tempfile::tempdir().unwrap();
    for (flag, values, field) in [
        ("--object-scale", &["2", "1"][..], "object_scale"),
        ("--light-tint", &["0.3", "-0.3"][..], "light_tint"),
        ("--distractors", &["3", "1"][..], "distractors"),
        ("--exposure", &["0", "1"][..], "exposure"),
    ] {
        let out = grasp_bin()
            .args(["synth", "--images", "2", "--out"])
            .arg(dir.path().join("x"))
            .arg(flag)
            .args(values)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{flag}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "{flag}: {err}");
    }
    assert!(!dir.path().join("x").exists(), "a bad config wrote files");
}
