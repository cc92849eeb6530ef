//! Synthetic table-top scenes written in Cornell format: a Kinect-like camera looks down at a table
//! with one object (or several) from a fixed catalogue, and grasp rectangles come from the objects'
//! geometry.
//!
//! Every image is a pure function of `(seed, index)`: its RNG is seeded from both, so images can be
//! made in any order, on any number of threads, and the same config writes byte-identical files.
//!
//! The variety settings (object sizes and shapes, distractors, backgrounds, lighting, looks, depth
//! models) widen the scenes for training (`Variety::Wide`) or move them out of those ranges for
//! scoring (`Variety::Outside`). At their defaults they draw nothing, so the files stay what they
//! were; what they add is drawn from RNG streams of its own.

mod camera;
mod catalogue;
mod labels;
mod render;
mod scene;
mod sensor;
mod shapes;
mod texture;
mod variety;

pub use render::{OBJECT_BASE, SURFACE_BACKGROUND, SURFACE_TABLE};
pub use sensor::DepthModel;
pub use variety::Variety;

use super::cornell::{folder_of, write_object_map_lines, write_record, CornellRecord};
use super::DataError;
use crate::files::write_atomic;
use crate::frame::{Intrinsics, RgbdFrame};
use crate::geometry::GraspRect;
use catalogue::{sample_object, vary_object, CatalogueObject};
use image::GrayImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use thiserror::Error;

/// Cornell numbers its images from 100 (`pcd0100`); names have four digits.
pub const FIRST_NUMBER: usize = 100;
pub const MAX_IMAGES: usize = 10_000 - FIRST_NUMBER;
/// Objects per multi-object scene are capped so surface codes fit a byte with room to spare.
pub const MAX_OBJECTS: usize = 16;
/// Name of the object map written beside the images.
pub const OBJECT_MAP: &str = "cgd_objects.txt";

/// Scenes are redrawn (with a fresh RNG stream) when some object got no drawable positive.
const MAX_ATTEMPTS: u64 = 8;
/// Most distractors beside a single object.
pub const MAX_DISTRACTORS: usize = 8;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthConfig {
    pub images: usize,
    pub seed: u64,
    /// Several objects spread over the table instead of one near the image centre.
    pub multi_object: bool,
    /// Most objects in a multi-object scene.
    pub max_objects: usize,
    pub write_point_clouds: bool,
    /// Distinct objects; default `images / 4` (at least 1), so each object shows in several images.
    pub catalogue_size: Option<usize>,
    /// Camera to table distance along the optical axis, metres `[min, max]`.
    pub camera_distance_m: [f64; 2],
    /// Angle of the optical axis from straight down, degrees `[min, max]`.
    pub tilt_deg: [f64; 2],
    /// Largest roll about the optical axis, degrees either way.
    pub max_roll_deg: f64,
    /// Single-object scenes: the object's footprint centre lands this many pixels at most from the
    /// image centre, along each axis (real frames seldom centre their object exactly).
    pub centre_offset_px: f64,
    /// Scale of the Kinect-like depth noise; 0 gives exact depth (no noise, no quantisation).
    pub depth_noise: f64,
    /// Kinect-like holes: projector shadows, ragged edges, dropouts, dead border bands.
    pub depth_holes: bool,
    /// Worker threads for `generate`; 0 uses every core.
    pub threads: usize,
    /// Each catalogue object is this many times its drawn size `[min, max]` (log-uniform, fixed per
    /// object); the camera then stays far enough back for it to fit 40 % of the frame width.
    pub object_scale: [f64; 2],
    /// Catalogue shapes: `cornell` (boxes, cylinders, ellipsoids, L, T, handles, spoons), `wide`
    /// (a third of them balls, discs, cards or blocks), `outside` (only crosses, U shapes, stacks,
    /// dumbbells).
    pub shapes: Variety,
    /// Share of catalogue objects drawn instead as a household tool (a hammer, a pan, a bottle):
    /// a graspable part joined to one too wide or too tall to grasp. Any shape set; 0 by default.
    pub tool_share: f64,
    /// Catalogue objects' colours, patterns and gloss.
    pub object_looks: Variety,
    /// Single-object scenes: other catalogue objects around the centred one, count `[min, max]`.
    /// They are labelled as multi-object scenes label every object.
    pub distractors: [usize; 2],
    /// Drop positives whose rectangle or fingers reach onto another object (always on when a
    /// scene has distractors).
    pub clear_grasps: bool,
    /// Table, floor and wall looks, and (not `cornell`) sometimes a mat on the table.
    pub backgrounds: Variety,
    /// Under `wide` backgrounds, the share of table tops and mats drawn busy: coarse blotches,
    /// large dots or wood grain in a contrasting colour. 0 by default.
    pub busy_tables: f64,
    /// Light elevation above the table, degrees `[min, max]`.
    pub light_elevation_deg: [f64; 2],
    /// Share of the light that is ambient (the rest comes from the light and casts shadows).
    pub ambient: [f64; 2],
    /// Brightness against the auto-exposure keyed on the table top.
    pub exposure: [f64; 2],
    /// Colour temperature: the light is `[1 + t, 1, 1 - t]` in RGB (t > 0 warm).
    pub light_tint: [f64; 2],
    /// Angular radius of the light, radians: shadow softness.
    pub light_spread: [f64; 2],
    /// Depth sensor models, one drawn per image.
    pub depth_models: Vec<DepthModel>,
    /// Depth noise at 1 m, metres `[min, max]` (times `depth_noise`).
    pub depth_sigma_1m: [f64; 2],
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            images: 100,
            seed: 0,
            multi_object: false,
            max_objects: 4,
            write_point_clouds: false,
            catalogue_size: None,
            camera_distance_m: [0.6, 1.2],
            tilt_deg: [0.0, 45.0],
            max_roll_deg: 5.0,
            centre_offset_px: 50.0,
            depth_noise: 1.0,
            depth_holes: true,
            threads: 0,
            object_scale: [1.0, 1.0],
            shapes: Variety::Cornell,
            tool_share: 0.0,
            object_looks: Variety::Cornell,
            distractors: [0, 0],
            clear_grasps: false,
            backgrounds: Variety::Cornell,
            busy_tables: 0.0,
            light_elevation_deg: [35.0, 85.0],
            ambient: [0.3, 0.6],
            exposure: [0.95, 1.12],
            light_tint: [-0.06, 0.06],
            light_spread: [0.02, 0.12],
            depth_models: vec![DepthModel::Kinect],
            depth_sigma_1m: [0.001, 0.003],
        }
    }
}

