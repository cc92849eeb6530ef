//! `grasp`: offline tools of grasp_detector: synthetic data, data set inspection.

mod dataset;
mod synth;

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
}

fn main() -> std::process::ExitCode {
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
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
