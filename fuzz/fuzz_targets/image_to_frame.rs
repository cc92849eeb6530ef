//! Fuzz target `image_to_frame`: sensor_msgs Image (+ depth, CameraInfo) to the frame. The body is `grasp_detector::fuzzing::image_to_frame`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::image_to_frame(data));