/// Where a range-valued variety setting may lie.
struct Bounds {
    name: &'static str,
    lo: f64,
    hi: f64,
}

const fn bounds(name: &'static str, lo: f64, hi: f64) -> Bounds {
    Bounds { name, lo, hi }
}

const OBJECT_SCALE: Bounds = bounds("object_scale", 0.2, 4.0);
const LIGHT_ELEVATION: Bounds = bounds("light_elevation_deg", 5.0, 90.0);
const AMBIENT: Bounds = bounds("ambient", 0.0, 0.95);
const EXPOSURE: Bounds = bounds("exposure", 0.2, 3.0);
const LIGHT_TINT: Bounds = bounds("light_tint", -0.5, 0.5);
const LIGHT_SPREAD: Bounds = bounds("light_spread", 0.0, 0.5);
const DEPTH_SIGMA: Bounds = bounds("depth_sigma_1m", 0.0, 0.05);
/// Most depth models to draw from.
const MAX_DEPTH_MODELS: usize = 8;

/// A synthetic data config that cannot be rendered; the message starts with the field's name.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SynthError {
    #[error("{name} must be 1..={max}, got {value}")]
    Count {
        name: &'static str,
        max: usize,
        value: usize,
    },
    #[error("catalogue_size must be at least 1")]
    CatalogueSize,
    #[error("{name} must satisfy {lo} <= min <= max <= {hi}, got {value:?}")]
    Range {
        name: &'static str,
        lo: f64,
        hi: f64,
        value: [f64; 2],
    },
    #[error("{name} must be 0..={hi}, got {value}")]
    Bound {
        name: &'static str,
        hi: f64,
        value: f64,
    },
    #[error("distractors must satisfy 0 <= min <= max <= {max}, got {value:?}")]
    Distractors { max: usize, value: [usize; 2] },
    #[error("depth_models must name 1..={max} models, got {count}")]
    DepthModels { max: usize, count: usize },
}

