//! Sampling one scene: camera pose, table (and a mat on it), floor and wall, light, background
//! clutter, and where the catalogue objects rest on the table.
//!
//! Everything Cornell-like comes from the image's main RNG stream, in the order it always did;
//! what the variety settings add comes from a second stream, and only when a setting asks for it.

use super::camera::{Camera, HEIGHT, WIDTH};
use super::catalogue::CatalogueObject;
use super::sensor::DepthModel;
use super::shapes::{Primitive, Shape, ShapeKind};
use super::texture::{hsv, Material, Pattern, Rgb};
use super::variety::{self, Variety};
use super::SynthConfig;
use crate::frame::Intrinsics;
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
    /// A second, flat surface lying on the top.
    pub mat: Option<Mat>,
}

impl Table {
    /// Whether a world point (z ignored) lies on the top, `margin` metres inside its edges.
    pub fn holds(&self, p: &V3, margin: f64) -> bool {
        let l = self.pose.to_local(p);
        l.x.abs() <= self.half.x - margin && l.y.abs() <= self.half.y - margin
    }

    /// The material at a point of the top, in the table's frame.
    pub fn material_at(&self, local: &V3) -> &Material {
        match &self.mat {
            Some(m) if m.covers(local) => &m.material,
            _ => &self.material,
        }
    }
}

/// A placemat, sheet or board on the table: a rectangle of no thickness (it reads as table in depth
/// and in the surface codes), in the table's frame.
#[derive(Debug, Clone)]
pub struct Mat {
    pub centre: Vector2<f64>,
    pub half: Vector2<f64>,
    /// Turn from the table's axes.
    pub yaw: f64,
    pub material: Material,
}

