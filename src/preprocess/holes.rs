use crate::frame::{is_valid_depth, DepthImage};
use multiversion::multiversion;

/// Fills NaN (and non-positive) depth by push-pull: average the valid pixels down a pyramid until
/// every level is covered, then fill each hole from the coarser level on the way back up. Linear in
/// the pixel count, smooth inside holes, and valid pixels keep their values. A frame with no valid
/// pixel at all comes back as zeros.
pub fn fill_holes(depth: &DepthImage) -> DepthImage {
    let (w, h) = (depth.width(), depth.height());
    let values = fill_holes_in(depth.as_raw(), w as usize, h as usize);
    DepthImage::from_raw(w, h, values).expect("same size")
}

/// [`fill_holes`] of a `w x h` depth image given as its pixels.
pub(crate) fn fill_holes_in(depth: &[f32], w: usize, h: usize) -> Vec<f32> {
    // Holes as NaN from here on: one f32 per pixel instead of an Option.
    let mut values: Vec<f32> = depth
        .iter()
        .map(|&d| if is_valid_depth(d) { d } else { f32::NAN })
        .collect();
    push_pull(&mut values, w, h);
    values
}

/// Fills the NaNs of `values` (a `w x h` image) in place.
fn push_pull(values: &mut [f32], w: usize, h: usize) {
    // Every value here is a valid depth or NaN (a pyramid level's means of valid depths are
    // valid), so the hole scan finds exactly the NaNs.
    if !has_holes(values) {
        return;
    }
    if w <= 1 && h <= 1 {
        values.iter_mut().for_each(|v| *v = 0.0);
        return;
    }
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let mut coarse = push(values, w, h);
    // Pull: holes take the bilinearly interpolated coarse value.
    push_pull(&mut coarse, cw, ch);
    for y in 0..h {
        let fy = ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (ch - 1) as f32);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(ch - 1);
        let ay = fy - y0 as f32;
        for x in 0..w {
            if !values[y * w + x].is_nan() {
                continue;
            }
            let fx = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (cw - 1) as f32);
            let x0 = fx.floor() as usize;
            let x1 = (x0 + 1).min(cw - 1);
            let ax = fx - x0 as f32;
            let at = |x: usize, y: usize| coarse[y * cw + x];
            values[y * w + x] = (at(x0, y0) * (1.0 - ax) + at(x1, y0) * ax) * (1.0 - ay)
                + (at(x0, y1) * (1.0 - ax) + at(x1, y1) * ax) * ay;
        }
    }
}

/// Whether any reading is not a valid depth (see [`is_valid_depth`]), in blocks whose test
/// vectorises (no exit per element; compiled also for AVX2 and AVX-512, picked at run time).
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub fn has_holes(depth: &[f32]) -> bool {
    !depth
        .chunks(1024)
        .all(|block| block.iter().fold(true, |ok, &d| ok & is_valid_depth(d)))
}

/// Push: each coarse pixel is the mean of the valid pixels of its 2x2 block (summed in f64 in
/// row order, NaNs adding nothing: branch-free, the same numbers as skipping them).
fn push(values: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let mut coarse = vec![f32::NAN; cw * ch];
    let valid = |v: f32| {
        if v.is_nan() {
            (0.0, 0u32)
        } else {
            (f64::from(v), 1)
        }
    };
    for (cy, out) in coarse.chunks_exact_mut(cw).enumerate() {
        let top = &values[2 * cy * w..(2 * cy + 1) * w];
        let bottom = (2 * cy + 1 < h).then(|| &values[(2 * cy + 1) * w..(2 * cy + 2) * w]);
        for (cx, c) in out.iter_mut().enumerate() {
            let x1 = (2 * cx + 1 < w).then_some(2 * cx + 1);
            let mut cells = [(0.0, 0u32); 4];
            cells[0] = valid(top[2 * cx]);
            if let Some(x1) = x1 {
                cells[1] = valid(top[x1]);
            }
            if let Some(row) = bottom {
                cells[2] = valid(row[2 * cx]);
                if let Some(x1) = x1 {
                    cells[3] = valid(row[x1]);
                }
            }
            let (sum, n) = cells
                .iter()
                .fold((0.0f64, 0u32), |(s, n), &(v, k)| (s + v, n + k));
            if n > 0 {
                *c = (sum / f64::from(n)) as f32;
            }
        }
    }
    coarse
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

    /// The push step as first written (nested loops over each block, skipping NaNs).
    fn push_reference(values: &[f32], w: usize, h: usize) -> Vec<f32> {
        let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
        let mut coarse = vec![f32::NAN; cw * ch];
        for cy in 0..ch {
            for cx in 0..cw {
                let (mut sum, mut n) = (0.0f64, 0u32);
                for y in (2 * cy)..(2 * cy + 2).min(h) {
                    for &v in &values[y * w + 2 * cx..y * w + (2 * cx + 2).min(w)] {
                        if !v.is_nan() {
                            sum += f64::from(v);
                            n += 1;
                        }
                    }
                }
                if n > 0 {
                    coarse[cy * cw + cx] = (sum / f64::from(n)) as f32;
                }
            }
        }
        coarse
    }

    #[test]
    fn push_matches_its_first_form_on_odd_sizes() {
        for (w, h) in [(37, 21), (8, 8), (1, 5), (6, 1), (13, 14)] {
            let mut values: Vec<f32> = (0..w * h).map(|i| 0.5 + (i % 11) as f32 * 0.037).collect();
            for (i, v) in values.iter_mut().enumerate() {
                if i % 3 == 0 || (i / w) % 5 == 2 {
                    *v = f32::NAN;
                }
            }
            let mut filled = values.clone();
            push_pull(&mut filled, w, h);
            assert!(filled.iter().all(|v| v.is_finite()), "{w}x{h}");
            for (a, b) in values.iter().zip(&filled) {
                assert!(a.is_nan() || a == b);
            }
            // The branch-free push gives the reference's numbers bit for bit.
            let (pushed, coarse) = (push(&values, w, h), push_reference(&values, w, h));
            assert_eq!(pushed.len(), coarse.len());
            for (a, b) in pushed.iter().zip(&coarse) {
                assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
            }
        }
    }

    #[test]
    fn all_nan_gives_zeros_not_a_panic() {
        let d = DepthImage::from_pixel(5, 4, Luma([f32::NAN]));
        assert!(fill_holes(&d).pixels().all(|p| p.0[0] == 0.0));
        assert_eq!(fill_holes(&DepthImage::new(0, 0)).dimensions(), (0, 0));
    }
}