fn check_range(name: &'static str, r: [f64; 2], lo: f64, hi: f64) -> Result<(), SynthError> {
    if r.iter().all(|v| v.is_finite()) && lo <= r[0] && r[0] <= r[1] && r[1] <= hi {
        Ok(())
    } else {
        Err(SynthError::Range {
            name,
            lo,
            hi,
            value: r,
        })
    }
}

/// `value` inside `0..=hi`, else the error naming `name`.
fn check_bound(name: &'static str, value: f64, hi: f64) -> Result<(), SynthError> {
    if (0.0..=hi).contains(&value) {
        Ok(())
    } else {
        Err(SynthError::Bound { name, hi, value })
    }
}

impl SynthConfig {
    /// Checks every field; the message names the first bad one.
    pub fn validate(&self) -> Result<(), SynthError> {
        if self.images == 0 || self.images > MAX_IMAGES {
            return Err(SynthError::Count {
                name: "images",
                max: MAX_IMAGES,
                value: self.images,
            });
        }
        if self.max_objects == 0 || self.max_objects > MAX_OBJECTS {
            return Err(SynthError::Count {
                name: "max_objects",
                max: MAX_OBJECTS,
                value: self.max_objects,
            });
        }
        if self.catalogue_size == Some(0) {
            return Err(SynthError::CatalogueSize);
        }
        check_range("camera_distance_m", self.camera_distance_m, 0.3, 3.0)?;
        check_range("tilt_deg", self.tilt_deg, 0.0, 60.0)?;
        check_bound("max_roll_deg", self.max_roll_deg, 30.0)?;
        check_bound("centre_offset_px", self.centre_offset_px, 200.0)?;
        check_bound("depth_noise", self.depth_noise, 10.0)?;
        check_bound("tool_share", self.tool_share, 1.0)?;
        check_bound("busy_tables", self.busy_tables, 1.0)?;
        for (b, r) in self.variety_ranges() {
            check_range(b.name, r, b.lo, b.hi)?;
        }
        let [d0, d1] = self.distractors;
        if d0 > d1 || d1 > MAX_DISTRACTORS {
            return Err(SynthError::Distractors {
                max: MAX_DISTRACTORS,
                value: self.distractors,
            });
        }
        if self.depth_models.is_empty() || self.depth_models.len() > MAX_DEPTH_MODELS {
            return Err(SynthError::DepthModels {
                max: MAX_DEPTH_MODELS,
                count: self.depth_models.len(),
            });
        }
        Ok(())
    }

    /// The range-valued variety settings with their bounds.
    fn variety_ranges(&self) -> [(Bounds, [f64; 2]); 7] {
        [
            (OBJECT_SCALE, self.object_scale),
            (LIGHT_ELEVATION, self.light_elevation_deg),
            (AMBIENT, self.ambient),
            (EXPOSURE, self.exposure),
            (LIGHT_TINT, self.light_tint),
            (LIGHT_SPREAD, self.light_spread),
            (DEPTH_SIGMA, self.depth_sigma_1m),
        ]
    }

    /// Whether catalogue objects differ from the Cornell-like ones (and need their own stream).
    fn varies_objects(&self) -> bool {
        self.object_scale != [1.0, 1.0]
            || self.shapes != Variety::Cornell
            || self.tool_share > 0.0
            || self.object_looks != Variety::Cornell
    }

