use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI};

/// A point in pixel coordinates: x to the right, y down.
pub type Point = [f64; 2];

/// An oriented grasp rectangle in pixel coordinates (x right, y down).
///
/// `width` is the gripper opening, `height` the plate length. `angle` (radians) is the direction of the
/// opening against the image x axis, measured in image coordinates, so the opening runs along
/// `(cos angle, sin angle)`: a positive angle turns clockwise on screen, as in the paper's
/// left-handed frame. A grasp at `angle` and `angle + pi` is the same grasp, so `angle` is kept in
/// (-pi/2, pi/2].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspRect {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
    pub angle: f64,
}

/// Brings an angle into (-pi/2, pi/2], the range of a grasp's orientation.
pub fn normalize_angle(angle: f64) -> f64 {
    let mut a = angle.rem_euclid(PI); // [0, pi)
    if a > FRAC_PI_2 {
        a -= PI;
    }
    a
}

impl GraspRect {
    /// A rectangle with its angle normalised.
    pub fn new(x: f64, y: f64, width: f64, height: f64, angle: f64) -> Self {
        Self {
            x,
            y,
            width,
            height,
            angle: normalize_angle(angle),
        }
    }

    /// The rectangle from Cornell's four corners, where corner 1 -> corner 2 runs along the opening
    /// and corner 2 -> corner 3 along the plate.
    pub fn from_corners(corners: &[Point; 4]) -> Self {
        let [p1, p2, p3, _] = corners;
        let x = corners.iter().map(|p| p[0]).sum::<f64>() / 4.0;
        let y = corners.iter().map(|p| p[1]).sum::<f64>() / 4.0;
        let width = (p2[0] - p1[0]).hypot(p2[1] - p1[1]);
        let height = (p3[0] - p2[0]).hypot(p3[1] - p2[1]);
        let angle = (p2[1] - p1[1]).atan2(p2[0] - p1[0]);
        Self::new(x, y, width, height, angle)
    }

    /// Cornell's four corners: corner 1 -> 2 along the opening, 2 -> 3 along the plate.
    pub fn corners(&self) -> [Point; 4] {
        let (s, c) = self.angle.sin_cos();
        let d = [c * self.width / 2.0, s * self.width / 2.0];
        let n = [-s * self.height / 2.0, c * self.height / 2.0];
        let at = |a: f64, b: f64| [self.x + a * d[0] + b * n[0], self.y + a * d[1] + b * n[1]];
        [at(-1.0, -1.0), at(1.0, -1.0), at(1.0, 1.0), at(-1.0, 1.0)]
    }

    /// The corners for drawing into a `width` x `height` picture, each held within one picture
    /// size of it (so that a line costs at most a few picture sides, whatever a network answered:
    /// a corner at 1e12 drawn as such loops for hours); `None` when the rectangle is not valid.
    pub fn drawable_corners(&self, width: u32, height: u32) -> Option<[Point; 4]> {
        if !self.is_valid() {
            return None;
        }
        let (w, h) = (f64::from(width), f64::from(height));
        Some(
            self.corners()
                .map(|[x, y]| [x.clamp(-w, 2.0 * w), y.clamp(-h, 2.0 * h)]),
        )
    }

    pub fn area(&self) -> f64 {
        self.width * self.height
    }

    pub fn center(&self) -> Point {
        [self.x, self.y]
    }

    /// Every field finite and both sides positive.
    pub fn is_valid(&self) -> bool {
        [self.x, self.y, self.width, self.height, self.angle]
            .iter()
            .all(|v| v.is_finite())
            && self.width > 0.0
            && self.height > 0.0
    }

