use anyhow::Result;
use clap::Args;
use grasp_detector::data::synth::{generate, SynthConfig};
use std::path::PathBuf;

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
    /// Single-object scenes: most pixels the object lands from the image centre, each axis.
    #[arg(long, default_value_t = 50.0)]
    pub centre_offset: f64,
    /// Camera to table distance, metres: MIN MAX.
    #[arg(long, num_args = 2, default_values_t = [0.6, 1.2])]
    pub camera_distance: Vec<f64>,
    /// Angle of the optical axis from straight down, degrees: MIN MAX.
    #[arg(long, num_args = 2, default_values_t = [0.0, 45.0])]
    pub tilt: Vec<f64>,
    /// Also write Cornell's PCD point clouds (about 10 MB per image).
    #[arg(long)]
    pub point_clouds: bool,
    /// Worker threads (0: all cores); the files do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

pub fn run(args: SynthArgs) -> Result<()> {
    let config = SynthConfig {
        images: args.images,
        seed: args.seed,
        multi_object: args.multi_object,
        max_objects: args.max_objects,
        write_point_clouds: args.point_clouds,
        catalogue_size: args.objects,
        centre_offset_px: args.centre_offset,
        camera_distance_m: [args.camera_distance[0], args.camera_distance[1]],
        tilt_deg: [args.tilt[0], args.tilt[1]],
        threads: args.threads,
        ..SynthConfig::default()
    };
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
