//! Fuzz target `compressed_to_frame`: sensor_msgs CompressedImage (colour and compressedDepth) to the frame. The body is `grasp_detector::fuzzing::compressed_to_frame`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::compressed_to_frame(data));
