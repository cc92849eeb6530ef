//! Grasp rectangles from each object's geometry, drawn the way Cornell's annotators drew them:
//! the opening across a narrow part with some clearance, parallel rectangles along elongated parts,
//! several orientations on round ones; negatives along the long axis or beside the object.

use super::camera::{Camera, HEIGHT, WIDTH};
use super::render::{OBJECT_BASE, SURFACE_TABLE};
use super::scene::{LabelParams, Scene, Thing};
use super::shapes::{GraspSpec, Section};
use crate::geometry::GraspRect;
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_4, TAU};

/// At most this many parallel rectangles along one part, as Cornell labels have.
const MAX_ALONG: usize = 6;
/// Rectangles thinner than this (pixels) are not drawable labels.
const MIN_SIDE_PX: f64 = 4.0;

/// One labelled object's rectangles.
#[derive(Debug, Clone, Default)]
pub struct ObjectLabels {
    pub positives: Vec<GraspRect>,
    /// Image direction of the part each positive grasps across; `None` for round parts.
    pub positive_axes: Vec<Option<f64>>,
    pub negatives: Vec<GraspRect>,
}

/// A grasp in the object's frame: the centre of the grasped cross-section, the unit opening
/// direction in the table plane, and that section's half-width (along the opening), half-height
/// and shape. The section is centred at height `z`.
struct LocalGrasp {
    centre: Vector2<f64>,
    opening_dir: Vector2<f64>,
    half_width: f64,
    half_height: f64,
    z: f64,
    section: Section,
}

impl LocalGrasp {
    /// Points on the grasped section's outline, object frame.
    fn outline(&self) -> Vec<Vector3<f64>> {
        let at =
            |across: f64, up: f64| local3(&(self.centre + self.opening_dir * across), self.z + up);
        let (w, h) = (self.half_width, self.half_height);
        match self.section {
            Section::Rect => vec![at(-w, -h), at(w, -h), at(w, h), at(-w, h)],
            Section::Ellipse => (0..12)
                .map(|k| {
                    let (s, c) = (k as f64 * TAU / 12.0).sin_cos();
                    at(w * c, h * s)
                })
                .collect(),
            Section::Upright => (0..32)
                .map(|k| {
                    let (s, c) = (k as f64 * TAU / 16.0).sin_cos();
                    let up = if k < 16 { -h } else { h };
                    local3(&(self.centre + Vector2::new(c, s) * w), self.z + up)
                })
                .collect(),
        }
    }
}

fn local3(p: &Vector2<f64>, z: f64) -> Vector3<f64> {
    Vector3::new(p.x, p.y, z)
}

