//! 2D max pooling on burn-flex through our kernels (`grasp_kernels::max_pool`): a burn backend
//! extension whose backward sends each gradient to its window's maximum, inside burn's autodiff.
//! Other devices and settings (dilation, ceil mode, `Same` or asymmetric padding) keep burn's.
//!
//! Why: burn-flex pools in 2D through its 3D kernel with `i64` indices, 6-8 % of a small
//! network's training step (bench/RESULTS.md).

use super::flex_data::{floats, tensor};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::nn::pool::MaxPool2d;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use burn::tensor::{DType, Shape};
use grasp_kernels::max_pool::{self, PoolGeometry};
use std::sync::Arc;

/// A pooling's window, stride and (symmetric) padding `[rows, columns]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolParams {
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 2],
}

impl PoolParams {
    fn geometry(self, input: &Shape) -> PoolGeometry {
        let [batch, channels, height, width] = input.dims();
        PoolGeometry {
            batch,
            channels,
            height,
            width,
            kernel: self.kernel,
            stride: self.stride,
            padding: self.padding,
        }
    }
}

/// The operation as burn routes it: on burn-flex, and on burn-flex under autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait FusedMaxPool: Backend {
    fn fused_max_pool2d(x: FloatTensor<Self>, params: PoolParams) -> FloatTensor<Self>;
}

/// What the autodiff wrapper calls on the backend inside it.
pub trait MaxPoolKernels: Backend {
    /// The pooled tensor and each output's place in its input plane.
    fn pool_forward(x: FloatTensor<Self>, params: PoolParams) -> (FloatTensor<Self>, Vec<u32>);
    fn pool_input_grad(
        input: Shape,
        argmax: &[u32],
        output_grad: FloatTensor<Self>,
        params: PoolParams,
    ) -> FloatTensor<Self>;
}

impl MaxPoolKernels for Flex {
    fn pool_forward(x: FlexTensor, params: PoolParams) -> (FlexTensor, Vec<u32>) {
        let g = params.geometry(&x.shape());
        let [oh, ow] = g.out_size().expect("checked by forward");
        let mut out = vec![0.0; g.output_len()];
        let mut argmax = vec![0; g.output_len()];
        max_pool::forward(&g, &floats(&x), &mut out, &mut argmax);
        let shape = Shape::new([g.batch, g.channels, oh, ow]);
        (tensor(out, shape), argmax)
    }

    fn pool_input_grad(
        input: Shape,
        argmax: &[u32],
        output_grad: FlexTensor,
        params: PoolParams,
    ) -> FlexTensor {
        let g = params.geometry(&input);
        let mut grad = vec![0.0; g.input_len()];
        max_pool::backward(&g, argmax, &floats(&output_grad), &mut grad);
        tensor(grad, input)
    }
}

impl FusedMaxPool for Flex {
    fn fused_max_pool2d(x: FlexTensor, params: PoolParams) -> FlexTensor {
        Self::pool_forward(x, params).0
    }
}

impl<B: MaxPoolKernels, C: CheckpointStrategy> FusedMaxPool for Autodiff<B, C> {
    fn fused_max_pool2d(x: FloatTensor<Self>, params: PoolParams) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct FusedMaxPoolBackward;

        impl<B: MaxPoolKernels> Backward<B, 1> for FusedMaxPoolBackward {
            type State = (Shape, Arc<[u32]>, PoolParams);

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let [node_x] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (input, argmax, params) = ops.state;
                if let Some(node) = node_x {
                    let g = B::pool_input_grad(input, &argmax, grad, params);
                    grads.register::<B>(node.id, g);
                }
            }
        }

        match FusedMaxPoolBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let input = x.primitive().shape();
                let (out, argmax) = B::pool_forward(x.into_primitive(), params);
                prep.finish((input, argmax.into(), params), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::pool_forward(x.into_primitive(), params).0),
        }
    }
}

