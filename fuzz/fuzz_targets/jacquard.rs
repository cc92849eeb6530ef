//! Fuzz target `jacquard`: Jacquard's grasps.txt, depth TIFF and RGB PNG. The body is `grasp_detector::fuzzing::jacquard`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::jacquard(data));
