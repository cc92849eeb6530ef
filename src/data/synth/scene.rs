//! Sampling one scene: camera pose, table, floor and wall, light, background clutter, and where the
//! catalogue objects rest on the table.

use super::camera::{Camera, HEIGHT, WIDTH};
use super::catalogue::CatalogueObject;
use super::shapes::{Primitive, Shape, ShapeKind};
use super::texture::{hsv, Material, Pattern, Rgb};
use super::SynthConfig;
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

type V3 = Vector3<f64>;

/// Where a thing's own frame sits in the world: turned by `yaw` about z, then moved to `position`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: V3,
    pub yaw: f64,
}

impl Pose {
    pub fn to_world(self, p: &V3) -> V3 {
        self.position + self.dir_to_world(p)
    }

    pub fn dir_to_world(self, d: &V3) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        V3::new(c * d.x - s * d.y, s * d.x + c * d.y, d.z)
    }

    pub fn to_local(self, p: &V3) -> V3 {
        self.dir_to_local(&(p - self.position))
    }

    pub fn dir_to_local(self, d: &V3) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        V3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z)
    }
}

/// A solid placed in the world.
#[derive(Debug, Clone)]
pub struct Thing {
    pub shape: Shape,
    pub material: Material,
    pub pose: Pose,
    /// Catalogue id for labelled objects; `None` for background clutter.
    pub catalogue_id: Option<usize>,
    /// Image-space bounding box `[u0, v0, u1, v1]` of the solid.
    pub bbox: [f64; 4],
}

#[derive(Debug, Clone)]
pub struct Table {
    pub pose: Pose,
    /// Half extents of the top along the table's own x and y.
    pub half: Vector2<f64>,
    pub thickness: f64,
    pub material: Material,
}

impl Table {
    /// Whether a world point (z ignored) lies on the top, `margin` metres inside its edges.
    pub fn holds(&self, p: &V3, margin: f64) -> bool {
        let l = self.pose.to_local(p);
        l.x.abs() <= self.half.x - margin && l.y.abs() <= self.half.y - margin
    }
}

/// A vertical wall facing the camera.
#[derive(Debug, Clone)]
pub struct Wall {
    pub point: V3,
    /// Unit normal, pointing back towards the camera.
    pub normal: V3,
    pub material: Material,
}

#[derive(Debug, Clone)]
pub struct Light {
    /// Unit vector towards the light.
    pub direction: V3,
    pub ambient: f64,
    pub diffuse: f64,
    pub colour: Rgb,
    /// Angular radius of the light (radians): how soft shadows are.
    pub spread: f64,
}

/// What the camera's sensors add to the ideal image.
#[derive(Debug, Clone)]
pub struct SensorParams {
    pub colour_noise: f64,
    pub blur: bool,
    pub vignetting: f64,
    /// Depth noise sigma at 1 m (metres); grows with the square of depth.
    pub depth_sigma_1m: f64,
    pub depth_holes: bool,
    pub noise_seed: u32,
}

/// How this image's (imagined) annotator draws rectangles.
#[derive(Debug, Clone)]
pub struct LabelParams {
    pub plate_px: f64,
    /// The opening is the object's width times (1 + `margin_rel`) plus `margin_abs` metres.
    pub margin_rel: f64,
    pub margin_abs: f64,
    /// Spacing of parallel rectangles along an object, in plate lengths.
    pub spacing: f64,
    /// Distance of the end rectangles' centres from an object's ends, in plate lengths.
    pub end_margin: f64,
    /// Orientation of the first of the openings on round objects.
    pub round_offset: f64,
}

#[derive(Debug, Clone)]
pub struct Scene {
    pub camera: Camera,
    pub table: Table,
    pub floor_z: f64,
    pub floor: Material,
    pub wall: Option<Wall>,
    pub light: Light,
    pub exposure: f64,
    /// Labelled objects; surface code `i + 2` in the rendered surface buffer.
    pub objects: Vec<Thing>,
    pub clutter: Vec<Thing>,
    pub sensor: SensorParams,
    pub labels: LabelParams,
}

