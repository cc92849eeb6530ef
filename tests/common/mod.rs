//! Shared fixtures of the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The real Cornell frames shipped beside the repository in `../shared/data/cornell`.
pub fn real_cornell_dir() -> PathBuf {
    std::env::var_os("GRASP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| grasp_detector::files::in_repository("../shared"))
        .join("data/cornell")
}

/// The `grasp` binary built for these tests.
pub fn grasp_bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_grasp"))
}

/// A random-weights `tiny` bundle of `kind` written by `grasp init` into `dir/m.bpk`.
pub fn init_tiny_bundle(dir: &Path, kind: &str) -> PathBuf {
    let bundle = dir.join("m.bpk");
    let status = grasp_bin()
        .args(["init", "--model", kind, "--preset", "tiny", "--out"])
        .arg(&bundle)
        .status()
        .unwrap();
    assert!(status.success(), "grasp init --model {kind}");
    bundle
}

/// A deterministic standardised-looking network input `[batch, 7, side, side]`.
pub fn model_input(batch: usize, side: usize, seed: u32) -> Vec<f32> {
    (0..batch * grasp_detector::models::INPUT_CHANNELS * side * side)
        .map(|i| {
            ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) % 1000) as f32 / 500.0 - 1.0
        })
        .collect()
}

/// The main numbers of a network output (rectangles, regressed values or probabilities).
pub fn output_values(out: &grasp_detector::models::ModelOutput) -> &[f32] {
    use grasp_detector::models::ModelOutput;
    match out {
        ModelOutput::Grid { rects, .. } => rects,
        ModelOutput::Regression { values, .. } => values,
        ModelOutput::Affordance { probability, .. } => probability,
    }
}