/// The rectangle an annotator would draw: the opening along the image direction of the grasp,
/// spanning the section's silhouette plus the clearance, the plates `plate_px` long.
fn image_grasp(
    camera: &Camera,
    thing: &Thing,
    g: &LocalGrasp,
    p: &LabelParams,
) -> Option<GraspRect> {
    let project = |q: &Vector3<f64>| {
        camera
            .project(&thing.pose.to_world(q))
            .map(|[u, v]| Vector2::new(u, v))
    };
    let c = project(&local3(&g.centre, g.z))?;
    let ahead = project(&local3(&(g.centre + g.opening_dir * 0.01), g.z))?;
    let dir = (ahead - c).try_normalize(1e-9)?;
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for q in g.outline() {
        let s = (project(&q)? - c).dot(&dir);
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let margin_px = p.margin_abs / metres_per_pixel(camera, thing, &g.centre, g.z);
    let width = (hi - lo) * (1.0 + p.margin_rel) + margin_px;
    let centre = c + dir * ((lo + hi) / 2.0);
    Some(GraspRect::new(
        centre.x,
        centre.y,
        width,
        p.plate_px,
        dir.y.atan2(dir.x),
    ))
}

/// Image direction of a local direction at a local point.
fn image_direction(
    camera: &Camera,
    thing: &Thing,
    at: &Vector2<f64>,
    dir: &Vector2<f64>,
    z: f64,
) -> Option<f64> {
    let a = camera.project(&thing.pose.to_world(&local3(at, z)))?;
    let b = camera.project(&thing.pose.to_world(&local3(&(at + dir * 0.01), z)))?;
    Some((b[1] - a[1]).atan2(b[0] - a[0]))
}

fn drawable(r: &GraspRect) -> bool {
    r.is_valid()
        && r.width >= MIN_SIDE_PX
        && r.height >= MIN_SIDE_PX
        && r.corners().iter().all(|p| {
            p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= WIDTH as f64 - 1.0 && p[1] <= HEIGHT as f64 - 1.0
        })
}

fn surface_at(surface: &[u8], x: f64, y: f64) -> Option<u8> {
    let (u, v) = (x.round(), y.round());
    (u >= 0.0 && v >= 0.0 && u < WIDTH as f64 && v < HEIGHT as f64)
        .then(|| surface[v as usize * WIDTH as usize + u as usize])
}

/// Metres per pixel at a local point of the thing.
fn metres_per_pixel(camera: &Camera, thing: &Thing, at: &Vector2<f64>, z: f64) -> f64 {
    let depth = camera
        .to_camera(&thing.pose.to_world(&local3(at, z)))
        .z
        .max(0.05);
    depth / camera.intrinsics.fx
}

/// The grasps of one part, with the part's axis (for `Along`).
fn part_grasps(
    camera: &Camera,
    thing: &Thing,
    spec: &GraspSpec,
    p: &LabelParams,
) -> Vec<(LocalGrasp, Option<Vector2<f64>>)> {
    match *spec {
        GraspSpec::Along {
            from,
            to,
            half_width,
            grasp_z,
            section,
            ..
        } => {
            let seg = to - from;
            let length = seg.norm();
            let dir = if length > 1e-9 {
                seg / length
            } else {
                Vector2::x()
            };
            let across = Vector2::new(-dir.y, dir.x);
            let mid = (from + to) / 2.0;
            let plate_m = p.plate_px * metres_per_pixel(camera, thing, &mid, grasp_z);
            let end = (p.end_margin * plate_m).min(0.45 * length);
            let span = (length - 2.0 * end).max(0.0);
            let mut spacing = p.spacing * plate_m;
            let mut count = (span / spacing).floor() as usize + 1;
            if count > MAX_ALONG {
                count = MAX_ALONG;
                spacing = span / (MAX_ALONG - 1) as f64;
            }
            let first = -spacing * (count - 1) as f64 / 2.0;
            (0..count)
                .map(|k| {
                    let centre = mid + dir * (first + spacing * k as f64);
                    let w = spec.half_width_at(&centre);
                    let g = LocalGrasp {
                        centre,
                        opening_dir: across,
                        half_width: w,
                        // Ellipsoids thin towards their tips in height as in width.
                        half_height: grasp_z * w / half_width,
                        z: grasp_z,
                        section,
                    };
                    (g, Some(dir))
                })
                .collect()
        }
        GraspSpec::Round {
            centre,
            radii,
            grasp_z,
            section,
        } => (0..4)
            .map(|k| {
                let a = p.round_offset + k as f64 * FRAC_PI_4;
                let (s, c) = a.sin_cos();
                // Half-extent of an ellipse with these radii along (c, s).
                let r = radii.x * radii.y / ((radii.y * c).powi(2) + (radii.x * s).powi(2)).sqrt();
                let g = LocalGrasp {
                    centre,
                    opening_dir: Vector2::new(c, s),
                    half_width: r,
                    half_height: grasp_z,
                    z: grasp_z,
                    section,
                };
                (g, None)
            })
            .collect(),
    }
}

/// Labels for every object of the scene, given the rendered surface codes (so labels only land on
/// what the image shows).
pub fn label_scene(scene: &Scene, surface: &[u8], rng: &mut ChaCha8Rng) -> Vec<ObjectLabels> {
    let camera = &scene.camera;
    let p = &scene.labels;
    scene
        .objects
        .iter()
        .enumerate()
        .map(|(i, thing)| {
            let code = OBJECT_BASE + i as u8;
            let mut labels = ObjectLabels::default();
            for spec in &thing.shape.grasps {
                for (g, axis) in part_grasps(camera, thing, spec, p) {
                    let Some(rect) = image_grasp(camera, thing, &g, p) else {
                        continue;
                    };
                    if !drawable(&rect) || surface_at(surface, rect.x, rect.y) != Some(code) {
                        continue;
                    }
                    if p.clear_of_others && reaches_another(&rect, surface, code) {
                        continue;
                    }
                    let axis_angle =
                        axis.and_then(|d| image_direction(camera, thing, &g.centre, &d, g.z));
                    labels.positives.push(rect);
                    labels.positive_axes.push(axis_angle);
                }
            }
            labels.negatives = negatives(scene, thing, surface, rng);
            labels
        })
        .collect()
}

/// Pixels past each plate that the fingers take up, along the opening.
const FINGER_PX: f64 = 3.0;

/// Whether the rectangle, or the fingers just past its plates, covers an object other than `own`:
/// probes on a 17 x 5 grid over the rectangle stretched by the fingers.
fn reaches_another(rect: &GraspRect, surface: &[u8], own: u8) -> bool {
    let (s, c) = rect.angle.sin_cos();
    let half_w = rect.width / 2.0 + FINGER_PX;
    let half_h = rect.height / 2.0;
    (0..17).any(|i| {
        let a = -half_w + 2.0 * half_w * i as f64 / 16.0;
        (0..5).any(|j| {
            let b = -half_h + 2.0 * half_h * j as f64 / 4.0;
            let (x, y) = (rect.x + a * c - b * s, rect.y + a * s + b * c);
            surface_at(surface, x, y).is_some_and(|k| k >= OBJECT_BASE && k != own)
        })
    })
}

/// A wrong-orientation rectangle on the longest elongated part (when the part is longer than the
/// opening, the fingers land on the object), and rectangles on bare table beside it.
fn negatives(scene: &Scene, thing: &Thing, surface: &[u8], rng: &mut ChaCha8Rng) -> Vec<GraspRect> {
    let camera = &scene.camera;
    let p = &scene.labels;
    let mut out = Vec::new();
    let longest = thing
        .shape
        .grasps
        .iter()
        .filter(|s| matches!(s, GraspSpec::Along { .. }))
        .max_by(|a, b| along_length(a).total_cmp(&along_length(b)));
    if let Some(spec) = longest {
        // The positive at the part's middle, turned onto the part's axis.
        let mut middle = part_grasps(camera, thing, spec, p);
        let (g, axis) = middle.swap_remove(middle.len() / 2);
        let positive = image_grasp(camera, thing, &g, p);
        let angle = axis.and_then(|d| image_direction(camera, thing, &g.centre, &d, g.z));
        let image_length = match spec {
            GraspSpec::Along {
                from, to, grasp_z, ..
            } => {
                let end =
                    |q: &Vector2<f64>| camera.project(&thing.pose.to_world(&local3(q, *grasp_z)));
                end(from)
                    .zip(end(to))
                    .map(|(a, b)| (b[0] - a[0]).hypot(b[1] - a[1]))
            }
            GraspSpec::Round { .. } => None,
        };
        if let (Some(r), Some(angle), Some(length)) = (positive, angle, image_length) {
            let turned = GraspRect::new(r.x, r.y, r.width, r.height, angle);
            if length > 1.2 * r.width && drawable(&turned) {
                out.push(turned);
            }
        }
    }
    let wanted = rng.random_range(1..=2);
    let radius = thing.shape.footprint_radius();
    for _ in 0..12 {
        if out.len() >= wanted + usize::from(longest.is_some()) {
            break;
        }
        let a = rng.random_range(0.0..TAU);
        let d = radius + rng.random_range(0.04..0.15);
        let at = thing.pose.position + Vector3::new(a.cos() * d, a.sin() * d, 0.0);
        let Some(c) = camera.project(&at) else {
            continue;
        };
        let rect = GraspRect::new(
            c[0],
            c[1],
            rng.random_range(35.0..80.0),
            p.plate_px,
            rng.random_range(-std::f64::consts::FRAC_PI_2..std::f64::consts::FRAC_PI_2),
        );
        if !drawable(&rect) {
            continue;
        }
        // Only bare table under the rectangle: its centre, corners and edge midpoints.
        let corners = rect.corners();
        let mut probes = vec![[rect.x, rect.y]];
        probes.extend(corners);
        probes.extend((0..4).map(|k| {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
        }));
        if probes
            .iter()
            .all(|q| surface_at(surface, q[0], q[1]) == Some(SURFACE_TABLE))
        {
            out.push(rect);
        }
    }
    out
}

fn along_length(spec: &GraspSpec) -> f64 {
    match spec {
        GraspSpec::Along { from, to, .. } => (to - from).norm(),
        GraspSpec::Round { .. } => 0.0,
    }
}
