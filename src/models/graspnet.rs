//! `graspnet` (paper 002, Asif et al.): a Dilated Dense Fire encoder-decoder that segments grasp
//! affordances on RGB-D at input resolution; the largest blob becomes the grasp rectangle.
//!
//! Choices where the paper is vague:
//! - Conv1 is a 7x7/2 convolution with batch norm (folded at load) and ReLU, then a 3x3/2 max-pool.
//! - A DDF module: two Fire blocks whose depths add up to the module's depth N (128, 256, 384, 512),
//!   so N/2 each; the dense concatenation [H, X1, X2, X1 + X2]; a 3x3 convolution with dilation δ
//!   and padding δ (so the map keeps its size; the paper's unpadded variant cannot stack four
//!   modules at δ = 8 on a 224 input) compressing to α·N channels; ReLU; dropout.
//! - 2x2 max-pools after DDF1 and DDF2 bring the encoder to 1/16 of the input.
//! - Decoder (FCN-style DAG): 1x1 score layers (2 classes) on DDF4, DDF2 and DDF1, three transposed
//!   convolutions (x2, x2, x4) and fuse connections summing the cropped scores.
//! - Parameter count: with α = 0.5, δ = 8 this gives about 4.3 M parameters against the paper's
//!   3.71 M; the gap is the H term of the concatenation, which the paper's equation has (without it
//!   the count would be about 3.65 M). `grasp models` prints the exact count.

