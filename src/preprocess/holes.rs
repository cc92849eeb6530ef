use crate::frame::DepthImage;

/// Fills NaN (and non-positive) depth by push-pull: average the valid pixels down a pyramid until
/// every level is covered, then fill each hole from the coarser level on the way back up. Linear in
/// the pixel count, smooth inside holes, and valid pixels keep their values. A frame with no valid
/// pixel at all comes back as zeros.
pub fn fill_holes(depth: &DepthImage) -> DepthImage {
    let (w, h) = (depth.width() as usize, depth.height() as usize);
    let values: Vec<Option<f32>> = depth
        .as_raw()
        .iter()
        .map(|&d| (d.is_finite() && d > 0.0).then_some(d))
        .collect();
    let filled = push_pull(&values, w, h);
    DepthImage::from_raw(w as u32, h as u32, filled).expect("same size")
}

fn push_pull(values: &[Option<f32>], w: usize, h: usize) -> Vec<f32> {
    if values.iter().all(Option::is_some) {
        return values.iter().map(|v| v.unwrap_or(0.0)).collect();
    }
    if w <= 1 && h <= 1 {
        return vec![values[0].unwrap_or(0.0)];
    }
    // Push: each coarse pixel is the mean of the valid pixels of its 2x2 block.
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let mut coarse = vec![None; cw * ch];
    for cy in 0..ch {
        for cx in 0..cw {
            let (mut sum, mut n) = (0.0f64, 0u32);
            for y in (2 * cy)..(2 * cy + 2).min(h) {
                for x in (2 * cx)..(2 * cx + 2).min(w) {
                    if let Some(v) = values[y * w + x] {
                        sum += f64::from(v);
                        n += 1;
                    }
                }
            }
            coarse[cy * cw + cx] = (n > 0).then(|| (sum / f64::from(n)) as f32);
        }
    }
    // Pull: holes take the bilinearly interpolated coarse value.
    let coarse = push_pull(&coarse, cw, ch);
    let sample = |x: usize, y: usize| {
        let fx = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (cw - 1) as f32);
        let fy = ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (ch - 1) as f32);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(cw - 1), (y0 + 1).min(ch - 1));
        let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
        let at = |x: usize, y: usize| coarse[y * cw + x];
        (at(x0, y0) * (1.0 - ax) + at(x1, y0) * ax) * (1.0 - ay)
            + (at(x0, y1) * (1.0 - ax) + at(x1, y1) * ax) * ay
    };
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| values[y * w + x].unwrap_or_else(|| sample(x, y)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    #[test]
    fn holes_take_nearby_values_and_valid_pixels_stay() {
        let mut d = DepthImage::from_fn(37, 21, |x, _| Luma([1.0 + x as f32 * 0.01]));
        for y in 5..15 {
            for x in 10..20 {
                d.put_pixel(x, y, Luma([f32::NAN]));
            }
        }
        d.put_pixel(0, 0, Luma([0.0]));
        let f = fill_holes(&d);
        assert!(f.pixels().all(|p| p.0[0].is_finite() && p.0[0] > 0.0));
        assert_eq!(f.get_pixel(30, 3).0[0], d.get_pixel(30, 3).0[0]);
        let inside = f.get_pixel(15, 10).0[0];
        assert!((1.05..1.25).contains(&inside), "{inside}");
    }

    #[test]
    fn all_nan_gives_zeros_not_a_panic() {
        let d = DepthImage::from_pixel(5, 4, Luma([f32::NAN]));
        assert!(fill_holes(&d).pixels().all(|p| p.0[0] == 0.0));
        assert_eq!(fill_holes(&DepthImage::new(0, 0)).dimensions(), (0, 0));
    }
}