    /// The rectangle moved by an affine map `p -> A p + t` given as `[[a, b, tx], [c, d, ty]]`.
    /// Exact for similarities (rotation, uniform scale, translation), which is all augmentation uses.
    pub fn transformed(&self, m: &[[f64; 3]; 2]) -> Self {
        let apply = |p: Point| {
            [
                m[0][0] * p[0] + m[0][1] * p[1] + m[0][2],
                m[1][0] * p[0] + m[1][1] * p[1] + m[1][2],
            ]
        };
        let c = self.corners().map(apply);
        Self::from_corners(&c)
    }

    /// The rectangle with its centre moved by (dx, dy).
    pub fn translated(&self, dx: f64, dy: f64) -> Self {
        Self {
            x: self.x + dx,
            y: self.y + dy,
            ..*self
        }
    }

    /// The rectangle with centre and sides multiplied by `s` (a resize of the whole image).
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            x: self.x * s,
            y: self.y * s,
            width: self.width * s,
            height: self.height * s,
            angle: self.angle,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drawable_corners_stay_near_the_picture() {
        let inside = GraspRect::new(30.0, 20.0, 10.0, 4.0, 0.5);
        assert_eq!(inside.drawable_corners(64, 48), Some(inside.corners()));
        let far = GraspRect::new(1e12, -1e12, 1e9, 1e9, 0.0);
        for [x, y] in far.drawable_corners(64, 48).unwrap() {
            assert!((-64.0..=128.0).contains(&x) && (-48.0..=96.0).contains(&y));
        }
        assert_eq!(
            GraspRect::new(f64::NAN, 0.0, 1.0, 1.0, 0.0).drawable_corners(64, 48),
            None
        );
    }

    #[test]
    fn corners_round_trip() {
        let r = GraspRect::new(283.0, 275.0, 62.0, 24.0, 0.3);
        let back = GraspRect::from_corners(&r.corners());
        assert!((back.x - r.x).abs() < 1e-9 && (back.y - r.y).abs() < 1e-9);
        assert!((back.width - r.width).abs() < 1e-9 && (back.height - r.height).abs() < 1e-9);
        assert!((back.angle - r.angle).abs() < 1e-9);
    }

    #[test]
    fn first_edge_runs_along_the_opening() {
        // A Cornell label: opening horizontal, 62 px; plates 24 px.
        let c = [
            [252.0, 263.0],
            [314.0, 263.0],
            [314.0, 287.0],
            [252.0, 287.0],
        ];
        let r = GraspRect::from_corners(&c);
        assert_eq!(
            (r.x, r.y, r.width, r.height, r.angle),
            (283.0, 275.0, 62.0, 24.0, 0.0)
        );
        assert_eq!(r.corners(), c);
    }

    #[test]
    fn angle_is_kept_in_half_open_range() {
        assert_eq!(normalize_angle(FRAC_PI_2), FRAC_PI_2);
        assert!((normalize_angle(-FRAC_PI_2) - FRAC_PI_2).abs() < 1e-12);
        assert!((normalize_angle(PI + 0.2) - 0.2).abs() < 1e-12);
        assert!((normalize_angle(-PI + 0.2) - 0.2).abs() < 1e-12);
        // Corners listed from the other end give the same grasp.
        let r = GraspRect::new(10.0, 10.0, 8.0, 4.0, 0.4);
        let [p1, p2, p3, p4] = r.corners();
        let flipped = GraspRect::from_corners(&[p3, p4, p1, p2]);
        assert!((flipped.angle - r.angle).abs() < 1e-9);
    }

    #[test]
    fn transform_rotates_the_angle() {
        let r = GraspRect::new(0.0, 0.0, 10.0, 4.0, 0.0);
        let a: f64 = 0.5;
        let m = [[a.cos(), -a.sin(), 3.0], [a.sin(), a.cos(), -2.0]];
        let t = r.transformed(&m);
        assert!((t.angle - 0.5).abs() < 1e-9);
        assert!((t.x - 3.0).abs() < 1e-9 && (t.y + 2.0).abs() < 1e-9);
        assert!((t.width - 10.0).abs() < 1e-9);
    }
}