use super::blocks::{max_pool, ConvBn, ConvSpec, Fire};
use super::ModelConfigError;
use super::{conv_op, max_pool_op};
use burn::nn::conv::{Conv2d, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::pool::MaxPool2d;
use burn::nn::{Dropout, DropoutConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

/// How the affordance blob becomes a rectangle (paper: opening = minor axis + 40 px, plate 30 px,
/// at a 224 input; scaled with the input size).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlobGraspConfig {
    pub opening_margin_px: f64,
    /// The blob's extent across it is multiplied by this before the margin is added: a blob
    /// painted from overlapping rectangles comes out wider than one of them (1 in the paper).
    #[serde(default = "one")]
    pub opening_scale: f64,
    pub plate_px: f64,
    /// Input side the two lengths above are given for.
    pub reference_input: f64,
    /// Smallest blob (pixels at the reference input) taken as a grasp.
    pub min_blob_px: usize,
    /// One rectangle per blob instead of the largest only.
    pub every_blob: bool,
    /// When no blob of the arg-max mask (p > 0.5) is large enough, the blobs above this fraction
    /// of the map's peak are taken instead, so a crop the network is unsure of still gets its
    /// likeliest grasp, scored by its low mean probability; 0 keeps the paper's rule (no grasp).
    #[serde(default = "half")]
    pub fallback_fraction: f64,
}

fn one() -> f64 {
    1.0
}

fn half() -> f64 {
    0.5
}

impl Default for BlobGraspConfig {
    fn default() -> Self {
        Self {
            opening_margin_px: 40.0,
            opening_scale: 1.0,
            plate_px: 30.0,
            reference_input: 224.0,
            min_blob_px: 20,
            every_blob: false,
            fallback_fraction: half(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspNetConfig {
    /// Side of the square input; a multiple of 16.
    pub input_size: usize,
    pub conv1: usize,
    /// Depth of the Fire pair of each DDF module.
    pub depths: [usize; 4],
    /// Squeeze channels are a Fire block's output over this.
    pub squeeze_ratio: usize,
    /// Channel compression α.
    pub alpha: f64,
    /// Dilation δ of the compression convolution.
    pub dilation: usize,
    pub dropout: f64,
    pub grasp: BlobGraspConfig,
}

impl GraspNetConfig {
    /// The paper's α = 0.5, δ = 8.
    pub fn full() -> Self {
        Self {
            input_size: 224,
            conv1: 96,
            depths: [128, 256, 384, 512],
            squeeze_ratio: 8,
            alpha: 0.5,
            dilation: 8,
            dropout: 0.5,
            grasp: BlobGraspConfig::default(),
        }
    }

    pub fn small() -> Self {
        Self {
            input_size: 224,
            conv1: 32,
            depths: [32, 64, 96, 128],
            squeeze_ratio: 4,
            alpha: 0.5,
            dilation: 2,
            dropout: 0.1,
            grasp: BlobGraspConfig::default(),
        }
    }

    pub fn tiny() -> Self {
        Self {
            input_size: 64,
            conv1: 8,
            depths: [16, 16, 32, 32],
            squeeze_ratio: 4,
            alpha: 0.5,
            dilation: 1,
            dropout: 0.0,
            grasp: BlobGraspConfig::default(),
        }
    }

    pub fn validate(&self) -> Result<(), ModelConfigError> {
        if self.input_size < 32 || !self.input_size.is_multiple_of(16) {
            return Err(ModelConfigError::GraspnetInputSize(self.input_size));
        }
        if self.conv1 == 0 || self.depths.iter().any(|&d| d < 2) || self.squeeze_ratio == 0 {
            return Err(ModelConfigError::GraspnetChannels);
        }
        if !(self.alpha > 0.0 && self.alpha <= 4.0) || self.dilation == 0 {
            return Err(ModelConfigError::GraspnetShape {
                alpha: self.alpha,
                dilation: self.dilation,
            });
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(ModelConfigError::Dropout {
                model: "graspnet",
                value: self.dropout,
            });
        }
        let g = &self.grasp;
        let positive = |v: f64| v > 0.0 && v.is_finite();
        if ![g.opening_scale, g.plate_px, g.reference_input]
            .into_iter()
            .all(positive)
            || !g.opening_margin_px.is_finite()
            || !(0.0..1.0).contains(&g.fallback_fraction)
        {
            return Err(ModelConfigError::GraspnetDecoder(Box::new(g.clone())));
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> GraspNet {
        let mut ddf = Vec::new();
        let mut channels = self.conv1;
        for &depth in &self.depths {
            let out = ((self.alpha * depth as f64).round() as usize).max(1);
            ddf.push(DenseFire::new(
                channels,
                depth,
                out,
                self.squeeze_ratio,
                self.dilation,
                self.dropout,
                device,
            ));
            channels = out;
        }
        let score = |c: usize| ConvSpec::new(c, 2, 1).padding(0).conv(true, device);
        let up = |k: usize, s: usize, p: usize| {
            ConvTranspose2dConfig::new([2, 2], [k, k])
                .with_stride([s, s])
                .with_padding([p, p])
                .init(device)
        };
        GraspNet {
            conv1: ConvSpec::new(super::INPUT_CHANNELS_RGBD, self.conv1, 7)
                .stride(2)
                .conv_bn(device),
            pool1: max_pool(3, 2, 1),
            pool2: max_pool(2, 2, 0),
            score1: score(ddf[0].out_channels),
            score2: score(ddf[1].out_channels),
            score4: score(ddf[3].out_channels),
            ddf,
            up4: up(4, 2, 1),
            up2: up(4, 2, 1),
            up1: up(8, 4, 2),
        }
    }
}

/// Dilated Dense Fire module.
#[derive(Module, Debug)]
pub struct DenseFire {
    pub fire1: Fire,
    pub fire2: Fire,
    pub compress: Conv2d,
    pub dropout: Dropout,
    pub out_channels: usize,
}

impl DenseFire {
    fn new(
        in_channels: usize,
        depth: usize,
        out: usize,
        squeeze_ratio: usize,
        dilation: usize,
        dropout: f64,
        device: &Device,
    ) -> Self {
        let half = depth / 2;
        Self {
            fire1: Fire::new(in_channels, half, squeeze_ratio, device),
            fire2: Fire::new(half, half, squeeze_ratio, device),
            compress: ConvSpec::new(in_channels + 3 * half, out, 3)
                .padding(dilation)
                .dilation(dilation)
                .conv(true, device),
            dropout: DropoutConfig::new(dropout).init(),
            out_channels: out,
        }
    }

    pub fn forward(&self, h: Tensor<4>) -> Tensor<4> {
        let x1 = self.fire1.forward(h.clone());
        let x2 = self.fire2.forward(x1.clone());
        let sum = x1.clone() + x2.clone();
        let g = Tensor::cat(vec![h, x1, x2, sum], 1);
        self.dropout
            .forward(relu(conv_op::forward(&self.compress, g)))
    }

    fn sync_stats(&self) {
        self.fire1.sync_stats();
        self.fire2.sync_stats();
    }

    fn fold(self) -> Self {
        Self {
            fire1: self.fire1.fold(),
            fire2: self.fire2.fold(),
            ..self
        }
    }
}

#[derive(Module, Debug)]
pub struct GraspNet {
    pub conv1: ConvBn,
    pub pool1: MaxPool2d,
    pub pool2: MaxPool2d,
    pub ddf: Vec<DenseFire>,
    pub score1: Conv2d,
    pub score2: Conv2d,
    pub score4: Conv2d,
    pub up4: ConvTranspose2d,
    pub up2: ConvTranspose2d,
    pub up1: ConvTranspose2d,
}

/// The centre `h` x `w` window of `x` (FCN's crop before a fuse), or `x` where it is smaller.
fn crop_to(x: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    let [_, _, xh, xw] = x.dims();
    let (ch, cw) = (h.min(xh), w.min(xw));
    x.narrow(2, (xh - ch) / 2, ch).narrow(3, (xw - cw) / 2, cw)
}

/// Sums two score maps over their common centre window.
fn fuse(a: Tensor<4>, b: Tensor<4>) -> Tensor<4> {
    let [_, _, ah, aw] = a.dims();
    let [_, _, bh, bw] = b.dims();
    let (h, w) = (ah.min(bh), aw.min(bw));
    crop_to(a, h, w) + crop_to(b, h, w)
}

impl GraspNet {
    /// RGB-D `[batch, 4, n, n]` -> affordance logits `[batch, 2, n, n]` (class 1: graspable).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, n, m] = x.dims();
        let h = max_pool_op::forward(&self.pool1, relu(self.conv1.forward(x)));
        let d1 = self.ddf[0].forward(h);
        let d2 = self.ddf[1].forward(max_pool_op::forward(&self.pool2, d1.clone()));
        let d3 = self.ddf[2].forward(max_pool_op::forward(&self.pool2, d2.clone()));
        let d4 = self.ddf[3].forward(d3);
        let s = self.up4.forward(conv_op::forward(&self.score4, d4));
        let s = self
            .up2
            .forward(fuse(s, conv_op::forward(&self.score2, d2)));
        let s = self
            .up1
            .forward(fuse(s, conv_op::forward(&self.score1, d1)));
        crop_to(s, n, m)
    }

    pub fn sync_stats(&self) {
        self.conv1.sync_stats();
        self.ddf.iter().for_each(DenseFire::sync_stats);
    }

    pub fn fold(self) -> Self {
        Self {
            conv1: self.conv1.fold(),
            ddf: self.ddf.into_iter().map(DenseFire::fold).collect(),
            ..self
        }
    }
}
