//! Building blocks shared by the networks: convolution with optional batch norm (foldable for
//! inference), pre-activation and standard residual blocks, the ResNet backbone, and Fire modules.

use super::{batch_norm_op, conv_op, max_pool_op};
use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

pub use grasp_kernels::conv_out;

/// A convolution followed by batch norm; [`ConvBn::fold`] merges the norm into the weights.
#[derive(Module, Debug)]
pub struct ConvBn {
    pub conv: Conv2d,
    pub bn: Option<BatchNorm>,
}

/// Settings of one convolution.
#[derive(Debug, Clone, Copy)]
pub struct ConvSpec {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    pub dilation: usize,
}

impl ConvSpec {
    pub fn new(in_channels: usize, out_channels: usize, kernel: usize) -> Self {
        Self {
            in_channels,
            out_channels,
            kernel,
            stride: 1,
            padding: kernel / 2,
            dilation: 1,
        }
    }

    pub fn stride(self, stride: usize) -> Self {
        Self { stride, ..self }
    }

    pub fn padding(self, padding: usize) -> Self {
        Self { padding, ..self }
    }

    pub fn dilation(self, dilation: usize) -> Self {
        Self { dilation, ..self }
    }

    /// The convolution, with a bias only when no batch norm follows it.
    pub fn conv(&self, bias: bool, device: &Device) -> Conv2d {
        Conv2dConfig::new(
            [self.in_channels, self.out_channels],
            [self.kernel, self.kernel],
        )
        .with_stride([self.stride, self.stride])
        .with_padding(PaddingConfig2d::Explicit(
            self.padding,
            self.padding,
            self.padding,
            self.padding,
        ))
        .with_dilation([self.dilation, self.dilation])
        .with_bias(bias)
        .init(device)
    }

    pub fn conv_bn(&self, device: &Device) -> ConvBn {
        ConvBn {
            conv: self.conv(false, device),
            bn: Some(BatchNormConfig::new(self.out_channels).init(device)),
        }
    }
}

/// Brings a batch norm's running statistics up to date. burn keeps training updates per thread
/// until they are synced, and a saved module holds the synced value only.
pub fn sync_batch_norm(bn: &BatchNorm) {
    let _ = bn.running_mean.value_sync();
    let _ = bn.running_var.value_sync();
}

/// Per-channel scale and shift of an inference-mode batch norm: `y = x * scale + shift`.
pub fn batch_norm_affine(bn: &BatchNorm) -> (Tensor<1>, Tensor<1>) {
    let var = bn.running_var.value();
    let mean = bn.running_mean.value();
    let scale = bn.gamma.val() / (var + bn.epsilon).sqrt();
    let shift = bn.beta.val() - mean * scale.clone();
    (scale, shift)
}

/// Folds `scale`/`shift` (per output channel) into a convolution's weights and bias.
pub fn fold_affine_into_conv(mut conv: Conv2d, scale: Tensor<1>, shift: Tensor<1>) -> Conv2d {
    let [out] = scale.dims();
    let weight = conv.weight.val() * scale.clone().reshape([out, 1, 1, 1]);
    let bias = match &conv.bias {
        Some(b) => b.val() * scale + shift,
        None => shift,
    };
    conv.weight = Param::from_tensor(weight);
    conv.bias = Some(Param::from_tensor(bias));
    conv
}

impl ConvBn {
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = conv_op::forward(&self.conv, x);
        match &self.bn {
            Some(bn) => batch_norm_op::forward(bn, y),
            None => y,
        }
    }

    pub fn sync_stats(&self) {
        if let Some(bn) = &self.bn {
            sync_batch_norm(bn);
        }
    }

    /// The same function with the batch norm merged into the convolution (inference only).
    pub fn fold(self) -> Self {
        match self.bn {
            None => self,
            Some(bn) => {
                let (scale, shift) = batch_norm_affine(&bn);
                Self {
                    conv: fold_affine_into_conv(self.conv, scale, shift),
                    bn: None,
                }
            }
        }
    }
}

