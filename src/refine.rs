//! Grasps checked against depth: where depth shows the object, a grasp's opening is widened to
//! span the object along it (plus a margin) and centred on it, and a grasp whose centre is off
//! the object, or whose opening would have to more than double to span it, loses most of its
//! score, so one that would close on an edge or on the table is not ranked first. Frames without
//! depth pass unchanged.
//!
//! The table is the plane fitted to the depth around the proposal's border: for a plane, 1 / z
//! is linear in the pixel coordinates, so a least-squares fit of 1 / z over the border pixels
//! (refitted once without the worst quarter, which drops objects that touch the border) gives
//! the table's depth under every pixel of the crop, tilted camera or not. A pixel is on an object
//! where it stands `min_height_m` or more in front of that plane.

use crate::frame::{is_valid_depth, RgbdFrame};
use crate::geometry::GraspRect;
use crate::proposals::{Proposal, Sample, Surface};
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// Apply the check (frames with depth only).
    pub enabled: bool,
    /// Height above the table that counts as object, metres.
    pub min_height_m: f64,
    /// Margin added on each side of the object's extent, as a share of that extent.
    pub margin: f64,
    /// At least this margin on each side, pixels.
    pub min_margin_px: f64,
    /// Score factor of a grasp whose centre is not on an object, or whose opening would have to
    /// grow past `max_widening` times to span it (an opening along a long object's length).
    pub off_object_factor: f32,
    /// Most an opening is widened, as a factor of the network's.
    pub max_widening: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_height_m: 0.01,
            margin: 0.1,
            min_margin_px: 3.0,
            off_object_factor: 0.25,
            max_widening: 2.0,
        }
    }
}

/// Refinement settings that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RefineError {
    #[error("invalid refine settings: {0:?}")]
    Settings(Box<RefineConfig>),
}

impl RefineConfig {
    pub fn validate(&self) -> Result<(), RefineError> {
        let ok = self.min_height_m.is_finite()
            && self.min_height_m > 0.0
            && self.margin.is_finite()
            && self.margin >= 0.0
            && self.min_margin_px.is_finite()
            && self.min_margin_px >= 0.0
            && self.off_object_factor.is_finite()
            && (0.0..=1.0).contains(&self.off_object_factor)
            && self.max_widening.is_finite()
            && self.max_widening >= 1.0;
        if ok {
            Ok(())
        } else {
            Err(RefineError::Settings(Box::new(self.clone())))
        }
    }
}

/// The table plane under one proposal (a plane [`Surface`] in inverse depth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TablePlane {
    surface: Surface,
}

impl TablePlane {
    /// Fits the plane to the valid depth on the border ring of `proposal` (a ring a tenth of its
    /// side wide); `None` when too few border pixels have depth.
    pub fn fit(frame: &RgbdFrame, proposal: &Proposal) -> Option<Self> {
        let (w, h) = frame.depth.dimensions();
        let (x0, y0, pw, ph) = proposal.bounds(w, h);
        if pw < 8 || ph < 8 {
            return None;
        }
        let scale = f64::from(w.max(h));
        let ring = (pw.min(ph) / 10).max(2);
        let step = (pw.min(ph) / 80).max(1) as usize;
        let mut samples = Vec::new();
        for y in (y0..y0 + ph).step_by(step) {
            for x in (x0..x0 + pw).step_by(step) {
                let inner =
                    x >= x0 + ring && x < x0 + pw - ring && y >= y0 + ring && y < y0 + ph - ring;
                if inner {
                    continue;
                }
                let z = frame.depth.get_pixel(x, y).0[0];
                if is_valid_depth(z) {
                    samples.push(Sample::at(f64::from(x), f64::from(y), f64::from(z), scale));
                }
            }
        }
        let first = Surface::fit_plane(&samples, scale)?;
        // Objects reaching the border stand in front of the table: drop the quarter of samples
        // nearest the camera relative to the first fit (largest 1 / z above the plane).
        samples.sort_by(|a, b| first.residual(a).total_cmp(&first.residual(b)));
        let keep = &samples[..samples.len() * 3 / 4];
        let surface = Surface::fit_plane(keep, scale).unwrap_or(first);
        Some(Self { surface })
    }

