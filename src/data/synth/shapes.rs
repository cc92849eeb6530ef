//! Solid primitives in an object's own frame (z up, resting on z = 0) and exact ray intersection.
//!
//! Rays are `o + t d` with `d` not normalised: the renderer scales `d` so that `t` is the depth along
//! the camera's optical axis, which is what the depth image stores.

use nalgebra::{Vector2, Vector3};

type V3 = Vector3<f64>;

/// The axis a cylinder runs along, in its object's frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    X,
    Z,
}

impl Axis {
    fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Z => 2,
        }
    }
}

/// An axis-aligned solid in its object's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    Box {
        centre: V3,
        half: V3,
    },
    Cylinder {
        centre: V3,
        radius: f64,
        half_length: f64,
        axis: Axis,
    },
    Ellipsoid {
        centre: V3,
        radii: V3,
    },
}

/// Where a ray meets a surface: ray parameter and outward unit normal.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub t: f64,
    pub normal: V3,
}

/// Rays must start this far (in `t`) from a surface to count, so shadow rays leave their own surface.
const T_MIN: f64 = 1e-6;

fn nearer(a: Option<Hit>, b: Option<Hit>) -> Option<Hit> {
    match (a, b) {
        (Some(x), Some(y)) => Some(if y.t < x.t { y } else { x }),
        (x, None) => x,
        (None, y) => y,
    }
}

/// Slab test against an axis-aligned box.
pub fn intersect_box(o: &V3, d: &V3, centre: &V3, half: &V3) -> Option<Hit> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut near_axis = 0;
    for i in 0..3 {
        let lo = centre[i] - half[i] - o[i];
        let hi = centre[i] + half[i] - o[i];
        if d[i].abs() < 1e-15 {
            if lo > 0.0 || hi < 0.0 {
                return None;
            }
            continue;
        }
        let (a, b) = (lo / d[i], hi / d[i]);
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        if a > t_near {
            t_near = a;
            near_axis = i;
        }
        t_far = t_far.min(b);
    }
    if t_near > t_far || t_near < T_MIN {
        return None;
    }
    let mut normal = V3::zeros();
    normal[near_axis] = -d[near_axis].signum();
    Some(Hit { t: t_near, normal })
}

fn intersect_cylinder(
    o: &V3,
    d: &V3,
    centre: &V3,
    radius: f64,
    half_length: f64,
    axis: Axis,
) -> Option<Hit> {
    let a = axis.index();
    let (b, c) = ((a + 1) % 3, (a + 2) % 3);
    let ob = o[b] - centre[b];
    let oc = o[c] - centre[c];
    let qa = d[b] * d[b] + d[c] * d[c];
    let mut best = None;
    if qa > 1e-18 {
        let qb = ob * d[b] + oc * d[c];
        let qc = ob * ob + oc * oc - radius * radius;
        let disc = qb * qb - qa * qc;
        if disc >= 0.0 {
            let t = (-qb - disc.sqrt()) / qa;
            let along = o[a] + t * d[a] - centre[a];
            if t > T_MIN && along.abs() <= half_length {
                let mut normal = V3::zeros();
                normal[b] = (ob + t * d[b]) / radius;
                normal[c] = (oc + t * d[c]) / radius;
                best = Some(Hit { t, normal });
            }
        }
    }
    if d[a].abs() > 1e-15 {
        for side in [-1.0, 1.0] {
            let t = (centre[a] + side * half_length - o[a]) / d[a];
            if t <= T_MIN {
                continue;
            }
            let pb = ob + t * d[b];
            let pc = oc + t * d[c];
            if pb * pb + pc * pc <= radius * radius {
                let mut normal = V3::zeros();
                normal[a] = side;
                best = nearer(best, Some(Hit { t, normal }));
            }
        }
    }
    best
}

fn intersect_ellipsoid(o: &V3, d: &V3, centre: &V3, radii: &V3) -> Option<Hit> {
    let os = (o - centre).component_div(radii);
    let ds = d.component_div(radii);
    let qa = ds.norm_squared();
    let qb = os.dot(&ds);
    let qc = os.norm_squared() - 1.0;
    let disc = qb * qb - qa * qc;
    if disc < 0.0 {
        return None;
    }
    let t = (-qb - disc.sqrt()) / qa;
    if t <= T_MIN {
        return None;
    }
    let p = o + d * t - centre;
    let normal = p.component_div(&radii.component_mul(radii)).normalize();
    Some(Hit { t, normal })
}

impl Primitive {
    /// The solid `s` times the size about the object's origin (still resting on z = 0).
    pub fn scaled(&self, s: f64) -> Self {
        match *self {
            Primitive::Box { centre, half } => Primitive::Box {
                centre: centre * s,
                half: half * s,
            },
            Primitive::Cylinder {
                centre,
                radius,
                half_length,
                axis,
            } => Primitive::Cylinder {
                centre: centre * s,
                radius: radius * s,
                half_length: half_length * s,
                axis,
            },
            Primitive::Ellipsoid { centre, radii } => Primitive::Ellipsoid {
                centre: centre * s,
                radii: radii * s,
            },
        }
    }

