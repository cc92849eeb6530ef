//! Objects standing on a table, found in the depth alone.
//!
//! A plane seen by a pinhole camera has an inverse depth that is linear in the pixel coordinates
//! (`1/z = a u + b v + c`), so the supporting plane is fitted by RANSAC in (u, v, 1/z) without
//! intrinsics. Pixels nearer than the plane by `min_height` form the object mask; its connected
//! regions, largest first, are the objects.

use super::ProposalError;
use crate::frame::DepthImage;
use image::{GrayImage, Luma};
use imageproc::region_labelling::{connected_components, Connectivity};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    /// Most objects (crops) per frame, largest first.
    pub max_objects: usize,
    /// Height above the plane (metres) from which a pixel belongs to an object.
    pub min_height: f64,
    /// Smallest object, as a fraction of the frame's pixels.
    pub min_area: f64,
    /// Margin around an object's box, as a fraction of its side on each side.
    pub margin: f64,
    /// RANSAC rounds of the plane fit.
    pub ransac_iterations: usize,
    /// Plane inlier band (metres).
    pub plane_tolerance: f64,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self {
            max_objects: 4,
            min_height: 0.012,
            min_area: 0.0015,
            margin: 0.15,
            ransac_iterations: 200,
            plane_tolerance: 0.006,
        }
    }
}

impl SegmentConfig {
    pub fn validate(&self) -> Result<(), ProposalError> {
        let positive = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ProposalError::NotPositive { name, value: v })
            }
        };
        positive("min_height", self.min_height)?;
        positive("plane_tolerance", self.plane_tolerance)?;
        if !(self.min_area.is_finite() && (0.0..1.0).contains(&self.min_area)) {
            return Err(ProposalError::OutOfRange {
                name: "min_area",
                range: "[0, 1)",
                value: self.min_area,
            });
        }
        if !(self.margin.is_finite() && (0.0..=2.0).contains(&self.margin)) {
            return Err(ProposalError::OutOfRange {
                name: "margin",
                range: "[0, 2]",
                value: self.margin,
            });
        }
        if self.max_objects == 0 {
            return Err(ProposalError::Zero("max_objects"));
        }
        if self.ransac_iterations == 0 {
            return Err(ProposalError::Zero("ransac_iterations"));
        }
        Ok(())
    }
}

/// One object region: the centre and longer side of its bounding box (pixels), its area.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentedObject {
    pub center: [f64; 2],
    pub size: f64,
    pub area: usize,
}

/// Inverse-depth plane `1/z = a u + b v + c`.
#[derive(Debug, Clone, Copy)]
struct Plane([f64; 3]);

impl Plane {
    fn through(p: [[f64; 3]; 3]) -> Option<Self> {
        // Solve [u v 1] [a b c]^T = w for the three samples.
        let m = nalgebra::Matrix3::new(
            p[0][0], p[0][1], 1.0, p[1][0], p[1][1], 1.0, p[2][0], p[2][1], 1.0,
        );
        let w = nalgebra::Vector3::new(p[0][2], p[1][2], p[2][2]);
        let x = m.lu().solve(&w)?;
        x.iter()
            .all(|v| v.is_finite())
            .then(|| Self([x[0], x[1], x[2]]))
    }

    fn depth_at(&self, u: f64, v: f64) -> f64 {
        1.0 / (self.0[0] * u + self.0[1] * v + self.0[2])
    }
}

/// Least-squares refit over the inliers.
fn refit(samples: &[[f64; 3]]) -> Option<Plane> {
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for s in samples {
        let r = nalgebra::Vector3::new(s[0], s[1], 1.0);
        ata += r * r.transpose();
        atb += r * s[2];
    }
    let x = ata.lu().solve(&atb)?;
    x.iter()
        .all(|v| v.is_finite())
        .then(|| Plane([x[0], x[1], x[2]]))
}

fn fit_plane(depth: &DepthImage, config: &SegmentConfig) -> Option<Plane> {
    let (w, h) = depth.dimensions();
    // A sparse grid keeps the fit cheap: ~5000 samples of a 640x480 frame.
    let stride = ((f64::from(w) * f64::from(h) / 5000.0).sqrt().floor() as u32).max(1);
    let mut samples = Vec::new();
    for v in (0..h).step_by(stride as usize) {
        for u in (0..w).step_by(stride as usize) {
            let z = f64::from(depth.get_pixel(u, v).0[0]);
            if z.is_finite() && z > 0.0 {
                samples.push([f64::from(u), f64::from(v), 1.0 / z]);
            }
        }
    }
    if samples.len() < 3 {
        return None;
    }
    let inliers = |p: &Plane| {
        samples
            .iter()
            .filter(|s| {
                let z = 1.0 / s[2];
                (p.depth_at(s[0], s[1]) - z).abs() < config.plane_tolerance
            })
            .count()
    };
    // Seeded: the same frame always gives the same proposals.
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
    let mut best: Option<(Plane, usize)> = None;
    for _ in 0..config.ransac_iterations {
        let pick = [0; 3].map(|_| samples[rng.random_range(0..samples.len())]);
        let Some(p) = Plane::through(pick) else {
            continue;
        };
        let n = inliers(&p);
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((p, n));
        }
    }
    let (plane, _) = best?;
    let kept: Vec<[f64; 3]> = samples
        .iter()
        .copied()
        .filter(|s| (plane.depth_at(s[0], s[1]) - 1.0 / s[2]).abs() < config.plane_tolerance)
        .collect();
    refit(&kept).or(Some(plane))
}