impl Mat {
    fn covers(&self, local: &V3) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (local.x - self.centre.x, local.y - self.centre.y);
        (c * dx + s * dy).abs() <= self.half.x && (-s * dx + c * dy).abs() <= self.half.y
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
    /// Depth noise sigma at 1 m (metres); grows with the square of depth (Kinect, stereo) or with
    /// depth (Gaussian, time of flight).
    pub depth_sigma_1m: f64,
    pub depth_holes: bool,
    pub depth_model: DepthModel,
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
    /// Drop positives whose rectangle (plates included) reaches onto another labelled object.
    pub clear_of_others: bool,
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

/// Replaces the Cornell table, floor and wall looks with `style`'s, and maybe lays a mat on the
/// table near the point under the image centre.
fn restyle_background(
    style: Variety,
    busy_share: f64,
    rng: &mut ChaCha8Rng,
    table: &mut Table,
    floor: &mut Material,
    wall: &mut Option<Wall>,
) {
    table.material = variety::table_material(style, busy_share, rng);
    *floor = variety::floor_material(style, rng);
    if let Some(w) = wall {
        w.material = variety::wall_material(style, rng);
    }
    if rng.random_bool(variety::mat_share(style)) {
        let aim = table.pose.to_local(&V3::zeros());
        table.mat = Some(Mat {
            centre: Vector2::new(
                aim.x + rng.random_range(-0.2..0.2),
                aim.y + rng.random_range(-0.2..0.2),
            ),
            half: Vector2::new(rng.random_range(0.1..0.35), rng.random_range(0.08..0.3)),
            yaw: rng.random_range(-0.4..0.4),
            material: variety::table_material(style, busy_share, rng),
        });
    }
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

/// Puts `objects` on the table: the first near the image centre (single-object scenes; any others
/// are distractors spread around it), or all of them spread over the visible table, never touching
/// each other in the world or in the image. Objects after the first that find no room are left out.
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
            let (u, v) = if spread || n > 0 {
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

/// An object fits the frame when its footprint spans at most this share of the image width...
const FIT_WIDTH: f64 = 0.4;
/// ...and its top stays this far below the camera.
const FIT_CLEARANCE_M: f64 = 0.25;

/// The least camera distance at which every one of `objects` fits the frame.
fn fitting_distance(objects: &[&CatalogueObject]) -> f64 {
    objects
        .iter()
        .map(|o| {
            let across = 2.0 * o.shape.footprint_radius() * Intrinsics::KINECT.fx
                / (FIT_WIDTH * WIDTH as f64);
            across.max(o.shape.bounds().1.z + FIT_CLEARANCE_M)
        })
        .fold(0.0, f64::max)
}

/// A draw `d` of `[lo, hi]` moved into `[need, hi]` (same place, proportionally), so rescaled
/// objects keep the configured camera range wherever they fit it; `hi` when nothing fits.
fn fit_distance(d: f64, [lo, hi]: [f64; 2], need: f64) -> f64 {
    if need <= lo {
        d
    } else if need >= hi {
        hi
    } else {
        need + (d - lo) / (hi - lo) * (hi - need)
    }
}

/// Samples everything but the per-pixel work. `objects` are the catalogue objects to show. `rng`
/// draws what the Cornell-like scene always drew; `variety` draws only what widened settings add.
pub fn sample_scene(
    config: &SynthConfig,
    objects: &[&CatalogueObject],
    rng: &mut ChaCha8Rng,
    variety: &mut ChaCha8Rng,
) -> Scene {
    let mut distance = range(rng, config.camera_distance_m);
    if config.object_scale != [1.0, 1.0] {
        distance = fit_distance(
            distance,
            config.camera_distance_m,
            fitting_distance(objects),
        );
    }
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
    let mut table = Table {
        pose: Pose {
            position: -table_pose.dir_to_world(&V3::new(offset.x, offset.y, 0.0)),
            yaw: table_yaw,
        },
        half,
        thickness: rng.random_range(0.01..0.05),
        material: table_material(rng),
        mat: None,
    };
    let floor_z = -(table.thickness + rng.random_range(0.0..0.8));
    let mut floor = floor_material(rng);
    let toward = V3::new(heading.cos(), heading.sin(), 0.0);
    let mut wall = rng.random_bool(0.7).then(|| {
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
    if config.backgrounds != Variety::Cornell {
        // The Cornell looks were drawn all the same, so the rest of the scene stays as it was.
        restyle_background(
            config.backgrounds,
            config.busy_tables,
            variety,
            &mut table,
            &mut floor,
            &mut wall,
        );
    }

    let elevation = range(rng, config.light_elevation_deg).to_radians();
    let azimuth = rng.random_range(0.0..TAU);
    let ambient = range(rng, config.ambient);
    let tint = range(rng, config.light_tint);
    let light = Light {
        direction: V3::new(
            elevation.cos() * azimuth.cos(),
            elevation.cos() * azimuth.sin(),
            elevation.sin(),
        ),
        ambient,
        diffuse: 1.0 - ambient,
        colour: [1.0 + tint, 1.0, 1.0 - tint],
        spread: range(rng, config.light_spread),
    };
    // Auto-exposure keyed on the table top, which fills most of a Cornell frame.
    let exposure = range(rng, config.exposure) / (ambient + (1.0 - ambient) * elevation.sin());

    let placed = place_objects(
        rng,
        &camera,
        &table,
        objects,
        config.multi_object,
        config.centre_offset_px,
    );
    let clutter = place_clutter(rng, &camera, &table, floor_z, wall.as_ref(), &placed);
    let depth_model = match config.depth_models.as_slice() {
        [] => DepthModel::Kinect,
        [only] => *only,
        many => many[variety.random_range(0..many.len())],
    };
    let sensor = SensorParams {
        colour_noise: rng.random_range(1.5..5.0) / 255.0,
        blur: rng.random_bool(0.7),
        vignetting: rng.random_range(0.0..0.25),
        depth_sigma_1m: config.depth_noise * range(rng, config.depth_sigma_1m),
        depth_holes: config.depth_holes,
        depth_model,
        noise_seed: rng.random(),
    };
    let labels = LabelParams {
        plate_px: rng.random_range(18.0..28.0),
        margin_rel: rng.random_range(0.15..0.35),
        margin_abs: rng.random_range(0.015..0.035),
        spacing: rng.random_range(0.75..0.9),
        end_margin: rng.random_range(0.55..0.9),
        round_offset: rng.random_range(0.0..PI / 4.0),
        clear_of_others: config.clear_grasps || (!config.multi_object && placed.len() > 1),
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
