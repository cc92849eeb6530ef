//! Grasps checked in colour, on frames without depth: where the background around a grasp is
//! plain (a table top), the object under the grasp is what differs from it, and the opening is
//! fitted to the object's extent along it as in depth (`super::fitted`). Scores are left alone:
//! colour tells object from background less surely than depth does, so it moves openings but
//! ranks nothing.
//!
//! The background is the median colour of the ring one to two openings from the grasp's centre
//! (the same ring the depth check fits its plane on); it is plain when `plain_share` of the ring
//! lies within `plain_tolerance` of it, and a pixel is object where it differs from it by more
//! than `contrast_factor` times the ring's spread (a median absolute deviation), and at least
//! `min_contrast`. On a textured background, with no object at the centre, or where the object
//! runs on or out of the frame, the grasp passes unchanged.

use super::{fitted, near_centre, ring_around, walks_from, RefineConfig, Walk};
use crate::geometry::GraspRect;
use image::RgbImage;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColourRefineConfig {
    /// Apply the colour check on frames without depth (and `RefineConfig::enabled`).
    pub enabled: bool,
    /// Share of the ring that must lie within `plain_tolerance` of its median colour.
    pub plain_share: f64,
    /// Colour distance (RGB, 0-255 a channel) within which a ring pixel is background.
    pub plain_tolerance: f64,
    /// Object pixels differ from the background by this many times the ring's spread...
    pub contrast_factor: f64,
    /// ... and by at least this colour distance.
    pub min_contrast: f64,
}

impl Default for ColourRefineConfig {
    fn default() -> Self {
        // Chosen on the real validation crops (README, "The models").
        Self {
            enabled: true,
            plain_share: 0.6,
            plain_tolerance: 30.0,
            contrast_factor: 4.0,
            min_contrast: 40.0,
        }
    }
}

impl ColourRefineConfig {
    pub(super) fn is_valid(&self) -> bool {
        let finite_non_negative = |v: f64| v.is_finite() && v >= 0.0;
        (0.0..=1.0).contains(&self.plain_share)
            && finite_non_negative(self.plain_tolerance)
            && finite_non_negative(self.contrast_factor)
            && finite_non_negative(self.min_contrast)
    }
}

/// Fewest ring pixels in the frame that give a background.
const BACKGROUND_SAMPLES: usize = 24;

type Colour = [f64; 3];

fn pixel(rgb: &RgbImage, x: f64, y: f64) -> Option<Colour> {
    let (u, v) = (x.round(), y.round());
    if !(u >= 0.0 && v >= 0.0 && u < f64::from(rgb.width()) && v < f64::from(rgb.height())) {
        return None;
    }
    let p = rgb.get_pixel(u as u32, v as u32).0;
    Some(p.map(f64::from))
}

fn distance(a: &Colour, b: &Colour) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q) * (p - q))
        .sum::<f64>()
        .sqrt()
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_unstable_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// The background colour around a grasp and the least distance from it that counts as object;
/// `None` where the ring is textured or mostly outside the frame.
fn background(
    rgb: &RgbImage,
    rect: &GraspRect,
    config: &ColourRefineConfig,
) -> Option<(Colour, f64)> {
    let ring: Vec<Colour> = ring_around(rect)
        .into_iter()
        .filter_map(|(x, y)| pixel(rgb, x, y))
        .collect();
    if ring.len() < BACKGROUND_SAMPLES {
        return None;
    }
    let mut channel = vec![0.0; ring.len()];
    let mut background = [0.0; 3];
    for (c, b) in background.iter_mut().enumerate() {
        for (v, p) in channel.iter_mut().zip(&ring) {
            *v = p[c];
        }
        *b = median(&mut channel);
    }
    let mut off: Vec<f64> = ring.iter().map(|p| distance(p, &background)).collect();
    let plain = off.iter().filter(|&&d| d < config.plain_tolerance).count();
    if (plain as f64) < config.plain_share * ring.len() as f64 {
        return None;
    }
    let spread = 1.4826 * median(&mut off);
    Some((
        background,
        config.min_contrast.max(config.contrast_factor * spread),
    ))
}

