//! Latency of single layers on burn-flex, for `bench/compare.py --layers`: which layer shapes take
//! our time. Reads a JSON list of layer specs (what compare.py records from the PyTorch net),
//! prints a JSON list of median milliseconds, one per spec.
//!
//! `layer_latency SPECS.json [THREADS] [RUNS]`; a spec is
//! `{"op": "conv" | "conv_transpose" | "max_pool", "cin", "cout", "k", "stride", "pad", "dil",
//! "bias", "h", "w"}` (batch 1; `cout` and `dil` ignored for `max_pool`).

use burn::nn::conv::{Conv2dConfig, ConvTranspose2dConfig};
use burn::nn::pool::MaxPool2dConfig;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use burn::tensor::Distribution;
use grasp_detector::models::BackendKind;
use serde::Deserialize;
use std::time::Instant;

#[derive(Deserialize)]
struct Spec {
    op: String,
    cin: usize,
    #[serde(default)]
    cout: usize,
    k: usize,
    stride: usize,
    pad: usize,
    #[serde(default = "one")]
    dil: usize,
    #[serde(default)]
    bias: bool,
    h: usize,
    w: usize,
}

fn one() -> usize {
    1
}

fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    f();
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let specs: Vec<Spec> = serde_json::from_str(&std::fs::read_to_string(&args[1])?)?;
    let threads: usize = args.get(2).map_or(Ok(0), |s| s.parse())?;
    let runs: usize = args.get(3).map_or(Ok(7), |s| s.parse())?;
    if threads > 0 {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()?;
    }
    let device = BackendKind::Flex.device();
    let mut out = Vec::new();
    for s in &specs {
        let x = Tensor::<4>::random([1, s.cin, s.h, s.w], Distribution::Default, &device);
        let pad = PaddingConfig2d::Explicit(s.pad, s.pad, s.pad, s.pad);
        let ms = match s.op.as_str() {
            "conv" => {
                let c = Conv2dConfig::new([s.cin, s.cout], [s.k, s.k])
                    .with_stride([s.stride, s.stride])
                    .with_padding(pad)
                    .with_dilation([s.dil, s.dil])
                    .with_bias(s.bias)
                    .init(&device);
                median_ms(runs, || {
                    std::hint::black_box(c.forward(x.clone()));
                })
            }
            "conv_transpose" => {
                let c = ConvTranspose2dConfig::new([s.cin, s.cout], [s.k, s.k])
                    .with_stride([s.stride, s.stride])
                    .with_padding([s.pad, s.pad])
                    .init(&device);
                median_ms(runs, || {
                    std::hint::black_box(c.forward(x.clone()));
                })
            }
            "max_pool" => {
                let p = MaxPool2dConfig::new([s.k, s.k])
                    .with_strides([s.stride, s.stride])
                    .with_padding(pad)
                    .init();
                median_ms(runs, || {
                    std::hint::black_box(p.forward(x.clone()));
                })
            }
            other => anyhow::bail!("unknown op {other}"),
        };
        out.push(ms);
    }
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
