//! Fuzz target `bundle`: model bundle loading, as the node loads one. The body is `grasp_detector::fuzzing::bundle`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::bundle(data));