    /// Depth of the table under pixel (u, v), metres; `None` where the plane is behind the camera.
    pub fn depth_at(&self, u: f64, v: f64) -> Option<f64> {
        self.surface.depth_at(u, v)
    }
}

/// Whether pixel (x, y) is on an object: its depth `min_height` or more in front of the table.
fn on_object(
    frame: &RgbdFrame,
    plane: &TablePlane,
    x: f64,
    y: f64,
    min_height: f64,
) -> Option<bool> {
    let (w, h) = frame.depth.dimensions();
    if !(x >= 0.0 && y >= 0.0 && x < f64::from(w) && y < f64::from(h)) {
        return None;
    }
    let z = frame.depth.get_pixel(x as u32, y as u32).0[0];
    if !is_valid_depth(z) {
        return None;
    }
    let table = plane.depth_at(x, y)?;
    Some(table - f64::from(z) >= min_height)
}

/// How a walk along the opening from the grasp's centre ended.
enum Walk {
    /// At the object's last pixel (offset along the opening).
    Ends(f64),
    /// Still on the object at the walk's limit.
    Goes,
    /// In holes or out of the frame.
    Unknown,
}

/// The grasp checked against the object under it (see the module): the rectangle, possibly
/// widened and moved along its opening, and the factor for its score.
pub fn refine_grasp(
    frame: &RgbdFrame,
    plane: &TablePlane,
    rect: &GraspRect,
    config: &RefineConfig,
) -> (GraspRect, f32) {
    let (dx, dy) = (rect.angle.cos(), rect.angle.sin());
    let at = |t: f64| {
        on_object(
            frame,
            plane,
            rect.x + t * dx,
            rect.y + t * dy,
            config.min_height_m,
        )
    };
    // The centre counts as on the object if any pixel of a small cross around it is.
    let near = (rect.height / 4.0).clamp(1.0, 4.0);
    let centre_on = [0.0, -near, near].iter().any(|&t| at(t) == Some(true))
        || [-near, near].iter().any(|&s| {
            on_object(
                frame,
                plane,
                rect.x - s * dy,
                rect.y + s * dx,
                config.min_height_m,
            ) == Some(true)
        });
    if !centre_on {
        // Without depth at the centre there is nothing to say.
        return match at(0.0) {
            None => (*rect, 1.0),
            Some(_) => (*rect, config.off_object_factor),
        };
    }
    // Walk out along the opening from the centre's object pixels to the object's ends; give up
    // past three times the opening (the object is longer than any gripper sees here).
    let start = [0.0, -near, near]
        .into_iter()
        .find(|&t| at(t) == Some(true))
        .unwrap_or(0.0);
    let limit = (rect.width * 1.5).max(8.0) + start.abs();
    let walk = |sign: f64| {
        let mut t = start;
        let mut last_on = start;
        let mut misses = 0;
        while (t - start).abs() < limit {
            t += sign;
            match at(t) {
                Some(true) => {
                    last_on = t;
                    misses = 0;
                }
                // A hole does not end the object; two pixels of table do.
                None => {}
                Some(false) => {
                    misses += 1;
                    if misses >= 2 {
                        return Walk::Ends(last_on);
                    }
                }
            }
        }
        if (t - last_on).abs() <= 2.0 {
            Walk::Goes
        } else {
            Walk::Unknown
        }
    };
    let (lo, hi) = match (walk(-1.0), walk(1.0)) {
        (Walk::Ends(lo), Walk::Ends(hi)) => (lo, hi),
        // The object runs on past three openings: this opening lies along its length.
        (Walk::Goes, _) | (_, Walk::Goes) => return (*rect, config.off_object_factor),
        _ => return (*rect, 1.0),
    };
    let extent = hi - lo + 1.0;
    let margin = (extent * config.margin).max(config.min_margin_px);
    let needed = extent + 2.0 * margin;
    if rect.width >= needed && lo - margin >= -rect.width / 2.0 && hi + margin <= rect.width / 2.0 {
        return (*rect, 1.0);
    }
    if needed > rect.width * config.max_widening {
        return (*rect, config.off_object_factor);
    }
    let mid = (lo + hi) / 2.0;
    let width = rect.width.max(needed);
    (
        GraspRect::new(
            rect.x + mid * dx,
            rect.y + mid * dy,
            width,
            rect.height,
            rect.angle,
        ),
        1.0,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{DepthImage, Intrinsics};
    use image::{Luma, RgbImage};

    /// A table at 0.8 m with a 60 x 20 px box 5 cm high centred at (100, 80).
    fn scene() -> RgbdFrame {
        let depth = DepthImage::from_fn(200, 160, |x, y| {
            let on = (70..130).contains(&x) && (70..90).contains(&y);
            Luma([if on { 0.75 } else { 0.8 }])
        });
        RgbdFrame::new(RgbImage::new(200, 160), depth, Some(Intrinsics::KINECT)).unwrap()
    }

    fn proposal() -> Proposal {
        Proposal {
            center: [99.5, 79.5],
            size: 160.0,
        }
    }

    #[test]
    fn the_table_plane_ignores_the_object() {
        let f = scene();
        let p = TablePlane::fit(&f, &proposal()).unwrap();
        assert!((p.depth_at(100.0, 80.0).unwrap() - 0.8).abs() < 1e-6);
        assert!((p.depth_at(10.0, 150.0).unwrap() - 0.8).abs() < 1e-6);
    }

    #[test]
    fn a_narrow_opening_is_widened_and_centred_on_the_object() {
        let f = scene();
        let plane = TablePlane::fit(&f, &proposal()).unwrap();
        // Across the box's short side (vertical opening), 12 px wide and 4 px off its middle.
        let r = GraspRect::new(110.0, 84.0, 14.0, 10.0, std::f64::consts::FRAC_PI_2);
        let (out, factor) = refine_grasp(&f, &plane, &r, &RefineConfig::default());
        assert_eq!(factor, 1.0);
        assert!((out.y - 79.5).abs() < 1.0, "{out:?}");
        assert!((out.x - 110.0).abs() < 1e-9);
        assert!(out.width >= 20.0 + 2.0 * 3.0 - 1e-9, "{out:?}");
        // A wide enough one, centred, is left alone.
        let wide = GraspRect::new(100.0, 79.5, 40.0, 10.0, std::f64::consts::FRAC_PI_2);
        assert_eq!(
            refine_grasp(&f, &plane, &wide, &RefineConfig::default()).0,
            wide
        );
    }

    #[test]
    fn an_opening_along_the_length_is_demoted_not_stretched() {
        let f = scene();
        let plane = TablePlane::fit(&f, &proposal()).unwrap();
        // Along the 60 px length with a 20 px opening: it would have to triple.
        let r = GraspRect::new(100.0, 80.0, 20.0, 10.0, 0.0);
        let (out, factor) = refine_grasp(&f, &plane, &r, &RefineConfig::default());
        assert_eq!(out, r);
        assert_eq!(factor, RefineConfig::default().off_object_factor);
        // With a 28 px opening the walk finds both ends (72 px needed, more than twice 28).
        let r = GraspRect::new(100.0, 80.0, 28.0, 10.0, 0.0);
        let (out, factor) = refine_grasp(&f, &plane, &r, &RefineConfig::default());
        assert_eq!(out, r);
        assert_eq!(factor, RefineConfig::default().off_object_factor);
    }

    #[test]
    fn a_grasp_off_the_object_loses_its_rank() {
        let f = scene();
        let plane = TablePlane::fit(&f, &proposal()).unwrap();
        let r = GraspRect::new(40.0, 40.0, 30.0, 10.0, 0.0);
        let (_, factor) = refine_grasp(&f, &plane, &r, &RefineConfig::default());
        assert_eq!(factor, RefineConfig::default().off_object_factor);
    }
}
