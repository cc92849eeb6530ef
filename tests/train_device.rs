//! `grasp train --device wgpu` against burn-flex: from the same weights, one training step on the
//! same batch gives the same loss and the same change of every parameter. Built with `--features wgpu`
//! (`cargo test --features wgpu --test train_device`); needs a wgpu adapter (a GPU, or the software
//! Vulkan lavapipe: Debian's `mesa-vulkan-drivers`). Without the feature this file is empty.
#![cfg(feature = "wgpu")]

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use grasp_detector::models::{
    GraspModel, ModelBundle, ModelConfig, ModelKind, Preset, INPUT_CHANNELS,
};
use grasp_detector::preprocess::ChannelStats;
use grasp_detector::train::{optimizer, random_batch, train_step, TrainConfig, TrainDevice};

/// The loss of one step on `device` and the network it leaves, as a bundle's bytes.
fn one_step(device: TrainDevice, config: &TrainConfig, start: &[u8]) -> (f64, Vec<u8>) {
    let device = device.burn_device().unwrap().autodiff();
    let mut bundle = ModelBundle::from_bytes(start, "start", None, &device).unwrap();
    let mut optim = optimizer(config);
    let lr = config.learning_rate_at(0);
    let (model, loss) = train_step(
        bundle.model,
        &mut optim,
        lr,
        random_batch(config, 7),
        &device,
    )
    .unwrap();
    bundle.model = model;
    (loss, bundle.to_bytes().unwrap())
}

/// Every trainable value of the network of `bytes` (weights, biases, batch-norm scales), in order.
fn parameters(bytes: &[u8]) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0
                .extend(param.val().into_data().try_into_vec::<f32>().unwrap());
        }
    }
    let bundle = ModelBundle::from_bytes(bytes, "parameters", None, &Device::flex()).unwrap();
    let mut c = Collect(Vec::new());
    match &bundle.model {
        GraspModel::ResnetGrid(m) => m.visit(&mut c),
        GraspModel::ResnetUnimodal(m, _) => m.visit(&mut c),
        GraspModel::ResnetMultimodal(m) => m.visit(&mut c),
        GraspModel::Graspnet(m) => m.visit(&mut c),
    }
    c.0
}

fn close(a: &[f32], b: &[f32], rel: f32) -> Result<(), String> {
    let scale = a.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
    match a
        .iter()
        .zip(b)
        .enumerate()
        .find(|(_, (x, y))| (*x - *y).abs() > rel * scale)
    {
        Some((i, (x, y))) => Err(format!("value {i}: {x} against {y} (scale {scale})")),
        None => Ok(()),
    }
}

#[test]
fn one_wgpu_training_step_matches_burn_flex() {
    // No dropout in these presets: both devices see exactly the same computation.
    for kind in [
        ModelKind::ResnetGrid,
        ModelKind::Graspnet,
        ModelKind::ResnetMultimodal,
    ] {
        let model = ModelConfig::preset(kind, Preset::Tiny);
        let mut config = TrainConfig::paper(model.clone());
        config.batch_size = 2;
        let start = ModelBundle::new(
            model.clone(),
            ChannelStats::identity(INPUT_CHANNELS),
            &Device::flex(),
        )
        .unwrap()
        .to_bytes()
        .unwrap();
        let (flex_loss, flex_after) = one_step(TrainDevice::Flex, &config, &start);
        let (gpu_loss, gpu_after) = one_step(TrainDevice::Wgpu, &config, &start);
        assert!(
            (flex_loss - gpu_loss).abs() <= 1e-4 * flex_loss.abs().max(1e-3),
            "{}: loss {flex_loss} on flex, {gpu_loss} on wgpu",
            kind.name()
        );
        // The step's change of every parameter (lr times its gradient, with momentum and decay),
        // the same on both devices up to float rounding.
        let before = parameters(&start);
        let delta = |after: &[u8]| -> Vec<f32> {
            parameters(after)
                .iter()
                .zip(&before)
                .map(|(a, b)| a - b)
                .collect()
        };
        let (flex, gpu) = (delta(&flex_after), delta(&gpu_after));
        assert!(
            flex.iter().any(|d| *d != 0.0),
            "{}: the step changed nothing",
            kind.name()
        );
        close(&flex, &gpu, 1e-3)
            .unwrap_or_else(|e| panic!("{}: the step's change, {e}", kind.name()));
    }
}
