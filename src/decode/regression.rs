//! One regressed grasp: (x, y, w, h) over the input side, then (sin 2θ, cos 2θ).
//!
//! A regressor gives no confidence; the length of the predicted (sin 2θ, cos 2θ), which training
//! pushes towards 1, stands in for one, so uncertain angle predictions rank lower.

use super::{decode_shape, encode_shape, Candidate};
use crate::geometry::GraspRect;

pub fn decode(v: &[f32; 6], side: f64) -> Candidate {
    let (w, h, angle) = decode_shape(&v[2..], side);
    Candidate {
        rect: GraspRect::new(f64::from(v[0]) * side, f64::from(v[1]) * side, w, h, angle),
        score: (f64::from(v[4]).hypot(f64::from(v[5])).min(1.0)) as f32,
    }
}

pub fn encode(rect: &GraspRect, side: f64) -> [f32; 6] {
    let [w, h, s, c] = encode_shape(rect, side);
    [(rect.x / side) as f32, (rect.y / side) as f32, w, h, s, c]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        for angle in [-1.5, -0.3, 0.0, 0.8, std::f64::consts::FRAC_PI_2] {
            let r = GraspRect::new(100.0, 60.0, 40.0, 18.0, angle);
            let d = decode(&encode(&r, 224.0), 224.0);
            assert!((d.rect.x - 100.0).abs() < 1e-3 && (d.rect.height - 18.0).abs() < 1e-3);
            assert!(crate::geometry::angle_difference(d.rect.angle, r.angle) < 1e-5);
            assert!((d.score - 1.0).abs() < 1e-5);
        }
    }
}
