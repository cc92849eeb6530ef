//! Fuzz target `cornell_cpos`: Cornell's rectangle files (cpos/cneg) and object map. The body is `grasp_detector::fuzzing::cornell_cpos`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::cornell_cpos(data));
