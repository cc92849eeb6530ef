//! Analytic ray casting of a scene: one ray per pixel gives z-depth, colour and which surface it hit.
//!
//! Objects are tested only inside their image-space bounding boxes, and shadow rays only against
//! objects whose bounding sphere they pass, so a frame costs little more than its background.

use super::camera::{HEIGHT, WIDTH};
use super::scene::{Scene, Thing};
use super::shapes::intersect_box;
use super::texture::{Material, Rgb};
use nalgebra::Vector3;

type V3 = Vector3<f64>;

/// Surface codes in [`Render::surface`]: background (floor, wall, clutter, table sides), table top,
/// then labelled object `i` as `OBJECT_BASE + i`.
pub const SURFACE_BACKGROUND: u8 = 0;
pub const SURFACE_TABLE: u8 = 1;
pub const OBJECT_BASE: u8 = 2;

/// Depths past this are out of the Kinect's range and read as holes.
const MAX_RANGE: f64 = 3.5;

/// The ideal, noise-free image.
pub struct Render {
    /// Linear colour, row-major.
    pub rgb: Vec<Rgb>,
    /// z-depth in metres; NaN where out of range.
    pub depth: Vec<f64>,
    pub surface: Vec<u8>,
}

/// Per-thing values that do not change from pixel to pixel.
struct Prepared<'a> {
    thing: &'a Thing,
    /// The camera centre in the thing's frame.
    origin: V3,
    bbox: [i64; 4],
    sphere_centre: V3,
    sphere_radius: f64,
}

impl<'a> Prepared<'a> {
    fn new(thing: &'a Thing, camera_position: &V3) -> Self {
        let (lo, hi) = thing.shape.bounds();
        let b = thing.bbox;
        Self {
            thing,
            origin: thing.pose.to_local(camera_position),
            bbox: [
                b[0].floor() as i64 - 1,
                b[1].floor() as i64 - 1,
                b[2].ceil() as i64 + 1,
                b[3].ceil() as i64 + 1,
            ],
            sphere_centre: thing.pose.to_world(&((lo + hi) / 2.0)),
            sphere_radius: (hi - lo).norm() / 2.0 * 1.01,
        }
    }

    fn covers(&self, u: i64, v: i64) -> bool {
        u >= self.bbox[0] && u <= self.bbox[2] && v >= self.bbox[1] && v <= self.bbox[3]
    }

    /// Whether the segment from `p` towards the light (unit `l`) passes through the thing.
    fn blocks(&self, p: &V3, l: &V3) -> bool {
        let to_centre = self.sphere_centre - p;
        let along = to_centre.dot(l);
        let r2 = self.sphere_radius * self.sphere_radius;
        if along < -self.sphere_radius || to_centre.norm_squared() - along * along > r2 {
            return false;
        }
        let o = self.thing.pose.to_local(p);
        let d = self.thing.pose.dir_to_local(l);
        self.thing.shape.intersect(&o, &d).is_some()
    }
}

/// Offsets of the shadow rays across the light's disc, in units of its angular radius.
const LIGHT_SAMPLES: [(f64, f64); 5] =
    [(0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)];

enum Surface<'a> {
    Floor,
    Wall,
    TableTop,
    TableSide(V3),
    Thing {
        prepared: &'a Prepared<'a>,
        code: u8,
        normal_local: V3,
    },
}