/// The grasp's opening fitted to the object under it in colour (see the module); the rectangle
/// unchanged where colour cannot tell.
pub fn refine_grasp_by_colour(
    rgb: &RgbImage,
    rect: &GraspRect,
    config: &RefineConfig,
) -> GraspRect {
    let Some((background, contrast)) = background(rgb, rect, &config.colour) else {
        return *rect;
    };
    let (dx, dy) = (rect.angle.cos(), rect.angle.sin());
    let at = |t: f64| {
        pixel(rgb, rect.x + t * dx, rect.y + t * dy).map(|p| distance(&p, &background) > contrast)
    };
    let Some(start) = near_centre(rect).into_iter().find(|&t| at(t) == Some(true)) else {
        return *rect;
    };
    let (Walk::Ends(lo), Walk::Ends(hi)) = walks_from(&at, rect, start) else {
        return *rect;
    };
    fitted(rect, lo, hi, config).unwrap_or(*rect)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    const WHITE: Rgb<u8> = Rgb([235, 232, 228]);
    const DARK: Rgb<u8> = Rgb([40, 45, 60]);

    /// A 200 x 160 white table with a dark bar 12 px wide (x 94..106) and 80 px long (y 40..120).
    fn bar() -> RgbImage {
        RgbImage::from_fn(200, 160, |x, y| {
            if (94..106).contains(&x) && (40..120).contains(&y) {
                DARK
            } else {
                WHITE
            }
        })
    }

    fn across(x: f64, width: f64) -> GraspRect {
        // Opening along x, across the bar.
        GraspRect::new(x, 80.0, width, 20.0, 0.0)
    }

    #[test]
    fn a_wide_opening_on_a_thin_object_is_narrowed_onto_it() {
        let config = RefineConfig::default();
        // 12 px of object: 12 + 2 x max(3.6, 3) = 19.2 px, under 0.7 x 40 = 28: held at 28.
        let out = refine_grasp_by_colour(&bar(), &across(97.0, 40.0), &config);
        assert!((out.width - 28.0).abs() < 1e-9, "{out:?}");
        assert!((out.x - 99.5).abs() < 1e-9, "centred on the bar: {out:?}");
        assert_eq!((out.y, out.height, out.angle), (80.0, 20.0, 0.0));
        // Allowed to shrink further, it fits the bar and its margins.
        let tight = RefineConfig {
            min_shrink: 0.1,
            ..Default::default()
        };
        let out = refine_grasp_by_colour(&bar(), &across(97.0, 40.0), &tight);
        assert!((out.width - 19.2).abs() < 1e-9, "{out:?}");
    }

    #[test]
    fn a_narrow_opening_is_widened_to_span_the_object() {
        let out = refine_grasp_by_colour(&bar(), &across(100.0, 10.0), &RefineConfig::default());
        assert!((out.width - 19.2).abs() < 1e-9, "{out:?}");
        // Past max_widening (2x) the grasp is left as it is.
        let r = across(100.0, 9.0);
        assert_eq!(
            refine_grasp_by_colour(&bar(), &r, &RefineConfig::default()),
            r
        );
    }

    #[test]
    fn what_colour_cannot_tell_passes_unchanged() {
        let config = RefineConfig::default();
        // Centre on the table, beside the bar.
        let off = across(60.0, 40.0);
        assert_eq!(refine_grasp_by_colour(&bar(), &off, &config), off);
        // Along the bar's length: spanning it would take more than twice the opening.
        let along = GraspRect::new(100.0, 80.0, 30.0, 10.0, std::f64::consts::FRAC_PI_2);
        assert_eq!(refine_grasp_by_colour(&bar(), &along, &config), along);
        // A checked table cloth: no plain background to tell the bar from.
        let checked = RgbImage::from_fn(200, 160, |x, y| {
            if (94..106).contains(&x) && (40..120).contains(&y) {
                DARK
            } else if (x / 4 + y / 4) % 2 == 0 {
                WHITE
            } else {
                Rgb([120, 20, 20])
            }
        });
        let r = across(97.0, 40.0);
        assert!(background(&checked, &r, &config.colour).is_none());
        assert_eq!(refine_grasp_by_colour(&checked, &r, &config), r);
        // An endless opening gives no ring; a centre that is not a number, no pixels.
        let endless = across(97.0, f64::INFINITY);
        assert_eq!(refine_grasp_by_colour(&bar(), &endless, &config), endless);
        let lost = GraspRect::new(f64::NAN, 80.0, 40.0, f64::NAN, 0.0);
        assert!(refine_grasp_by_colour(&bar(), &lost, &config).x.is_nan());
    }
}
