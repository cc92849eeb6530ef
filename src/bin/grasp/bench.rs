//! `grasp bench`: single-frame latency of a network preset (random weights, batch norms folded,
//! batch 1, a seven-channel `input_size`² input) on a CPU backend, with the config JSON so that
//! `bench/compare.py` can build the identical network in PyTorch and onnxruntime. With `--train`,
//! one training step instead (`bench_train.rs`).

use crate::bench_train::{self, TrainSetup};
use anyhow::{bail, Context, Result};
use clap::Args;
use grasp_detector::files::write_atomic;
use grasp_detector::models::fused::FusedModel;
use grasp_detector::models::{BackendKind, ModelConfig, ModelKind, Preset, INPUT_CHANNELS};
use serde::Serialize;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct BenchArgs {
    /// Network to measure (or `--all`).
    #[arg(long, required_unless_present = "all")]
    pub model: Option<ModelKind>,
    /// Size preset of `--model`.
    #[arg(long, default_value = "small")]
    pub preset: Preset,
    /// Every network at each of `--presets`.
    #[arg(long, conflicts_with = "model")]
    pub all: bool,
    /// Presets measured with `--all`.
    #[arg(long, value_delimiter = ',', default_value = "small,full")]
    pub presets: Vec<Preset>,
    /// Backend to run on: fused (our kernels), flex or ndarray (burn).
    #[arg(long, default_value = "fused")]
    pub backend: BackendKind,
    /// Threads of rayon's global pool, which burn-flex's kernels (and gemm) run on; 0: rayon's
    /// default (`RAYON_NUM_THREADS`, else one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Untimed runs before measuring.
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Untimed runs go on until at least this many seconds have passed: a fresh process runs
    /// its first tenth of a second up to twice as slow (seen on this 2-vCPU machine at one and
    /// two threads), and a node runs for hours.
    #[arg(long, default_value_t = 0.5)]
    pub warmup_seconds: f64,
    /// Timed runs.
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// Stop a network's timed runs after this many seconds (at least 3 runs are kept); 0: never.
    #[arg(long, default_value_t = 0.0)]
    pub max_seconds: f64,
    /// Seed of the random weights.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write the JSON to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Time one training step (what `grasp train` runs per batch: forward in training mode, the
    /// loss, backward, the SGD update) on a random batch, with autodiff on `--device`.
    #[arg(long)]
    pub train: bool,
    /// `--train`: where the steps run (`flex`, `ndarray`, `wgpu`, `cuda`; as `grasp train`).
    #[arg(long, default_value = "flex", value_parser = crate::args::parse_device)]
    pub device: grasp_detector::train::TrainDevice,
    /// `--train`: images per batch.
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    /// `--train`: the network's input side instead of the preset's.
    #[arg(long)]
    pub input_size: Option<usize>,
    /// `--train`: a training config whose optimiser, clipping, ground truths and augmentation
    /// apply (its network is replaced by the preset), or a folder of `<model>.stage1.json`
    /// (e.g. weights/recipes); without it, the first paper's settings.
    #[arg(long)]
    pub recipe: Option<PathBuf>,
    /// `--train`: also time the data pipeline's batch (augmentation, crop, resize, targets) on
    /// synthetic frames, apart from the step.
    #[arg(long)]
    pub pipeline: bool,
    /// `--train`: write the batch, its targets and the outputs at initialisation (raw f32) into
    /// this folder, one subfolder per network, for `bench/compare.py --train`.
    #[arg(long)]
    pub dump: Option<PathBuf>,
}

/// Latency of one network preset.
#[derive(Debug, Serialize)]
pub struct BenchRow {
    pub model: &'static str,
    pub preset: &'static str,
    pub backend: &'static str,
    /// Threads of rayon's global pool during the runs.
    pub threads: usize,
    pub input_size: usize,
    /// `[1, 7, n, n]`: what `GraspModel::forward` is given (it narrows to the channels it uses).
    pub input_shape: [usize; 4],
    /// Parameter count before folding, as `grasp models` prints it (burn counts batch norms'
    /// running mean and variance too).
    pub parameters: usize,
    /// Parameter count of the folded network that is timed.
    pub parameters_folded: usize,
    pub warmup: usize,
    pub warmup_seconds: f64,
    #[serde(flatten)]
    pub times: Times,
    /// The network's config (`ModelConfig`, tagged by `kind`).
    pub config: ModelConfig,
}

