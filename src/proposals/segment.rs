//! Objects standing on a table, found in the depth alone.
//!
//! A plane seen by a pinhole camera has an inverse depth that is linear in the pixel coordinates
//! (`1/z = a u + b v + c`), so the support is fitted by RANSAC in (u, v, 1/z) without
//! intrinsics, then refitted with quadratic terms, which take up the bow of a real sensor's
//! table. Pixels nearer than the support by `min_height`, or by `noise_factor` times the depth
//! noise about it where that is more (a far or noisy sensor), form the object mask; its
//! connected regions, largest first, are the objects. The dominant surface may be the floor
//! under a table: a region too large to be one object is fitted again on its own, and where it
//! is itself a surface (a table top, a wall) the objects are what stands on it, or nothing.
//! Regions too large for one crop are dropped, and objects cut by the frame's edge are proposed
//! only when none is seen whole.

use super::surface::{robust_deviation, Sample, Surface};
use super::ProposalError;
use crate::frame::{is_valid_depth, DepthImage};
use image::{GrayImage, ImageBuffer, Luma};
use imageproc::region_labelling::{connected_components, Connectivity};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    /// Most objects (crops) per frame, largest first.
    pub max_objects: usize,
    /// Height above the support (metres) from which a pixel belongs to an object.
    pub min_height: f64,
    /// The height that counts as object is at least this many times the depth noise about the
    /// support at that depth (the noise measured on the frame, taken to grow as z²).
    pub noise_factor: f64,
    /// Smallest object, as a fraction of the frame's pixels.
    pub min_area: f64,
    /// Margin around an object's box, as a fraction of its side on each side.
    pub margin: f64,
    /// RANSAC rounds of the support fit.
    pub ransac_iterations: usize,
    /// Support inlier band (metres).
    pub plane_tolerance: f64,
    /// A region of at least this fraction of the frame's pixels is checked for being a support
    /// (table top, wall) rather than an object; 1 never checks.
    pub support_area: f64,
    /// Largest object: the longer side of its box as a fraction of the frame's shorter side.
    pub max_size: f64,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self {
            max_objects: 4,
            min_height: 0.012,
            noise_factor: NOISE_FACTOR,
            min_area: 0.0005,
            margin: 0.15,
            ransac_iterations: 200,
            plane_tolerance: 0.006,
            support_area: SUPPORT_AREA,
            max_size: 0.9,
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
        if !(self.noise_factor.is_finite() && self.noise_factor >= 0.0) {
            return Err(ProposalError::OutOfRange {
                name: "noise_factor",
                range: "[0, inf)",
                value: self.noise_factor,
            });
        }
        if !(self.min_area.is_finite() && (0.0..1.0).contains(&self.min_area)) {
            return Err(ProposalError::OutOfRange {
                name: "min_area",
                range: "[0, 1)",
                value: self.min_area,
            });
        }
        if !(self.support_area.is_finite() && self.support_area > 0.0 && self.support_area <= 1.0) {
            return Err(ProposalError::OutOfRange {
                name: "support_area",
                range: "(0, 1]",
                value: self.support_area,
            });
        }
        positive("max_size", self.max_size)?;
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

/// RANSAC scores each candidate plane on at most this many samples.
const RANSAC_SAMPLES: usize = 1500;

/// The first, wide inlier band (metres): a bowed real table still falls inside it; the
/// quadratic refits then narrow it to `plane_tolerance`.
const COARSE_BAND: f64 = 0.025;

/// A region this large (fraction of the frame) is checked for being a support, by default.
const SUPPORT_AREA: f64 = 0.2;
/// A region is a support when its own surface holds this share of its depth samples.
const SUPPORT_INLIERS: f64 = 0.5;

/// A pixel rectangle `[x0, y0, x1, y1)` of the frame.
type Bounds = [u32; 4];

/// The support band is at least this many times the depth noise about the support.
const NOISE_BAND: f64 = 2.5;
/// Default `noise_factor`.
const NOISE_FACTOR: f64 = 5.0;

/// A support surface fitted to depth samples.
#[derive(Debug, Clone, Copy)]
struct Support {
    surface: Surface,
    /// Share of the samples within the support band of it.
    share: f64,
    /// Depth noise of its pixels in inverse depth (1/m: metres of noise at 1 m), `pixel_noise`.
    noise: f64,
}

/// The depth noise of the pixels in `bounds` that `keep`, in inverse depth (see
/// `Support::noise`): the scaled median absolute difference between each sampled pixel and its
/// right-hand neighbour. Differences, not residuals about a fitted surface, so a table's bow or
/// steps the surface does not follow are not taken for noise; edges are too few to move the
/// median. 0 where the sensor's depth comes in steps coarser than its noise (neighbours equal).
fn pixel_noise(
    depth: &DepthImage,
    bounds: Bounds,
    stride: usize,
    keep: impl Fn(u32, u32) -> bool,
) -> f64 {
    let [x0, y0, x1, y1] = bounds;
    let mut steps = Vec::new();
    for v in (y0..y1).step_by(stride) {
        for u in (x0..x1.saturating_sub(1)).step_by(stride) {
            let (a, b) = (depth.get_pixel(u, v).0[0], depth.get_pixel(u + 1, v).0[0]);
            if keep(u, v) && keep(u + 1, v) && is_valid_depth(a) && is_valid_depth(b) {
                steps.push((1.0 / f64::from(a) - 1.0 / f64::from(b)).abs());
            }
        }
    }
    // A difference of two pixels has sqrt(2) times one pixel's deviation.
    robust_deviation(&mut steps).map_or(0.0, |d| d / std::f64::consts::SQRT_2)
}

/// The support surface of the pixels in `bounds` that `keep`: RANSAC of a plane in a wide band,
/// then quadratic refits in narrowing bands, none narrower than the noise about the surface.
fn fit_support(
    depth: &DepthImage,
    config: &SegmentConfig,
    bounds: Bounds,
    keep: impl Fn(u32, u32) -> bool,
) -> Option<Support> {
    let [x0, y0, x1, y1] = bounds;
    // A sparse grid keeps the fit cheap: ~5000 samples of a whole 640x480 frame.
    let area = f64::from(x1 - x0) * f64::from(y1 - y0);
    let stride = ((area / 5000.0).sqrt().floor() as usize).max(1);
    let scale = f64::from(depth.width().max(depth.height()));
    let mut samples = Vec::new();
    for v in (y0..y1).step_by(stride) {
        for u in (x0..x1).step_by(stride) {
            let z = depth.get_pixel(u, v).0[0];
            if keep(u, v) && is_valid_depth(z) {
                samples.push(Sample::at(f64::from(u), f64::from(v), f64::from(z), scale));
            }
        }
    }
    if samples.len() < 3 {
        return None;
    }
    let count = |p: &Surface, of: &[Sample], band: f64, noise_band: f64| {
        of.iter()
            .filter(|q| p.holds_within(q, band, noise_band))
            .count()
    };
    let scored: Vec<Sample> = samples
        .iter()
        .step_by(samples.len().div_ceil(RANSAC_SAMPLES))
        .copied()
        .collect();
    let tolerance = config.plane_tolerance;
    let coarse = tolerance.max(COARSE_BAND);
    // Seeded: the same frame always gives the same proposals.
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
    let mut best: Option<(Surface, usize)> = None;
    for _ in 0..config.ransac_iterations {
        let pick = [0; 3].map(|_| &samples[rng.random_range(0..samples.len())]);
        let Some(p) = Surface::plane_through(pick, scale) else {
            continue;
        };
        let n = count(&p, &scored, coarse, 0.0);
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((p, n));
        }
    }
    let (mut surface, _) = best?;
    let noise = pixel_noise(depth, bounds, stride, &keep);
    for band in [coarse, (2.0 * tolerance).min(coarse), tolerance] {
        let kept = samples
            .iter()
            .filter(|q| surface.holds_within(q, band, NOISE_BAND * noise));
        if let Some(refit) = Surface::fit(kept, scale) {
            surface = refit;
        }
    }
    let held = count(&surface, &samples, tolerance, NOISE_BAND * noise);
    Some(Support {
        surface,
        share: held as f64 / samples.len() as f64,
        noise,
    })
}

