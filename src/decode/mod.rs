//! Network outputs -> ranked grasp rectangles in network-input pixels, and the inverse encodings
//! that training uses, so both directions live in one place.
//!
//! - `grid`: the 7x7 grid of `resnet_grid`;
//! - `regression`: the single grasp of the ResNet regressors;
//! - `blob`: GraspNet's affordance map -> largest blob (or each) -> rectangle.

pub mod blob;
pub mod grid;
pub mod regression;

use crate::geometry::GraspRect;
use crate::models::{ModelConfig, ModelOutput};

/// A rectangle with the network's confidence in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub rect: GraspRect,
    pub score: f32,
}

/// Orientation from (sin 2θ, cos 2θ).
pub fn angle_from_double(sin2: f64, cos2: f64) -> f64 {
    sin2.atan2(cos2) / 2.0
}

/// The part every encoding shares after the centre: (w, h) over the input side, sin 2θ, cos 2θ.
pub(crate) fn encode_shape(rect: &GraspRect, side: f64) -> [f32; 4] {
    let (s, c) = (2.0 * rect.angle).sin_cos();
    [
        (rect.width / side) as f32,
        (rect.height / side) as f32,
        s as f32,
        c as f32,
    ]
}

/// The inverse of [`encode_shape`]: width and height in pixels and the angle.
pub(crate) fn decode_shape(v: &[f32], side: f64) -> (f64, f64, f64) {
    let f = |i: usize| f64::from(v[i]);
    (
        f(0).abs() * side,
        f(1).abs() * side,
        angle_from_double(f(2), f(3)),
    )
}

/// Decodes image `index` of a batch's output into candidates, best first, in input pixels.
pub fn decode(output: &ModelOutput, index: usize, config: &ModelConfig) -> Vec<Candidate> {
    let side = config.input_size() as f64;
    let mut c = match output {
        ModelOutput::Grid {
            grid,
            confidence,
            rects,
            ..
        } => {
            let cells = grid * grid;
            grid::decode(
                &confidence[index * cells..(index + 1) * cells],
                &rects[index * cells * 6..(index + 1) * cells * 6],
                *grid,
                side,
            )
        }
        ModelOutput::Regression { values, .. } => {
            let v: [f32; 6] = values[index * 6..index * 6 + 6]
                .try_into()
                .expect("six values");
            vec![regression::decode(&v, side)]
        }
        ModelOutput::Affordance {
            side: n,
            probability,
            ..
        } => {
            let blob_config = match config {
                ModelConfig::Graspnet(g) => g.grasp.clone(),
                _ => Default::default(),
            };
            blob::decode(
                &probability[index * n * n..(index + 1) * n * n],
                *n,
                &blob_config,
            )
        }
    };
    c.retain(|c| c.rect.is_valid() && c.score.is_finite());
    c.sort_by(|a, b| b.score.total_cmp(&a.score));
    c
}
