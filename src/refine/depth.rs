//! Grasps checked against depth: where depth shows the object, a grasp's opening is fitted to
//! the object along it (plus a margin) and centred on it, and a grasp whose centre is off the
//! object, or whose opening would have to more than double to span it, loses most of its score,
//! so one that would close on an edge or on the table is not ranked first. Frames without
//! depth pass unchanged (the colour check, `colour.rs`, is theirs).
//!
//! The object is judged against the surface it stands on *around the grasp*: a plane fitted to
//! the depth on a ring one to two openings from the grasp's centre, where the fingers come down
//! and beyond (for a plane, 1 / z is linear in the pixel coordinates, so a tilted camera needs no
//! intrinsics). A ring, not the proposal's border, because a crop seen from afar holds several
//! surfaces (a board on a table, the table's edge, the floor) and the border may lie on another
//! one than the object's. The plane is the one most of the ring lies on (RANSAC, then least
//! squares on its inliers), so objects beside the grasp and a strip of floor past a table's edge
//! do not tilt it, and a pixel is on an object where it stands `min_height_m`, or `noise_factor`
//! times the depth noise seen on the ring, in front of that plane. Depth is read through a 3 x 3
//! median, which takes out single flying pixels.

use super::{fitted, near_centre, ring_around, walks_from, RefineConfig, Walk};
use crate::frame::{is_valid_depth, RgbdFrame};
use crate::geometry::GraspRect;
use crate::proposals::{robust_deviation, Sample, Surface};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Depth at pixel (x, y) through a 3 x 3 median of its valid neighbours; `None` outside the
/// frame or where fewer than half of them have depth.
fn smoothed_depth(frame: &RgbdFrame, x: f64, y: f64) -> Option<f64> {
    let (w, h) = frame.depth.dimensions();
    if !(x >= 0.0 && y >= 0.0 && x < f64::from(w) && y < f64::from(h)) {
        return None;
    }
    let (x, y) = (x as u32, y as u32);
    let mut near = [0f32; 9];
    let mut n = 0;
    for v in y.saturating_sub(1)..(y + 2).min(h) {
        for u in x.saturating_sub(1)..(x + 2).min(w) {
            let z = frame.depth.get_pixel(u, v).0[0];
            if is_valid_depth(z) {
                near[n] = z;
                n += 1;
            }
        }
    }
    if n < 5 {
        return None;
    }
    let near = &mut near[..n];
    near.sort_unstable_by(f32::total_cmp);
    Some(f64::from(near[n / 2]))
}

/// The depth noise about `surface` (metres): the median absolute deviation of the samples near
/// it, scaled to a deviation. Other surfaces in the ring (the floor past a table's edge) are left
/// out; objects beside the grasp are too few to move it much.
fn noise_about(surface: &Surface, samples: &[Sample]) -> Option<f64> {
    let mut off: Vec<f64> = samples
        .iter()
        .map(|q| (surface.residual(q) / (q.w * q.w)).abs())
        .filter(|&d| d < NOISE_REACH)
        .collect();
    robust_deviation(&mut off)
}

/// Fewest ring samples with depth that give a support.
const SUPPORT_SAMPLES: usize = 16;
/// RANSAC rounds of the support's plane, and its inlier band (metres).
const RANSAC_ROUNDS: usize = 40;
const RANSAC_BAND: f64 = 0.005;
/// Samples this far off the support (metres) lie on another surface and do not count as noise.
const NOISE_REACH: f64 = 0.1;

/// The surface a grasp's object stands on, seen on a ring around the grasp (see the module), and
/// the least height in front of it that counts as object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Support {
    surface: Surface,
    object_height_m: f64,
}

