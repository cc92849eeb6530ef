//! `grasp synth`: the synthetic data set's command line, presets first, then any flag given.

use anyhow::Result;
use clap::{Args, ValueEnum};
use grasp_detector::data::synth::{generate, DepthModel, SynthConfig, Variety};
use std::path::PathBuf;

/// A preset or a palette: Cornell-like, widened for training, or held out of the widened ranges.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum VarietyArg {
    Cornell,
    Wide,
    Outside,
}

impl From<VarietyArg> for Variety {
    fn from(v: VarietyArg) -> Self {
        match v {
            VarietyArg::Cornell => Variety::Cornell,
            VarietyArg::Wide => Variety::Wide,
            VarietyArg::Outside => Variety::Outside,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum DepthModelArg {
    Kinect,
    Gaussian,
    Stereo,
    Tof,
}

impl From<DepthModelArg> for DepthModel {
    fn from(m: DepthModelArg) -> Self {
        match m {
            DepthModelArg::Kinect => DepthModel::Kinect,
            DepthModelArg::Gaussian => DepthModel::Gaussian,
            DepthModelArg::Stereo => DepthModel::Stereo,
            DepthModelArg::Tof => DepthModel::Tof,
        }
    }
}

#[derive(Args)]
pub struct SynthArgs {
    /// Output folder (Cornell layout: 01/pcd0100r.png, ..., and cgd_objects.txt).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of images.
    #[arg(long, default_value_t = 100)]
    pub images: usize,
    /// Seed: the same seed writes the same files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Several objects per scene instead of one.
    #[arg(long)]
    pub multi_object: bool,
    /// Most objects in a multi-object scene.
    #[arg(long, default_value_t = 4)]
    pub max_objects: usize,
    /// Distinct objects to draw scenes from (default: a quarter of the images).
    #[arg(long)]
    pub objects: Option<usize>,
    /// Preset for every setting below that is not given.
    ///
    /// cornell: the defaults shown with each flag.
    ///
    /// wide (a training distribution): object scale 0.6-1.8, wide shapes, looks and backgrounds,
    /// 0-3 distractors, camera 0.45-1.5 m, tilt 0-50 deg, roll 10 deg, centre offset 80 px, light
    /// elevation 25-89 deg, ambient 0.15-0.65, exposure 0.7-1.4, tint -0.15-0.15, light spread
    /// 0.01-0.2 rad, depth models kinect, gaussian and stereo, depth sigma 0.5-5 mm at 1 m, clear
    /// grasps.
    ///
    /// outside (held out of every wide range, for scoring): object scale 1.8-2.4, outside shapes
    /// (crosses, U shapes, stacks, dumbbells), looks (black, chrome, fluorescent, fine patterns,
    /// glare) and backgrounds (dark or vivid tables with fine checks, grids, stripes), 4-6
    /// distractors, camera 1.5-2.2 m, tilt 50-60 deg, roll 20 deg, centre offset 110 px, light
    /// elevation 10-25 deg, ambient 0.05-0.15, exposure 1.4-1.8, tint 0.15-0.3 (warm), light spread
    /// 0.2-0.35 rad, time-of-flight depth, depth sigma 5-10 mm at 1 m, clear grasps.
    #[arg(long, value_enum, default_value_t = VarietyArg::Cornell, verbatim_doc_comment)]
    pub variety: VarietyArg,
    /// Single-object scenes: most pixels the object lands from the image centre, each axis
    /// [default: 50].
    #[arg(long)]
    pub centre_offset: Option<f64>,
    /// Camera to table distance, metres: MIN MAX [default: 0.6 1.2].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub camera_distance: Option<Vec<f64>>,
    /// Angle of the optical axis from straight down, degrees: MIN MAX [default: 0 45].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub tilt: Option<Vec<f64>>,
    /// Largest roll about the optical axis, degrees either way [default: 5].
    #[arg(long)]
    pub max_roll: Option<f64>,
    /// Catalogue objects' size factor, MIN MAX, log-uniform and fixed per object; the camera backs
    /// off (within --camera-distance) until an object fits 40% of the frame width [default: 1 1].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub object_scale: Option<Vec<f64>>,
    /// Catalogue shapes: cornell; wide (a third balls, discs, cards, blocks); outside (only
    /// crosses, U shapes, stacks, dumbbells) [default: cornell].
    #[arg(long, value_enum)]
    pub shapes: Option<VarietyArg>,
    /// Share of catalogue objects drawn instead as household tools (hammers, pans, bottles: a
    /// graspable handle or body joined to a part too wide or tall to grasp), 0-1; under any shape
    /// set, outside included [default: 0].
    #[arg(long)]
    pub tool_share: Option<f64>,
    /// Catalogue objects' colours, patterns and gloss [default: cornell].
    #[arg(long, value_enum)]
    pub object_looks: Option<VarietyArg>,
    /// Table, floor and wall looks; wide and outside sometimes lay a mat on the table
    /// [default: cornell].
    #[arg(long, value_enum)]
    pub backgrounds: Option<VarietyArg>,
    /// Share of table tops and mats under wide backgrounds drawn busy (printed cloth, posters):
    /// coarse blotches, large dots or wood grain in a contrasting colour, 0-1 [default: 0].
    #[arg(long)]
    pub busy_tables: Option<f64>,
    /// Single-object scenes: other catalogue objects around the centred one, MIN MAX; they are
    /// labelled too, and no positive reaches onto another object [default: 0 0].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub distractors: Option<Vec<usize>>,
    /// Drop positives whose rectangle or fingers reach onto another object (multi-object scenes;
    /// scenes with distractors always do) [default: false].
    #[arg(long)]
    pub clear_grasps: Option<bool>,
    /// Light elevation above the table, degrees: MIN MAX [default: 35 85].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub light_elevation: Option<Vec<f64>>,
    /// Ambient share of the light (less: darker shadows): MIN MAX [default: 0.3 0.6].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub ambient: Option<Vec<f64>>,
    /// Brightness against the auto-exposure: MIN MAX [default: 0.95 1.12].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub exposure: Option<Vec<f64>>,
    /// Colour temperature t, the light being RGB (1+t, 1, 1-t), t > 0 warm: MIN MAX
    /// [default: -0.06 0.06].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"], allow_negative_numbers = true)]
    pub light_tint: Option<Vec<f64>>,
    /// Angular radius of the light, radians (more: softer shadows): MIN MAX [default: 0.02 0.12].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub light_spread: Option<Vec<f64>>,
    /// Depth models to draw one per image from, comma-separated [default: kinect].
    #[arg(long, value_enum, value_delimiter = ',')]
    pub depth_models: Option<Vec<DepthModelArg>>,
    /// Depth noise sigma at 1 m, metres: MIN MAX [default: 0.001 0.003].
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"])]
    pub depth_sigma: Option<Vec<f64>>,
    /// Factor on all depth noise; 0 gives exact depth [default: 1].
    #[arg(long)]
    pub depth_noise: Option<f64>,
    /// No depth holes (shadows, ragged edges, dropouts, blank-surface holes).
    #[arg(long)]
    pub no_depth_holes: bool,
    /// Also write Cornell's PCD point clouds (about 10 MB per image).
    #[arg(long)]
    pub point_clouds: bool,
    /// Worker threads (0: all cores); the files do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// `[MIN, MAX]` of a two-value flag (clap gives exactly two).
fn pair<T: Copy>(v: &[T]) -> [T; 2] {
    [v[0], v[1]]
}

impl SynthArgs {
    /// The preset, then every flag given on top of it.
    pub fn config(&self) -> SynthConfig {
        let mut c = SynthConfig {
            images: self.images,
            seed: self.seed,
            multi_object: self.multi_object,
            max_objects: self.max_objects,
            write_point_clouds: self.point_clouds,
            catalogue_size: self.objects,
            depth_holes: !self.no_depth_holes,
            threads: self.threads,
            ..SynthConfig::default()
        }
        .with_variety(self.variety.into());
        let set = |field: &mut [f64; 2], v: &Option<Vec<f64>>| {
            if let Some(v) = v {
                *field = pair(v);
            }
        };
        set(&mut c.camera_distance_m, &self.camera_distance);
        set(&mut c.tilt_deg, &self.tilt);
        set(&mut c.object_scale, &self.object_scale);
        set(&mut c.light_elevation_deg, &self.light_elevation);
        set(&mut c.ambient, &self.ambient);
        set(&mut c.exposure, &self.exposure);
        set(&mut c.light_tint, &self.light_tint);
        set(&mut c.light_spread, &self.light_spread);
        set(&mut c.depth_sigma_1m, &self.depth_sigma);
        if let Some(v) = self.centre_offset {
            c.centre_offset_px = v;
        }
        if let Some(v) = self.max_roll {
            c.max_roll_deg = v;
        }
        if let Some(v) = self.shapes {
            c.shapes = v.into();
        }
        if let Some(v) = self.tool_share {
            c.tool_share = v;
        }
        if let Some(v) = self.object_looks {
            c.object_looks = v.into();
        }
        if let Some(v) = self.backgrounds {
            c.backgrounds = v.into();
        }
        if let Some(v) = self.busy_tables {
            c.busy_tables = v;
        }
        if let Some(v) = &self.distractors {
            c.distractors = pair(v);
        }
        if let Some(v) = self.clear_grasps {
            c.clear_grasps = v;
        }
        if let Some(v) = &self.depth_models {
            c.depth_models = v.iter().map(|&m| m.into()).collect();
        }
        if let Some(v) = self.depth_noise {
            c.depth_noise = v;
        }
        c
    }
}

pub fn run(args: SynthArgs) -> Result<()> {
    let config = args.config();
    let bar = indicatif::ProgressBar::new(args.images as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} images {per_sec} eta {eta}")
            .expect("valid template"),
    );
    let summary = generate(&args.out, &config, |written| {
        bar.set_position(written as u64)
    })?;
    bar.finish_and_clear();
    println!(
        "{} images of {} objects ({} shown), {} positive and {} negative rectangles -> {}",
        summary.images,
        summary.catalogue_objects,
        summary.objects_shown,
        summary.positives,
        summary.negatives,
        args.out.display()
    );
    Ok(())
}
