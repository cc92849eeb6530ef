//! Intersection over union of rotated rectangles and the difference of grasp angles.

use super::GraspRect;
use std::f64::consts::PI;

type Pt = [f64; 2];

fn cross(o: Pt, a: Pt, b: Pt) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Twice the signed area of a polygon (positive counter-clockwise in x-right, y-up terms).
fn twice_signed_area(p: &[Pt]) -> f64 {
    (0..p.len())
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % p.len()]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum()
}

/// Area of the intersection of two convex quadrilaterals (Sutherland-Hodgman: `subject` clipped
/// by each edge of `clip`). Two convex quads meet in at most 8 vertices, so fixed buffers do.
fn intersection_area(subject: &[Pt; 4], clip: &[Pt; 4]) -> f64 {
    let orientation = twice_signed_area(clip).signum();
    let mut poly = [[0.0; 2]; 8];
    let mut len = 4;
    poly[..4].copy_from_slice(subject);
    for k in 0..4 {
        let (p, q) = (clip[k], clip[(k + 1) % 4]);
        let inside = |r: Pt| orientation * cross(p, q, r) >= 0.0;
        let mut out = [[0.0; 2]; 8];
        let mut n = 0;
        for i in 0..len {
            let (prev, cur) = (poly[(i + len - 1) % len], poly[i]);
            let (pi, ci) = (inside(prev), inside(cur));
            if pi != ci && n < 8 {
                // Where prev -> cur crosses the line p -> q.
                let (dp, dc) = (cross(p, q, prev), cross(p, q, cur));
                let t = dp / (dp - dc);
                out[n] = [
                    prev[0] + t * (cur[0] - prev[0]),
                    prev[1] + t * (cur[1] - prev[1]),
                ];
                n += 1;
            }
            if ci && n < 8 {
                out[n] = cur;
                n += 1;
            }
        }
        if n < 3 {
            return 0.0;
        }
        poly = out;
        len = n;
    }
    twice_signed_area(&poly[..len]).abs() / 2.0
}

/// Exact intersection over union of two rotated rectangles, by convex polygon clipping.
/// Degenerate (zero-area or non-finite) rectangles have IoU 0.
pub fn iou(a: &GraspRect, b: &GraspRect) -> f64 {
    if !a.is_valid() || !b.is_valid() {
        return 0.0;
    }
    // Disjoint bounding circles: no overlap, skip the clipping.
    let ra = a.width.hypot(a.height) / 2.0;
    let rb = b.width.hypot(b.height) / 2.0;
    if (a.x - b.x).hypot(a.y - b.y) >= ra + rb {
        return 0.0;
    }
    let inter = intersection_area(&a.corners(), &b.corners());
    let union = a.area() + b.area() - inter;
    if union <= 0.0 {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0)
}

/// Difference of two grasp orientations modulo pi, in [0, pi/2].
pub fn angle_difference(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rect() -> impl Strategy<Value = GraspRect> {
        (
            -200.0..200.0f64,
            -200.0..200.0f64,
            1.0..120.0f64,
            1.0..120.0f64,
            -PI..PI,
        )
            .prop_map(|(x, y, w, h, a)| GraspRect::new(x, y, w, h, a))
    }

    /// The reference: geo's boolean ops (they snap to a fine grid: ~1e-7 of the exact value).
    fn geo_iou(a: &GraspRect, b: &GraspRect) -> f64 {
        use geo::{Area, BooleanOps, Coord, LineString, Polygon};
        let polygon = |r: &GraspRect| {
            let ring: Vec<Coord<f64>> = r
                .corners()
                .iter()
                .map(|p| Coord { x: p[0], y: p[1] })
                .collect();
            Polygon::new(LineString::new(ring), vec![])
        };
        let inter = polygon(a).intersection(&polygon(b)).unsigned_area();
        let union = a.area() + b.area() - inter;
        if union <= 0.0 {
            0.0
        } else {
            (inter / union).clamp(0.0, 1.0)
        }
    }

    #[test]
    fn known_overlaps() {
        let a = GraspRect::new(0.0, 0.0, 10.0, 10.0, 0.0);
        let b = GraspRect::new(5.0, 0.0, 10.0, 10.0, 0.0);
        assert!((iou(&a, &b) - 50.0 / 150.0).abs() < 1e-7);
        // A square turned by 45 degrees inside a larger one: intersection is the smaller square.
        let c = GraspRect::new(0.0, 0.0, 4.0, 4.0, PI / 4.0);
        assert!((iou(&a, &c) - 16.0 / 100.0).abs() < 1e-7);
        // The same rectangle turned by 90 degrees: a 10x2 cross -> 4 / (20 + 20 - 4).
        let d = GraspRect::new(0.0, 0.0, 10.0, 2.0, 0.0);
        let e = GraspRect::new(0.0, 0.0, 10.0, 2.0, PI / 2.0);
        assert!((iou(&d, &e) - 4.0 / 36.0).abs() < 1e-7);
    }

    proptest! {
        #[test]
        fn clipping_matches_geo(a in rect(), b in rect(), near in 0.0..1.0f64) {
            // Half the cases moved close, so that most overlap.
            let b = b.translated((a.x - b.x) * near, (a.y - b.y) * near);
            let (ours, geo) = (iou(&a, &b), geo_iou(&a, &b));
            prop_assert!((ours - geo).abs() < 1e-6, "{ours} vs {geo}: {a:?} {b:?}");
        }

        #[test]
        fn symmetric(a in rect(), b in rect()) {
            prop_assert!((iou(&a, &b) - iou(&b, &a)).abs() < 1e-6);
        }

        #[test]
        fn one_with_itself(a in rect()) {
            prop_assert!((iou(&a, &a) - 1.0).abs() < 1e-6);
        }

        #[test]
        fn within_unit_interval(a in rect(), b in rect()) {
            let v = iou(&a, &b);
            prop_assert!((0.0..=1.0).contains(&v));
        }

        #[test]
        fn zero_when_disjoint(a in rect(), b in rect()) {
            let ra = a.width.hypot(a.height) / 2.0;
            let rb = b.width.hypot(b.height) / 2.0;
            let far = b.translated(2.0 * (ra + rb) + 1.0 + (a.x - b.x).abs(), 0.0);
            prop_assert_eq!(iou(&a, &far), 0.0);
        }

        #[test]
        fn invariant_under_joint_rigid_motion(a in rect(), b in rect(), t in -PI..PI,
                                              dx in -100.0..100.0f64, dy in -100.0..100.0f64) {
            let m = [[t.cos(), -t.sin(), dx], [t.sin(), t.cos(), dy]];
            let before = iou(&a, &b);
            let after = iou(&a.transformed(&m), &b.transformed(&m));
            prop_assert!((before - after).abs() < 1e-6, "{before} vs {after}");
        }

        #[test]
        fn angle_difference_is_symmetric_mod_pi(a in -10.0..10.0f64, b in -10.0..10.0f64, k in -3i32..3) {
            let d = angle_difference(a, b);
            prop_assert!((0.0..=PI / 2.0 + 1e-12).contains(&d));
            prop_assert!((d - angle_difference(b, a)).abs() < 1e-9);
            prop_assert!((d - angle_difference(a + k as f64 * PI, b)).abs() < 1e-9);
        }
    }
}
