//! Single-frame latency of every network preset (random weights, batch norms folded, one 7-channel
//! input), on the fused path. `GRASP_BENCH_PRESETS=tiny,small` limits the presets (default: all
//! three). `GRASP_BENCH_BACKEND=flex` (or `ndarray`) measures burn instead.

use criterion::{criterion_group, criterion_main, Criterion};
use grasp_detector::models::fused::FusedModel;
use grasp_detector::models::{BackendKind, ModelConfig, ModelKind, Preset};
use std::time::Duration;

fn latency(c: &mut Criterion) {
    grasp_kernels::retain_freed_memory();
    let presets: Vec<Preset> = std::env::var("GRASP_BENCH_PRESETS")
        .unwrap_or_else(|_| "tiny,small,full".into())
        .split(',')
        .map(|p| p.trim().parse().expect("preset name"))
        .collect();
    let backend: BackendKind = std::env::var("GRASP_BENCH_BACKEND")
        .unwrap_or_else(|_| "fused".into())
        .parse()
        .expect("backend name");
    let device = backend.device();
    let mut group = c.benchmark_group(format!("latency_{}", backend.name()));
    group.sample_size(10).warm_up_time(Duration::from_secs(1));
    for preset in presets {
        for kind in ModelKind::ALL {
            let config = ModelConfig::preset(kind, preset);
            let side = config.input_size();
            let model = config.init(&device).fold();
            let input: Vec<f32> = (0..7 * side * side)
                .map(|i| (i % 17) as f32 / 17.0)
                .collect();
            let fused = (backend == BackendKind::Fused).then(|| FusedModel::compile(&model));
            group.bench_function(format!("{}/{}/{side}", kind.name(), preset.name()), |b| {
                b.iter(|| match &fused {
                    Some(f) => f.forward(&input, 1, side),
                    None => model.forward(&input, 1, side, &device),
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, latency);
criterion_main!(benches);