    /// The config with every field forced into range, so rendering never panics on a bad one.
    fn sanitized(&self) -> Self {
        let clamp_range = |r: [f64; 2], lo: f64, hi: f64, default: [f64; 2]| {
            if r.iter().all(|v| v.is_finite()) {
                let a = r[0].clamp(lo, hi);
                [a, r[1].clamp(a, hi)]
            } else {
                default
            }
        };
        let d = Self::default();
        Self {
            images: self.images.clamp(1, MAX_IMAGES),
            max_objects: self.max_objects.clamp(1, MAX_OBJECTS),
            catalogue_size: self.catalogue_size.map(|n| n.max(1)),
            camera_distance_m: clamp_range(self.camera_distance_m, 0.3, 3.0, d.camera_distance_m),
            tilt_deg: clamp_range(self.tilt_deg, 0.0, 60.0, d.tilt_deg),
            max_roll_deg: if self.max_roll_deg.is_finite() {
                self.max_roll_deg.clamp(0.0, 30.0)
            } else {
                d.max_roll_deg
            },
            centre_offset_px: if self.centre_offset_px.is_finite() {
                self.centre_offset_px.clamp(0.0, 200.0)
            } else {
                d.centre_offset_px
            },
            depth_noise: if self.depth_noise.is_finite() {
                self.depth_noise.clamp(0.0, 10.0)
            } else {
                d.depth_noise
            },
            tool_share: if self.tool_share.is_finite() {
                self.tool_share.clamp(0.0, 1.0)
            } else {
                d.tool_share
            },
            busy_tables: if self.busy_tables.is_finite() {
                self.busy_tables.clamp(0.0, 1.0)
            } else {
                d.busy_tables
            },
            object_scale: clamp_range(
                self.object_scale,
                OBJECT_SCALE.lo,
                OBJECT_SCALE.hi,
                d.object_scale,
            ),
            light_elevation_deg: clamp_range(
                self.light_elevation_deg,
                LIGHT_ELEVATION.lo,
                LIGHT_ELEVATION.hi,
                d.light_elevation_deg,
            ),
            ambient: clamp_range(self.ambient, AMBIENT.lo, AMBIENT.hi, d.ambient),
            exposure: clamp_range(self.exposure, EXPOSURE.lo, EXPOSURE.hi, d.exposure),
            light_tint: clamp_range(self.light_tint, LIGHT_TINT.lo, LIGHT_TINT.hi, d.light_tint),
            light_spread: clamp_range(
                self.light_spread,
                LIGHT_SPREAD.lo,
                LIGHT_SPREAD.hi,
                d.light_spread,
            ),
            depth_sigma_1m: clamp_range(
                self.depth_sigma_1m,
                DEPTH_SIGMA.lo,
                DEPTH_SIGMA.hi,
                d.depth_sigma_1m,
            ),
            distractors: {
                let hi = self.distractors[1].min(MAX_DISTRACTORS);
                [self.distractors[0].min(hi), hi]
            },
            depth_models: if self.depth_models.is_empty() {
                d.depth_models
            } else {
                self.depth_models
                    .iter()
                    .copied()
                    .take(MAX_DEPTH_MODELS)
                    .collect()
            },
            ..self.clone()
        }
    }

    /// Number of distinct catalogue objects.
    pub fn catalogue_len(&self) -> usize {
        self.catalogue_size.unwrap_or(self.images / 4).max(1)
    }

    /// The catalogue object image `index` is about. Runs of consecutive images show one object, as
    /// Cornell's do; indices past `images` cycle through the catalogue.
    pub fn primary_object(&self, index: usize) -> usize {
        let n = self.catalogue_len();
        let images = self.images.max(1);
        if index < images {
            index * n / images
        } else {
            index % n
        }
    }
}

/// One object shown in a scene.
#[derive(Debug, Clone)]
pub struct SceneObject {
    /// Index in the catalogue; the object map's object id.
    pub catalogue_id: usize,
    pub name: String,
    /// Pixel where the object's footprint centre is.
    pub centre: [f64; 2],
    /// Image bounding box of the solid, `[u0, v0, u1, v1]`.
    pub bbox: [f64; 4],
    pub positives: Vec<GraspRect>,
    /// For each positive, the image direction of the part it grasps across (`None`: a round part).
    pub positive_axes: Vec<Option<f64>>,
    pub negatives: Vec<GraspRect>,
}

/// A rendered scene with its labels.
#[derive(Debug, Clone)]
pub struct SynthScene {
    pub frame: RgbdFrame,
    /// All objects' positives, in object order.
    pub positives: Vec<GraspRect>,
    pub negatives: Vec<GraspRect>,
    /// The primary object (the one of `SynthConfig::primary_object`) is last, because Cornell's
    /// object-map readers keep the last line of an image.
    pub objects: Vec<SceneObject>,
    /// What each pixel shows: [`SURFACE_BACKGROUND`], [`SURFACE_TABLE`] or object `i` as
    /// `OBJECT_BASE + i`.
    pub surface: GrayImage,
}

impl SynthScene {
    /// Index into `objects` of what pixel (x, y) shows, if an object.
    pub fn object_at(&self, x: u32, y: u32) -> Option<usize> {
        let code = self.surface.get_pixel_checked(x, y)?.0[0];
        (code >= OBJECT_BASE).then(|| (code - OBJECT_BASE) as usize)
    }
}

