//! The 7x7 grid of `resnet_grid`: per cell (row-major) a confidence and (x, y, w, h, sin 2θ, cos 2θ),
//! (x, y) being the centre's offset inside the cell in [0, 1] and (w, h) the size over the input side.

use super::{decode_shape, encode_shape, Candidate};
use crate::geometry::GraspRect;

/// Candidates of every cell, in input pixels, scored by the cell's confidence.
pub fn decode(confidence: &[f32], rects: &[f32], grid: usize, side: f64) -> Vec<Candidate> {
    let cell = side / grid as f64;
    (0..grid * grid)
        .map(|i| {
            let v = &rects[i * 6..i * 6 + 6];
            let (row, col) = ((i / grid) as f64, (i % grid) as f64);
            let x = (col + f64::from(v[0]).clamp(0.0, 1.0)) * cell;
            let y = (row + f64::from(v[1]).clamp(0.0, 1.0)) * cell;
            let (w, h, angle) = decode_shape(&v[2..], side);
            Candidate {
                rect: GraspRect::new(x, y, w, h, angle),
                score: confidence[i],
            }
        })
        .collect()
}

/// The cell holding `rect` (input pixels) and its six target values; `None` when the centre lies
/// outside the input.
pub fn encode(rect: &GraspRect, grid: usize, side: f64) -> Option<(usize, [f32; 6])> {
    let cell = side / grid as f64;
    let (cx, cy) = (rect.x / cell, rect.y / cell);
    if !(0.0..grid as f64).contains(&cx) || !(0.0..grid as f64).contains(&cy) {
        return None;
    }
    let (col, row) = (cx.floor(), cy.floor());
    let [w, h, s, c] = encode_shape(rect, side);
    Some((
        row as usize * grid + col as usize,
        [(cx - col) as f32, (cy - row) as f32, w, h, s, c],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_then_decode_gives_the_rectangle() {
        let r = GraspRect::new(150.3, 40.7, 50.0, 20.0, -0.7);
        let (cell, v) = encode(&r, 7, 224.0).unwrap();
        assert_eq!(cell, 7 + 4); // row 1 (32..64), column 4 (128..160)
        let mut conf = vec![0.0f32; 49];
        conf[cell] = 0.9;
        let mut rects = vec![0.0f32; 49 * 6];
        rects[cell * 6..cell * 6 + 6].copy_from_slice(&v);
        let c = decode(&conf, &rects, 7, 224.0);
        let best = c.iter().max_by(|a, b| a.score.total_cmp(&b.score)).unwrap();
        assert!((best.rect.x - r.x).abs() < 1e-3 && (best.rect.y - r.y).abs() < 1e-3);
        assert!((best.rect.width - 50.0).abs() < 1e-3 && (best.rect.angle - r.angle).abs() < 1e-5);
        assert!(encode(&r.translated(200.0, 0.0), 7, 224.0).is_none());
    }
}
