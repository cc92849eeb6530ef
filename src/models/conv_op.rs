//! 2D convolutions on burn-flex through our own kernels (`grasp_kernels::nchw`): a burn backend
//! extension whose forward pass and both gradients are ours, inside burn's autodiff, so that
//! training and the burn backends keep one model definition. Other devices keep burn's conv2d.
//!
//! Why: burn-flex runs a 2D convolution as a 3D one and its weight gradient as a convolution with
//! batch and channels swapped; that im2col, its layout copies and allocations were about half of
//! a small network's training step, and its direct loop for the 3-channel stems ran at 1-2
//! GFLOP/s (bench/RESULTS.md).

use super::flex_data::{floats, tensor};
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::NodeId;
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use burn::tensor::{DType, Shape};
use grasp_kernels::nchw::{self, ConvGeometry};

/// A convolution's stride, padding (`[top, left, bottom, right]`) and dilation; the sizes come
/// from the tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvParams {
    pub stride: [usize; 2],
    pub padding: [usize; 4],
    pub dilation: [usize; 2],
}

impl ConvParams {
    fn geometry(self, input: &Shape, weight: &Shape) -> ConvGeometry {
        let [batch, in_channels, height, width] = input.dims();
        let [out_channels, _, kh, kw] = weight.dims();
        ConvGeometry {
            batch,
            in_channels,
            height,
            width,
            out_channels,
            kernel: [kh, kw],
            stride: self.stride,
            padding: self.padding,
            dilation: self.dilation,
        }
    }
}

/// The operation as burn routes it: on burn-flex, and on burn-flex under autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait GemmConv: Backend {
    /// `conv2d(x, weight)` without bias.
    fn gemm_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        params: ConvParams,
    ) -> FloatTensor<Self>;
}

/// What the autodiff wrapper calls on the backend inside it.
pub trait GemmConvKernels: Backend {
    fn conv_forward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        params: ConvParams,
    ) -> FloatTensor<Self>;
    fn conv_input_grad(
        input: Shape,
        weight: FloatTensor<Self>,
        output_grad: FloatTensor<Self>,
        params: ConvParams,
    ) -> FloatTensor<Self>;
    fn conv_weight_grad(
        x: FloatTensor<Self>,
        weight: Shape,
        output_grad: FloatTensor<Self>,
        params: ConvParams,
    ) -> FloatTensor<Self>;
}

impl GemmConvKernels for Flex {
    fn conv_forward(x: FlexTensor, weight: FlexTensor, params: ConvParams) -> FlexTensor {
        let g = params.geometry(&x.shape(), &weight.shape());
        let [oh, ow] = g.out_size().expect("checked by forward");
        let mut out = vec![0.0; g.output_len()];
        nchw::forward(&g, &floats(&x), &floats(&weight), &mut out);
        tensor(out, Shape::new([g.batch, g.out_channels, oh, ow]))
    }

    fn conv_input_grad(
        input: Shape,
        weight: FlexTensor,
        output_grad: FlexTensor,
        params: ConvParams,
    ) -> FlexTensor {
        let g = params.geometry(&input, &weight.shape());
        let mut grad = vec![0.0; g.input_len()];
        nchw::input_grad(&g, &floats(&weight), &floats(&output_grad), &mut grad);
        tensor(grad, input)
    }

    fn conv_weight_grad(
        x: FlexTensor,
        weight: Shape,
        output_grad: FlexTensor,
        params: ConvParams,
    ) -> FlexTensor {
        let g = params.geometry(&x.shape(), &weight);
        let mut grad = vec![0.0; g.weight_len()];
        nchw::weight_grad(&g, &floats(&x), &floats(&output_grad), &mut grad);
        tensor(grad, weight)
    }
}

impl GemmConv for Flex {
    fn gemm_conv2d(x: FlexTensor, weight: FlexTensor, params: ConvParams) -> FlexTensor {
        Self::conv_forward(x, weight, params)
    }
}

impl<B: GemmConvKernels, C: CheckpointStrategy> GemmConv for Autodiff<B, C> {
    fn gemm_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        params: ConvParams,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct GemmConvBackward;

        impl<B: GemmConvKernels> Backward<B, 2> for GemmConvBackward {
            type State = (NodeId, NodeId, ConvParams);

