//! `grasp`: offline tools of grasp_detector: synthetic data, data sets, models, detection.

mod args;
mod bench;
mod bench_train;
mod cv;
mod dataset;
mod detect;
mod eval;
mod models;
mod synth;
mod train;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "grasp",
    version,
    about = "Grasp detection tools: data sets, synthetic scenes"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a synthetic table-top data set in Cornell's format.
    Synth(synth::SynthArgs),
    /// Draw one image of a data set with its labelled rectangles.
    Show(dataset::ShowArgs),
    /// Inspect a data set.
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Detect grasps in one RGB-D frame and draw them.
    Detect(detect::DetectArgs),
    /// List every network preset with its parameter count.
    Models(models::ModelsArgs),
    /// Write a bundle with random weights (for benchmarks and tests).
    Init(models::InitArgs),
    /// Write the mean of bundles of one network (weights and batch-norm statistics: a model soup).
    Average(models::AverageArgs),
    /// Rectangle-metric accuracy and speed of a model on a data set.
    Eval(eval::EvalArgs),
    /// Train a network (the papers' losses, SGD with Nesterov momentum, on-line augmentation).
    Train(train::TrainArgs),
    /// Cross-validate: train and score every fold, report mean, median and best (Table I).
    Cv(cv::CvArgs),
    /// Single-frame latency of network presets (random weights, folded), with their configs;
    /// `--train`: one training step's time.
    Bench(bench::BenchArgs),
}

fn main() -> std::process::ExitCode {
    grasp_kernels::retain_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Synth(args) => synth::run(args),
        Command::Show(args) => dataset::show(args),
        Command::Dataset(cmd) => dataset::run(cmd),
        Command::Detect(args) => detect::run(args),
        Command::Models(args) => models::list(args),
        Command::Init(args) => models::init(args),
        Command::Average(args) => models::average(args),
        Command::Eval(args) => eval::run(args),
        Command::Train(args) => train::run(args),
        Command::Cv(args) => cv::run(args),
        Command::Bench(args) => bench::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
