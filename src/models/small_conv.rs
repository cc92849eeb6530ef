//! Convolutions with few channels (the 3-input stems) computed in a form burn-flex runs on gemm.
//!
//! burn-flex sends a convolution with at most 4 input and 16 output channels to a direct loop
//! that, for a 7x7/2 stem of 3 -> 16 channels, runs at 1-2 GFLOP/s and was 38 % of a small
//! regressor's training step (bench/RESULTS.md). The same weights, as an im2col and one matrix
//! product, run on gemm forward and backward, and burn's autodiff differentiates them.

use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;

/// burn-flex's small-channel rule (`should_use_small_channel_conv`).
const FLEX_SMALL_IN: usize = 4;
const FLEX_SMALL_OUT: usize = 16;

/// `conv.forward(x)`, as an im2col and matrix product when burn-flex would take its
/// small-channel loop for it; otherwise `conv.forward(x)` itself.
pub fn forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [_, c, h, w] = x.dims();
    let [o, _, kh, kw] = conv.weight.dims();
    let fits = |size: usize, (before, after): (usize, usize), kernel: usize, dilation: usize| {
        size + before + after > dilation * (kernel - 1)
    };
    // Other backends (the GPUs') have their own convolutions for these shapes.
    let small = conv.groups == 1
        && c <= FLEX_SMALL_IN
        && o <= FLEX_SMALL_OUT
        && x.device() == Device::flex();
    match padding_pairs(conv) {
        Some((rows, cols))
            if small
                && fits(h, rows, kh, conv.dilation[0])
                && fits(w, cols, kw, conv.dilation[1]) =>
        {
            im2col_forward(conv, x)
        }
        // Anything else (an input smaller than the kernel included) is burn's to handle.
        _ => conv.forward(x),
    }
}

/// `((top, bottom), (left, right))`, for the paddings the networks use (`Same` keeps burn's path).
fn padding_pairs(conv: &Conv2d) -> Option<((usize, usize), (usize, usize))> {
    match conv.padding {
        PaddingConfig2d::Valid => Some(((0, 0), (0, 0))),
        PaddingConfig2d::Explicit(top, left, bottom, right) => Some(((top, bottom), (left, right))),
        PaddingConfig2d::Same => None,
    }
}

/// The convolution as `weight [O, C*KH*KW] x columns [C*KH*KW, B*OH*OW]`.
fn im2col_forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let [o, _, kh, kw] = conv.weight.dims();
    let [sh, sw] = conv.stride;
    let [dh, dw] = conv.dilation;
    let ((top, bottom), (left, right)) = padding_pairs(conv).expect("checked by forward");
    let oh = (h + top + bottom - dh * (kh - 1) - 1) / sh + 1;
    let ow = (w + left + right - dw * (kw - 1) - 1) / sw + 1;
    // Channels first, so that the stacked taps are already in the columns' order.
    let x = x.swap_dims(0, 1);
    let x = if top + bottom + left + right > 0 {
        x.pad(
            [(top, bottom), (left, right)],
            burn::tensor::ops::PadMode::Constant(0.0),
        )
    } else {
        x
    };
    let mut taps = Vec::with_capacity(kh * kw);
    for i in 0..kh {
        for j in 0..kw {
            let r = i * dh;
            let q = j * dw;
            taps.push(x.clone().slice(s![
                ..,
                ..,
                r..r + (oh - 1) * sh + 1;sh,
                q..q + (ow - 1) * sw + 1;sw
            ]));
        }
    }
    // [C, KH*KW, B, OH, OW] -> [C*KH*KW, B*OH*OW]
    let cols: Tensor<5> = Tensor::stack(taps, 1);
    let cols = cols.reshape([c * kh * kw, b * oh * ow]);
    let y = conv.weight.val().reshape([o, c * kh * kw]).matmul(cols);
    let y = match &conv.bias {
        Some(bias) => y + bias.val().reshape([o, 1]),
        None => y,
    };
    y.reshape([o, b, oh, ow]).swap_dims(0, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::blocks::ConvSpec;
    use burn::module::Param;
    use burn::tensor::Distribution;

    /// Largest absolute difference over the largest magnitude of `want`.
    fn rel_diff<const D: usize>(got: Tensor<D>, want: Tensor<D>) -> f32 {
        assert_eq!(got.dims(), want.dims());
        let scale = want.clone().abs().max().into_scalar::<f32>();
        let diff = (got - want).abs().max().into_scalar::<f32>();
        diff / scale.max(f32::MIN_POSITIVE)
    }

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
        let (y1, gx1, gw1, gb1) = run(&im2col_forward);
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
    fn im2col_matches_burns_conv2d_forward_and_backward() {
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
    fn only_burn_flexs_small_channel_shapes_change_path() {
        // Wider convolutions keep burn's own conv2d: the result is its result exactly.
        let device = Device::flex();
        let conv = ConvSpec::new(5, 16, 3).conv(true, &device);
        let x = Tensor::<4>::random([1, 5, 9, 9], Distribution::Uniform(-1.0, 1.0), &device);
        let a = forward(&conv, x.clone()).into_data();
        let b = conv.forward(x).into_data();
        assert_eq!(a, b);
    }
}