/// A connected region of object pixels: its label, inclusive pixel box and area.
#[derive(Debug, Clone, Copy)]
struct Region {
    label: u32,
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    area: usize,
}

impl Region {
    fn bounds(&self) -> Bounds {
        [self.x0, self.y0, self.x1 + 1, self.y1 + 1]
    }

    fn object(&self) -> SegmentedObject {
        SegmentedObject {
            center: [
                f64::from(self.x0 + self.x1) / 2.0,
                f64::from(self.y0 + self.y1) / 2.0,
            ],
            size: f64::from((self.x1 - self.x0 + 1).max(self.y1 - self.y0 + 1)),
            area: self.area,
        }
    }
}

/// The connected regions of the pixels in `bounds` that `keep` and stand `min_height` (or
/// `noise_factor` times the noise at their depth) or more in front of `support`, with their label
/// image (covering `bounds`, 0 where no region is).
fn regions_above(
    depth: &DepthImage,
    support: &Support,
    config: &SegmentConfig,
    bounds: Bounds,
    keep: impl Fn(u32, u32) -> bool,
) -> (ImageBuffer<Luma<u32>, Vec<u32>>, Vec<Region>) {
    let [x0, y0, x1, y1] = bounds;
    let mask = GrayImage::from_fn(x1 - x0, y1 - y0, |i, j| {
        let (u, v) = (x0 + i, y0 + j);
        let z = depth.get_pixel(u, v).0[0];
        let above = keep(u, v)
            && is_valid_depth(z)
            && support
                .surface
                .depth_at(f64::from(u), f64::from(v))
                .is_some_and(|table| {
                    let z = f64::from(z);
                    let least = config
                        .min_height
                        .max(config.noise_factor * support.noise * z * z);
                    table - z > least
                });
        Luma([u8::from(above) * 255])
    });
    // Opening removes speckle and thin edge artefacts before labelling.
    let mask = imageproc::morphology::open(&mask, imageproc::distance_transform::Norm::LInf, 2);
    let labels = connected_components(&mask, Connectivity::Eight, Luma([0u8]));
    let mut regions: Vec<Region> = Vec::new();
    for (i, j, l) in labels.enumerate_pixels() {
        let label = l.0[0];
        if label == 0 {
            continue;
        }
        let (u, v) = (x0 + i, y0 + j);
        let at = label as usize - 1;
        if regions.len() <= at {
            regions.resize(
                at + 1,
                Region {
                    label: 0,
                    x0: u32::MAX,
                    y0: u32::MAX,
                    x1: 0,
                    y1: 0,
                    area: 0,
                },
            );
        }
        let r = &mut regions[at];
        r.label = label;
        r.x0 = r.x0.min(u);
        r.y0 = r.y0.min(v);
        r.x1 = r.x1.max(u);
        r.y1 = r.y1.max(v);
        r.area += 1;
    }
    regions.retain(|r| r.area > 0);
    (labels, regions)
}

