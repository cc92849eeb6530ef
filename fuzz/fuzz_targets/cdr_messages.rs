//! Fuzz target `cdr_messages`: CDR deserialisation of every message the node receives. The body is `grasp_detector::fuzzing::cdr_messages`,
//! which the corpus replay test (`tests/fuzz_corpora.rs`) runs too.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| grasp_detector::fuzzing::cdr_messages(data));