    pub fn intersect(&self, o: &V3, d: &V3) -> Option<Hit> {
        match self {
            Primitive::Box { centre, half } => intersect_box(o, d, centre, half),
            Primitive::Cylinder {
                centre,
                radius,
                half_length,
                axis,
            } => intersect_cylinder(o, d, centre, *radius, *half_length, *axis),
            Primitive::Ellipsoid { centre, radii } => intersect_ellipsoid(o, d, centre, radii),
        }
    }

    /// The box this solid fits in: (min corner, max corner).
    pub fn bounds(&self) -> (V3, V3) {
        let (c, h) = match self {
            Primitive::Box { centre, half } => (*centre, *half),
            Primitive::Cylinder {
                centre,
                radius,
                half_length,
                axis,
            } => {
                let mut h = V3::repeat(*radius);
                h[axis.index()] = *half_length;
                (*centre, h)
            }
            Primitive::Ellipsoid { centre, radii } => (*centre, *radii),
        };
        (c - h, c + h)
    }
}

/// The width of an object across a grasp line, as it changes along the line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Profile {
    Constant,
    /// Narrows as an ellipse of semi-axis `semi` (along the line) centred at the line's `centre`.
    Ellipse {
        centre: Vector2<f64>,
        semi: f64,
    },
}

/// The outline of a part across its grasp line, for measuring what the opening must span in the
/// image. Parts rest on the table, so a section reaches from z = 0 to twice its `grasp_z`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    /// A box: a rectangle.
    Rect,
    /// A lying cylinder or an ellipsoid: an ellipse.
    Ellipse,
    /// A standing cylinder: the whole solid, both cap circles.
    Upright,
}

/// Where an object can be grasped, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GraspSpec {
    /// An elongated part: grasp centres along `from`..`to`, the opening across it in the table plane.
    Along {
        from: Vector2<f64>,
        to: Vector2<f64>,
        /// Half the part's extent across the line.
        half_width: f64,
        profile: Profile,
        /// Height of the part's widest cross-section, where the fingers close.
        grasp_z: f64,
        section: Section,
    },
    /// A round part: several openings through `centre`; `radii` are the part's half-extents along
    /// its x and y.
    Round {
        centre: Vector2<f64>,
        radii: Vector2<f64>,
        grasp_z: f64,
        section: Section,
    },
}

impl GraspSpec {
    /// The grasps of the solid scaled by `s`.
    pub fn scaled(&self, s: f64) -> Self {
        match *self {
            GraspSpec::Along {
                from,
                to,
                half_width,
                profile,
                grasp_z,
                section,
            } => GraspSpec::Along {
                from: from * s,
                to: to * s,
                half_width: half_width * s,
                profile: match profile {
                    Profile::Constant => Profile::Constant,
                    Profile::Ellipse { centre, semi } => Profile::Ellipse {
                        centre: centre * s,
                        semi: semi * s,
                    },
                },
                grasp_z: grasp_z * s,
                section,
            },
            GraspSpec::Round {
                centre,
                radii,
                grasp_z,
                section,
            } => GraspSpec::Round {
                centre: centre * s,
                radii: radii * s,
                grasp_z: grasp_z * s,
                section,
            },
        }
    }

    /// Half the part's width across the line at `point` (a point on the line), for `Along`.
    pub fn half_width_at(&self, point: &Vector2<f64>) -> f64 {
        match self {
            GraspSpec::Along {
                half_width,
                profile,
                ..
            } => match profile {
                Profile::Constant => *half_width,
                Profile::Ellipse { centre, semi } => {
                    let s = ((point - centre).norm() / semi).min(1.0);
                    half_width * (1.0 - s * s).sqrt()
                }
            },
            GraspSpec::Round { radii, .. } => radii.x.max(radii.y),
        }
    }
}

/// The kinds of catalogue object, named as the object map names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShapeKind {
    Box,
    Cylinder,
    StandingCylinder,
    Ellipsoid,
    LShape,
    TShape,
    Handle,
    Spoon,
    // Kinds only the `wide` shape set draws.
    Ball,
    Disc,
    Card,
    Block,
    // Kinds only the `outside` shape set draws: held out of every training range.
    Cross,
    UShape,
    Stack,
    Dumbbell,
    // Household tools, drawn under any shape set by `tool_share`.
    Hammer,
    Pan,
    Bottle,
}