impl Support {
    /// Samples on the ring between one and two openings (at least 8 px) from the grasp's centre;
    /// `None` when too few of them have depth.
    pub fn around(frame: &RgbdFrame, rect: &GraspRect, config: &RefineConfig) -> Option<Self> {
        let (w, h) = frame.depth.dimensions();
        let scale = f64::from(w.max(h));
        let samples: Vec<Sample> = ring_around(rect)
            .into_iter()
            .filter_map(|(x, y)| smoothed_depth(frame, x, y).map(|z| Sample::at(x, y, z, scale)))
            .collect();
        if samples.len() < SUPPORT_SAMPLES {
            return None;
        }
        // The plane most of the ring lies on, in a band narrower than any object is tall (a
        // wide one would take a plane through a box's top and the table as well); seeded, so a
        // frame always gives the same grasps.
        let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
        let holding = |p: &Surface| samples.iter().filter(|q| p.holds(q, RANSAC_BAND)).count();
        let mut best: Option<(Surface, usize)> = None;
        for _ in 0..RANSAC_ROUNDS {
            let pick = [0; 3].map(|_| &samples[rng.random_range(0..samples.len())]);
            if let Some(p) = Surface::plane_through(pick, scale) {
                let n = holding(&p);
                if best.is_none_or(|(_, m)| n > m) {
                    best = Some((p, n));
                }
            }
        }
        let (plane, _) = best?;
        // Least squares on the samples within the noise of that plane, then the noise again.
        let band = RANSAC_BAND.max(2.5 * noise_about(&plane, &samples)?);
        let inliers: Vec<Sample> = samples
            .iter()
            .filter(|q| plane.holds(q, band))
            .copied()
            .collect();
        let surface = Surface::fit_plane(&inliers, scale).unwrap_or(plane);
        let noise = noise_about(&surface, &samples)?;
        Some(Self {
            surface,
            object_height_m: config.min_height_m.max(config.noise_factor * noise),
        })
    }

    /// Depth of the support under pixel (u, v), metres; `None` where it is behind the camera.
    pub fn depth_at(&self, u: f64, v: f64) -> Option<f64> {
        self.surface.depth_at(u, v)
    }

    /// Least height in front of the support that counts as object, metres.
    pub fn object_height_m(&self) -> f64 {
        self.object_height_m
    }
}

/// Whether pixel (x, y) is on an object: its depth far enough in front of the support.
fn on_object(frame: &RgbdFrame, support: &Support, x: f64, y: f64) -> Option<bool> {
    let z = smoothed_depth(frame, x, y)?;
    let below = support.depth_at(x, y)?;
    Some(below - z >= support.object_height_m)
}