/// Full pre-activation residual block (He et al., "Identity Mappings"): BN-ReLU-conv twice plus the
/// identity, or a 1x1 projection of the pre-activated input where the shape changes. The second
/// batch norm follows the first convolution directly and folds into it.
#[derive(Module, Debug)]
pub struct PreActBlock {
    pub bn1: BatchNorm,
    pub conv1: ConvBn,
    pub conv2: Conv2d,
    pub shortcut: Option<Conv2d>,
}

impl PreActBlock {
    pub fn new(in_channels: usize, out_channels: usize, stride: usize, device: &Device) -> Self {
        let shortcut = (stride != 1 || in_channels != out_channels).then(|| {
            ConvSpec::new(in_channels, out_channels, 1)
                .stride(stride)
                .padding(0)
                .conv(false, device)
        });
        Self {
            bn1: BatchNormConfig::new(in_channels).init(device),
            conv1: ConvSpec::new(in_channels, out_channels, 3)
                .stride(stride)
                .conv_bn(device),
            conv2: ConvSpec::new(out_channels, out_channels, 3).conv(false, device),
            shortcut,
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let a = relu(batch_norm_op::forward(&self.bn1, x.clone()));
        let skip = match &self.shortcut {
            Some(proj) => conv_op::forward(proj, a.clone()),
            None => x,
        };
        let h = relu(self.conv1.forward(a));
        conv_op::forward(&self.conv2, h) + skip
    }

    pub fn fold(self) -> Self {
        Self {
            conv1: self.conv1.fold(),
            ..self
        }
    }

    pub fn sync_stats(&self) {
        sync_batch_norm(&self.bn1);
        self.conv1.sync_stats();
    }
}

/// Residual block kinds of the standard (post-activation) ResNet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BlockKind {
    /// Two 3x3 convolutions (ResNet-18/34).
    Basic,
    /// 1x1, 3x3, 1x1 with four-fold expansion (ResNet-50/101/152).
    Bottleneck,
}

impl BlockKind {
    pub fn expansion(self) -> usize {
        match self {
            Self::Basic => 1,
            Self::Bottleneck => 4,
        }
    }
}

/// A standard ResNet block (torchvision layout): conv-BN-ReLU, ..., plus the (projected) input.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub convs: Vec<ConvBn>,
    pub downsample: Option<ConvBn>,
}

impl ResidualBlock {
    pub fn new(
        kind: BlockKind,
        in_channels: usize,
        width: usize,
        stride: usize,
        device: &Device,
    ) -> Self {
        let out = width * kind.expansion();
        let convs = match kind {
            BlockKind::Basic => vec![
                ConvSpec::new(in_channels, width, 3)
                    .stride(stride)
                    .conv_bn(device),
                ConvSpec::new(width, width, 3).conv_bn(device),
            ],
            BlockKind::Bottleneck => vec![
                ConvSpec::new(in_channels, width, 1).conv_bn(device),
                ConvSpec::new(width, width, 3)
                    .stride(stride)
                    .conv_bn(device),
                ConvSpec::new(width, out, 1).conv_bn(device),
            ],
        };
        let downsample = (stride != 1 || in_channels != out).then(|| {
            ConvSpec::new(in_channels, out, 1)
                .stride(stride)
                .padding(0)
                .conv_bn(device)
        });
        Self { convs, downsample }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let skip = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let last = self.convs.len() - 1;
        let mut h = x;
        for (i, conv) in self.convs.iter().enumerate() {
            h = conv.forward(h);
            if i < last {
                h = relu(h);
            }
        }
        relu(h + skip)
    }

    pub fn fold(self) -> Self {
        Self {
            convs: self.convs.into_iter().map(ConvBn::fold).collect(),
            downsample: self.downsample.map(ConvBn::fold),
        }
    }

