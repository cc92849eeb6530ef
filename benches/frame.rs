//! One real 640x480 Cornell frame (`../shared/data/cornell`, or `GRASP_SHARED_DIR`) through the
//! stages the node runs on every frame, with the shipped `resnet_grid` bundle on the fused path:
//! preparing the frame (depth holes filled), proposals, the crop warp with normals and
//! standardisation, and the whole detection. `GRASP_BENCH_PROPOSALS=depth_segment` (or `full`)
//! picks the proposal mode (default: the node's `center`).

use criterion::{criterion_group, criterion_main, Criterion};
use grasp_detector::data::{cornell::CornellDataset, GraspDataset};
use grasp_detector::detector::{Detector, DetectorConfig};
use grasp_detector::models::bundle::{shipped_bundle_path, ModelBundle};
use grasp_detector::models::{BackendKind, ModelKind};
use grasp_detector::preprocess::PreparedFrame;
use grasp_detector::proposals::{propose, ProposalConfig};
use std::path::PathBuf;
use std::time::Duration;

fn frame_stages(c: &mut Criterion) {
    grasp_kernels::retain_freed_memory();
    let shared = std::env::var_os("GRASP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let data = CornellDataset::open(&shared.join("data/cornell")).expect("the Cornell frames");
    let frame = data.load(0).expect("the first Cornell frame").frame;
    let mode = std::env::var("GRASP_BENCH_PROPOSALS").unwrap_or_else(|_| "center".into());
    let config = DetectorConfig {
        proposals: ProposalConfig {
            mode: mode.parse().expect("proposal mode"),
            ..ProposalConfig::default()
        },
        ..DetectorConfig::default()
    };
    let kind = ModelKind::ResnetGrid;
    let device = BackendKind::Fused.device();
    let bundle = ModelBundle::load_for_inference(&shipped_bundle_path(kind), Some(kind), &device)
        .expect("the shipped bundle");
    let side = bundle.header.config.input_size() as u32;
    let stats = bundle.header.stats.clone();
    let detector =
        Detector::with_backend(bundle, BackendKind::Fused, config.clone()).expect("detector");
    let proposals = propose(&frame, &config.proposals);
    let warp = proposals.first().expect("a proposal").warp(side);
    let prepared = PreparedFrame::new(&frame);

    let mut group = c.benchmark_group(format!("frame_{mode}"));
    group.sample_size(20).warm_up_time(Duration::from_secs(1));
    group.bench_function("prepare", |b| b.iter(|| PreparedFrame::new(&frame)));
    group.bench_function("proposals", |b| {
        b.iter(|| propose(&frame, &config.proposals))
    });
    group.bench_function("warp_standardise", |b| {
        b.iter(|| {
            let mut input = prepared.warp(&warp);
            stats.standardise(&mut input);
            input
        })
    });
    group.bench_function("detect", |b| b.iter(|| detector.detect(&frame, None)));
    group.finish();
}

criterion_group!(benches, frame_stages);
criterion_main!(benches);
