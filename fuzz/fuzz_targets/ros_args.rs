//! Fuzz target `ros_args`: the node's command line (--ros-args). The body is `grasp_detector::fuzzing::ros_args`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::ros_args(data));
