//! `grasp bench --train`: the time of one training step (`train::train_step`, what `grasp train`
//! takes per batch) on a random batch, and, apart from it, the data pipeline's time per batch.

use crate::bench::{Times, Timing};
use anyhow::{bail, Context, Result};
use grasp_detector::data::synth::{render_scene, SynthConfig};
use grasp_detector::models::{ModelConfig, ModelKind, ModelTensors, Preset, INPUT_CHANNELS};
use grasp_detector::preprocess::Augmenter;
use grasp_detector::train::loss::{self, Targets};
use grasp_detector::train::{
    input_statistics, optimizer, prepare_batch, random_batch, train_step, Batch, Frames,
    TrainConfig, TrainDevice,
};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What a training bench runs besides the network.
pub struct TrainSetup<'a> {
    pub batch_size: usize,
    /// Overrides the preset's input side.
    pub input_size: Option<usize>,
    /// A training config (or a folder of `<kind>.stage1.json`) whose optimiser, clipping, truths
    /// and augmentation apply; none: the first paper's.
    pub recipe: Option<&'a Path>,
    /// Write the timed batch, its targets and the outputs at initialisation here.
    pub dump: Option<&'a Path>,
    /// Also time the data pipeline on one batch of synthetic frames.
    pub pipeline: bool,
    /// Where the steps run.
    pub device: TrainDevice,
}

/// The data pipeline's share, measured on its own (never overlapped with a step).
#[derive(Debug, Serialize)]
pub struct PipelineRow {
    /// Synthetic 640x480 RGB-D frames (`grasp synth`'s default scenes), one batch of them.
    pub frames: usize,
    /// Once per frame when a run loads it (`Frames::push`: depth holes filled).
    pub prepare_frame_ms: f64,
    /// Per batch, every epoch (`train::prepare_batch`: augmentation with its crop and resize,
    /// standardisation, lighting, depth dropout, targets).
    pub batch: Times,
}

/// One training step of a network preset.
#[derive(Debug, Serialize)]
pub struct TrainBenchRow {
    pub mode: &'static str,
    pub model: &'static str,
    pub preset: &'static str,
    pub backend: String,
    pub threads: usize,
    pub input_size: usize,
    pub batch_size: usize,
    /// `[batch, 7, n, n]`.
    pub input_shape: [usize; 4],
    pub parameters: usize,
    /// The recipe the training settings came from (none: the first paper's).
    pub recipe: Option<PathBuf>,
    /// The settings the step ran with (its model is the preset at `input_size`).
    pub train: TrainConfig,
    pub learning_rate: f64,
    /// The loss at initialisation on the timed batch (the outputs in `dump`).
    pub initial_loss: f64,
    /// The loss of the last timed step.
    pub final_loss: f64,
    /// Times the loss became non-finite and the weights and optimiser started again.
    pub restarts: usize,
    pub warmup: usize,
    pub warmup_seconds: f64,
    #[serde(flatten)]
    pub times: Times,
    pub pipeline: Option<PipelineRow>,
    /// Files written with `--dump` (raw little-endian f32), by name.
    pub dump: Option<Vec<DumpedArray>>,
    pub config: ModelConfig,
}

#[derive(Debug, Serialize)]
pub struct DumpedArray {
    pub name: String,
    pub path: PathBuf,
    pub shape: Vec<usize>,
}

fn training_config(kind: ModelKind, preset: Preset, setup: &TrainSetup) -> Result<TrainConfig> {
    let mut model = ModelConfig::preset(kind, preset);
    if let Some(n) = setup.input_size {
        model.set_input_size(n);
    }
    let mut config = match setup.recipe {
        None => TrainConfig::paper(model.clone()),
        Some(p) => {
            let file = if p.is_dir() {
                p.join(format!("{}.stage1.json", kind.name()))
            } else {
                p.to_path_buf()
            };
            TrainConfig::read(&file).with_context(|| format!("recipe {}", file.display()))?
        }
    };
    if config.model.kind() != kind {
        bail!(
            "the recipe trains {}, not {}",
            config.model.kind().name(),
            kind.name()
        );
    }
    // Random weights of the preset: the recipe gives the settings, not the network.
    config.model = model;
    config.augment.output_size = config.model.input_size() as u32;
    config.batch_size = setup.batch_size;
    config.init_from = None;
    config.validate()?;
    Ok(config)
}

