//! The convolution kernels this CPU picks (AVX-512 micro-kernels where present), checked
//! against the definition: see `common`.
mod common;

#[test]
fn wide_outputs_match_the_definition() {
    common::wide_outputs_match_the_definition();
}

#[test]
fn narrow_outputs_match_the_definition() {
    common::narrow_outputs_match_the_definition();
}

#[test]
fn slices_dilation_residual_and_batches_match_the_definition() {
    common::slices_dilation_residual_and_batches_match_the_definition();
}

#[test]
fn winograd_layers_match_the_definition() {
    common::winograd_layers_match_the_definition();
}

#[test]
fn skipped_taps_match_the_definition() {
    common::skipped_taps_match_the_definition();
}

#[test]
fn planar_interleave_matches_the_definition() {
    common::planar_interleave_matches_the_definition();
}

#[test]
fn planar_inputs_match_the_definition() {
    common::planar_inputs_match_the_definition();
}

#[test]
fn transposed_convolutions_match_the_definition() {
    common::transposed_convolutions_match_the_definition();
}

#[test]
fn max_pooling_matches_the_definition() {
    common::max_pooling_matches_the_definition();
}

#[test]
fn dense_layers_match_the_definition() {
    common::dense_layers_match_the_definition();
}
