//! The fallback convolution path (im2col tiles and the `gemm` crate, what CPUs without AVX-512
//! run), forced with `GRASP_NO_AVX512` and checked against the definition on the same cases as
//! `conv.rs`. One test, so the variable is set before any kernel reads it (once per process).
// The transposed-convolution case has no fallback of its own: `conv.rs` runs it. Max pooling
// has one (plain loops where the CPU lacks AVX-512).
#[allow(dead_code)]
mod common;

#[test]
fn the_fallback_path_matches_the_definition() {
    std::env::set_var("GRASP_NO_AVX512", "1");
    assert!(
        !grasp_kernels::packed::available(),
        "the micro-kernels are off"
    );
    common::wide_outputs_match_the_definition();
    common::narrow_outputs_match_the_definition();
    common::slices_dilation_residual_and_batches_match_the_definition();
    common::winograd_layers_match_the_definition();
    common::skipped_taps_match_the_definition();
    common::planar_interleave_matches_the_definition();
    common::planar_inputs_match_the_definition();
    common::max_pooling_matches_the_definition();
}