/// The grasp checked against the object under it (see the module): the rectangle, possibly
/// widened and moved along its opening, and the factor for its score.
pub fn refine_grasp(
    frame: &RgbdFrame,
    rect: &GraspRect,
    config: &RefineConfig,
) -> (GraspRect, f32) {
    let Some(support) = Support::around(frame, rect, config) else {
        return (*rect, 1.0);
    };
    let (dx, dy) = (rect.angle.cos(), rect.angle.sin());
    let at = |t: f64| on_object(frame, &support, rect.x + t * dx, rect.y + t * dy);
    // The centre counts as on the object if any pixel of a small cross around it is.
    let along = near_centre(rect);
    let start = along.into_iter().find(|&t| at(t) == Some(true));
    let centre_on = start.is_some()
        || along[1..]
            .iter()
            .any(|&s| on_object(frame, &support, rect.x - s * dy, rect.y + s * dx) == Some(true));
    if !centre_on {
        // Without depth at the centre there is nothing to say.
        return match at(0.0) {
            None => (*rect, 1.0),
            Some(_) => (*rect, config.off_object_factor),
        };
    }
    // Walk out along the opening from the centre's object pixels to the object's ends.
    let (lo, hi) = match walks_from(&at, rect, start.unwrap_or(0.0)) {
        (Walk::Ends(lo), Walk::Ends(hi)) => (lo, hi),
        // The object runs on past three openings: this opening lies along its length.
        (Walk::Goes, _) | (_, Walk::Goes) => return (*rect, config.off_object_factor),
        _ => return (*rect, 1.0),
    };
    match fitted(rect, lo, hi, config) {
        Some(rect) => (rect, 1.0),
        None => (*rect, config.off_object_factor),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{DepthImage, Intrinsics};
    use crate::test_noise::gaussian;
    use image::{Luma, RgbImage};
    use std::f64::consts::FRAC_PI_2;

    fn frame(w: u32, h: u32, depth: impl Fn(u32, u32) -> f32) -> RgbdFrame {
        let depth = DepthImage::from_fn(w, h, |x, y| Luma([depth(x, y)]));
        RgbdFrame::new(RgbImage::new(w, h), depth, Some(Intrinsics::KINECT)).unwrap()
    }

    /// A table at 0.8 m with a 60 x 20 px box 5 cm high centred at (100, 80).
    fn scene() -> RgbdFrame {
        frame(200, 160, |x, y| {
            let on = (70..130).contains(&x) && (70..90).contains(&y);
            if on {
                0.75
            } else {
                0.8
            }
        })
    }

    #[test]
    fn the_support_is_the_table_around_the_grasp_not_the_object() {
        let f = scene();
        let r = GraspRect::new(100.0, 80.0, 30.0, 10.0, FRAC_PI_2);
        let s = Support::around(&f, &r, &RefineConfig::default()).unwrap();
        assert!((s.depth_at(100.0, 80.0).unwrap() - 0.8).abs() < 1e-6);
        assert!((s.depth_at(10.0, 150.0).unwrap() - 0.8).abs() < 1e-6);
        // Noise-free depth: the least object height is the configured one.
        assert!((s.object_height_m() - 0.01).abs() < 1e-9);
    }

    #[test]
    fn openings_are_fitted_to_the_object_and_centred_on_it() {
        let f = scene();
        // The box is 20 px along a vertical opening: fitted, it spans 20 + 2 x 6 px.
        // A narrow one 4 px off the box's middle is widened and moved onto it.
        let r = GraspRect::new(110.0, 84.0, 17.0, 10.0, FRAC_PI_2);
        let (out, factor) = refine_grasp(&f, &r, &RefineConfig::default());
        assert_eq!(factor, 1.0);
        // The box covers rows 70-89, y from 70 to 90.
        assert!((out.y - 80.0).abs() <= 0.5, "{out:?}");
        assert!((out.x - 110.0).abs() < 1e-9);
        assert!((out.width - 32.0).abs() < 1e-9, "{out:?}");
        // A wide one is narrowed onto it, down to 0.7 of its own opening at most.
        let wide = GraspRect::new(100.0, 79.5, 40.0, 10.0, FRAC_PI_2);
        let (out, factor) = refine_grasp(&f, &wide, &RefineConfig::default());
        assert_eq!((factor, out.x, out.y), (1.0, 100.0, 80.0));
        assert!((out.width - 32.0).abs() < 1e-9, "{out:?}");
        let wider = GraspRect::new(100.0, 79.5, 60.0, 10.0, FRAC_PI_2);
        let out = refine_grasp(&f, &wider, &RefineConfig::default());
        assert!((out.0.width - 42.0).abs() < 1e-9, "{out:?}");
    }

    #[test]
    fn an_opening_along_the_length_is_demoted_not_stretched() {
        let f = scene();
        // Along the 60 px length with a 20 px opening: it would have to triple.
        let r = GraspRect::new(100.0, 80.0, 20.0, 10.0, 0.0);
        let (out, factor) = refine_grasp(&f, &r, &RefineConfig::default());
        assert_eq!(out, r);
        assert_eq!(factor, RefineConfig::default().off_object_factor);
        // With a 28 px opening the walk finds both ends (72 px needed, more than twice 28).
        let r = GraspRect::new(100.0, 80.0, 28.0, 10.0, 0.0);
        let (out, factor) = refine_grasp(&f, &r, &RefineConfig::default());
        assert_eq!(out, r);
        assert_eq!(factor, RefineConfig::default().off_object_factor);
    }

    #[test]
    fn a_grasp_off_the_object_loses_its_rank() {
        let f = scene();
        let r = GraspRect::new(40.0, 40.0, 30.0, 10.0, 0.0);
        let (_, factor) = refine_grasp(&f, &r, &RefineConfig::default());
        assert_eq!(factor, RefineConfig::default().off_object_factor);
    }

    /// Without depth on the ring (holes all around the grasp) nothing is judged.
    #[test]
    fn a_grasp_without_depth_around_it_passes_unchanged() {
        let f = frame(200, 160, |x, y| {
            let near = (80..120).contains(&x) && (60..100).contains(&y);
            if near {
                0.75
            } else {
                f32::NAN
            }
        });
        let r = GraspRect::new(100.0, 80.0, 30.0, 10.0, 0.0);
        assert!(Support::around(&f, &r, &RefineConfig::default()).is_none());
        assert_eq!(refine_grasp(&f, &r, &RefineConfig::default()), (r, 1.0));
        assert_eq!(
            noise_about(
                &Support::around(&scene(), &r, &RefineConfig::default())
                    .unwrap()
                    .surface,
                &[]
            ),
            None
        );
    }

    /// A far, noisy sensor (a time-of-flight camera at 2 m: 15 mm of noise): the least object
    /// height follows the noise, so bare table is not taken for object, and a 12 cm box still is.
    #[test]
    fn noisy_depth_raises_the_object_height_and_keeps_the_judgement() {
        let f = frame(240, 200, |x, y| {
            let on = (90..150).contains(&x) && (90..110).contains(&y);
            (if on { 1.88 } else { 2.0 }) + 0.015 * gaussian(x, y)
        });
        let config = RefineConfig::default();
        let across = GraspRect::new(120.0, 100.0, 30.0, 10.0, FRAC_PI_2);
        let s = Support::around(&f, &across, &config).unwrap();
        // The 3 x 3 median leaves about 0.42 of the noise (6 mm): five times that, and some
        // for the fit's own error, is well above the 10 mm floor.
        assert!(
            (0.02..0.06).contains(&s.object_height_m()),
            "{}",
            s.object_height_m()
        );
        let (out, factor) = refine_grasp(&f, &across, &config);
        assert_eq!(factor, 1.0);
        assert!((out.y - 99.5).abs() <= 2.0, "{out:?}");
        // Grasps on bare table, all over it: each loses its rank.
        for (x, y) in [
            (40.0, 40.0),
            (200.0, 40.0),
            (40.0, 160.0),
            (200.0, 160.0),
            (120.0, 40.0),
        ] {
            let r = GraspRect::new(x, y, 30.0, 10.0, 0.3);
            assert_eq!(
                refine_grasp(&f, &r, &config).1,
                config.off_object_factor,
                "{x} {y}"
            );
        }
    }

    /// A board 10 cm above the floor with a box on it, seen from afar: the crop's border is floor,
    /// but the box is judged against the board around it; a grasp on the board's edge is not.
    #[test]
    fn an_object_on_a_board_is_judged_against_the_board() {
        let f = frame(320, 240, |x, y| {
            let board = (40..280).contains(&x) && (40..200).contains(&y);
            let on = (130..190).contains(&x) && (110..130).contains(&y);
            match (board, on) {
                (_, true) => 0.85,
                (true, false) => 0.9,
                _ => 1.0,
            }
        });
        let config = RefineConfig::default();
        let across = GraspRect::new(160.0, 120.0, 30.0, 10.0, FRAC_PI_2);
        let (out, factor) = refine_grasp(&f, &across, &config);
        assert_eq!(factor, 1.0);
        // The box's 20 px and the margins, centred on it.
        assert!(
            (out.width - 32.0).abs() < 1e-9 && (out.y - 119.5).abs() < 1e-9,
            "{out:?}"
        );
        let edge = GraspRect::new(280.0, 120.0, 30.0, 10.0, 0.0);
        assert_eq!(refine_grasp(&f, &edge, &config).1, config.off_object_factor);
    }
}