fn range(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

/// Light colours for table tops: mostly white board, sometimes beige, grey, pale wood or pastel.
fn table_material(rng: &mut ChaCha8Rng) -> Material {
    let base = match rng.random_range(0..100) {
        0..=54 => {
            let v = rng.random_range(0.86..0.99);
            hsv(rng.random_range(0.05..0.18), rng.random_range(0.0..0.08), v)
        }
        55..=69 => hsv(
            rng.random_range(0.07..0.12),
            rng.random_range(0.12..0.35),
            rng.random_range(0.7..0.92),
        ),
        70..=84 => {
            let v = rng.random_range(0.62..0.85);
            hsv(rng.random(), rng.random_range(0.0..0.06), v)
        }
        _ => hsv(
            rng.random(),
            rng.random_range(0.08..0.3),
            rng.random_range(0.72..0.95),
        ),
    };
    let darker = base.map(|c| c * rng.random_range(0.8..0.95));
    let pattern = match rng.random_range(0..100) {
        0..=59 => Pattern::Spots {
            // Scuffs and specks.
            cell: rng.random_range(0.05..0.25),
            radius: rng.random_range(0.001..0.004),
            fill: rng.random_range(0.1..0.6),
        },
        60..=89 => Pattern::Noise {
            scale: rng.random_range(0.05..0.4),
        },
        _ => Pattern::Plain,
    };
    let accent = match pattern {
        Pattern::Noise { .. } => base.map(|c| c * rng.random_range(0.9..0.97)),
        _ => darker,
    };
    Material {
        base,
        accent,
        pattern,
        grain: rng.random_range(0.01..0.08),
        grain_scale: rng.random_range(0.002..0.02),
        specular: rng.random_range(0.0..0.12),
        shininess: rng.random_range(4.0..30.0),
        seed: rng.random(),
    }
}

/// Carpet, lino, concrete: darker and busier than the table.
fn floor_material(rng: &mut ChaCha8Rng) -> Material {
    let base = hsv(
        rng.random(),
        rng.random_range(0.0..0.45),
        rng.random_range(0.15..0.65),
    );
    Material {
        base,
        accent: base.map(|c| c * rng.random_range(0.6..0.9)),
        pattern: if rng.random_bool(0.7) {
            Pattern::Noise {
                scale: rng.random_range(0.01..0.1),
            }
        } else {
            Pattern::Checker {
                size: rng.random_range(0.15..0.5),
            }
        },
        grain: rng.random_range(0.1..0.35),
        grain_scale: rng.random_range(0.002..0.008),
        specular: 0.0,
        shininess: 8.0,
        seed: rng.random(),
    }
}

fn wall_material(rng: &mut ChaCha8Rng) -> Material {
    let base = if rng.random_bool(0.4) {
        let v = rng.random_range(0.8..0.97);
        hsv(rng.random_range(0.05..0.15), rng.random_range(0.0..0.1), v)
    } else {
        hsv(
            rng.random(),
            rng.random_range(0.0..0.5),
            rng.random_range(0.3..0.9),
        )
    };
    let mut m = Material::plain(base, rng.random());
    m.grain = rng.random_range(0.01..0.1);
    m.grain_scale = 0.02;
    m
}

/// Projects the corners of a shape's bounding box: `[u0, v0, u1, v1]`, or `None` if any is behind
/// the camera.
pub fn image_bounds(camera: &Camera, shape: &Shape, pose: &Pose) -> Option<[f64; 4]> {
    let (lo, hi) = shape.bounds();
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for i in 0..8 {
        let corner = V3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        );
        let [u, v] = camera.project(&pose.to_world(&corner))?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    Some(b)
}

fn boxes_overlap(a: &[f64; 4], b: &[f64; 4], gap: f64) -> bool {
    a[0] - gap < b[2] && b[0] - gap < a[2] && a[1] - gap < b[3] && b[1] - gap < a[3]
}

fn inside_image(b: &[f64; 4], margin: f64) -> bool {
    b[0] >= margin
        && b[1] >= margin
        && b[2] <= WIDTH as f64 - 1.0 - margin
        && b[3] <= HEIGHT as f64 - 1.0 - margin
}

/// Whether the whole footprint of `shape` at `pose` lies on the table top.
fn on_table(table: &Table, shape: &Shape, pose: &Pose) -> bool {
    let (lo, hi) = shape.bounds();
    [(lo.x, lo.y), (lo.x, hi.y), (hi.x, lo.y), (hi.x, hi.y)]
        .iter()
        .all(|&(x, y)| table.holds(&pose.to_world(&V3::new(x, y, 0.0)), 0.01))
}

/// Puts `objects` on the table: the first near the image centre (single-object scenes), or all of
/// them spread over the visible table without touching each other in the world or in the image.
fn place_objects(
    rng: &mut ChaCha8Rng,
    camera: &Camera,
    table: &Table,
    objects: &[&CatalogueObject],
    spread: bool,
    centre_offset: f64,
) -> Vec<Thing> {
    let (cx, cy) = (camera.intrinsics.cx, camera.intrinsics.cy);
    let mut placed: Vec<Thing> = Vec::new();
    for (n, object) in objects.iter().enumerate() {
        let shape = &object.shape;
        let radius = shape.footprint_radius();
        let mut found = None;
        for _ in 0..60 {
            let (u, v) = if spread {
                (rng.random_range(70.0..570.0), rng.random_range(60.0..420.0))
            } else {
                let mut off = || {
                    if centre_offset > 0.0 {
                        rng.random_range(-centre_offset..centre_offset)
                    } else {
                        0.0
                    }
                };
                (cx + off(), cy + off())
            };
            let Some(position) = camera.on_plane(u, v, 0.0) else {
                continue;
            };
            let pose = Pose {
                position,
                yaw: rng.random_range(0.0..TAU),
            };
            if !on_table(table, shape, &pose) {
                continue;
            }
            let Some(bbox) = image_bounds(camera, shape, &pose) else {
                continue;
            };
            if !inside_image(&bbox, 4.0) {
                continue;
            }
            let clear = placed.iter().all(|other| {
                let d = (other.pose.position - position).xy().norm();
                d > radius + other.shape.footprint_radius() + 0.02
                    && !boxes_overlap(&bbox, &other.bbox, 4.0)
            });
            if clear {
                found = Some((pose, bbox));
                break;
            }
        }
        if found.is_none() && n == 0 {
            // The table's centre region always has room for one object, whatever the aim gave.
            let pose = Pose {
                position: camera.on_plane(cx, cy, 0.0).unwrap_or_else(V3::zeros),
                yaw: rng.random_range(0.0..TAU),
            };
            let bbox = image_bounds(camera, shape, &pose).unwrap_or([
                cx - 1.0,
                cy - 1.0,
                cx + 1.0,
                cy + 1.0,
            ]);
            found = Some((pose, bbox));
        }
        if let Some((pose, bbox)) = found {
            placed.push(Thing {
                shape: object.shape.clone(),
                material: object.material.clone(),
                pose,
                catalogue_id: Some(object.id),
                bbox,
            });
        }
    }
    placed
}

/// Boxes standing on the floor off the table (bins, cardboard, furniture), never in front of the
/// labelled objects.
fn place_clutter(
    rng: &mut ChaCha8Rng,
    camera: &Camera,
    table: &Table,
    floor_z: f64,
    wall: Option<&Wall>,
    objects: &[Thing],
) -> Vec<Thing> {
    let count = rng.random_range(0..=3);
    let mut clutter = Vec::new();
    for _ in 0..count {
        for _ in 0..15 {
            let (u, v) = match rng.random_range(0..3) {
                0 => (rng.random_range(0.0..640.0), rng.random_range(0.0..200.0)),
                1 => (rng.random_range(0.0..120.0), rng.random_range(0.0..480.0)),
                _ => (rng.random_range(520.0..640.0), rng.random_range(0.0..480.0)),
            };
            let Some(position) = camera.on_plane(u, v, floor_z) else {
                continue;
            };
            let half = V3::new(
                rng.random_range(0.03..0.25),
                rng.random_range(0.03..0.25),
                rng.random_range(0.03..0.25),
            );
            let radius = half.xy().norm();
            let l = table.pose.to_local(&position);
            if l.x.abs() < table.half.x + radius + 0.05 && l.y.abs() < table.half.y + radius + 0.05
            {
                continue;
            }
            if let Some(w) = wall {
                if (position - w.point).dot(&w.normal) < radius {
                    continue;
                }
            }
            let shape = Shape {
                kind: ShapeKind::Box,
                parts: vec![Primitive::Box {
                    centre: V3::new(0.0, 0.0, half.z),
                    half,
                }],
                grasps: Vec::new(),
            };
            let pose = Pose {
                position,
                yaw: rng.random_range(0.0..TAU),
            };
            let Some(bbox) = image_bounds(camera, &shape, &pose) else {
                continue;
            };
            if objects.iter().any(|o| boxes_overlap(&bbox, &o.bbox, 2.0)) {
                continue;
            }
            let base = super::texture::object_colour(rng);
            let mut material = Material::plain(base, rng.random());
            material.grain = rng.random_range(0.0..0.15);
            material.grain_scale = 0.01;
            clutter.push(Thing {
                shape,
                material,
                pose,
                catalogue_id: None,
                bbox,
            });
            break;
        }
    }
    clutter
}

/// Samples everything but the per-pixel work. `objects` are the catalogue objects to show.
pub fn sample_scene(
    config: &SynthConfig,
    objects: &[&CatalogueObject],
    rng: &mut ChaCha8Rng,
) -> Scene {
    let distance = range(rng, config.camera_distance_m);
    let tilt = range(rng, config.tilt_deg).to_radians();
    let roll = rng.random_range(-1.0..=1.0) * config.max_roll_deg.to_radians();
    let heading = rng.random_range(0.0..TAU);
    let camera = Camera::looking_at(V3::zeros(), distance, tilt, heading, roll);

    // Tables mostly square to the view, as a board laid out in front of a camera is.
    let table_yaw = heading
        + if rng.random_bool(0.8) {
            rng.random_range(-0.15..0.15)
        } else {
            rng.random_range(-PI..PI)
        };
    let half: Vector2<f64> = Vector2::new(rng.random_range(0.3..0.9), rng.random_range(0.3..0.9));
    let offset = Vector2::new(
        rng.random_range(-1.0..1.0) * (half.x - 0.25).max(0.0),
        rng.random_range(-1.0..1.0) * (half.y - 0.25).max(0.0),
    );
    let table_pose = Pose {
        position: V3::zeros(),
        yaw: table_yaw,
    };
    let table = Table {
        pose: Pose {
            position: -table_pose.dir_to_world(&V3::new(offset.x, offset.y, 0.0)),
            yaw: table_yaw,
        },
        half,
        thickness: rng.random_range(0.01..0.05),
        material: table_material(rng),
    };
    let floor_z = -(table.thickness + rng.random_range(0.0..0.8));
    let floor = floor_material(rng);
    let toward = V3::new(heading.cos(), heading.sin(), 0.0);
    let wall = rng.random_bool(0.7).then(|| {
        let far_edge = [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
            .iter()
            .map(|&(sx, sy)| {
                table
                    .pose
                    .to_world(&V3::new(sx * half.x, sy * half.y, 0.0))
                    .dot(&toward)
            })
            .fold(f64::NEG_INFINITY, f64::max);
        Wall {
            point: toward * (far_edge + rng.random_range(0.0..1.5)),
            normal: -toward,
            material: wall_material(rng),
        }
    });

    let elevation = rng.random_range(35f64..85.0).to_radians();
    let azimuth = rng.random_range(0.0..TAU);
    let ambient = rng.random_range(0.3..0.6);
    let tint = rng.random_range(-0.06..0.06);
    let light = Light {
        direction: V3::new(
            elevation.cos() * azimuth.cos(),
            elevation.cos() * azimuth.sin(),
            elevation.sin(),
        ),
        ambient,
        diffuse: 1.0 - ambient,
        colour: [1.0 + tint, 1.0, 1.0 - tint],
        spread: rng.random_range(0.02..0.12),
    };
    // Auto-exposure keyed on the table top, which fills most of a Cornell frame.
    let exposure = rng.random_range(0.95..1.12) / (ambient + (1.0 - ambient) * elevation.sin());

    let placed = place_objects(
        rng,
        &camera,
        &table,
        objects,
        config.multi_object,
        config.centre_offset_px,
    );
    let clutter = place_clutter(rng, &camera, &table, floor_z, wall.as_ref(), &placed);
    let sensor = SensorParams {
        colour_noise: rng.random_range(1.5..5.0) / 255.0,
        blur: rng.random_bool(0.7),
        vignetting: rng.random_range(0.0..0.25),
        depth_sigma_1m: config.depth_noise * rng.random_range(0.001..0.003),
        depth_holes: config.depth_holes,
        noise_seed: rng.random(),
    };
    let labels = LabelParams {
        plate_px: rng.random_range(18.0..28.0),
        margin_rel: rng.random_range(0.15..0.35),
        margin_abs: rng.random_range(0.015..0.035),
        spacing: rng.random_range(0.75..0.9),
        end_margin: rng.random_range(0.55..0.9),
        round_offset: rng.random_range(0.0..PI / 4.0),
    };
    Scene {
        camera,
        table,
        floor_z,
        floor,
        wall,
        light,
        exposure,
        objects: placed,
        clutter,
        sensor,
        labels,
    }
}
