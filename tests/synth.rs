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
