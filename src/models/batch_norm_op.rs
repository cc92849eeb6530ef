//! Batch normalisation in training mode on burn-flex through our kernels
//! (`grasp_kernels::batch_norm`): a burn backend extension with its own backward, inside burn's
//! autodiff; `forward` stands in for `BatchNorm::forward` and updates the running statistics as
//! burn does. Elsewhere (inference, other devices, a frozen layer) it is burn's.
//!
//! Why: burn's default training batch norm and its backward are a dozen tensor operations, each
//! a pass over the activation and an allocation (bench/RESULTS.md).

use super::flex_data::{floats, tensor};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::nn::BatchNorm;
use burn::prelude::*;
use burn::tensor::{DType, Shape};
use grasp_kernels::batch_norm::{self, NormShape};

/// `(output, mean, variance)` of a batch.
type Normalised<B> = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>);

/// The operation as burn routes it: on burn-flex, and on burn-flex under autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait FusedBatchNorm: Backend {
    /// Batch norm with the batch's statistics: the output, and the per-channel mean and
    /// (biased) variance as constants.
    fn fused_batch_norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

/// What the autodiff wrapper calls on the backend inside it.
pub trait BatchNormKernels: Backend {
    fn norm_forward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> Normalised<Self>;
    /// The gradients of input, gamma and beta.
    fn norm_backward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        variance: FloatTensor<Self>,
        epsilon: f64,
        output_grad: FloatTensor<Self>,
    ) -> Normalised<Self>;
}

fn norm_shape(x: &Shape) -> NormShape {
    let dims = x.as_slice();
    NormShape {
        batch: dims[0],
        channels: dims[1],
        plane: dims[2..].iter().product(),
    }
}

impl BatchNormKernels for Flex {
    fn norm_forward(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
    ) -> Normalised<Self> {
        let shape = x.shape();
        let s = norm_shape(&shape);
        let mut out = vec![0.0; s.len()];
        let (mean, var) = batch_norm::forward(
            &s,
            &floats(&x),
            &floats(&gamma),
            &floats(&beta),
            epsilon,
            &mut out,
        );
        let c = Shape::new([s.channels]);
        (tensor(out, shape), tensor(mean, c.clone()), tensor(var, c))
    }

    fn norm_backward(
        x: FlexTensor,
        gamma: FlexTensor,
        mean: FlexTensor,
        variance: FlexTensor,
        epsilon: f64,
        output_grad: FlexTensor,
    ) -> Normalised<Self> {
        let shape = x.shape();
        let s = norm_shape(&shape);
        let g = batch_norm::backward(
            &s,
            &floats(&x),
            &floats(&gamma),
            &floats(&mean),
            &floats(&variance),
            epsilon,
            &floats(&output_grad),
        );
        let c = Shape::new([s.channels]);
        (
            tensor(g.input, shape),
            tensor(g.gamma, c.clone()),
            tensor(g.beta, c),
        )
    }
}

impl FusedBatchNorm for Flex {
    fn fused_batch_norm_train(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
    ) -> Normalised<Self> {
        Self::norm_forward(x, gamma, beta, epsilon)
    }
}

impl<B: BatchNormKernels, C: CheckpointStrategy> FusedBatchNorm for Autodiff<B, C> {
    fn fused_batch_norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> Normalised<Self> {
        #[derive(Debug)]
        struct FusedBatchNormBackward;

        impl<B: BatchNormKernels> Backward<B, 3> for FusedBatchNormBackward {
            type State = (NodeId, NodeId, FloatTensor<B>, FloatTensor<B>, f64);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                checkpointer: &mut Checkpointer,
            ) {
                let [node_x, node_gamma, node_beta] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (x_state, gamma_state, mean, variance, epsilon) = ops.state;
                let x: FloatTensor<B> = checkpointer.retrieve_node_output(x_state);
                let gamma: FloatTensor<B> = checkpointer.retrieve_node_output(gamma_state);
                let (gx, ggamma, gbeta) = B::norm_backward(x, gamma, mean, variance, epsilon, grad);
                if let Some(node) = node_x {
                    grads.register::<B>(node.id, gx);
                }
                if let Some(node) = node_gamma {
                    grads.register::<B>(node.id, ggamma);
                }
                if let Some(node) = node_beta {
                    grads.register::<B>(node.id, gbeta);
                }
            }
        }

        match FusedBatchNormBackward
            .prepare::<C>([x.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let gamma_state = prep.checkpoint(&gamma);
                let (out, mean, variance) = B::norm_forward(
                    x.into_primitive(),
                    gamma.into_primitive(),
                    beta.into_primitive(),
                    epsilon,
                );
                let out = prep.finish(
                    (
                        x_state,
                        gamma_state,
                        mean.clone(),
                        variance.clone(),
                        epsilon,
                    ),
                    out,
                );
                (
                    out,
                    <FloatTensor<Self>>::new(mean),
                    <FloatTensor<Self>>::new(variance),
                )
            }
            OpsKind::UnTracked(prep) => {
                let (out, mean, variance) = B::norm_forward(
                    x.into_primitive(),
                    gamma.into_primitive(),
                    beta.into_primitive(),
                    epsilon,
                );
                (
                    prep.finish(out),
                    <FloatTensor<Self>>::new(mean),
                    <FloatTensor<Self>>::new(variance),
                )
            }
        }
    }
}