fn write_f32(dir: &Path, name: &str, data: &[f32], shape: Vec<usize>) -> Result<DumpedArray> {
    let path = dir.join(format!("{name}.f32"));
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    let tmp = dir.join(format!(".{name}.f32.tmp"));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    Ok(DumpedArray {
        name: name.into(),
        path,
        shape,
    })
}

fn values(t: burn::prelude::Tensor<2>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float tensor")
}

/// The batch, its targets and the network's outputs at initialisation, as raw files.
fn dump(dir: &Path, batch: &Batch, outputs: &ModelTensors) -> Result<Vec<DumpedArray>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (n, side) = (batch.len, batch.side);
    let mut out = vec![write_f32(
        dir,
        "input",
        &batch.input,
        vec![n, INPUT_CHANNELS, side, side],
    )?];
    match &batch.targets {
        Targets::Grid {
            confidence,
            rects,
            mask,
            cells,
        } => {
            out.push(write_f32(dir, "t_confidence", confidence, vec![n, *cells])?);
            out.push(write_f32(dir, "t_rects", rects, vec![n, *cells, 6])?);
            out.push(write_f32(dir, "t_mask", mask, vec![n, *cells, 1])?);
        }
        Targets::Regression { values, truths } => {
            out.push(write_f32(dir, "t_values", values, vec![n, *truths, 6])?);
        }
        Targets::Affordance { onehot, side } => {
            out.push(write_f32(
                dir,
                "t_onehot",
                onehot,
                vec![n, 2, *side, *side],
            )?);
        }
    }
    match outputs {
        ModelTensors::Grid(c, r) => {
            let dims = r.dims();
            out.push(write_f32(
                dir,
                "out_confidence",
                &values(c.clone()),
                c.dims().to_vec(),
            )?);
            out.push(write_f32(
                dir,
                "out_rects",
                &values(r.clone().flatten(1, 2)),
                dims.to_vec(),
            )?);
        }
        ModelTensors::Regression(v) => {
            out.push(write_f32(
                dir,
                "out_values",
                &values(v.clone()),
                v.dims().to_vec(),
            )?);
        }
        ModelTensors::Affordance(l) => {
            let dims = l.dims();
            out.push(write_f32(
                dir,
                "out_logits",
                &values(l.clone().flatten(1, 3)),
                dims.to_vec(),
            )?);
        }
    }
    Ok(out)
}

/// `config`'s data pipeline on `frames` synthetic frames: their one-time preparation, then each
/// batch of an epoch as `prepare_batch` builds it.
fn time_pipeline(config: &TrainConfig, timing: &Timing, seed: u64) -> PipelineRow {
    let synth = SynthConfig {
        seed,
        ..SynthConfig::default()
    };
    let scenes: Vec<_> = (0..config.batch_size)
        .map(|i| render_scene(&synth, i))
        .collect();
    let mut frames = Frames::new();
    let started = Instant::now();
    for (i, s) in scenes.into_iter().enumerate() {
        frames.push(format!("synth{i}"), s.frame, s.positives);
    }
    let prepare_frame_ms = ms_since(started) / config.batch_size as f64;
    let augmenter = Augmenter::new(
        config.augment.clone(),
        input_statistics(&frames, &config.augment),
    )
    .expect("a validated config's augmentation");
    let chunk: Vec<usize> = (0..frames.len()).collect();
    // Each run another epoch: other augmentations, as training sees them.
    let mut epoch = 0;
    let mut once = || {
        epoch += 1;
        let t = Instant::now();
        std::hint::black_box(prepare_batch(config, &augmenter, &frames, &chunk, epoch, 0));
        ms_since(t)
    };
    let samples = timed(&mut once, timing).1;
    PipelineRow {
        frames: frames.len(),
        prepare_frame_ms,
        batch: Times::of(samples),
    }
}

