//! Openings checked against the object under them, after decoding: in depth where the frame has
//! it (`depth`: demote grasps off the object or along its length), in colour on frames without
//! depth (`colour`: only where the background around the grasp is plain). Both walk out along the
//! opening from the grasp's centre to the object's ends (`walk`) and fit the opening to the
//! object's extent plus a margin, centred on it (`fitted`: widened, or narrowed to no less than
//! `min_shrink` of the network's).

mod colour;
mod depth;

pub use colour::{refine_grasp_by_colour, ColourRefineConfig};
pub use depth::{refine_grasp, Support};

use crate::geometry::GraspRect;
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// Apply the checks (in depth, and in colour on frames without depth).
    pub enabled: bool,
    /// Least height above the support that counts as object, metres.
    pub min_height_m: f64,
    /// The height that counts as object is at least this many times the depth noise seen on
    /// the ring around the grasp (noisy sensors, far cameras).
    pub noise_factor: f64,
    /// Margin added on each side of the object's extent, as a share of that extent.
    pub margin: f64,
    /// Least opening after fitting, as a factor of the network's.
    pub min_shrink: f64,
    /// At least this margin on each side, pixels.
    pub min_margin_px: f64,
    /// Score factor of a grasp whose centre is not on an object, or whose opening would have to
    /// grow past `max_widening` times to span it (an opening along a long object's length).
    pub off_object_factor: f32,
    /// Most an opening is widened, as a factor of the network's.
    pub max_widening: f64,
    /// The check in colour, on frames without depth.
    pub colour: ColourRefineConfig,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_height_m: 0.01,
            noise_factor: 5.0,
            // Chosen on the validation sets (README, "The models"): colour on the real
            // validation objects, depth on synth-val, wide-val and outside-val.
            margin: 0.3,
            min_shrink: 0.7,
            min_margin_px: 3.0,
            off_object_factor: 0.25,
            max_widening: 2.0,
            colour: ColourRefineConfig::default(),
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
            && self.noise_factor.is_finite()
            && self.noise_factor >= 0.0
            && self.margin.is_finite()
            && self.margin >= 0.0
            && self.min_shrink.is_finite()
            && self.min_shrink > 0.0
            && self.min_shrink <= 1.0
            && self.min_margin_px.is_finite()
            && self.min_margin_px >= 0.0
            && self.off_object_factor.is_finite()
            && (0.0..=1.0).contains(&self.off_object_factor)
            && self.max_widening.is_finite()
            && self.max_widening >= 1.0
            && self.colour.is_valid();
        if ok {
            Ok(())
        } else {
            Err(RefineError::Settings(Box::new(self.clone())))
        }
    }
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

/// Offsets along the opening where the object is looked for under the grasp: its centre, then a
/// little either side (a quarter of the plate, 1-4 px).
fn near_centre(rect: &GraspRect) -> [f64; 3] {
    let near = (rect.height / 4.0).clamp(1.0, 4.0);
    [0.0, -near, near]
}

/// Walks out both ways along the opening from offset `start` (on the object) to the object's
/// ends; each gives up 1.5 openings (at least 8 px) past `start`, so an object longer than three
/// openings `Goes` on.
fn walks_from(at: &impl Fn(f64) -> Option<bool>, rect: &GraspRect, start: f64) -> (Walk, Walk) {
    let limit = (rect.width * 1.5).max(8.0) + start.abs();
    (walk(at, start, limit, -1.0), walk(at, start, limit, 1.0))
}

/// Walks from offset `start` (on the object) along the opening in steps of `sign` pixels, at
/// most `limit` pixels, while `at(t)` says the object goes on: `Some(true)` on the object,
/// `Some(false)` off it (two such pixels in a row end it), `None` unknown (a depth hole, out of
/// the frame), which neither ends nor extends it.
fn walk(at: &impl Fn(f64) -> Option<bool>, start: f64, limit: f64, sign: f64) -> Walk {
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
}

/// `rect` fitted to an object from offset `lo` to `hi` along its opening: the opening spans the
/// object plus `margin` on each side (at least `min_margin_px`), no narrower than `min_shrink` of
/// the network's, centred on the object; `None` where that would widen it past `max_widening`.
fn fitted(rect: &GraspRect, lo: f64, hi: f64, config: &RefineConfig) -> Option<GraspRect> {
    let extent = hi - lo + 1.0;
    let needed = extent + 2.0 * (extent * config.margin).max(config.min_margin_px);
    if needed > rect.width * config.max_widening {
        return None;
    }
    let mid = (lo + hi) / 2.0;
    Some(GraspRect::new(
        rect.x + mid * rect.angle.cos(),
        rect.y + mid * rect.angle.sin(),
        needed.max(rect.width * config.min_shrink),
        rect.height,
        rect.angle,
    ))
}

/// Sample points on the ring between one and two openings (at least 8 px) from the grasp's
/// centre, where the fingers come down and beyond: a square lattice of step a third of the
/// opening, about a hundred points.
fn ring_around(rect: &GraspRect) -> Vec<(f64, f64)> {
    let inner = rect.width.max(8.0);
    let outer = 2.0 * inner;
    let step = (outer / 6.0).max(1.0);
    let mut points = Vec::with_capacity(160);
    let mut dy = -outer;
    while dy <= outer {
        let mut dx = -outer;
        while dx <= outer {
            if (inner..outer).contains(&dx.hypot(dy)) {
                points.push((rect.x + dx, rect.y + dy));
            }
            dx += step;
        }
        dy += step;
    }
    points
}
