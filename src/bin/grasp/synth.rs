use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct SynthArgs {
    /// Output folder (Cornell layout: 01/pcd0100r.png, ...).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of images.
    #[arg(long, default_value_t = 100)]
    pub images: usize,
    /// Seed: the same seed writes the same files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(_args: SynthArgs) -> Result<()> {
    anyhow::bail!("synthetic generation is not wired yet")
}