/// What `generate` wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SynthSummary {
    pub images: usize,
    pub catalogue_objects: usize,
    /// Objects over all images (more than `images` in multi-object sets).
    pub objects_shown: usize,
    pub positives: usize,
    pub negatives: usize,
}

/// RNG streams never shared between purposes: the catalogue's and each image attempt's, and what
/// the variety settings add to each.
const DOMAIN_CATALOGUE: u64 = 1;
const DOMAIN_IMAGE: u64 = 2;
const DOMAIN_CATALOGUE_VARIETY: u64 = 3;
const DOMAIN_IMAGE_VARIETY: u64 = 4;

fn rng_for(seed: u64, domain: u64, a: u64, b: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    for (chunk, word) in key.chunks_exact_mut(8).zip([seed, domain, a, b]) {
        chunk.copy_from_slice(&word.to_le_bytes());
    }
    ChaCha8Rng::from_seed(key)
}

fn catalogue_object(config: &SynthConfig, id: usize) -> CatalogueObject {
    let object = sample_object(
        id,
        &mut rng_for(config.seed, DOMAIN_CATALOGUE, id as u64, 0),
    );
    if !config.varies_objects() {
        return object;
    }
    let mut rng = rng_for(config.seed, DOMAIN_CATALOGUE_VARIETY, id as u64, 0);
    vary_object(object, config, &mut rng)
}

/// `count - 1` catalogue ids other than `primary`, after it.
fn with_others(primary: usize, n: usize, count: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    let mut ids = vec![primary];
    ids.extend(
        rand::seq::index::sample(rng, n - 1, count - 1)
            .into_iter()
            .map(|k| if k >= primary { k + 1 } else { k }),
    );
    ids
}

/// Catalogue ids for one scene, primary first. Distractors come from `variety`, the multi-object
/// draws from `rng` as they always did.
fn choose_objects(
    config: &SynthConfig,
    index: usize,
    rng: &mut ChaCha8Rng,
    variety: &mut ChaCha8Rng,
) -> Vec<usize> {
    let primary = config.primary_object(index);
    let n = config.catalogue_len();
    if !config.multi_object {
        let [lo, hi] = config.distractors;
        if hi == 0 || n == 1 {
            return vec![primary];
        }
        let count = 1 + variety.random_range(lo..=hi).min(n - 1);
        return with_others(primary, n, count, variety);
    }
    if n == 1 || config.max_objects == 1 {
        return vec![primary];
    }
    let count = rng.random_range(2..=config.max_objects).min(n);
    with_others(primary, n, count, rng)
}

/// Renders image `index` of the data set `config` describes. Deterministic in `(seed, index)` and
/// the config; a config that fails [`SynthConfig::validate`] is forced into range, never a panic.
pub fn render_scene(config: &SynthConfig, index: usize) -> SynthScene {
    let config = config.sanitized();
    let mut attempt = 0;
    loop {
        let mut rng = rng_for(config.seed, DOMAIN_IMAGE, index as u64, attempt);
        let mut variety = rng_for(config.seed, DOMAIN_IMAGE_VARIETY, index as u64, attempt);
        let ids = choose_objects(&config, index, &mut rng, &mut variety);
        let objects: Vec<CatalogueObject> = ids
            .iter()
            .map(|&id| catalogue_object(&config, id))
            .collect();
        let refs: Vec<&CatalogueObject> = objects.iter().collect();
        let mut scene = scene::sample_scene(&config, &refs, &mut rng, &mut variety);
        scene.objects.rotate_left(1);
        let ideal = render::render(&scene);
        let labels = labels::label_scene(&scene, &ideal.surface, &mut rng);
        attempt += 1;
        if labels.iter().any(|l| l.positives.is_empty()) && attempt < MAX_ATTEMPTS {
            continue;
        }
        let rgb = sensor::colour_image(&ideal, &scene.sensor);
        let depth = sensor::depth_image(&ideal, &scene, &mut rng);
        let surface = GrayImage::from_raw(camera::WIDTH, camera::HEIGHT, ideal.surface)
            .expect("buffer has width x height values");
        let objects: Vec<SceneObject> = scene
            .objects
            .iter()
            .zip(labels)
            .map(|(thing, l)| SceneObject {
                catalogue_id: thing.catalogue_id.unwrap_or(0),
                name: thing.shape.kind.name().to_owned(),
                centre: scene
                    .camera
                    .project(&thing.pose.position)
                    .unwrap_or([f64::NAN; 2]),
                bbox: thing.bbox,
                positives: l.positives,
                positive_axes: l.positive_axes,
                negatives: l.negatives,
            })
            .collect();
        return SynthScene {
            frame: RgbdFrame {
                rgb,
                depth,
                intrinsics: Some(Intrinsics::KINECT),
            },
            positives: objects
                .iter()
                .flat_map(|o| o.positives.iter().copied())
                .collect(),
            negatives: objects
                .iter()
                .flat_map(|o| o.negatives.iter().copied())
                .collect(),
            objects,
            surface,
        };
    }
}

