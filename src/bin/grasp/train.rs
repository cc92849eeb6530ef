use crate::args::{SplitArgs, TrainConfigArgs};
use anyhow::{Context, Result};
use clap::Args;
use grasp_detector::data::{open_dataset, part_indices, Part};
use grasp_detector::eval::test_indices;
use grasp_detector::proposals::ProposalMode;
use grasp_detector::train::{Frames, Progress, TrainDevice, Trainer};
use std::path::PathBuf;

#[derive(Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub what: TrainConfigArgs,
    /// Data set folder (Cornell, Cornell crops or Jacquard layout); repeat to train on several.
    /// A Cornell-crops set trains on its protocol's training objects and validates on its
    /// validation objects (object id % 5 == 1); its test objects (id % 5 == 0) are never loaded.
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Data set scored every epoch for validation (every image); repeatable.
    #[arg(long)]
    pub val_data: Vec<PathBuf>,
    /// Output folder: checkpoint, curves, final model.bpk.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from the checkpoint in `--out`.
    #[arg(long)]
    pub resume: bool,
    /// Where the training steps run: `flex` (CPU), `ndarray` (CPU), `wgpu` or `cuda` (GPU; the
    /// build needs `--features wgpu` or `--features cuda`).
    #[arg(long, default_value = "flex", value_parser = crate::args::parse_device)]
    pub device: TrainDevice,
    /// Hold out one fold of each `--data` set (not Cornell crops) for validation.
    #[command(flatten)]
    pub split: SplitArgs,
}

pub fn run(args: TrainArgs) -> Result<()> {
    let config = args.what.config()?;
    let choice = args.split.choice()?;
    let bar = indicatif::ProgressBar::new_spinner();
    let mut train = Frames::new();
    let mut val = Frames::new();
    for dir in &args.data {
        let data = open_dataset(dir)?;
        let (train_idx, val_idx) = if data.kind() == "cornell_crops" {
            (
                part_indices(data.as_ref(), Part::Train)?,
                part_indices(data.as_ref(), Part::Val)?,
            )
        } else {
            match &choice {
                Some(c) => {
                    let val = test_indices(data.as_ref(), Some(c))?;
                    let train: Vec<usize> = (0..data.len()).filter(|i| !val.contains(i)).collect();
                    (train, val)
                }
                None => ((0..data.len()).collect(), Vec::new()),
            }
        };
        bar.set_message(format!(
            "{}: loading {} training and {} validation images",
            dir.display(),
            train_idx.len(),
            val_idx.len()
        ));
        let context = || format!("loading {}", dir.display());
        train.append(Frames::load_for_training(data.as_ref(), &train_idx).with_context(context)?);
        val.append(Frames::load(data.as_ref(), &val_idx).with_context(context)?);
    }
    for dir in &args.val_data {
        let data = open_dataset(dir)?;
        let all: Vec<usize> = (0..data.len()).collect();
        val.append(
            Frames::load(data.as_ref(), &all)
                .with_context(|| format!("loading {}", dir.display()))?,
        );
    }
    if config.frame_proposals == ProposalMode::DepthSegment {
        bar.set_message("finding the objects in the depth");
        train.look_at_objects(&config.augment, config.frame_crop_depth);
        val.look_at_objects(&config.augment, config.frame_crop_depth);
    }
    bar.finish_and_clear();
    tracing::info!(
        "training on {} images ({} with depth), validating on {}",
        train.len(),
        train.with_depth(),
        val.len()
    );
    let trainer = Trainer {
        config: config.clone(),
        out: args.out.clone(),
        train: &train,
        val: (!val.is_empty()).then_some(&val),
        stop_after: None,
        device: args.device,
    };
    // Counted in samples, so that the rate shown is samples per second.
    let samples = train.len() as u64;
    let batch_size = config.batch_size as u64;
    let bar = indicatif::ProgressBar::new(samples * config.epochs as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} epoch {msg} {per_sec:.1} samples eta {eta}",
        )
        .expect("valid template"),
    );
    let outcome = trainer.run(args.resume, |p| match p {
        Progress::Batch {
            epoch, batch, loss, ..
        } => {
            let done = ((batch as u64 + 1) * batch_size).min(samples);
            bar.set_position(epoch as u64 * samples + done);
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