/// The window, stride and padding of `pool` on `x` where our kernels take it: burn-flex, f32,
/// no dilation, floor mode, symmetric explicit or no padding, a window that fits.
fn ours(pool: &MaxPool2d, x: &Tensor<4>) -> Option<PoolParams> {
    let padding = match pool.padding {
        PaddingConfig2d::Valid => [0, 0],
        PaddingConfig2d::Explicit(top, left, bottom, right) if top == bottom && left == right => {
            [top, left]
        }
        _ => return None,
    };
    let params = PoolParams {
        kernel: pool.kernel_size,
        stride: pool.stride,
        padding,
    };
    let fits = params.geometry(&Shape::new(x.dims())).out_size().is_some();
    (pool.dilation == [1, 1]
        && !pool.ceil_mode
        && fits
        && x.dtype() == DType::F32
        && x.device() == Device::flex())
    .then_some(params)
}

/// `pool.forward(x)`: on our kernels on burn-flex (with or without autodiff), burn's elsewhere.
pub fn forward(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    match ours(pool, &x) {
        Some(params) => Tensor::from_dispatch(<Dispatch as FusedMaxPool>::fused_max_pool2d(
            x.into_dispatch(),
            params,
        )),
        None => pool.forward(x),
    }
}

#[cfg(test)]
mod tests {
    use super::super::flex_data::rel_diff;
    use super::*;
    use crate::models::blocks::max_pool;
    use burn::tensor::activation::relu;
    use burn::tensor::Distribution;

    #[test]
    fn ours_matches_burns_max_pool_forward_and_backward() {
        let device = Device::flex().autodiff();
        for (pool, dims) in [
            (max_pool(3, 2, 1), [2, 5, 15, 17]),
            (max_pool(2, 2, 0), [3, 4, 8, 9]),
            (max_pool(3, 1, 0), [1, 2, 6, 6]),
        ] {
            let input = Tensor::<4>::random(dims, Distribution::Uniform(-1.0, 1.0), &device);
            assert!(ours(&pool, &input).is_some());
            let out_dims = pool.forward(input.clone()).dims();
            let r = Tensor::<4>::random(out_dims, Distribution::Uniform(-1.0, 1.0), &device);
            // After a ReLU, as in the networks: many windows tie at zero.
            let run = |f: &dyn Fn(&MaxPool2d, Tensor<4>) -> Tensor<4>| {
                let x = input.clone().detach().require_grad();
                let y = f(&pool, relu(x.clone()));
                let grads = (y.clone() * r.clone()).sum().backward();
                (y.detach(), x.grad(&grads).expect("input gradient").detach())
            };
            let (y0, g0) = run(&|p, x| p.forward(x));
            let (y1, g1) = run(&forward);
            assert!(rel_diff(y1, y0) < 1e-6, "{dims:?} output");
            assert!(rel_diff(g1, g0) < 1e-6, "{dims:?} input gradient");
        }
    }

    #[test]
    fn other_settings_keep_burns_pooling() {
        let device = Device::flex();
        let x = Tensor::<4>::zeros([1, 2, 8, 8], &device);
        assert!(ours(&max_pool(3, 2, 1), &x).is_some());
        let mut pool = max_pool(3, 2, 1);
        pool.ceil_mode = true;
        assert!(ours(&pool, &x).is_none(), "ceil mode");
        let mut pool = max_pool(3, 2, 1);
        pool.dilation = [2, 2];
        assert!(ours(&pool, &x).is_none(), "dilation");
        let mut pool = max_pool(3, 2, 1);
        pool.padding = PaddingConfig2d::Explicit(1, 1, 0, 0);
        assert!(ours(&pool, &x).is_none(), "asymmetric padding");
        #[allow(deprecated)]
        let ndarray = Device::ndarray();
        assert!(ours(
            &max_pool(3, 2, 1),
            &Tensor::<4>::zeros([1, 2, 8, 8], &ndarray)
        )
        .is_none());
    }
}
