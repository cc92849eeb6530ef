//! The object catalogue: fixed shapes, sizes and looks, so one object shows up in several images
//! (object-wise folds need that) while its pose changes from image to image. The variety settings
//! add shapes (the `wide` and the held-out `outside` sets), rescale objects and restyle them.

use super::shapes::{Axis, GraspSpec, Primitive, Profile, Section, Shape, ShapeKind};
use super::texture::{accent_colour, object_colour, object_pattern, Material};
use super::variety::{self, Variety};
use super::SynthConfig;
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// One object of the catalogue. Its id is its index.
#[derive(Debug, Clone, PartialEq)]
pub struct CatalogueObject {
    pub id: usize,
    pub shape: Shape,
    pub material: Material,
}

fn v2(x: f64, y: f64) -> Vector2<f64> {
    Vector2::new(x, y)
}

fn v3(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

/// Grasps along a box-shaped part.
fn along(from: Vector2<f64>, to: Vector2<f64>, half_width: f64, grasp_z: f64) -> GraspSpec {
    GraspSpec::Along {
        section: Section::Rect,
        from,
        to,
        half_width,
        profile: Profile::Constant,
        grasp_z,
    }
}

/// A box of `length` x `width` x `height`, long side on x. Near-square boxes can be grasped both ways.
fn box_shape(kind: ShapeKind, length: f64, width: f64, height: f64) -> Shape {
    let (l, w) = (length.max(width), length.min(width));
    let mut grasps = vec![along(
        v2(-l / 2.0, 0.0),
        v2(l / 2.0, 0.0),
        w / 2.0,
        height / 2.0,
    )];
    if l < 1.3 * w {
        grasps.push(along(
            v2(0.0, -w / 2.0),
            v2(0.0, w / 2.0),
            l / 2.0,
            height / 2.0,
        ));
    }
    Shape {
        kind,
        parts: vec![Primitive::Box {
            centre: v3(0.0, 0.0, height / 2.0),
            half: v3(l / 2.0, w / 2.0, height / 2.0),
        }],
        grasps,
    }
}

fn lying_cylinder(kind: ShapeKind, length: f64, radius: f64) -> Shape {
    Shape {
        kind,
        parts: vec![Primitive::Cylinder {
            centre: v3(0.0, 0.0, radius),
            radius,
            half_length: length / 2.0,
            axis: Axis::X,
        }],
        grasps: vec![GraspSpec::Along {
            from: v2(-length / 2.0, 0.0),
            to: v2(length / 2.0, 0.0),
            half_width: radius,
            profile: Profile::Constant,
            grasp_z: radius,
            section: Section::Ellipse,
        }],
    }
}

fn standing_cylinder(kind: ShapeKind, radius: f64, height: f64) -> Shape {
    Shape {
        kind,
        parts: vec![Primitive::Cylinder {
            centre: v3(0.0, 0.0, height / 2.0),
            radius,
            half_length: height / 2.0,
            axis: Axis::Z,
        }],
        grasps: vec![GraspSpec::Round {
            centre: v2(0.0, 0.0),
            radii: v2(radius, radius),
            grasp_z: height / 2.0,
            section: Section::Upright,
        }],
    }
}

/// Samples one shape with sizes between about 2 and 25 cm, narrow sides a gripper can span.
fn sample_shape(rng: &mut ChaCha8Rng) -> Shape {
    match rng.random_range(0..100) {
        0..=19 => {
            let length = rng.random_range(0.04..0.25);
            let width = rng.random_range(0.025..(0.10f64).min(length));
            let height = rng.random_range(0.012..0.09);
            box_shape(ShapeKind::Box, length, width, height)
        }
        20..=31 => {
            let radius: f64 = rng.random_range(0.012..0.045);
            let length = rng.random_range((3.0 * radius).max(0.06)..0.25);
            lying_cylinder(ShapeKind::Cylinder, length, radius)
        }
        32..=41 => {
            let radius = rng.random_range(0.015..0.05);
            let height = rng.random_range(0.03..0.2);
            standing_cylinder(ShapeKind::StandingCylinder, radius, height)
        }
        42..=53 => {
            let a: f64 = rng.random_range(0.025..0.12);
            let b: f64 = rng.random_range(0.015..a.min(0.05));
            let c = rng.random_range(0.012..b.min(0.04));
            let grasps = if a > 1.3 * b {
                vec![GraspSpec::Along {
                    from: v2(-0.7 * a, 0.0),
                    to: v2(0.7 * a, 0.0),
                    half_width: b,
                    profile: Profile::Ellipse {
                        centre: v2(0.0, 0.0),
                        semi: a,
                    },
                    grasp_z: c,
                    section: Section::Ellipse,
                }]
            } else {
                vec![GraspSpec::Round {
                    centre: v2(0.0, 0.0),
                    radii: v2(a, b),
                    grasp_z: c,
                    section: Section::Ellipse,
                }]
            };
            Shape {
                kind: ShapeKind::Ellipsoid,
                parts: vec![Primitive::Ellipsoid {
                    centre: v3(0.0, 0.0, c),
                    radii: v3(a, b, c),
                }],
                grasps,
            }
        }
        54..=63 => {
            // Arm one along x, arm two along y at its far end; centred on the bounding box.
            let w = rng.random_range(0.02..0.05);
            let l1 = rng.random_range(0.07..0.2);
            let l2 = rng.random_range(0.06..0.15);
            let h = rng.random_range(0.012..0.05);
            let (cx, cy) = (l1 / 2.0, l2 / 2.0);
            Shape {
                kind: ShapeKind::LShape,
                parts: vec![
                    Primitive::Box {
                        centre: v3(l1 / 2.0 - cx, w / 2.0 - cy, h / 2.0),
                        half: v3(l1 / 2.0, w / 2.0, h / 2.0),
                    },
                    Primitive::Box {
                        centre: v3(l1 - w / 2.0 - cx, l2 / 2.0 - cy, h / 2.0),
                        half: v3(w / 2.0, l2 / 2.0, h / 2.0),
                    },
                ],
                grasps: vec![
                    along(
                        v2(-cx, w / 2.0 - cy),
                        v2(l1 - w - cx, w / 2.0 - cy),
                        w / 2.0,
                        h / 2.0,
                    ),
                    along(
                        v2(l1 - w / 2.0 - cx, w - cy),
                        v2(l1 - w / 2.0 - cx, l2 - cy),
                        w / 2.0,
                        h / 2.0,
                    ),
                ],
            }
        }
        64..=71 => {
            // Bar along y at x in [0, wb]; stem along x from the bar's middle.
            let wb = rng.random_range(0.02..0.045);
            let ws = rng.random_range(0.02..0.045);
            let lb = rng.random_range(0.08..0.18);
            let ls = rng.random_range(0.06..0.15);
            let h = rng.random_range(0.012..0.05);
            let cx = (wb + ls) / 2.0;
            let bar_x = wb / 2.0 - cx;
            Shape {
                kind: ShapeKind::TShape,
                parts: vec![
                    Primitive::Box {
                        centre: v3(bar_x, 0.0, h / 2.0),
                        half: v3(wb / 2.0, lb / 2.0, h / 2.0),
                    },
                    Primitive::Box {
                        centre: v3(wb + ls / 2.0 - cx, 0.0, h / 2.0),
                        half: v3(ls / 2.0, ws / 2.0, h / 2.0),
                    },
                ],
                grasps: vec![
                    along(v2(wb - cx, 0.0), v2(wb + ls - cx, 0.0), ws / 2.0, h / 2.0),
                    along(v2(bar_x, ws / 2.0), v2(bar_x, lb / 2.0), wb / 2.0, h / 2.0),
                    along(
                        v2(bar_x, -lb / 2.0),
                        v2(bar_x, -ws / 2.0),
                        wb / 2.0,
                        h / 2.0,
                    ),
                ],
            }
        }
        72..=91 => {
            // Remotes, rulers, pens, markers.
            let length = rng.random_range(0.08..0.22);
            let width = rng.random_range(0.012..0.05);
            if rng.random_bool(0.6) {
                let height = rng.random_range(0.008..0.03);
                box_shape(ShapeKind::Handle, length, width, height)
            } else {
                lying_cylinder(ShapeKind::Handle, length, width / 2.0)
            }
        }
        _ => {
            let lh = rng.random_range(0.08..0.15);
            let wh = rng.random_range(0.01..0.022);
            let hh = rng.random_range(0.005..0.012);
            let a = rng.random_range(0.02..0.04);
            let b = rng.random_range(0.015..0.03);
            let c = rng.random_range(0.006..0.012);
            let cx = (lh + 2.0 * a) / 2.0;
            Shape {
                kind: ShapeKind::Spoon,
                parts: vec![
                    Primitive::Box {
                        centre: v3(lh / 2.0 - cx, 0.0, hh / 2.0),
                        half: v3(lh / 2.0, wh / 2.0, hh / 2.0),
                    },
                    Primitive::Ellipsoid {
                        centre: v3(lh + a * 0.8 - cx, 0.0, c),
                        radii: v3(a, b, c),
                    },
                ],
                grasps: vec![along(
                    v2(-cx, 0.0),
                    v2(lh - 0.01 - cx, 0.0),
                    wh / 2.0,
                    hh / 2.0,
                )],
            }
        }
    }
}

/// Shapes the `wide` set mixes in: balls, discs, flat cards and near-cubic blocks.
fn wide_shape(rng: &mut ChaCha8Rng) -> Shape {
    match rng.random_range(0..4) {
        0 => {
            let r = rng.random_range(0.02..0.07);
            Shape {
                kind: ShapeKind::Ball,
                parts: vec![Primitive::Ellipsoid {
                    centre: v3(0.0, 0.0, r),
                    radii: v3(r, r, r),
                }],
                grasps: vec![GraspSpec::Round {
                    centre: v2(0.0, 0.0),
                    radii: v2(r, r),
                    grasp_z: r,
                    section: Section::Ellipse,
                }],
            }
        }
        1 => {
            let radius = rng.random_range(0.03..0.08);
            let height = rng.random_range(0.008..0.035);
            standing_cylinder(ShapeKind::Disc, radius, height)
        }
        2 => {
            let length = rng.random_range(0.05..0.16);
            let width = rng.random_range(0.03..(0.1f64).min(length));
            let height = rng.random_range(0.002..0.008);
            box_shape(ShapeKind::Card, length, width, height)
        }
        _ => {
            let side = rng.random_range(0.03..0.08);
            let mut jitter = || side * rng.random_range(0.85..1.15);
            box_shape(ShapeKind::Block, jitter(), jitter(), jitter())
        }
    }
}

/// Shapes no training set draws: crosses, U shapes, stacked boxes and dumbbells.
fn outside_shape(rng: &mut ChaCha8Rng) -> Shape {
    match rng.random_range(0..4) {
        0 => {
            let w = rng.random_range(0.02..0.045);
            let lx = rng.random_range(0.09..0.2);
            let ly = rng.random_range(0.09..0.2);
            let h = rng.random_range(0.012..0.05);
            Shape {
                kind: ShapeKind::Cross,
                parts: vec![
                    Primitive::Box {
                        centre: v3(0.0, 0.0, h / 2.0),
                        half: v3(lx / 2.0, w / 2.0, h / 2.0),
                    },
                    Primitive::Box {
                        centre: v3(0.0, 0.0, h / 2.0),
                        half: v3(w / 2.0, ly / 2.0, h / 2.0),
                    },
                ],
                // One grasp line per arm, from the crossing outwards.
                grasps: vec![
                    along(v2(w / 2.0, 0.0), v2(lx / 2.0, 0.0), w / 2.0, h / 2.0),
                    along(v2(-lx / 2.0, 0.0), v2(-w / 2.0, 0.0), w / 2.0, h / 2.0),
                    along(v2(0.0, w / 2.0), v2(0.0, ly / 2.0), w / 2.0, h / 2.0),
                    along(v2(0.0, -ly / 2.0), v2(0.0, -w / 2.0), w / 2.0, h / 2.0),
                ],
            }
        }
        1 => {
            // A base bar along x at the bottom (-y), arms up +y at both ends; the gap between the
            // arms leaves a finger room.
            let w = rng.random_range(0.018..0.04);
            let lx = rng.random_range(3.0 * w + 0.03..0.2);
            let ly = rng.random_range(0.07..0.18);
            let h = rng.random_range(0.012..0.05);
            let base_y = -ly / 2.0 + w / 2.0;
            let arm_x = lx / 2.0 - w / 2.0;
            let arm = |x: f64| Primitive::Box {
                centre: v3(x, w / 2.0, h / 2.0),
                half: v3(w / 2.0, (ly - w) / 2.0, h / 2.0),
            };
            let arm_grasp = |x: f64| along(v2(x, -ly / 2.0 + w), v2(x, ly / 2.0), w / 2.0, h / 2.0);
            Shape {
                kind: ShapeKind::UShape,
                parts: vec![
                    Primitive::Box {
                        centre: v3(0.0, base_y, h / 2.0),
                        half: v3(lx / 2.0, w / 2.0, h / 2.0),
                    },
                    arm(-arm_x),
                    arm(arm_x),
                ],
                grasps: vec![
                    along(
                        v2(-lx / 2.0 + w, base_y),
                        v2(lx / 2.0 - w, base_y),
                        w / 2.0,
                        h / 2.0,
                    ),
                    arm_grasp(-arm_x),
                    arm_grasp(arm_x),
                ],
            }
        }
        2 => {
            // A narrower box on a box: the fingers close over both, so the section is the
            // lower box's width and the whole height.
            let l1: f64 = rng.random_range(0.06..0.2);
            let w1 = rng.random_range(0.03..(0.09f64).min(0.7 * l1));
            let h1 = rng.random_range(0.02..0.06);
            let l2 = l1 * rng.random_range(0.4..0.9);
            let w2 = w1 * rng.random_range(0.5..0.85);
            let h2 = rng.random_range(0.015..0.05);
            let dx = rng.random_range(-1.0..1.0) * (l1 - l2) / 2.0;
            Shape {
                kind: ShapeKind::Stack,
                parts: vec![
                    Primitive::Box {
                        centre: v3(0.0, 0.0, h1 / 2.0),
                        half: v3(l1 / 2.0, w1 / 2.0, h1 / 2.0),
                    },
                    Primitive::Box {
                        centre: v3(dx, 0.0, h1 + h2 / 2.0),
                        half: v3(l2 / 2.0, w2 / 2.0, h2 / 2.0),
                    },
                ],
                grasps: vec![along(
                    v2(-l1 / 2.0, 0.0),
                    v2(l1 / 2.0, 0.0),
                    w1 / 2.0,
                    (h1 + h2) / 2.0,
                )],
            }
        }
        _ => {
            // A bar between two cubes; only the bar is graspable.
            let lb = rng.random_range(0.08..0.18);
            let wb: f64 = rng.random_range(0.015..0.03);
            let hb = rng.random_range(0.012..0.025);
            let side = rng.random_range(1.8 * wb..0.06);
            let weight = |x: f64| Primitive::Box {
                centre: v3(x, 0.0, side / 2.0),
                half: v3(side / 2.0, side / 2.0, side / 2.0),
            };
            Shape {
                kind: ShapeKind::Dumbbell,
                parts: vec![
                    Primitive::Box {
                        centre: v3(0.0, 0.0, hb / 2.0),
                        half: v3(lb / 2.0, wb / 2.0, hb / 2.0),
                    },
                    weight(-(lb + side) / 2.0),
                    weight((lb + side) / 2.0),
                ],
                grasps: vec![along(
                    v2(-lb / 2.0, 0.0),
                    v2(lb / 2.0, 0.0),
                    wb / 2.0,
                    hb / 2.0,
                )],
            }
        }
    }
}

/// Household tools: a hammer (handle and head, both graspable), a pan (only its handle: the
/// disc is wider than any opening) and a bottle, standing or lying (only its body: the neck is
/// off the table). Each joins a graspable part to one the labels must leave alone, so a network
/// learns to pick the part rather than the whole outline.
fn tool_shape(rng: &mut ChaCha8Rng) -> Shape {
    match rng.random_range(0..3) {
        0 => {
            // Handle along x from x = 0 to `lh`, head across it beyond; centred on the box.
            let lh = rng.random_range(0.12..0.25);
            let wh = rng.random_range(0.018..0.035);
            let ax = rng.random_range(0.025..0.045);
            let ly = rng.random_range(0.08..0.14);
            let hd = rng.random_range(0.025..0.045);
            let cx = (lh + ax) / 2.0;
            let lying = rng.random_bool(0.5);
            let (handle, hh, section) = if lying {
                let part = Primitive::Cylinder {
                    centre: v3(lh / 2.0 - cx, 0.0, wh / 2.0),
                    radius: wh / 2.0,
                    half_length: lh / 2.0,
                    axis: Axis::X,
                };
                (part, wh, Section::Ellipse)
            } else {
                let hh = rng.random_range(0.012..(0.8 * hd));
                let part = Primitive::Box {
                    centre: v3(lh / 2.0 - cx, 0.0, hh / 2.0),
                    half: v3(lh / 2.0, wh / 2.0, hh / 2.0),
                };
                (part, hh, Section::Rect)
            };
            let head_x = lh + ax / 2.0 - cx;
            // Fingers need room before the head, and beside the handle on the head.
            let room = 0.5 * wh + 0.01;
            let head =
                |from: f64, to: f64| along(v2(head_x, from), v2(head_x, to), ax / 2.0, hd / 2.0);
            Shape {
                kind: ShapeKind::Hammer,
                parts: vec![
                    handle,
                    Primitive::Box {
                        centre: v3(head_x, 0.0, hd / 2.0),
                        half: v3(ax / 2.0, ly / 2.0, hd / 2.0),
                    },
                ],
                grasps: vec![
                    GraspSpec::Along {
                        from: v2(-cx, 0.0),
                        to: v2(lh - room - cx, 0.0),
                        half_width: wh / 2.0,
                        profile: Profile::Constant,
                        grasp_z: hh / 2.0,
                        section,
                    },
                    head(-ly / 2.0, -room),
                    head(room, ly / 2.0),
                ],
            }
        }
        1 => {
            // A low disc at the origin side, the handle along +x from its rim.
            let rp = rng.random_range(0.085..0.12);
            let hp = rng.random_range(0.02..0.05);
            let lh = rng.random_range(0.12..0.22);
            let wh = rng.random_range(0.02..0.035);
            let hh = rng.random_range(0.012..0.025);
            let cx = lh / 2.0;
            Shape {
                kind: ShapeKind::Pan,
                parts: vec![
                    Primitive::Cylinder {
                        centre: v3(-cx, 0.0, hp / 2.0),
                        radius: rp,
                        half_length: hp / 2.0,
                        axis: Axis::Z,
                    },
                    Primitive::Box {
                        centre: v3(rp + lh / 2.0 - cx - 0.005, 0.0, hh / 2.0),
                        half: v3(lh / 2.0 + 0.005, wh / 2.0, hh / 2.0),
                    },
                ],
                grasps: vec![along(
                    v2(rp + 0.015 - cx, 0.0),
                    v2(rp + lh - cx, 0.0),
                    wh / 2.0,
                    hh / 2.0,
                )],
            }
        }
        _ => {
            let rb = rng.random_range(0.025..0.045);
            let lb = rng.random_range(0.1..0.22);
            let rn = rb * rng.random_range(0.35..0.5);
            let ln = rng.random_range(0.03..0.06);
            if rng.random_bool(0.5) {
                // Standing: the neck on top; the fingers close on the body.
                Shape {
                    kind: ShapeKind::Bottle,
                    parts: vec![
                        Primitive::Cylinder {
                            centre: v3(0.0, 0.0, lb / 2.0),
                            radius: rb,
                            half_length: lb / 2.0,
                            axis: Axis::Z,
                        },
                        Primitive::Cylinder {
                            centre: v3(0.0, 0.0, lb + ln / 2.0),
                            radius: rn,
                            half_length: ln / 2.0,
                            axis: Axis::Z,
                        },
                    ],
                    grasps: vec![GraspSpec::Round {
                        centre: v2(0.0, 0.0),
                        radii: v2(rb, rb),
                        grasp_z: lb / 2.0,
                        section: Section::Upright,
                    }],
                }
            } else {
                // Lying along x, the neck at +x on the body's axis.
                let cx = (lb + ln) / 2.0;
                Shape {
                    kind: ShapeKind::Bottle,
                    parts: vec![
                        Primitive::Cylinder {
                            centre: v3(lb / 2.0 - cx, 0.0, rb),
                            radius: rb,
                            half_length: lb / 2.0,
                            axis: Axis::X,
                        },
                        Primitive::Cylinder {
                            centre: v3(lb + ln / 2.0 - cx, 0.0, rb),
                            radius: rn,
                            half_length: ln / 2.0,
                            axis: Axis::X,
                        },
                    ],
                    grasps: vec![GraspSpec::Along {
                        from: v2(-cx, 0.0),
                        to: v2(lb - cx, 0.0),
                        half_width: rb,
                        profile: Profile::Constant,
                        grasp_z: rb,
                        section: Section::Ellipse,
                    }],
                }
            }
        }
    }
}

/// Share of `wide` catalogue objects that take one of the added shapes.
const WIDE_SHAPE_SHARE: f64 = 0.35;

/// Catalogue object `object` (as [`sample_object`] drew it) under `config`'s shape set, size range
/// and looks. Draws only from `rng`, a stream of its own, and none at all under the defaults, so the
/// default catalogue stays what it was.
pub fn vary_object(
    mut object: CatalogueObject,
    config: &SynthConfig,
    rng: &mut ChaCha8Rng,
) -> CatalogueObject {
    let cornell_size = object.shape.size();
    match config.shapes {
        Variety::Cornell => {}
        Variety::Wide => {
            if rng.random_bool(WIDE_SHAPE_SHARE) {
                object.shape = wide_shape(rng);
            }
        }
        Variety::Outside => object.shape = outside_shape(rng),
    }
    if config.tool_share > 0.0 && rng.random_bool(config.tool_share) {
        object.shape = tool_shape(rng);
    }
    if config.object_scale != [1.0, 1.0] {
        let [lo, hi] = config.object_scale.map(f64::ln);
        let s = if hi > lo {
            rng.random_range(lo..hi).exp()
        } else {
            lo.exp()
        };
        object.shape = object.shape.scaled(s);
    }
    let size = object.shape.size();
    object.material = match config.object_looks {
        // Patterns are sized to the object: keep them so on a new shape or size.
        Variety::Cornell => object.material.scaled(size / cornell_size),
        looks => variety::object_material(looks, rng, size),
    };
    object
}

/// Samples catalogue object `id` from its own RNG.
pub fn sample_object(id: usize, rng: &mut ChaCha8Rng) -> CatalogueObject {
    let shape = sample_shape(rng);
    let base = object_colour(rng);
    let pattern = object_pattern(rng, shape.size());
    let accent = accent_colour(rng, base);
    let material = Material {
        base,
        accent,
        pattern,
        grain: rng.random_range(0.0..0.25),
        grain_scale: rng.random_range(0.002..0.01),
        specular: if rng.random_bool(0.5) {
            rng.random_range(0.05..0.5)
        } else {
            0.0
        },
        shininess: rng.random_range(8.0..60.0),
        seed: rng.random(),
    };
    CatalogueObject {
        id,
        shape,
        material,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Every tool grasp leaves its fingers room: just outside the grasped section, on both sides
    /// and all along the line, a ray straight down meets no part of the tool (the pan's disc, the
    /// hammer's head and the bottle's neck included) but the table.
    #[test]
    fn tool_grasps_leave_the_fingers_on_the_table() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let down = v3(0.0, 0.0, -1.0);
        let mut kinds = std::collections::HashSet::new();
        for _ in 0..300 {
            let shape = tool_shape(&mut rng);
            kinds.insert(shape.kind.name());
            assert!(!shape.grasps.is_empty());
            for g in &shape.grasps {
                // (point on the line, unit opening direction) pairs to check.
                let mut openings = Vec::new();
                match *g {
                    GraspSpec::Along { from, to, .. } => {
                        let dir = (to - from).normalize();
                        let across = v2(-dir.y, dir.x);
                        for k in 0..=10 {
                            // Just inside the ends, which lie on the part's edge.
                            let t = 0.01 + 0.98 * k as f64 / 10.0;
                            openings.push((from + (to - from) * t, across));
                        }
                    }
                    GraspSpec::Round { centre, .. } => {
                        for k in 0..8 {
                            let a = k as f64 * std::f64::consts::PI / 8.0;
                            openings.push((centre, v2(a.cos(), a.sin())));
                        }
                    }
                }
                for (p, across) in openings {
                    let reach = g.half_width_at(&p) + 0.004;
                    for side in [-1.0, 1.0] {
                        let f = p + across * (side * reach);
                        let hit = shape.intersect(&v3(f.x, f.y, 1.0), &down);
                        assert!(
                            hit.is_none(),
                            "{}: a finger at {f:?} lands on the tool ({g:?})",
                            shape.kind.name()
                        );
                    }
                    // The line itself runs over the tool.
                    assert!(shape.intersect(&v3(p.x, p.y, 1.0), &down).is_some());
                }
            }
        }
        assert_eq!(kinds.len(), 3, "{kinds:?}");
    }
}
