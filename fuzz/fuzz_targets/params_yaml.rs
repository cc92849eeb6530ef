//! Fuzz target `params_yaml`: --params-file YAML files. The body is `grasp_detector::fuzzing::params_yaml`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::params_yaml(data));
