//! Shared fixtures of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// The real Cornell frames shipped beside the repository in `../shared/data/cornell`.
pub fn real_cornell_dir() -> PathBuf {
    std::env::var_os("GRASP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"))
        .join("data/cornell")
}

/// The `grasp` binary built for these tests.
pub fn grasp_bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_grasp"))
}