/// Timed runs in milliseconds, each one in order and their summary (one row's fields in the JSON).
#[derive(Debug, Serialize)]
pub struct Times {
    pub runs: usize,
    pub median_ms: f64,
    pub p10_ms: f64,
    pub p90_ms: f64,
    pub mean_ms: f64,
    pub min_ms: f64,
    pub samples_ms: Vec<f64>,
}

impl Times {
    pub fn of(samples: Vec<f64>) -> Self {
        let s = summarise(&samples);
        Self {
            runs: samples.len(),
            median_ms: s.median,
            p10_ms: s.p10,
            p90_ms: s.p90,
            mean_ms: s.mean,
            min_ms: s.min,
            samples_ms: samples,
        }
    }
}

/// Summary statistics of samples in milliseconds: median, 10th and 90th percentiles, mean, min.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub median: f64,
    pub p10: f64,
    pub p90: f64,
    pub mean: f64,
    pub min: f64,
}

/// The `q` quantile (0..=1) of sorted samples, linearly interpolated between neighbours.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of no samples");
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

pub fn summarise(samples_ms: &[f64]) -> Summary {
    let mut s = samples_ms.to_vec();
    s.sort_by(f64::total_cmp);
    Summary {
        median: quantile(&s, 0.5),
        p10: quantile(&s, 0.1),
        p90: quantile(&s, 0.9),
        mean: s.iter().sum::<f64>() / s.len() as f64,
        min: s[0],
    }
}

/// How many runs warm up and how many are timed.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// Untimed runs at least.
    pub warmup: usize,
    /// Untimed runs go on for at least this long.
    pub warmup_seconds: f64,
    pub runs: usize,
    /// Timed runs stop after this long (at least 3 are kept); 0: never.
    pub max_seconds: f64,
}

/// Builds the preset with random weights, folds it and times one frame's forward pass (through
/// the fused kernels compiled from it, or burn's `GraspModel::forward`).
pub fn measure(
    kind: ModelKind,
    preset: Preset,
    backend: BackendKind,
    timing: &Timing,
    seed: u64,
) -> BenchRow {
    let Timing {
        warmup,
        warmup_seconds,
        runs,
        max_seconds,
    } = *timing;
    let device = backend.device();
    device.seed(seed);
    let config = ModelConfig::preset(kind, preset);
    let side = config.input_size();
    let model = config.init(&device);
    let parameters = model.num_params();
    let model = model.fold();
    let parameters_folded = model.num_params();
    let input: Vec<f32> = (0..INPUT_CHANNELS * side * side)
        .map(|i| ((i * 7919) % 2003) as f32 / 1001.5 - 1.0)
        .collect();
    let fused = (backend == BackendKind::Fused).then(|| FusedModel::compile(&model));
    let forward = || match &fused {
        Some(f) => f.forward(&input, 1, side),
        None => model.forward(&input, 1, side, &device),
    };
    let warming = Instant::now();
    let mut warm_runs = 0;
    while warm_runs < warmup || warming.elapsed().as_secs_f64() < warmup_seconds {
        std::hint::black_box(forward());
        warm_runs += 1;
    }
    let budget = (max_seconds > 0.0).then(|| Duration::from_secs_f64(max_seconds));
    let start = Instant::now();
    let mut samples = Vec::with_capacity(runs);
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        std::hint::black_box(forward());
        samples.push(t.elapsed().as_secs_f64() * 1e3);
        if budget.is_some_and(|b| samples.len() >= 3 && start.elapsed() >= b) {
            break;
        }
    }
    BenchRow {
        model: kind.name(),
        preset: preset.name(),
        backend: backend.name(),
        threads: rayon::current_num_threads(),
        input_size: side,
        input_shape: [1, INPUT_CHANNELS, side, side],
        parameters,
        parameters_folded,
        warmup: warm_runs,
        warmup_seconds,
        times: Times::of(samples),
        config,
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    // Before anything touches rayon's global pool: it is built once, on first use.
    if args.threads > 0 {
        rayon::ThreadPoolBuilder::new()
            .num_threads(args.threads)
            .build_global()
            .context("setting up rayon's thread pool")?;
    }
    let jobs: Vec<(ModelKind, Preset)> = if args.all {
        args.presets
            .iter()
            .flat_map(|&p| ModelKind::ALL.into_iter().map(move |k| (k, p)))
            .collect()
    } else {
        match args.model {
            Some(k) => vec![(k, args.preset)],
            None => bail!("give --model KIND or --all"),
        }
    };
    let timing = Timing {
        warmup: args.warmup,
        warmup_seconds: args.warmup_seconds,
        runs: args.runs,
        max_seconds: args.max_seconds,
    };
    if args.train {
        return run_train(&args, &jobs, &timing);
    }
    let mut rows = Vec::new();
    for (kind, preset) in jobs {
        let row = measure(kind, preset, args.backend, &timing, args.seed);
        if !args.json {
            println!(
                "{:<18} {:<6} {:<7} {} threads  input {:>3}  median {:>8.2} ms  p10 {:>8.2}  p90 {:>8.2}  ({} runs, {} parameters)",
                row.model,
                row.preset,
                row.backend,
                row.threads,
                row.input_size,
                row.times.median_ms,
                row.times.p10_ms,
                row.times.p90_ms,
                row.times.runs,
                row.parameters
            );
        }
        rows.push(row);
    }
    emit(&args, &rows)
}

