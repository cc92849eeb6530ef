use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use grasp_detector::data::{object_ids, open_dataset, Folds, GraspDataset, Part};
use grasp_detector::files::save_png_atomic;
use grasp_detector::overlay::{depth_picture, draw_rect, RectStyle};
use grasp_detector::preprocess::{warp_rgb_nearest, AugmentConfig, Augmenter, ChannelStats};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeSet;
use std::path::PathBuf;

#[derive(Args)]
pub struct ShowArgs {
    /// Data set folder (Cornell or Jacquard layout).
    pub data: PathBuf,
    /// Image index in the data set's order (see `grasp dataset stats`).
    #[arg(long, default_value_t = 0)]
    pub index: usize,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw on the depth image instead of the colour image.
    #[arg(long)]
    pub depth: bool,
    /// Also draw the negative rectangles.
    #[arg(long)]
    pub negatives: bool,
    /// Show the training augmentation's geometric part (rotation, shifted crop, resize) drawn with
    /// this seed, rectangles moved with the pixels.
    #[arg(long, value_name = "SEED")]
    pub augment: Option<u64>,
}

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Print counts of images, rectangles, skipped rectangles, objects and fold sizes.
    Stats(StatsArgs),
}

#[derive(Args)]
pub struct StatsArgs {
    /// Data set folder (Cornell or Jacquard layout).
    pub data: PathBuf,
    /// Number of cross-validation folds to size.
    #[arg(long, default_value_t = 5)]
    pub folds: usize,
    /// Seed of the fold shuffle.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn show(args: ShowArgs) -> Result<()> {
    let data = open_dataset(&args.data)?;
    if args.index >= data.len() {
        bail!(
            "index {} is out of range: the data set has {} images",
            args.index,
            data.len()
        );
    }
    let sample = data.load(args.index)?;
    let mut img = if args.depth {
        depth_picture(&sample.frame.depth)
    } else {
        sample.frame.rgb.clone()
    };
    let (mut negatives, mut positives) = (sample.negatives.clone(), sample.positives.clone());
    if let Some(seed) = args.augment {
        let augmenter = Augmenter::new(AugmentConfig::default(), ChannelStats::identity(7))?;
        let warp = augmenter.sample_warp(
            img.width(),
            img.height(),
            &mut ChaCha8Rng::seed_from_u64(seed),
        );
        img = warp_rgb_nearest(&img, &warp);
        for r in negatives.iter_mut().chain(positives.iter_mut()) {
            *r = warp.rect_to_output(r);
        }
    }
    if args.negatives {
        for r in &negatives {
            draw_rect(&mut img, r, RectStyle::NEGATIVE);
        }
    }
    for r in &positives {
        draw_rect(&mut img, r, RectStyle::POSITIVE);
    }
    save_png_atomic(&img, &args.out).with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{}: {} positive, {} negative rectangles -> {}",
        sample.name,
        sample.positives.len(),
        sample.negatives.len(),
        args.out.display()
    );
    Ok(())
}

#[derive(Serialize)]
struct Stats {
    kind: &'static str,
    images: usize,
    positives: usize,
    negatives: usize,
    skipped_rectangles: usize,
    unreadable_images: Vec<String>,
    objects: Option<usize>,
    image_folds: Vec<usize>,
    object_folds: Option<Vec<usize>>,
    /// Images, frames and objects of each part of the object-wise protocol (numeric ids only).
    protocol: Option<Vec<PartStats>>,
    /// Images without depth.
    without_depth: usize,
}

#[derive(Serialize)]
struct PartStats {
    part: Part,
    images: usize,
    objects: usize,
}

pub fn run(cmd: DatasetCommand) -> Result<()> {
    let DatasetCommand::Stats(args) = cmd;
    let data = open_dataset(&args.data)?;
    let stats = stats(data.as_ref(), &args)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&stats)?);
        return Ok(());
    }
    println!("data set   {} ({})", args.data.display(), stats.kind);
    println!("images     {}", stats.images);
    println!("positives  {}", stats.positives);
    println!("negatives  {}", stats.negatives);
    println!(
        "skipped    {} rectangles with NaN corners",
        stats.skipped_rectangles
    );
    for name in &stats.unreadable_images {
        println!("unreadable {name}");
    }
    match stats.objects {
        Some(n) => println!("objects    {n}"),
        None => println!("objects    unknown (no object map): object-wise folds unavailable"),
    }
    println!("image-wise folds  {:?}", stats.image_folds);
    if let Some(f) = &stats.object_folds {
        println!("object-wise folds {f:?}");
    }
    println!("colour only {} images (no depth)", stats.without_depth);
    if let Some(parts) = &stats.protocol {
        let text: Vec<String> = parts
            .iter()
            .map(|p| {
                format!(
                    "{} {} images of {} objects",
                    p.part.name(),
                    p.images,
                    p.objects
                )
            })
            .collect();
        println!(
            "protocol (object id % 5: 0 test, 1 val) {}",
            text.join(", ")
        );
    }
    Ok(())
}

fn stats(data: &dyn GraspDataset, args: &StatsArgs) -> Result<Stats> {
    let (mut positives, mut negatives, mut skipped, mut without_depth) = (0, 0, 0, 0);
    let mut unreadable = Vec::new();
    let bar = indicatif::ProgressBar::new(data.len() as u64);
    for i in 0..data.len() {
        match data.load(i) {
            Ok(s) => {
                positives += s.positives.len();
                negatives += s.negatives.len();
                skipped += s.skipped_rects;
                without_depth += usize::from(!s.frame.has_depth());
            }
            Err(e) => {
                tracing::warn!("{e}");
                unreadable.push(data.name(i).to_owned());
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let k = args.folds.min(data.len());
    let ids = object_ids(data);
    let objects = ids
        .as_ref()
        .map(|ids| ids.iter().collect::<BTreeSet<_>>().len());
    let image_folds = if k >= 2 {
        Folds::image_wise(data.len(), k, args.seed)?.sizes()
    } else {
        Vec::new()
    };
    let object_folds = match &ids {
        Some(ids) => Folds::object_wise(ids, args.folds, args.seed)
            .map(|f| f.sizes())
            .map_err(|e| tracing::warn!("{e}"))
            .ok(),
        None => None,
    };
    let protocol = ids
        .as_ref()
        .filter(|ids| ids.iter().all(|id| Part::of_object(id).is_some()))
        .map(|ids| {
            Part::ALL
                .into_iter()
                .map(|part| {
                    let of_part: Vec<&String> = ids
                        .iter()
                        .filter(|id| Part::of_object(id) == Some(part))
                        .collect();
                    PartStats {
                        part,
                        images: of_part.len(),
                        objects: of_part.into_iter().collect::<BTreeSet<_>>().len(),
                    }
                })
                .collect()
        });
    Ok(Stats {
        kind: data.kind(),
        images: data.len(),
        positives,
        negatives,
        skipped_rectangles: skipped,
        unreadable_images: unreadable,
        objects,
        image_folds,
        object_folds,
        protocol,
        without_depth,
    })
}