/// The objects standing on the dominant surface of `depth`, largest first, at most
/// `config.max_objects`. A region of `support_area` or more that is itself mostly a surface is a
/// support (the table on a floor, a wall): the objects standing on it replace it. Empty when no
/// support can be fitted or nothing stands on it.
pub fn segment_objects(depth: &DepthImage, config: &SegmentConfig) -> Vec<SegmentedObject> {
    let (w, h) = depth.dimensions();
    let frame = [0, 0, w, h];
    let Some(support) = fit_support(depth, config, frame, |_, _| true) else {
        return Vec::new();
    };
    let (labels, regions) = regions_above(depth, &support, config, frame, |_, _| true);
    let pixels = f64::from(w) * f64::from(h);
    let min_area = (config.min_area * pixels).ceil() as usize;
    let mut found: Vec<Region> = Vec::new();
    for r in regions.iter().filter(|r| r.area >= min_area) {
        if (r.area as f64) < config.support_area * pixels {
            found.push(*r);
            continue;
        }
        let inside = |u: u32, v: u32| labels.get_pixel(u, v).0[0] == r.label;
        match fit_support(depth, config, r.bounds(), inside) {
            Some(top) if top.share >= SUPPORT_INLIERS => {
                let (_, on_top) = regions_above(depth, &top, config, r.bounds(), inside);
                found.extend(on_top.iter().filter(|o| o.area >= min_area));
            }
            _ => found.push(*r),
        }
    }
    // Too large to be one object in one crop: background, a support that is not flat.
    let max_side = config.max_size * f64::from(w.min(h));
    found.retain(|r| r.object().size <= max_side);
    // Objects cut by the frame's edge are proposed only when none is seen whole.
    let cut = |r: &Region| r.x0 == 0 || r.y0 == 0 || r.x1 + 1 >= w || r.y1 + 1 >= h;
    if found.iter().any(|r| !cut(r)) {
        found.retain(|r| !cut(r));
    }
    let mut objects: Vec<SegmentedObject> = found.iter().map(Region::object).collect();
    objects.sort_by_key(|o| std::cmp::Reverse(o.area));
    objects.truncate(config.max_objects);
    objects
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_noise::gaussian;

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

    /// Inverse depth of a table plane 0.8-0.9 m away, tilted, as a pinhole camera sees it.
    fn table_inverse(u: u32, v: u32) -> f64 {
        1.0 / 0.8 - 0.12 * f64::from(v) / 480.0 + 0.02 * f64::from(u) / 640.0
    }

    #[test]
    fn finds_the_objects_on_a_table_standing_on_a_floor() {
        // The floor, 1.4 m away, fills the frame; a table top 0.25 m above it covers its middle
        // (40% of the frame) and carries a box.
        let depth = DepthImage::from_fn(640, 480, |u, v| {
            let floor = 1.4 - 0.1 * f64::from(v) / 480.0;
            let z = if (150..230).contains(&u) && (200..260).contains(&v) {
                floor - 0.25 - 0.04
            } else if (80..560).contains(&u) && (90..390).contains(&v) {
                floor - 0.25
            } else {
                floor
            };
            Luma([z as f32])
        });
        let objects = segment_objects(&depth, &SegmentConfig::default());
        assert_eq!(objects.len(), 1, "{objects:?}");
        assert!(
            (objects[0].center[0] - 189.5).abs() < 3.0
                && (objects[0].center[1] - 229.5).abs() < 3.0
        );
        assert!((objects[0].size - 80.0).abs() < 4.0, "{:?}", objects[0]);
        // Checked as an object instead (support_area 1): the table top itself, too large a crop.
        let unchecked = SegmentConfig {
            support_area: 1.0,
            ..Default::default()
        };
        assert!(segment_objects(&depth, &unchecked).is_empty());
    }

    #[test]
    fn a_bowed_table_is_not_an_object() {
        // A real sensor bows the table: here its middle 40 mm nearer than its corners; a box
        // 30 mm tall stands on it. Against one plane the middle would stand out as an object.
        let depth = DepthImage::from_fn(640, 480, |u, v| {
            let (s, t) = (f64::from(u) / 320.0 - 1.0, f64::from(v) / 240.0 - 1.0);
            let table = 1.0 / table_inverse(u, v) - 0.04 * (1.0 - (s * s + t * t) / 2.0);
            let z = if (300..360).contains(&u) && (200..250).contains(&v) {
                table - 0.03
            } else {
                table
            };
            Luma([z as f32])
        });
        // Neither the support check nor the size limit may hide a wrong fit here.
        let config = SegmentConfig {
            support_area: 1.0,
            max_size: 2.0,
            ..Default::default()
        };
        let objects = segment_objects(&depth, &config);
        assert_eq!(objects.len(), 1, "{objects:?}");
        assert!(
            (objects[0].center[0] - 329.5).abs() < 3.0
                && (objects[0].center[1] - 224.5).abs() < 3.0
        );
    }

    #[test]
    fn an_object_cut_by_the_edge_only_when_none_is_whole() {
        let with = |whole: bool| {
            DepthImage::from_fn(640, 480, |u, v| {
                let table = 1.0 / table_inverse(u, v);
                let cut = u < 60 && (300..380).contains(&v);
                let inside = whole && (300..340).contains(&u) && (100..140).contains(&v);
                Luma([(table - if cut || inside { 0.05 } else { 0.0 }) as f32])
            })
        };
        let both = segment_objects(&with(true), &SegmentConfig::default());
        assert_eq!(both.len(), 1, "{both:?}");
        assert!((both[0].center[0] - 319.5).abs() < 3.0);
        let edge_only = segment_objects(&with(false), &SegmentConfig::default());
        assert_eq!(edge_only.len(), 1, "{edge_only:?}");
        assert!(edge_only[0].center[0] < 40.0);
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

    /// A floor tilted away from 1.6 to 2.4 m, a board 0.25 m above it over a quarter of the
    /// frame and a box 0.2 m tall on the board, seen by a noisy sensor: deviation `sigma_1m` z²
    /// (20 mm at 2 m for 5 mm at 1 m).
    fn far_noisy_board(sigma_1m: f64) -> DepthImage {
        DepthImage::from_fn(640, 480, |u, v| {
            let floor = 1.6 + 0.8 * f64::from(v) / 480.0;
            let on_board = (160..480).contains(&u) && (120..360).contains(&v);
            let on_box = (280..360).contains(&u) && (200..280).contains(&v);
            let z = floor
                - if on_box {
                    0.45
                } else if on_board {
                    0.25
                } else {
                    0.0
                };
            Luma([(z + sigma_1m * z * z * f64::from(gaussian(u, v))) as f32])
        })
    }

    #[test]
    fn pixel_noise_is_the_sensors_deviation_at_one_metre() {
        for sigma in [0.0, 0.002, 0.005] {
            let depth = far_noisy_board(sigma);
            let noise = pixel_noise(&depth, [0, 0, 640, 480], 4, |_, _| true);
            assert!(
                (noise - sigma).abs() <= 0.2 * sigma + 1e-4,
                "{sigma}: {noise}"
            );
        }
    }

    #[test]
    fn a_board_seen_far_by_a_noisy_sensor_is_a_support_not_an_object() {
        let depth = far_noisy_board(0.005);
        let objects = segment_objects(&depth, &SegmentConfig::default());
        assert_eq!(objects.len(), 1, "{objects:?}");
        let o = objects[0];
        assert!(
            (o.center[0] - 319.5).abs() < 6.0 && (o.center[1] - 239.5).abs() < 6.0,
            "{o:?}"
        );
        assert!((o.size - 80.0).abs() < 10.0, "{o:?}");
        // The board is a support because its band follows the noise: within the fixed
        // `plane_tolerance` alone (6 mm, against 9-23 mm of noise) too little of it would lie.
        let config = SegmentConfig::default();
        let board = |u: u32, v: u32| (160..480).contains(&u) && (120..360).contains(&v);
        let top = fit_support(&depth, &config, [160, 120, 480, 360], board).unwrap();
        assert!(top.share >= SUPPORT_INLIERS, "{top:?}");
        let samples: Vec<Sample> = (120..360)
            .step_by(4)
            .flat_map(|v| (160..480).step_by(4).map(move |u| (u, v)))
            .map(|(u, v)| {
                Sample::at(
                    f64::from(u),
                    f64::from(v),
                    f64::from(depth.get_pixel(u, v).0[0]),
                    640.0,
                )
            })
            .collect();
        let narrow = samples
            .iter()
            .filter(|q| top.surface.holds(q, config.plane_tolerance))
            .count();
        assert!(
            (narrow as f64) < SUPPORT_INLIERS * samples.len() as f64,
            "{narrow}"
        );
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