/// The rows as JSON: printed with `--json`, written (atomically) to `--out`.
fn emit(args: &BenchArgs, rows: &[impl Serialize]) -> Result<()> {
    let json = serde_json::to_string_pretty(rows)?;
    if args.json {
        println!("{json}");
    }
    if let Some(out) = &args.out {
        write_atomic(out, |w| w.write_all(json.as_bytes()))
            .with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

fn run_train(args: &BenchArgs, jobs: &[(ModelKind, Preset)], timing: &Timing) -> Result<()> {
    let mut rows = Vec::new();
    for &(kind, preset) in jobs {
        let dump = args
            .dump
            .as_ref()
            .map(|d| d.join(format!("{}_{}", kind.name(), preset.name())));
        let setup = TrainSetup {
            batch_size: args.batch_size,
            input_size: args.input_size,
            recipe: args.recipe.as_deref(),
            dump: dump.as_deref(),
            pipeline: args.pipeline,
            device: args.device,
        };
        let row = bench_train::measure(kind, preset, &setup, timing, args.seed)?;
        if !args.json {
            let pipeline = row.pipeline.as_ref().map_or(String::new(), |p| {
                format!("  data pipeline {:.2} ms/batch", p.batch.median_ms)
            });
            let restarts = match row.restarts {
                0 => String::new(),
                n => format!(", diverged and started again {n} times"),
            };
            println!(
                "{:<18} {:<6} train {} threads  batch {} x {:>3}²  step median {:>8.1} ms  p10 {:>8.1}  p90 {:>8.1}  ({} runs, loss {:.4} -> {:.4}{restarts}){pipeline}",
                row.model,
                row.preset,
                row.threads,
                row.batch_size,
                row.input_size,
                row.times.median_ms,
                row.times.p10_ms,
                row.times.p90_ms,
                row.times.runs,
                row.initial_loss,
                row.final_loss,
            );
        }
        rows.push(row);
    }
    emit(args, &rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let s = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&s, 0.5), 3.0);
        assert_eq!(quantile(&s, 0.0), 1.0);
        assert_eq!(quantile(&s, 1.0), 5.0);
        assert!((quantile(&s, 0.1) - 1.4).abs() < 1e-12);
        let sum = summarise(&[4.0, 1.0, 3.0, 2.0]);
        assert_eq!(sum.median, 2.5);
        assert_eq!(sum.min, 1.0);
        assert_eq!(sum.mean, 2.5);
    }

    #[test]
    fn tiny_preset_row_has_config_and_times() {
        let row = measure(
            ModelKind::Graspnet,
            Preset::Tiny,
            BackendKind::Flex,
            &Timing {
                warmup: 1,
                warmup_seconds: 0.0,
                runs: 3,
                max_seconds: 0.0,
            },
            0,
        );
        assert_eq!((row.times.runs, row.warmup), (3, 1));
        assert_eq!(row.input_shape, [1, 7, 64, 64]);
        assert!(row.times.p10_ms <= row.times.median_ms && row.times.median_ms <= row.times.p90_ms);
        assert_eq!(
            row.config,
            ModelConfig::preset(ModelKind::Graspnet, Preset::Tiny)
        );
        let json = serde_json::to_value(&row).unwrap();
        assert_eq!(json["config"]["kind"], "graspnet");
        assert!(row.parameters > row.parameters_folded / 2);
    }
}
