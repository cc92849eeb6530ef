use anyhow::{Context, Result};
use clap::Args;
use grasp_detector::models::{BackendKind, ModelBundle, ModelConfig, ModelKind, Preset};
use grasp_detector::preprocess::{channel, ChannelStats};
use std::path::PathBuf;

#[derive(Args)]
pub struct ModelsArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Builds every preset (random weights) and prints its parameter count.
pub fn list(args: ModelsArgs) -> Result<()> {
    let device = BackendKind::Flex.device();
    let mut rows = Vec::new();
    for kind in ModelKind::ALL {
        for preset in Preset::ALL {
            let config = ModelConfig::preset(kind, preset);
            let params = config.init(&device).num_params();
            rows.push(serde_json::json!({
                "model": kind.name(),
                "preset": preset.name(),
                "input_size": config.input_size(),
                "parameters": params,
            }));
            if !args.json {
                println!(
                    "{:<18} {:<6} input {:>3}  {:>12} parameters ({:.2} M)",
                    kind.name(),
                    preset.name(),
                    config.input_size(),
                    params,
                    params as f64 / 1e6
                );
            }
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    }
    Ok(())
}

#[derive(Args)]
pub struct InitArgs {
    /// Network to build.
    #[arg(long)]
    pub model: ModelKind,
    /// Size preset.
    #[arg(long, default_value = "small")]
    pub preset: Preset,
    /// Seed of the random weights.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output bundle file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Writes a bundle with random weights and neutral input statistics (for benchmarks and tests).
pub fn init(args: InitArgs) -> Result<()> {
    let device = BackendKind::Flex.device();
    device.seed(args.seed);
    let mut bundle = ModelBundle::new(
        ModelConfig::preset(args.model, args.preset),
        ChannelStats::identity(channel::COUNT),
        &device,
    )?;
    bundle.header.description = format!(
        "{} {} with random weights (seed {}), untrained",
        args.model,
        args.preset.name(),
        args.seed
    );
    bundle
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{} ({} parameters) -> {}",
        bundle.header.description,
        bundle.model.num_params(),
        args.out.display()
    );
    Ok(())
}

#[derive(Args)]
pub struct AverageArgs {
    /// Bundles of one network (the same config and input statistics), e.g. runs fine-tuned from
    /// one start.
    #[arg(required = true, num_args = 2..)]
    pub bundles: Vec<PathBuf>,
    /// Output bundle file.
    #[arg(long)]
    pub out: PathBuf,
}

/// Writes the mean of the bundles' weights and batch-norm statistics (a uniform model soup).
pub fn average(args: AverageArgs) -> Result<()> {
    let device = BackendKind::Flex.device();
    let bundles = args
        .bundles
        .iter()
        .map(|p| ModelBundle::load(p, None, &device).with_context(|| p.display().to_string()))
        .collect::<Result<Vec<_>>>()?;
    let names: Vec<String> = args
        .bundles
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let mean = grasp_detector::train::average::average(bundles, &names)?;
    mean.save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("{} -> {}", mean.header.description, args.out.display());
    Ok(())
}
