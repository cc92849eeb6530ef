//! One real 640x480 Cornell frame (`../shared/data/cornell`, or `GRASP_SHARED_DIR`) through the
//! stages the node runs on every frame, with the shipped `resnet_grid` bundle on the fused path:
//! preparing the frame (depth holes filled), proposals, the crop warp with normals and
//! standardisation (of a frame prepared once, and of a new frame each time, as in the node),
//! the whole detection, and the node's conversion of the frame's depth message
//! (32FC1 as the rclpy benchmark sends it, and 16UC1 millimetres as depth cameras do). `GRASP_BENCH_PROPOSALS=depth_segment` (or `full`)
//! picks the proposal mode (default: the node's `center`).

use criterion::{criterion_group, criterion_main, Criterion};
use grasp_detector::data::{cornell::CornellDataset, GraspDataset};
use grasp_detector::detector::{Detector, DetectorConfig};
use grasp_detector::models::bundle::{shipped_bundle_path, ModelBundle};
use grasp_detector::models::{BackendKind, ModelKind};
use grasp_detector::preprocess::PreparedFrame;
use grasp_detector::proposals::{propose, ProposalConfig};
use grasp_detector::ros::convert::depth_from_msg;
use grasp_detector::ros::msgs::Image;
use serde_bytes::ByteBuf;
use std::path::PathBuf;
use std::time::Duration;

fn frame_stages(c: &mut Criterion) {
    grasp_kernels::retain_freed_memory();
    let shared = std::env::var_os("GRASP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| grasp_detector::files::in_repository("../shared"));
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
    // What the node does per frame: a new frame each time, so a crop with a hole pays for the
    // whole frame's hole filling.
    group.bench_function("prepare_warp_standardise", |b| {
        b.iter(|| {
            let mut input = PreparedFrame::new(&frame).warp(&warp);
            stats.standardise(&mut input);
            input
        })
    });
    group.bench_function("detect", |b| b.iter(|| detector.detect(&frame, None)));
    let (w, h) = frame.depth.dimensions();
    let depth = frame.depth.as_raw();
    let message = |encoding: &str, data: Vec<u8>| Image {
        width: w,
        height: h,
        step: data.len() as u32 / h,
        encoding: encoding.into(),
        data: ByteBuf::from(data),
        ..Default::default()
    };
    let metres = message(
        "32FC1",
        depth.iter().flat_map(|v| v.to_le_bytes()).collect(),
    );
    let millimetres = message(
        "16UC1",
        depth
            .iter()
            .flat_map(|&v| {
                (if v.is_nan() {
                    0
                } else {
                    (v * 1000.0).round() as u16
                })
                .to_le_bytes()
            })
            .collect(),
    );
    group.bench_function("depth_32fc1", |b| b.iter(|| depth_from_msg(&metres)));
    group.bench_function("depth_16uc1", |b| b.iter(|| depth_from_msg(&millimetres)));
    group.finish();
}

criterion_group!(benches, frame_stages);
criterion_main!(benches);
