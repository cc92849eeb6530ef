//! Fuzz target `cornell_pcd`: Cornell's PCD point clouds. The body is `grasp_detector::fuzzing::cornell_pcd`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::cornell_pcd(data));
