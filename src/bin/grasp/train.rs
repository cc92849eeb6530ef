use crate::args::{SplitArgs, TrainConfigArgs};
use anyhow::{Context, Result};
use clap::Args;
use grasp_detector::data::open_dataset;
use grasp_detector::eval::test_indices;
use grasp_detector::train::{Frames, Progress, Trainer};
use std::path::PathBuf;

#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub what: TrainConfigArgs,
    /// Data set folder (Cornell or Jacquard layout).
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder: checkpoint, curves, final model.bpk.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from the checkpoint in `--out`.
    #[arg(long)]
    pub resume: bool,
    /// Hold out one fold for validation.
    #[command(flatten)]
    pub split: SplitArgs,
}

pub fn run(args: TrainArgs) -> Result<()> {
    let config = args.what.config()?;
    let data = open_dataset(&args.data)?;
    let choice = args.split.choice()?;
    let (train_idx, val_idx) = match &choice {
        Some(c) => {
            let val = test_indices(data.as_ref(), Some(c))?;
            let train: Vec<usize> = (0..data.len()).filter(|i| !val.contains(i)).collect();
            (train, val)
        }
        None => ((0..data.len()).collect(), Vec::new()),
    };
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_message(format!("loading {} training images", train_idx.len()));
    let train = Frames::load(data.as_ref(), &train_idx).context("loading training images")?;
    let val = Frames::load(data.as_ref(), &val_idx).context("loading validation images")?;
    bar.finish_and_clear();
    let trainer = Trainer {
        config: config.clone(),
        out: args.out.clone(),
        train: &train,
        val: (!val.is_empty()).then_some(&val),
        stop_after: None,
    };
    let batches = train.len().div_ceil(config.batch_size) as u64;
    let bar = indicatif::ProgressBar::new(batches * config.epochs as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} epoch {msg} {per_sec} eta {eta}")
            .expect("valid template"),
    );
    let outcome = trainer.run(args.resume, |p| match p {
        Progress::Batch {
            epoch, batch, loss, ..
        } => {
            bar.set_position(epoch as u64 * batches + batch as u64 + 1);
            bar.set_message(format!("{}/{} loss {loss:.4}", epoch + 1, config.epochs));
        }
        Progress::Epoch(_) => {}
    })?;
    bar.finish_and_clear();
    println!("epoch  lr        train_loss  train_acc  val_loss  val_acc  seconds");
    for r in &outcome.history {
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
        println!(
            "{:>5}  {:<8.2e}  {:>10.4}  {:>9.3}  {:>8}  {:>7}  {:>7.1}",
            r.epoch + 1,
            r.learning_rate,
            r.train_loss,
            r.train_accuracy,
            opt(r.val_loss),
            opt(r.val_accuracy),
            r.seconds
        );
    }
    if let Some(m) = outcome.model {
        println!("model -> {}", m.display());
    }
    Ok(())
}