impl ShapeKind {
    pub fn name(self) -> &'static str {
        match self {
            ShapeKind::Box => "box",
            ShapeKind::Cylinder => "cylinder",
            ShapeKind::StandingCylinder => "standing_cylinder",
            ShapeKind::Ellipsoid => "ellipsoid",
            ShapeKind::LShape => "l_shape",
            ShapeKind::TShape => "t_shape",
            ShapeKind::Handle => "handle",
            ShapeKind::Spoon => "spoon",
            ShapeKind::Ball => "ball",
            ShapeKind::Disc => "disc",
            ShapeKind::Card => "card",
            ShapeKind::Block => "block",
            ShapeKind::Cross => "cross",
            ShapeKind::UShape => "u_shape",
            ShapeKind::Stack => "stack",
            ShapeKind::Dumbbell => "dumbbell",
            ShapeKind::Hammer => "hammer",
            ShapeKind::Pan => "pan",
            ShapeKind::Bottle => "bottle",
        }
    }
}

/// A union of primitives with where it can be grasped.
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub kind: ShapeKind,
    pub parts: Vec<Primitive>,
    pub grasps: Vec<GraspSpec>,
}

impl Shape {
    /// The same object `s` times the size.
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            kind: self.kind,
            parts: self.parts.iter().map(|p| p.scaled(s)).collect(),
            grasps: self.grasps.iter().map(|g| g.scaled(s)).collect(),
        }
    }

    /// Nearest hit over all parts.
    pub fn intersect(&self, o: &V3, d: &V3) -> Option<Hit> {
        self.parts
            .iter()
            .fold(None, |best, p| nearer(best, p.intersect(o, d)))
    }

    /// The box all parts fit in.
    pub fn bounds(&self) -> (V3, V3) {
        self.parts.iter().map(Primitive::bounds).fold(
            (V3::repeat(f64::INFINITY), V3::repeat(f64::NEG_INFINITY)),
            |(lo, hi), (a, b)| (lo.inf(&a), hi.sup(&b)),
        )
    }

    /// Radius of the circle about the frame's origin that holds the footprint.
    pub fn footprint_radius(&self) -> f64 {
        let (lo, hi) = self.bounds();
        let x = lo.x.abs().max(hi.x.abs());
        let y = lo.y.abs().max(hi.y.abs());
        x.hypot(y)
    }

    /// Longest side of the bounding box, for scaling textures.
    pub fn size(&self) -> f64 {
        let (lo, hi) = self.bounds();
        (hi - lo).max()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_hit_from_above_has_upward_normal() {
        let b = Primitive::Box {
            centre: V3::new(0.0, 0.0, 0.5),
            half: V3::new(1.0, 1.0, 0.5),
        };
        let h = b
            .intersect(&V3::new(0.2, 0.1, 3.0), &V3::new(0.0, 0.0, -1.0))
            .unwrap();
        assert!((h.t - 2.0).abs() < 1e-12);
        assert_eq!(h.normal, V3::new(0.0, 0.0, 1.0));
        assert!(b
            .intersect(&V3::new(2.0, 0.0, 3.0), &V3::new(0.0, 0.0, -1.0))
            .is_none());
    }

    #[test]
    fn cylinders_and_ellipsoids_hit_where_expected() {
        let lying = Primitive::Cylinder {
            centre: V3::new(0.0, 0.0, 0.1),
            radius: 0.1,
            half_length: 0.5,
            axis: Axis::X,
        };
        let down = V3::new(0.0, 0.0, -1.0);
        let h = lying.intersect(&V3::new(0.3, 0.0, 1.0), &down).unwrap();
        assert!((h.t - 0.8).abs() < 1e-12 && (h.normal.z - 1.0).abs() < 1e-12);
        // Past the end cap: a miss.
        assert!(lying.intersect(&V3::new(0.6, 0.0, 1.0), &down).is_none());
        // Into the end cap from the side.
        let h = lying
            .intersect(&V3::new(2.0, 0.0, 0.1), &V3::new(-1.0, 0.0, 0.0))
            .unwrap();
        assert!((h.t - 1.5).abs() < 1e-12 && h.normal.x == 1.0);
        let standing = Primitive::Cylinder {
            centre: V3::new(0.0, 0.0, 0.2),
            radius: 0.05,
            half_length: 0.2,
            axis: Axis::Z,
        };
        let h = standing.intersect(&V3::new(0.0, 0.0, 1.0), &down).unwrap();
        assert!((h.t - 0.6).abs() < 1e-12);
        let e = Primitive::Ellipsoid {
            centre: V3::new(0.0, 0.0, 0.1),
            radii: V3::new(0.3, 0.2, 0.1),
        };
        let h = e.intersect(&V3::new(0.0, 0.0, 1.0), &down).unwrap();
        assert!((h.t - 0.8).abs() < 1e-12 && (h.normal.z - 1.0).abs() < 1e-9);
        assert!(e.intersect(&V3::new(0.0, 0.25, 1.0), &down).is_none());
    }
}
