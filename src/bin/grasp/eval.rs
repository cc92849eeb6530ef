use crate::args::{DetectorArgs, PartArgs, SplitArgs};
use anyhow::Result;
use clap::Args;
use grasp_detector::data::{open_dataset, part_indices, Part, SplitKind};
use grasp_detector::detector::DetectorConfig;
use grasp_detector::eval::{evaluate, test_indices, EvalOptions, EvalReport, FoldChoice};
use grasp_detector::proposals::ProposalMode;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// Data set folder (Cornell or Jacquard layout).
    #[arg(long)]
    pub data: PathBuf,
    #[command(flatten)]
    pub split: SplitArgs,
    #[command(flatten)]
    pub part: PartArgs,
    /// Also list every image's result (the JSON always has them).
    #[arg(long)]
    pub per_image: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The report with what it was a report of.
#[derive(Serialize)]
struct Output<'a> {
    model_file: PathBuf,
    model: &'static str,
    data: &'a PathBuf,
    dataset: &'static str,
    backend: &'static str,
    proposals: ProposalMode,
    crop_size: f64,
    crop_depth: f64,
    split: Option<FoldChoice>,
    part: Option<Part>,
    #[serde(flatten)]
    report: &'a EvalReport,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let split = args.split.choice()?;
    let data = open_dataset(&args.data)?;
    let indices = match args.part.part {
        Some(part) => part_indices(data.as_ref(), part)?,
        None => test_indices(data.as_ref(), split.as_ref())?,
    };
    let view = data.view();
    let detector = args
        .detector
        .detector_viewing(DetectorConfig::default().top_k, view)?;
    let bar = indicatif::ProgressBar::new(indices.len() as u64);
    let report = evaluate(
        &detector,
        data.as_ref(),
        &indices,
        &EvalOptions::default(),
        |done| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    let out = Output {
        model_file: args.detector.model_path(),
        model: detector.kind().name(),
        data: &args.data,
        dataset: data.kind(),
        backend: args.detector.backend.name(),
        proposals: detector.config().proposals.mode,
        crop_size: detector.config().proposals.crop_size,
        crop_depth: detector.config().proposals.crop_depth,
        split,
        part: args.part.part,
        report: &report,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print_table(&out, args.per_image);
    }
    Ok(())
}

fn print_table(o: &Output, per_image: bool) {
    let r = o.report;
    println!(
        "model     {} ({}), backend {}, proposals {}",
        o.model,
        o.model_file.display(),
        o.backend,
        match o.proposals {
            ProposalMode::Center => format!("center {} px", o.crop_size),
            ProposalMode::Full => "full frame".to_string(),
            ProposalMode::DepthSegment => format!("depth_segment (at least {} px)", o.crop_size),
        }
    );
    if o.crop_depth > 0.0 && o.proposals == ProposalMode::DepthSegment {
        println!("          (crops shrink beyond {} m)", o.crop_depth);
    }
    let images = match (&o.split, o.part) {
        (_, Some(part)) => format!("the protocol's {} objects", part.name()),
        (None, None) => "all images".to_string(),
        (Some(s), None) => format!(
            "test images of {}-wise fold {} of {} (seed {})",
            match s.kind {
                SplitKind::Image => "image",
                SplitKind::Object => "object",
            },
            s.fold,
            s.folds,
            s.seed
        ),
    };
    println!(
        "data      {} ({}), {images}: {} frames",
        o.data.display(),
        o.dataset,
        r.metric.frames
    );
    if r.without_positives > 0 {
        println!(
            "          {} frames have no positive rectangle (scored as failures)",
            r.without_positives
        );
    }
    if per_image {
        println!("image          x       y   width  height   angle  score  best IoU  ok");
        for i in &r.images {
            match &i.prediction {
                Some(p) => println!(
                    "{:<10} {:>6.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>6.3} {:>9.3}  {}",
                    i.name,
                    p.x,
                    p.y,
                    p.width,
                    p.height,
                    p.angle.to_degrees(),
                    i.score.unwrap_or(f32::NAN),
                    i.best_iou,
                    if i.success { "yes" } else { "no" }
                ),
                None => println!("{:<10} no grasp{:>50}", i.name, "no"),
            }
        }
    }
    let mut head = String::from("IoU >          ");
    let mut acc = String::from("accuracy (%)   ");
    let mut hits = String::from("successes      ");
    for t in &r.metric.thresholds {
        head += &format!("{:>7.2}", t.iou_threshold);
        acc += &format!("{:>7.1}", t.accuracy * 100.0);
        hits += &format!("{:>7}", t.successes);
    }
    println!("{head}\n{acc}\n{hits}");
    println!(
        "(top-ranked grasp; angle within {:.0} degrees of a positive rectangle)",
        r.metric.max_angle_deg
    );
    let m = r.mean_ms;
    println!(
        "speed     {:.2} fps from the files on disk: {:.1} ms a frame (load {:.1}, proposals {:.1}, \
         preprocess {:.1}, inference {:.1}, decode {:.1} ms)",
        r.frames_per_second, m.total, m.load, m.proposals, m.preprocess, m.inference, m.decode
    );
}
