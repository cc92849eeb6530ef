use crate::args::TrainConfigArgs;
use anyhow::Result;
use clap::Args;
use grasp_detector::data::{open_dataset, SplitKind};
use grasp_detector::train::cv::cross_validate;
use std::path::PathBuf;

#[derive(Args)]
pub struct CvArgs {
    #[command(flatten)]
    pub what: TrainConfigArgs,
    /// Data set folder (Cornell or Jacquard layout).
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, default_value = "object")]
    pub split: SplitKind,
    #[arg(long, default_value_t = 5)]
    pub folds: usize,
    /// Cross-validation tries, each with its own fold shuffle (the paper: five).
    #[arg(long, default_value_t = 1)]
    pub repeats: usize,
    /// Where each fold's training run is written.
    #[arg(long)]
    pub out: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: CvArgs) -> Result<()> {
    let config = args.what.config()?;
    let data = open_dataset(&args.data)?;
    let report = cross_validate(
        data.as_ref(),
        &config,
        args.split,
        args.folds,
        args.repeats,
        &args.out,
        |r| {
            if !args.json {
                println!(
                    "repeat {} fold {}: {}/{} held-out images succeed ({} training images)",
                    r.repeat, r.fold, r.successes[0], r.test_images, r.train_images
                );
            }
        },
    )?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "{} {}-fold cross-validation, {} repeat(s), accuracy at IoU 0.25: mean {:.1}%, median {:.1}%, best {:.1}%",
        config.model.kind(),
        args.folds,
        args.repeats,
        100.0 * report.mean,
        100.0 * report.median,
        100.0 * report.best
    );
    Ok(())
}