    pub fn sync_stats(&self) {
        self.convs.iter().for_each(ConvBn::sync_stats);
        if let Some(d) = &self.downsample {
            d.sync_stats();
        }
    }
}

/// Shape of a standard ResNet backbone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackboneConfig {
    pub block: BlockKind,
    /// Blocks in each of the four stages.
    pub layers: [usize; 4],
    /// Width of each stage (before the bottleneck expansion).
    pub widths: [usize; 4],
    /// Channels of the stem convolution.
    pub stem: usize,
}

impl BackboneConfig {
    /// The torchvision ResNet of that depth (18, 34, 50, 101, 152).
    pub fn resnet(depth: usize) -> Option<Self> {
        let (block, layers) = match depth {
            18 => (BlockKind::Basic, [2, 2, 2, 2]),
            34 => (BlockKind::Basic, [3, 4, 6, 3]),
            50 => (BlockKind::Bottleneck, [3, 4, 6, 3]),
            101 => (BlockKind::Bottleneck, [3, 4, 23, 3]),
            152 => (BlockKind::Bottleneck, [3, 8, 36, 3]),
            _ => return None,
        };
        Some(Self {
            block,
            layers,
            widths: [64, 128, 256, 512],
            stem: 64,
        })
    }

    /// Length of the pooled feature vector.
    pub fn features(&self) -> usize {
        self.widths[3] * self.block.expansion()
    }

    pub fn init(&self, in_channels: usize, device: &Device) -> Backbone {
        let mut blocks = Vec::new();
        let mut channels = self.stem;
        for (stage, (&n, &width)) in self.layers.iter().zip(&self.widths).enumerate() {
            for i in 0..n {
                let stride = if stage > 0 && i == 0 { 2 } else { 1 };
                blocks.push(ResidualBlock::new(
                    self.block, channels, width, stride, device,
                ));
                channels = width * self.block.expansion();
            }
        }
        Backbone {
            stem: ConvSpec::new(in_channels, self.stem, 7)
                .stride(2)
                .conv_bn(device),
            pool: max_pool(3, 2, 1),
            blocks,
        }
    }
}

pub fn max_pool(kernel: usize, stride: usize, padding: usize) -> MaxPool2d {
    MaxPool2dConfig::new([kernel, kernel])
        .with_strides([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(
            padding, padding, padding, padding,
        ))
        .init()
}

/// A standard ResNet without its classifier: stem, max-pool, four stages, global average pool.
#[derive(Module, Debug)]
pub struct Backbone {
    pub stem: ConvBn,
    pub pool: MaxPool2d,
    pub blocks: Vec<ResidualBlock>,
}

impl Backbone {
    /// Pooled features `[batch, features]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut h = max_pool_op::forward(&self.pool, relu(self.stem.forward(x)));
        for b in &self.blocks {
            h = b.forward(h);
        }
        h.mean_dims(&[2, 3]).flatten(1, 3)
    }

    pub fn fold(self) -> Self {
        Self {
            stem: self.stem.fold(),
            pool: self.pool,
            blocks: self.blocks.into_iter().map(ResidualBlock::fold).collect(),
        }
    }

    pub fn sync_stats(&self) {
        self.stem.sync_stats();
        self.blocks.iter().for_each(ResidualBlock::sync_stats);
    }
}

/// SqueezeNet's Fire block with batch norm at its output (GraspNet, section 4.1): a 1x1 squeeze,
/// then 1x1 and 3x3 expands concatenated, batch norm, ReLU.
#[derive(Module, Debug)]
pub struct Fire {
    pub squeeze: Conv2d,
    pub expand1: Conv2d,
    pub expand3: Conv2d,
    pub bn: Option<BatchNorm>,
}