            fn backward(
                self,
                ops: Ops<Self::State, 2>,
                grads: &mut Gradients,
                checkpointer: &mut Checkpointer,
            ) {
                let [node_x, node_weight] = ops.parents;
                let grad = grads.consume::<B>(&ops.node);
                let (x_state, weight_state, params) = ops.state;
                let x: FloatTensor<B> = checkpointer.retrieve_node_output(x_state);
                let weight: FloatTensor<B> = checkpointer.retrieve_node_output(weight_state);
                // An input that needs no gradient (the network's own input) costs nothing.
                if let Some(node) = node_x {
                    let g = B::conv_input_grad(x.shape(), weight.clone(), grad.clone(), params);
                    grads.register::<B>(node.id, g);
                }
                if let Some(node) = node_weight {
                    let g = B::conv_weight_grad(x, weight.shape(), grad, params);
                    grads.register::<B>(node.id, g);
                }
            }
        }

        match GemmConvBackward
            .prepare::<C>([x.node(), weight.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let weight_state = prep.checkpoint(&weight);
                let out = B::conv_forward(x.into_primitive(), weight.into_primitive(), params);
                prep.finish((x_state, weight_state, params), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::conv_forward(
                x.into_primitive(),
                weight.into_primitive(),
                params,
            )),
        }
    }
}

/// The stride, padding and dilation of `conv` on `x` where our kernels take it: burn-flex, f32,
/// groups 1, explicit or no padding, and a kernel that fits the padded input.
fn ours(conv: &Conv2d, x: &Tensor<4>) -> Option<ConvParams> {
    let padding = match conv.padding {
        PaddingConfig2d::Valid => [0; 4],
        PaddingConfig2d::Explicit(top, left, bottom, right) => [top, left, bottom, right],
        // `Same` keeps burn's path (its asymmetric split is burn's to decide).
        PaddingConfig2d::Same => return None,
    };
    let params = ConvParams {
        stride: conv.stride,
        padding,
        dilation: conv.dilation,
    };
    let fits = params
        .geometry(&Shape::new(x.dims()), &Shape::new(conv.weight.dims()))
        .out_size()
        .is_some();
    (conv.groups == 1 && fits && x.dtype() == DType::F32 && x.device() == Device::flex())
        .then_some(params)
}

/// `conv.forward(x)`: on our kernels on burn-flex (with or without autodiff), burn's elsewhere.
pub fn forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let Some(params) = ours(conv, &x) else {
        return conv.forward(x);
    };
    let y = Tensor::<4>::from_dispatch(<Dispatch as GemmConv>::gemm_conv2d(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        params,
    ));
    match &conv.bias {
        Some(bias) => {
            let o = bias.dims()[0];
            y + bias.val().reshape([1, o, 1, 1])
        }
        None => y,
    }
}

#[cfg(test)]
mod tests {
    use super::super::flex_data::rel_diff;
    use super::*;
    use crate::models::blocks::ConvSpec;
    use burn::module::Param;
    use burn::tensor::Distribution;

    /// Output, input gradient, weight gradient and bias gradient against burn's conv2d.
    fn check(conv: Conv2d, x: [usize; 4], device: &Device) {
        let mut conv = conv;
        let [o, _, _, _] = conv.weight.dims();
        conv.weight = Param::from_tensor(
            Tensor::random(conv.weight.dims(), Distribution::Uniform(-1.0, 1.0), device)
                .require_grad(),
        );
        if conv.bias.is_some() {
            conv.bias = Some(Param::from_tensor(
                Tensor::random([o], Distribution::Uniform(-1.0, 1.0), device).require_grad(),
            ));
        }
        let input = Tensor::<4>::random(x, Distribution::Uniform(-1.0, 1.0), device);
        assert!(ours(&conv, &input).is_some(), "{x:?} takes our path");
        // A random linear function of the output, so that every output element's gradient
        // differs.
        let r_dims = conv.forward(input.clone()).dims();
        let r = Tensor::<4>::random(r_dims, Distribution::Uniform(-1.0, 1.0), device);
        let run = |f: &dyn Fn(&Conv2d, Tensor<4>) -> Tensor<4>| {
            let x = input.clone().detach().require_grad();
            let y = f(&conv, x.clone());
            let grads = (y.clone() * r.clone()).sum().backward();
            let gx = x.grad(&grads).expect("input gradient");
            let gw = conv.weight.val().grad(&grads).expect("weight gradient");
            let gb = conv
                .bias
                .as_ref()
                .map(|b| b.val().grad(&grads).expect("bias gradient"));
            (y.detach(), gx, gw, gb)
        };
        let (y0, gx0, gw0, gb0) = run(&|c, x| c.forward(x));
        let (y1, gx1, gw1, gb1) = run(&forward);
        let tol = 1e-4;
        let d = rel_diff(y1, y0);
        assert!(d < tol, "output {d}");
        let d = rel_diff(gx1.detach(), gx0.detach());
        assert!(d < tol, "input gradient {d}");
        let d = rel_diff(gw1.detach(), gw0.detach());
        assert!(d < tol, "weight gradient {d}");
        if let (Some(a), Some(b)) = (gb1, gb0) {
            let d = rel_diff(a.detach(), b.detach());
            assert!(d < tol, "bias gradient {d}");
        }
    }

