//! Fuzz target `cornell_crops`: the Cornell crops' label files, file names and PNGs. The body is `grasp_detector::fuzzing::cornell_crops`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::cornell_crops(data));