impl Fire {
    /// A Fire block with `out` output channels (half from each expand) and `out / squeeze_ratio`
    /// squeeze channels.
    pub fn new(in_channels: usize, out: usize, squeeze_ratio: usize, device: &Device) -> Self {
        let s = (out / squeeze_ratio).max(1);
        let half = out / 2;
        Self {
            squeeze: ConvSpec::new(in_channels, s, 1).conv(true, device),
            expand1: ConvSpec::new(s, half, 1).conv(false, device),
            expand3: ConvSpec::new(s, out - half, 3).conv(false, device),
            bn: Some(BatchNormConfig::new(out).init(device)),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let s = relu(conv_op::forward(&self.squeeze, x));
        let e = Tensor::cat(
            vec![
                conv_op::forward(&self.expand1, s.clone()),
                conv_op::forward(&self.expand3, s),
            ],
            1,
        );
        relu(match &self.bn {
            Some(bn) => batch_norm_op::forward(bn, e),
            None => e,
        })
    }

    pub fn sync_stats(&self) {
        if let Some(bn) = &self.bn {
            sync_batch_norm(bn);
        }
    }

    /// The batch norm split between the two expands and folded into them.
    pub fn fold(self) -> Self {
        let Some(bn) = self.bn else { return self };
        let (scale, shift) = batch_norm_affine(&bn);
        let [half, ..] = self.expand1.weight.dims();
        let [total] = scale.dims();
        Self {
            squeeze: self.squeeze,
            expand1: fold_affine_into_conv(
                self.expand1,
                scale.clone().narrow(0, 0, half),
                shift.clone().narrow(0, 0, half),
            ),
            expand3: fold_affine_into_conv(
                self.expand3,
                scale.narrow(0, half, total - half),
                shift.narrow(0, half, total - half),
            ),
            bn: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::RunningState;
    use burn::tensor::Distribution;

    fn randomise(bn: &mut BatchNorm, c: usize, device: &Device) {
        let r = |lo: f64, hi: f64| Tensor::<1>::random([c], Distribution::Uniform(lo, hi), device);
        bn.gamma = Param::from_tensor(r(0.5, 1.5));
        bn.beta = Param::from_tensor(r(-0.5, 0.5));
        bn.running_mean = RunningState::new(r(-1.0, 1.0));
        bn.running_var = RunningState::new(r(0.3, 2.0));
    }

    fn input(c: usize, device: &Device) -> Tensor<4> {
        Tensor::random([2, c, 9, 9], Distribution::Uniform(-1.0, 1.0), device)
    }

    fn max_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

    #[test]
    fn folded_conv_bn_computes_the_same() {
        let device = Device::flex();
        let mut cb = ConvSpec::new(3, 5, 3).conv_bn(&device);
        randomise(cb.bn.as_mut().unwrap(), 5, &device);
        let x = input(3, &device);
        let before = cb.forward(x.clone());
        let after = cb.fold().forward(x);
        assert!(max_diff(before, after) < 1e-4);
    }

    #[test]
    fn folded_fire_and_preact_blocks_compute_the_same() {
        let device = Device::flex();
        let mut fire = Fire::new(4, 6, 2, &device);
        randomise(fire.bn.as_mut().unwrap(), 6, &device);
        let x = input(4, &device);
        let before = fire.forward(x.clone());
        assert!(max_diff(before, fire.fold().forward(x.clone())) < 1e-4);

        let mut block = PreActBlock::new(4, 8, 2, &device);
        randomise(block.conv1.bn.as_mut().unwrap(), 8, &device);
        randomise(&mut block.bn1, 4, &device);
        let before = block.forward(x.clone());
        assert!(max_diff(before, block.fold().forward(x)) < 1e-4);
    }

    #[test]
    fn output_sides() {
        assert_eq!(conv_out(224, 7, 2, 3, 1), 112);
        assert_eq!(conv_out(112, 3, 2, 1, 1), 56);
        assert_eq!(conv_out(7, 3, 2, 1, 1), 4);
        assert_eq!(conv_out(56, 3, 1, 8, 8), 56);
    }
}