/// What one written image adds to the object map and the summary.
struct Written {
    index: usize,
    /// (object id, name, positives) per object, in rectangle order.
    objects: Vec<(usize, String, usize)>,
    positives: usize,
    negatives: usize,
}

fn write_image(out: &Path, config: &SynthConfig, index: usize) -> Result<Written, DataError> {
    let scene = render_scene(config, index);
    write_record(
        out,
        &CornellRecord {
            number: (FIRST_NUMBER + index) as u32,
            frame: &scene.frame,
            positives: &scene.positives,
            negatives: &scene.negatives,
            write_point_cloud: config.write_point_clouds,
        },
    )?;
    Ok(Written {
        index,
        objects: scene
            .objects
            .iter()
            .map(|o| (o.catalogue_id, o.name.clone(), o.positives.len()))
            .collect(),
        positives: scene.positives.len(),
        negatives: scene.negatives.len(),
    })
}

/// Writes `config.images` scenes under `out` in Cornell's layout (`01/pcd0100r.png`, ...) and the
/// object map `out/cgd_objects.txt`, so object-wise folds work. `on_image` is called after each
/// image with the number written so far. Files of the same names are replaced.
pub fn generate(
    out: &Path,
    config: &SynthConfig,
    mut on_image: impl FnMut(usize),
) -> Result<SynthSummary, DataError> {
    config
        .validate()
        .map_err(|m| DataError::format(out, format!("bad synthetic data config: {m}")))?;
    std::fs::create_dir_all(out).map_err(|e| DataError::io(out, e))?;
    let threads = match config.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(config.images);
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut written: Vec<Option<Written>> = (0..config.images).map(|_| None).collect();
    let mut first_error: Option<(usize, DataError)> = None;
    std::thread::scope(|s| {
        let (tx, rx) = mpsc::channel();
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, stop) = (&next, &stop);
            s.spawn(move || loop {
                let index = next.fetch_add(1, Ordering::Relaxed);
                if index >= config.images || stop.load(Ordering::Relaxed) {
                    break;
                }
                let result = write_image(out, config, index).map_err(|e| (index, e));
                if tx.send(result).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        let mut done = 0;
        for result in rx {
            match result {
                Ok(w) => {
                    done += 1;
                    let i = w.index;
                    written[i] = Some(w);
                    on_image(done);
                }
                Err((index, e)) => {
                    stop.store(true, Ordering::Relaxed);
                    // Keep the lowest index's error, whichever thread saw it first.
                    if first_error.as_ref().is_none_or(|(i, _)| index < *i) {
                        first_error = Some((index, e));
                    }
                }
            }
        }
    });
    if let Some((_, e)) = first_error {
        return Err(e);
    }
    let mut summary = SynthSummary {
        images: config.images,
        catalogue_objects: config.catalogue_len(),
        ..SynthSummary::default()
    };
    let map_path = out.join(OBJECT_MAP);
    write_atomic(&map_path, |w| {
        for image in written.iter().flatten() {
            let number = (FIRST_NUMBER + image.index) as u32;
            for (id, name, rects) in &image.objects {
                write_object_map_lines(w, number, *id as u32, name, *rects)?;
            }
        }
        Ok(())
    })
    .map_err(|e| DataError::io(&map_path, e))?;
    for image in written.iter().flatten() {
        summary.objects_shown += image.objects.len();
        summary.positives += image.positives;
        summary.negatives += image.negatives;
    }
    tracing::info!(
        out = %out.display(),
        images = summary.images,
        folders = %format!("{}..{}", folder_of(FIRST_NUMBER as u32), folder_of((FIRST_NUMBER + config.images - 1) as u32)),
        positives = summary.positives,
        "wrote synthetic data set"
    );
    Ok(summary)
}

#[cfg(test)]
mod tests;
