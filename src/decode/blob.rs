//! GraspNet's affordance map -> rectangle (paper 002, section 3): threshold the graspable-class
//! probability at 0.5 (the arg-max of two classes; where no blob passes, at a fraction of the
//! map's peak), take the largest 8-connected blob (or every blob), and place a rectangle at its
//! centroid whose opening runs along the blob's minor axis: opening = the blob's extent along
//! that axis (times a calibration factor) + a margin, plate = a fixed length, both scaled from the
//! reference input size. Score: the blob's mean probability.

use super::Candidate;
use crate::geometry::GraspRect;
use crate::models::BlobGraspConfig;
use image::{GrayImage, Luma};
use imageproc::region_labelling::{connected_components, Connectivity};

/// Pixels of one blob, as accumulated moments.
#[derive(Debug, Clone, Default)]
struct Blob {
    n: usize,
    sum_p: f64,
    pixels: Vec<(f64, f64)>,
}

pub fn decode(probability: &[f32], side: usize, config: &BlobGraspConfig) -> Vec<Candidate> {
    let scale = side as f64 / config.reference_input;
    let min_px = (config.min_blob_px as f64 * scale * scale).max(1.0) as usize;
    let mut blobs = blobs_above(probability, side, 0.5, min_px);
    if blobs.is_empty() && config.fallback_fraction > 0.0 {
        let peak = probability.iter().copied().fold(0.0f32, f32::max);
        if peak > 0.0 {
            let threshold = peak * config.fallback_fraction as f32;
            blobs = blobs_above(probability, side, threshold, min_px);
        }
    }
    if !config.every_blob {
        blobs.truncate(1);
    }
    blobs
        .iter()
        .map(|b| rectangle_of(b, scale, config))
        .collect()
}

/// The 8-connected blobs of pixels above `threshold` with at least `min_px` pixels, largest first.
fn blobs_above(probability: &[f32], side: usize, threshold: f32, min_px: usize) -> Vec<Blob> {
    let mask = GrayImage::from_fn(side as u32, side as u32, |x, y| {
        Luma([u8::from(
            probability[y as usize * side + x as usize] > threshold,
        )])
    });
    let labels = connected_components(&mask, Connectivity::Eight, Luma([0u8]));
    let mut blobs: Vec<Blob> = Vec::new();
    for (x, y, l) in labels.enumerate_pixels() {
        let l = l.0[0] as usize;
        if l == 0 {
            continue;
        }
        if blobs.len() < l {
            blobs.resize(l, Blob::default());
        }
        let b = &mut blobs[l - 1];
        b.n += 1;
        b.sum_p += f64::from(probability[y as usize * side + x as usize]);
        b.pixels.push((f64::from(x), f64::from(y)));
    }
    blobs.retain(|b| b.n >= min_px);
    blobs.sort_by_key(|b| std::cmp::Reverse(b.n));
    blobs
}

fn rectangle_of(b: &Blob, scale: f64, config: &BlobGraspConfig) -> Candidate {
    let n = b.n as f64;
    let (mx, my) = b
        .pixels
        .iter()
        .fold((0.0, 0.0), |(sx, sy), (x, y)| (sx + x, sy + y));
    let (mx, my) = (mx / n, my / n);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for (x, y) in &b.pixels {
        let (dx, dy) = (x - mx, y - my);
        sxx += dx * dx;
        syy += dy * dy;
        sxy += dx * dy;
    }
    // Major axis of the 2x2 covariance; the opening runs across it, along the minor axis.
    let major = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let minor = major + std::f64::consts::FRAC_PI_2;
    let (s, c) = minor.sin_cos();
    let (lo, hi) = b
        .pixels
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), (x, y)| {
            let t = (x - mx) * c + (y - my) * s;
            (lo.min(t), hi.max(t))
        });
    let extent = hi - lo + 1.0;
    Candidate {
        rect: GraspRect::new(
            mx,
            my,
            extent * config.opening_scale + config.opening_margin_px * scale,
            config.plate_px * scale,
            minor,
        ),
        score: (b.sum_p / n) as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elongated_blob_is_grasped_across() {
        // A 60 x 12 bar, turned 30 degrees, on a 224 map.
        let side = 224;
        let a: f64 = 30f64.to_radians();
        let mut p = vec![0.1f32; side * side];
        for y in 0..side {
            for x in 0..side {
                let (dx, dy) = (x as f64 - 100.0, y as f64 - 120.0);
                let along = dx * a.cos() + dy * a.sin();
                let across = -dx * a.sin() + dy * a.cos();
                if along.abs() <= 30.0 && across.abs() <= 6.0 {
                    p[y * side + x] = 0.9;
                }
            }
        }
        // A smaller second blob that must lose to the bar.
        for y in 10..20 {
            for x in 10..20 {
                p[y * side + x] = 0.8;
            }
        }
        let c = decode(&p, side, &BlobGraspConfig::default());
        assert_eq!(c.len(), 1);
        let r = c[0].rect;
        assert!(
            (r.x - 100.0).abs() < 0.5 && (r.y - 120.0).abs() < 0.5,
            "{r:?}"
        );
        let expected = a + std::f64::consts::FRAC_PI_2;
        assert!(
            crate::geometry::angle_difference(r.angle, expected) < 0.02,
            "{r:?}"
        );
        assert!((r.width - (13.0 + 40.0)).abs() < 2.0, "{r:?}");
        assert_eq!(r.height, 30.0);
        assert!((c[0].score - 0.9).abs() < 1e-5);
        let narrower = BlobGraspConfig {
            opening_scale: 0.5,
            ..Default::default()
        };
        let w = decode(&p, side, &narrower)[0].rect.width;
        assert!((w - (6.5 + 40.0)).abs() < 1.0, "{w}");
        let every = BlobGraspConfig {
            every_blob: true,
            ..Default::default()
        };
        assert_eq!(decode(&p, side, &every).len(), 2);
        assert!(decode(&vec![0.0; side * side], side, &every).is_empty());
    }

    /// A map that never reaches 0.5 still gives its likeliest blob, scored low; with the
    /// fallback off it gives nothing, as the paper's rule does.
    #[test]
    fn an_unsure_map_gives_its_peak_blob_unless_the_fallback_is_off() {
        let side = 112;
        let mut p = vec![0.05f32; side * side];
        // A faint 20 x 8 bar (0.3) and a fainter, larger square (0.14) elsewhere.
        for y in 50..58 {
            for x in 30..50 {
                p[y * side + x] = 0.3;
            }
        }
        for y in 80..100 {
            for x in 70..90 {
                p[y * side + x] = 0.14;
            }
        }
        let config = BlobGraspConfig::default();
        let c = decode(&p, side, &config);
        assert_eq!(c.len(), 1);
        let r = c[0].rect;
        assert!(
            (r.x - 39.5).abs() < 0.5 && (r.y - 53.5).abs() < 0.5,
            "{r:?}"
        );
        assert!((c[0].score - 0.3).abs() < 1e-5);
        let paper = BlobGraspConfig {
            fallback_fraction: 0.0,
            ..config
        };
        assert!(decode(&p, side, &paper).is_empty());
        // A blob that passes 0.5 is taken as before, whatever the fallback.
        p[0] = 0.9;
        for y in 50..58 {
            for x in 30..50 {
                p[y * side + x] = 0.7;
            }
        }
        let c = decode(&p, side, &BlobGraspConfig::default());
        assert_eq!(c.len(), 1);
        assert!((c[0].score - 0.7).abs() < 1e-5);
    }
}