/// Untimed runs (at least `warmup`, for at least `warmup_seconds`), then the timed ones; `f`
/// runs once and returns the milliseconds of what it times.
fn timed(f: &mut impl FnMut() -> f64, timing: &Timing) -> (usize, Vec<f64>) {
    let warming = Instant::now();
    let mut warm = 0;
    while warm < timing.warmup || warming.elapsed().as_secs_f64() < timing.warmup_seconds {
        f();
        warm += 1;
    }
    let budget = (timing.max_seconds > 0.0).then(|| Duration::from_secs_f64(timing.max_seconds));
    let start = Instant::now();
    let mut samples = Vec::with_capacity(timing.runs);
    for _ in 0..timing.runs.max(1) {
        samples.push(f());
        if budget.is_some_and(|b| samples.len() >= 3 && start.elapsed() >= b) {
            break;
        }
    }
    (warm, samples)
}

/// Fresh starts a bench allows before a diverging network is an error.
const MAX_RESTARTS: usize = 100;

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Builds the preset with random weights and times `train_step` on one random batch (the same
/// batch every step; only the clone of its inputs is left out of the time).
pub fn measure(
    kind: ModelKind,
    preset: Preset,
    setup: &TrainSetup,
    timing: &Timing,
    seed: u64,
) -> Result<TrainBenchRow> {
    let config = training_config(kind, preset, setup)?;
    let device = setup.device.burn_device()?.autodiff();
    // The preset's random weights, the same each time: the start, and any start again.
    let fresh_model = || {
        device.seed(seed);
        config.model.init(&device)
    };
    let model = fresh_model();
    let parameters = model.num_params();
    let mut optim = optimizer(&config);
    let lr = config.learning_rate_at(0);
    let batch = random_batch(&config, seed);
    let side = batch.side;
    let shape = [batch.len, INPUT_CHANNELS, side, side];

    // The loss at initialisation, from outputs that are kept (dropout draws masks each pass).
    let x = burn::prelude::Tensor::<4>::from_data(
        burn::prelude::TensorData::new(batch.input.clone(), shape),
        &device,
    );
    let outputs = model.forward_tensor(x);
    let dumped = match setup.dump {
        Some(dir) => Some(dump(dir, &batch, &outputs)?),
        None => None,
    };
    let initial_loss = f64::from(loss::loss(outputs, &batch.targets, &device).into_scalar::<f32>());

    let mut final_loss = f64::NAN;
    let mut failed = None;
    let mut sync_failed = None;
    let mut restarts = 0;
    let mut slot = Some(model);
    let mut one_step = || loop {
        let Some(m) = slot.take() else {
            return 0.0;
        };
        // The copy of the inputs is left out of the time: training moves its fresh batch in.
        let b = Batch {
            input: batch.input.clone(),
            len: batch.len,
            side,
            targets: batch.targets.clone(),
        };
        let t = Instant::now();
        let step = train_step(m, &mut optim, lr, b, &device);
        // A GPU runs the update after the call returns: the step ends when it has run.
        if let Err(e) = device.sync() {
            sync_failed = Some(format!("{e:?}"));
        }
        let ms = ms_since(t);
        match step {
            Ok((m, loss)) => {
                final_loss = loss;
                slot = Some(m);
                return ms;
            }
            // The same batch over and over can drive a network's loss to infinity; the step
            // costs the same from the start again, so start again and time a finite step.
            Err(_) if restarts < MAX_RESTARTS => {
                restarts += 1;
                slot = Some(fresh_model());
                optim = optimizer(&config);
            }
            Err(e) => {
                failed = Some(e.0);
                return ms;
            }
        }
    };
    let (warm, samples) = timed(&mut one_step, timing);
    if let Some(l) = failed {
        bail!("the loss became {l} on a random batch, {restarts} times from the start");
    }
    if let Some(e) = sync_failed {
        bail!("{}: the device failed: {e}", setup.device.name());
    }
    let pipeline = setup.pipeline.then(|| time_pipeline(&config, timing, seed));
    Ok(TrainBenchRow {
        mode: "train",
        model: kind.name(),
        preset: preset.name(),
        backend: format!("{}-autodiff", setup.device.name()),
        threads: rayon::current_num_threads(),
        input_size: side,
        batch_size: batch.len,
        input_shape: shape,
        parameters,
        recipe: setup.recipe.map(Path::to_path_buf),
        learning_rate: lr,
        initial_loss,
        final_loss,
        restarts,
        warmup: warm,
        warmup_seconds: timing.warmup_seconds,
        times: Times::of(samples),
        pipeline,
        dump: dumped,
        config: config.model.clone(),
        train: config,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::prelude::{Tensor, TensorData};

    fn read(d: &DumpedArray) -> Vec<f32> {
        let bytes = std::fs::read(&d.path).unwrap();
        assert_eq!(
            bytes.len(),
            d.shape.iter().product::<usize>() * 4,
            "{}",
            d.name
        );
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect()
    }

    #[test]
    fn tiny_steps_and_their_dump_give_the_initial_loss_back() {
        let dir = tempfile::tempdir().unwrap();
        let timing = Timing {
            warmup: 1,
            warmup_seconds: 0.0,
            runs: 2,
            max_seconds: 0.0,
        };
        for kind in ModelKind::ALL {
            let out = dir.path().join(kind.name());
            let setup = TrainSetup {
                batch_size: 2,
                input_size: None,
                recipe: None,
                dump: Some(&out),
                pipeline: kind == ModelKind::Graspnet,
                device: TrainDevice::Flex,
            };
            let row = measure(kind, Preset::Tiny, &setup, &timing, 1).unwrap();
            assert_eq!(
                (row.times.runs, row.warmup, row.times.samples_ms.len()),
                (2, 1, 2)
            );
            assert_eq!(row.input_shape, [2, 7, 64, 64]);
            assert!(row.initial_loss.is_finite() && row.initial_loss > 0.0);
            assert!(row.final_loss.is_finite());
            assert_eq!(row.pipeline.is_some(), kind == ModelKind::Graspnet);
            // The dumped outputs and targets, read back, give the loss the bench reported.
            let files = row.dump.as_ref().unwrap();
            let get = |name: &str| files.iter().find(|d| d.name == name).unwrap();
            let device = burn::tensor::Device::flex();
            let t = |name: &str| TensorData::new(read(get(name)), get(name).shape.clone());
            let outputs = match kind {
                ModelKind::ResnetGrid => ModelTensors::Grid(
                    Tensor::from_data(t("out_confidence"), &device),
                    Tensor::from_data(t("out_rects"), &device),
                ),
                ModelKind::Graspnet => {
                    ModelTensors::Affordance(Tensor::from_data(t("out_logits"), &device))
                }
                _ => ModelTensors::Regression(Tensor::from_data(t("out_values"), &device)),
            };
            let again = loss::loss(outputs, &random_batch(&row.train, 1).targets, &device);
            let again = f64::from(again.into_scalar::<f32>());
            assert!(
                (again - row.initial_loss).abs() <= 1e-5 * row.initial_loss,
                "{}: {again} against {}",
                kind.name(),
                row.initial_loss
            );
            assert_eq!(read(get("input")), random_batch(&row.train, 1).input);
        }
    }

    #[test]
    fn a_diverging_network_starts_again_and_is_still_timed() {
        let dir = tempfile::tempdir().unwrap();
        let recipe = dir.path().join("diverge.json");
        let config = TrainConfig {
            learning_rate: 1e12,
            gradient_clip_norm: None,
            ..TrainConfig::paper(ModelConfig::preset(ModelKind::ResnetGrid, Preset::Tiny))
        };
        std::fs::write(&recipe, serde_json::to_string(&config).unwrap()).unwrap();
        let timing = Timing {
            warmup: 0,
            warmup_seconds: 0.0,
            runs: 4,
            max_seconds: 0.0,
        };
        let setup = TrainSetup {
            batch_size: 2,
            input_size: None,
            recipe: Some(&recipe),
            dump: None,
            pipeline: false,
            device: TrainDevice::Flex,
        };
        let row = measure(ModelKind::ResnetGrid, Preset::Tiny, &setup, &timing, 1).unwrap();
        assert!(row.restarts > 0, "a learning rate of 1e12 did not diverge");
        assert_eq!(row.times.samples_ms.len(), 4);
        assert!(row.times.samples_ms.iter().all(|&ms| ms > 0.0));
        assert!(row.final_loss.is_finite());
    }
}