pub fn render(scene: &Scene) -> Render {
    let camera = &scene.camera;
    let o = camera.position;
    let objects: Vec<Prepared> = scene.objects.iter().map(|t| Prepared::new(t, &o)).collect();
    let clutter: Vec<Prepared> = scene.clutter.iter().map(|t| Prepared::new(t, &o)).collect();
    let table = &scene.table;
    let table_origin = table.pose.to_local(&o);
    let table_centre = V3::new(0.0, 0.0, -table.thickness / 2.0);
    let table_half = V3::new(table.half.x, table.half.y, table.thickness / 2.0);

    let light = &scene.light;
    let l = light.direction;
    let side_a = l.cross(&V3::z()).try_normalize(1e-9).unwrap_or_else(V3::x);
    let side_b = l.cross(&side_a);
    let light_dirs: Vec<V3> = LIGHT_SAMPLES
        .iter()
        .map(|&(a, b)| (l + side_a * (a * light.spread) + side_b * (b * light.spread)).normalize())
        .collect();

    let n = (WIDTH * HEIGHT) as usize;
    let mut out = Render {
        rgb: vec![[0.0; 3]; n],
        depth: vec![f64::NAN; n],
        surface: vec![SURFACE_BACKGROUND; n],
    };
    for v in 0..HEIGHT as i64 {
        for u in 0..WIDTH as i64 {
            let d = camera.ray(u as f64, v as f64);
            let mut best_t = f64::INFINITY;
            let mut surface = Surface::Floor;
            if d.z < 0.0 {
                best_t = (scene.floor_z - o.z) / d.z;
            }
            if let Some(w) = &scene.wall {
                let dn = d.dot(&w.normal);
                if dn < 0.0 {
                    let t = (w.point - o).dot(&w.normal) / dn;
                    if t > 0.0 && t < best_t {
                        best_t = t;
                        surface = Surface::Wall;
                    }
                }
            }
            let dl = table.pose.dir_to_local(&d);
            if let Some(hit) = intersect_box(&table_origin, &dl, &table_centre, &table_half) {
                if hit.t < best_t {
                    best_t = hit.t;
                    surface = if hit.normal.z > 0.5 {
                        Surface::TableTop
                    } else {
                        Surface::TableSide(table.pose.dir_to_world(&hit.normal))
                    };
                }
            }
            let groups = [(&clutter, None), (&objects, Some(OBJECT_BASE))];
            for (list, base) in groups {
                for (i, p) in list.iter().enumerate() {
                    if !p.covers(u, v) {
                        continue;
                    }
                    let dl = p.thing.pose.dir_to_local(&d);
                    if let Some(hit) = p.thing.shape.intersect(&p.origin, &dl) {
                        if hit.t < best_t {
                            best_t = hit.t;
                            surface = Surface::Thing {
                                prepared: p,
                                code: base.map_or(SURFACE_BACKGROUND, |b| b + i as u8),
                                normal_local: hit.normal,
                            };
                        }
                    }
                }
            }
            if !best_t.is_finite() {
                continue;
            }
            let point = o + d * best_t;
            let (material, local, normal, code, self_thing): (
                &Material,
                V3,
                V3,
                u8,
                Option<&Thing>,
            ) = match &surface {
                Surface::Floor => {
                    // Textured in the floor's plane, which keeps its noise two-dimensional.
                    let flat = V3::new(point.x, point.y, 0.0);
                    (&scene.floor, flat, V3::z(), SURFACE_BACKGROUND, None)
                }
                Surface::Wall => {
                    let w = scene.wall.as_ref().expect("wall hit implies a wall");
                    (&w.material, point, w.normal, SURFACE_BACKGROUND, None)
                }
                Surface::TableTop => {
                    let local = table.pose.to_local(&point);
                    (
                        table.material_at(&local),
                        local,
                        V3::z(),
                        SURFACE_TABLE,
                        None,
                    )
                }
                Surface::TableSide(nw) => (
                    &table.material,
                    table.pose.to_local(&point),
                    *nw,
                    SURFACE_BACKGROUND,
                    None,
                ),
                Surface::Thing {
                    prepared,
                    code,
                    normal_local,
                } => {
                    let t = prepared.thing;
                    (
                        &t.material,
                        t.pose.to_local(&point),
                        t.pose.dir_to_world(normal_local),
                        *code,
                        Some(t),
                    )
                }
            };
            let albedo = material.albedo(&local);
            let lambert = normal.dot(&l);
            let mut lit = 0.0;
            if lambert > 0.0 {
                // Lift the shadow ray's start off the surface so it does not hit its own solid.
                let start = point + normal * 1e-4;
                let free = light_dirs
                    .iter()
                    .filter(|ld| {
                        !objects
                            .iter()
                            .filter(|p| !self_thing.is_some_and(|s| std::ptr::eq(s, p.thing)))
                            .any(|p| p.blocks(&start, ld))
                    })
                    .count();
                lit = free as f64 / light_dirs.len() as f64;
            }
            let shade = light.ambient + light.diffuse * lambert.max(0.0) * lit;
            let mut specular = 0.0;
            if material.specular > 0.0 && lit > 0.0 {
                let half = (l - d.normalize()).normalize();
                specular =
                    material.specular * normal.dot(&half).max(0.0).powf(material.shininess) * lit;
            }
            let side_darkening = if matches!(surface, Surface::TableSide(_)) {
                0.8
            } else {
                1.0
            };
            let idx = v as usize * WIDTH as usize + u as usize;
            out.rgb[idx] = [0, 1, 2].map(|c| {
                (albedo[c] * shade * side_darkening + specular) * light.colour[c] * scene.exposure
            });
            out.surface[idx] = code;
            if best_t <= MAX_RANGE {
                out.depth[idx] = best_t;
            }
        }
    }
    out
}