/// The objects standing on the dominant plane of `depth`, largest first, at most
/// `config.max_objects`. Empty when no plane can be fitted or nothing stands on it.
pub fn segment_objects(depth: &DepthImage, config: &SegmentConfig) -> Vec<SegmentedObject> {
    let Some(plane) = fit_plane(depth, config) else {
        return Vec::new();
    };
    let (w, h) = depth.dimensions();
    let mask = GrayImage::from_fn(w, h, |u, v| {
        let z = f64::from(depth.get_pixel(u, v).0[0]);
        let table = plane.depth_at(f64::from(u), f64::from(v));
        let above = z.is_finite() && z > 0.0 && table.is_finite() && table - z > config.min_height;
        Luma([u8::from(above) * 255])
    });
    // Opening removes speckle and thin edge artefacts before labelling.
    let mask = imageproc::morphology::open(&mask, imageproc::distance_transform::Norm::LInf, 2);
    let labels = connected_components(&mask, Connectivity::Eight, Luma([0u8]));
    let mut boxes: Vec<[u32; 5]> = Vec::new(); // x0, y0, x1, y1, area per label
    for (x, y, l) in labels.enumerate_pixels() {
        let l = l.0[0] as usize;
        if l == 0 {
            continue;
        }
        if boxes.len() < l {
            boxes.resize(l, [u32::MAX, u32::MAX, 0, 0, 0]);
        }
        let b = &mut boxes[l - 1];
        b[0] = b[0].min(x);
        b[1] = b[1].min(y);
        b[2] = b[2].max(x);
        b[3] = b[3].max(y);
        b[4] += 1;
    }
    let min_area = (config.min_area * f64::from(w) * f64::from(h)).ceil() as u32;
    let mut objects: Vec<SegmentedObject> = boxes
        .iter()
        .filter(|b| b[4] > 0 && b[4] >= min_area)
        .map(|b| SegmentedObject {
            center: [f64::from(b[0] + b[2]) / 2.0, f64::from(b[1] + b[3]) / 2.0],
            size: f64::from((b[2] - b[0] + 1).max(b[3] - b[1] + 1)),
            area: b[4] as usize,
        })
        .collect();
    objects.sort_by_key(|o| std::cmp::Reverse(o.area));
    objects.truncate(config.max_objects);
    objects
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tilted table 0.8-0.9 m away with two boxes on it.
    fn table_with_boxes() -> DepthImage {
        DepthImage::from_fn(640, 480, |u, v| {
            let table = 0.8 + 0.1 * f64::from(v) / 480.0;
            let z = if (100..180).contains(&u) && (200..260).contains(&v) {
                table - 0.05
            } else if (400..440).contains(&u) && (100..200).contains(&v) {
                table - 0.03
            } else if u % 97 == 0 && v % 53 == 0 {
                f64::NAN // holes
            } else {
                table
            };
            Luma([z as f32])
        })
    }

    #[test]
    fn finds_each_box_on_a_tilted_table() {
        let objects = segment_objects(&table_with_boxes(), &SegmentConfig::default());
        assert_eq!(objects.len(), 2, "{objects:?}");
        let a = objects[0];
        assert!((a.center[0] - 139.5).abs() < 3.0 && (a.center[1] - 229.5).abs() < 3.0);
        assert!((a.size - 80.0).abs() < 4.0, "{a:?}");
        let b = objects[1];
        assert!((b.center[0] - 419.5).abs() < 3.0 && (b.center[1] - 149.5).abs() < 3.0);
        assert!((b.size - 100.0).abs() < 4.0, "{b:?}");
    }

    #[test]
    fn empty_table_and_no_depth_give_nothing() {
        let flat = DepthImage::from_fn(64, 48, |_, v| Luma([0.8 + 0.001 * v as f32]));
        assert!(segment_objects(&flat, &SegmentConfig::default()).is_empty());
        let none = DepthImage::from_pixel(64, 48, Luma([f32::NAN]));
        assert!(segment_objects(&none, &SegmentConfig::default()).is_empty());
    }

    #[test]
    fn max_objects_keeps_the_largest() {
        let config = SegmentConfig {
            max_objects: 1,
            ..Default::default()
        };
        let objects = segment_objects(&table_with_boxes(), &config);
        assert_eq!(objects.len(), 1);
        assert!((objects[0].center[0] - 139.5).abs() < 3.0);
    }
}