    #[test]
    fn ours_matches_burns_conv2d_forward_and_backward() {
        let device = Device::flex().autodiff();
        // The small regressors' stem: 3 -> 16, 7x7/2, padding 3, at an odd input side too.
        check(
            ConvSpec::new(3, 16, 7).stride(2).conv(false, &device),
            [2, 3, 24, 24],
            &device,
        );
        check(
            ConvSpec::new(3, 16, 7).stride(2).conv(true, &device),
            [3, 3, 19, 21],
            &device,
        );
        // A residual block's 3x3 and a 1x1 projection with stride 2, batch above the threads.
        check(
            ConvSpec::new(8, 12, 3).conv(false, &device),
            [5, 8, 14, 14],
            &device,
        );
        check(
            ConvSpec::new(8, 12, 1)
                .stride(2)
                .padding(0)
                .conv(false, &device),
            [4, 8, 14, 14],
            &device,
        );
        check(
            ConvSpec::new(8, 6, 1).padding(0).conv(true, &device),
            [4, 8, 7, 9],
            &device,
        );
        // Narrow images, as in ResNet-152's 7x7 and 4x4 stages: several images a product.
        check(
            ConvSpec::new(16, 24, 3).conv(false, &device),
            [8, 16, 7, 7],
            &device,
        );
        check(
            ConvSpec::new(24, 16, 1).padding(0).conv(false, &device),
            [8, 24, 4, 4],
            &device,
        );
        // One input channel, dilation, no padding, bias.
        check(
            ConvSpec::new(1, 8, 3)
                .dilation(2)
                .padding(0)
                .conv(true, &device),
            [2, 1, 13, 11],
            &device,
        );
        // Asymmetric padding, rectangular stride.
        let mut conv = ConvSpec::new(4, 5, 4).conv(false, &device);
        conv.padding = PaddingConfig2d::Explicit(2, 0, 1, 3);
        conv.stride = [1, 3];
        check(conv, [1, 4, 10, 17], &device);
    }

    #[test]
    fn without_autodiff_the_output_is_burns() {
        let device = Device::flex();
        let conv = ConvSpec::new(5, 16, 3).conv(true, &device);
        let x = Tensor::<4>::random([2, 5, 9, 9], Distribution::Uniform(-1.0, 1.0), &device);
        assert!(ours(&conv, &x).is_some());
        let d = rel_diff(forward(&conv, x.clone()), conv.forward(x));
        assert!(d < 1e-5, "{d}");
    }

    #[test]
    fn other_backends_and_shapes_keep_burns_conv2d() {
        #[allow(deprecated)]
        let ndarray = Device::ndarray();
        let conv = ConvSpec::new(5, 16, 3).conv(true, &ndarray);
        let x = Tensor::<4>::zeros([1, 5, 9, 9], &ndarray);
        assert!(ours(&conv, &x).is_none());
        // A kernel larger than the padded input is burn's to refuse.
        let device = Device::flex();
        let conv = ConvSpec::new(2, 3, 5).padding(0).conv(false, &device);
        assert!(ours(&conv, &Tensor::<4>::zeros([1, 2, 3, 3], &device)).is_none());
    }
}