/// Whether `bn` on `x` trains (burn's rule: an autodiff device and the layer not frozen) on
/// our kernels (burn-flex, f32).
fn ours(bn: &BatchNorm, x: &Tensor<4>) -> bool {
    let device = x.device();
    device.is_autodiff()
        && bn.training.is_enabled()
        && x.dtype() == DType::F32
        && device == Device::flex()
}

/// `bn.forward(x)`: on our kernels when training on burn-flex, burn's otherwise.
pub fn forward(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    if !ours(bn, &x) {
        return bn.forward(x);
    }
    let device = x.device();
    let (out, mean, variance) = <Dispatch as FusedBatchNorm>::fused_batch_norm_train(
        x.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
        bn.epsilon,
    );
    let mean = Tensor::<1>::from_dispatch(mean).detach();
    let variance = Tensor::<1>::from_dispatch(variance).detach();
    // As burn's `BatchNorm::forward_train`.
    let m = bn.momentum;
    let running_mean = bn.running_mean.value_sync().to_device(&device);
    let running_var = bn.running_var.value_sync().to_device(&device);
    bn.running_mean
        .update((running_mean.mul_scalar(1.0 - m) + mean.mul_scalar(m)).detach());
    bn.running_var
        .update((running_var.mul_scalar(1.0 - m) + variance.mul_scalar(m)).detach());
    Tensor::from_dispatch(out)
}

#[cfg(test)]
mod tests {
    use super::super::flex_data::rel_diff;
    use super::*;
    use burn::module::{Param, RunningState};
    use burn::nn::BatchNormConfig;
    use burn::tensor::Distribution;

    fn layer(c: usize, device: &Device) -> BatchNorm {
        let mut bn = BatchNormConfig::new(c).init(device);
        bn.gamma = Param::from_tensor(Tensor::random([c], Distribution::Uniform(0.5, 1.5), device));
        bn.beta = Param::from_tensor(Tensor::random(
            [c],
            Distribution::Uniform(-0.5, 0.5),
            device,
        ));
        bn
    }

    #[test]
    fn ours_matches_burns_batch_norm_in_training() {
        let device = Device::flex().autodiff();
        for (dims, offset) in [
            ([4, 6, 5, 7], 3.0),
            ([1, 3, 9, 9], -1.0),
            ([8, 16, 2, 2], 0.0),
        ] {
            let bn = layer(dims[1], &device);
            let input = Tensor::<4>::random(dims, Distribution::Uniform(-1.0, 1.0), &device)
                .mul_scalar(2.0)
                .add_scalar(offset);
            assert!(ours(&bn, &input));
            let r = Tensor::<4>::random(dims, Distribution::Uniform(-1.0, 1.0), &device);
            let start = Tensor::<1>::random([dims[1]], Distribution::Default, &device);
            let run = |f: &dyn Fn(&BatchNorm, Tensor<4>) -> Tensor<4>| {
                // Clones share their running statistics: each run starts from its own.
                let mut bn = bn.clone();
                bn.running_mean = RunningState::new(start.clone());
                bn.running_var = RunningState::new(Tensor::ones([dims[1]], &device));
                let x = input.clone().detach().require_grad();
                let y = f(&bn, x.clone());
                let grads = (y.clone() * r.clone()).sum().backward();
                (
                    y.detach(),
                    x.grad(&grads).expect("input gradient").detach(),
                    bn.gamma
                        .val()
                        .grad(&grads)
                        .expect("gamma gradient")
                        .detach(),
                    bn.beta.val().grad(&grads).expect("beta gradient").detach(),
                    bn.running_mean.value_sync(),
                    bn.running_var.value_sync(),
                )
            };
            let want = run(&|bn, x| bn.forward(x));
            let got = run(&forward);
            let tol = 1e-4;
            for (name, d) in [
                ("output", rel_diff(got.0, want.0)),
                ("input gradient", rel_diff(got.1, want.1)),
                ("gamma gradient", rel_diff(got.2, want.2)),
                ("beta gradient", rel_diff(got.3, want.3)),
                ("running mean", rel_diff(got.4, want.4)),
                ("running variance", rel_diff(got.5, want.5)),
            ] {
                assert!(d < tol, "{dims:?} {name}: {d}");
            }
        }
    }

    #[test]
    fn inference_and_frozen_layers_keep_burns_path() {
        let device = Device::flex();
        let bn = layer(4, &device);
        let x = Tensor::<4>::random([2, 4, 3, 3], Distribution::Default, &device);
        assert!(!ours(&bn, &x), "no autodiff");
        let device = Device::flex().autodiff();
        let bn = layer(4, &device).freeze();
        let x = Tensor::<4>::random([2, 4, 3, 3], Distribution::Default, &device);
        assert!(!ours(&bn, &x), "frozen");
        #[allow(deprecated)]
        let ndarray = Device::ndarray().autodiff();
        let bn = layer(4, &ndarray);
        let x = Tensor::<4>::zeros([2, 4, 3, 3], &ndarray);
        assert!(!ours(&bn, &x), "ndarray");
    }
}
