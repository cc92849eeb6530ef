//! The fused inference path: a trained burn network compiled once, at load, into our own NHWC
//! kernels. Batch norms are folded into the convolutions, bias, residual and ReLU are applied
//! inside each convolution's GEMM tiles, weights are packed once, pooling keeps no indices, and
//! concatenations are read in place. burn (flex) stays the reference: the parity tests run both.
//!
//! Why: burn-flex spends most of a small network's time outside the arithmetic (a slow path for
//! convolutions with few channels, layout copies around every GEMM); see README, "Speed".

use super::blocks::{batch_norm_affine, Backbone, ConvBn, Fire, PreActBlock, ResidualBlock};
use super::graspnet::{DenseFire, GraspNet};
use super::to_vec as values;
use super::{
    GraspModel, ModelOutput, ResnetGrid, ResnetMultimodal, ResnetUnimodal, UnimodalInput,
    INPUT_CHANNELS,
};
use crate::preprocess::channel;
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::nn::{BatchNorm, Linear, PaddingConfig2d};
use burn::prelude::*;
use grasp_kernels::{
    max_pool, mean_pool, with_team, Affine, Conv, Deconv, Dense, Maps, PlanarInput, Target, View,
};

/// A layer's bias as numbers, zeros when it has none.
fn bias(b: &Option<burn::module::Param<Tensor<1>>>, n: usize) -> Vec<f32> {
    b.as_ref().map_or_else(|| vec![0.0; n], |b| values(b.val()))
}

/// The one padding of a symmetric explicit (or valid) padding.
fn symmetric(padding: &PaddingConfig2d) -> usize {
    match *padding {
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && t == b && t == r => t,
        PaddingConfig2d::Valid => 0,
        ref p => panic!("fused path: symmetric explicit padding only, not {p:?}"),
    }
}

/// Kernel, stride and padding of a square max-pool.
fn pool_shape(pool: &burn::nn::pool::MaxPool2d) -> [usize; 3] {
    [
        pool.kernel_size[0],
        pool.stride[0],
        symmetric(&pool.padding),
    ]
}

fn affine(bn: &BatchNorm) -> Affine {
    let (scale, shift) = batch_norm_affine(bn);
    Affine {
        scale: values(scale),
        shift: values(shift),
    }
}

fn conv(c: &Conv2d) -> Conv {
    let [out, inp, kh, kw] = c.weight.dims();
    assert!(
        kh == kw && c.groups == 1 && c.stride[0] == c.stride[1] && c.dilation[0] == c.dilation[1],
        "fused path: square, ungrouped convolutions only"
    );
    Conv::from_oihw(
        &values(c.weight.val()),
        bias(&c.bias, out),
        [out, inp, kh],
        c.stride[0],
        symmetric(&c.padding),
        c.dilation[0],
    )
}

fn conv_bn(c: &ConvBn) -> Conv {
    let mut k = conv(&c.conv);
    if let Some(bn) = &c.bn {
        k.fold_affine(&affine(bn));
    }
    k
}

fn dense(l: &Linear) -> Dense {
    let [inputs, outputs] = l.weight.dims();
    Dense {
        inputs,
        outputs,
        weights: values(l.weight.val()),
        bias: bias(&l.bias, outputs),
    }
}

fn deconv(d: &ConvTranspose2d) -> Deconv {
    let [inp, out, kh, kw] = d.weight.dims();
    assert!(
        kh == kw
            && d.groups == 1
            && d.stride[0] == d.stride[1]
            && d.padding[0] == d.padding[1]
            && d.dilation == [1, 1]
            && d.padding_out == [0, 0],
        "fused path: plain square transposed convolutions only"
    );
    Deconv::from_iokk(
        &values(d.weight.val()),
        bias(&d.bias, out),
        [inp, out, kh],
        d.stride[0],
        d.padding[0],
    )
}

/// ResNet stem and max-pool: 7x7/2 convolution + ReLU, 3x3/2 pool.
#[derive(Debug, Clone)]
struct Stem {
    conv: Conv,
    pool: [usize; 3],
}

impl Stem {
    fn new(conv: Conv, pool: &burn::nn::pool::MaxPool2d) -> Self {
        Self {
            conv,
            pool: pool_shape(pool),
        }
    }

    /// From the planes of the network input that the stem reads.
    fn forward(&self, x: PlanarInput) -> Maps {
        let h = self.conv.forward_planar(x, true);
        max_pool(&h, self.pool[0], self.pool[1], self.pool[2])
    }
}

/// Post-activation residual block (torchvision layout).
#[derive(Debug, Clone)]
struct Residual {
    convs: Vec<Conv>,
    downsample: Option<Conv>,
}

impl Residual {
    fn new(b: &ResidualBlock) -> Self {
        Self {
            convs: b.convs.iter().map(conv_bn).collect(),
            downsample: b.downsample.as_ref().map(conv_bn),
        }
    }

    fn forward(&self, x: Maps) -> Maps {
        let skip = self
            .downsample
            .as_ref()
            .map(|d| d.forward(&[x.view()], false));
        let skip = skip.as_ref().unwrap_or(&x);
        let (last, inner) = self.convs.split_last().expect("a block has convolutions");
        let mut h: Option<Maps> = None;
        for c in inner {
            h = Some(c.forward(&[h.as_ref().unwrap_or(&x).view()], true));
        }
        let input = h.as_ref().unwrap_or(&x);
        last.forward_with(&[input.view()], Some(skip.view()), true)
    }
}

/// A standard ResNet to its pooled features.
#[derive(Debug, Clone)]
struct ResnetBackbone {
    stem: Stem,
    blocks: Vec<Residual>,
}

impl ResnetBackbone {
    fn new(b: &Backbone) -> Self {
        Self {
            stem: Stem::new(conv_bn(&b.stem), &b.pool),
            blocks: b.blocks.iter().map(Residual::new).collect(),
        }
    }

    /// With the stem's weights summed over its inputs, for an input of one plane repeated.
    fn single_plane(mut self) -> Self {
        self.stem.conv = self.stem.conv.sum_inputs();
        self
    }

    fn forward(&self, x: PlanarInput) -> Vec<f32> {
        let mut h = self.stem.forward(x);
        for b in &self.blocks {
            h = b.forward(h);
        }
        mean_pool(&h)
    }
}

/// Full pre-activation block: BN-ReLU, then conv (with the next BN folded) ReLU conv, plus the
/// identity or a projection of the pre-activated input.
#[derive(Debug, Clone)]
struct PreAct {
    bn1: Affine,
    conv1: Conv,
    conv2: Conv,
    shortcut: Option<Conv>,
}

impl PreAct {
    fn new(b: &PreActBlock) -> Self {
        Self {
            bn1: affine(&b.bn1),
            conv1: conv_bn(&b.conv1),
            conv2: conv(&b.conv2),
            shortcut: b.shortcut.as_ref().map(conv),
        }
    }

    fn forward(&self, x: Maps) -> Maps {
        let a = self.bn1.apply(&x, true);
        let skip = self
            .shortcut
            .as_ref()
            .map(|s| s.forward(&[a.view()], false));
        let skip = skip.as_ref().unwrap_or(&x);
        let h = self.conv1.forward(&[a.view()], true);
        self.conv2
            .forward_with(&[h.view()], Some(skip.view()), false)
    }
}

#[derive(Debug, Clone)]
pub struct FusedGrid {
    stem: Stem,
    blocks: Vec<PreAct>,
    final_bn: Affine,
    /// Rows reordered from burn's channel-major flattening to our pixel-major one.
    confidence: Dense,
    rectangles: Dense,
    /// The rectangle layer reads the flattened features (reordered like `confidence`).
    rectangles_flat: bool,
    cells: usize,
}

/// A dense layer over flattened `[channels, side, side]` features, its rows reordered from burn's
/// channel-major flattening to our pixel-major (NHWC) one.
fn pixel_major(mut layer: Dense, channels: usize) -> Dense {
    let area = layer.inputs / channels;
    let n = layer.outputs;
    let mut reordered = vec![0.0; layer.weights.len()];
    for c in 0..channels {
        for p in 0..area {
            let (burn_row, our_row) = (c * area + p, p * channels + c);
            reordered[our_row * n..(our_row + 1) * n]
                .copy_from_slice(&layer.weights[burn_row * n..(burn_row + 1) * n]);
        }
    }
    layer.weights = reordered;
    layer
}

impl FusedGrid {
    fn new(m: &ResnetGrid) -> Self {
        let channels = m.final_bn.gamma.dims()[0];
        let rectangles = dense(&m.rectangles);
        Self {
            stem: Stem::new(conv_bn(&m.stem), &m.pool),
            blocks: m.blocks.iter().map(PreAct::new).collect(),
            final_bn: affine(&m.final_bn),
            confidence: pixel_major(dense(&m.confidence), channels),
            rectangles: if m.rectangles_flat {
                pixel_major(rectangles, channels)
            } else {
                rectangles
            },
            rectangles_flat: m.rectangles_flat,
            cells: m.cells,
        }
    }

    fn forward(&self, x: PlanarInput) -> ModelOutput {
        let mut h = self.stem.forward(x);
        for b in &self.blocks {
            h = b.forward(h);
        }
        let h = self.final_bn.apply(&h, true);
        let confidence = self.confidence.forward(&h.data, h.batch, false);
        let rects = if self.rectangles_flat {
            self.rectangles.forward(&h.data, h.batch, false)
        } else {
            self.rectangles.forward(&mean_pool(&h), h.batch, false)
        };
        ModelOutput::Grid {
            batch: h.batch,
            grid: (self.cells as f64).sqrt().round() as usize,
            confidence,
            rects,
        }
    }
}

#[derive(Debug, Clone)]
pub struct FusedUnimodal {
    planes: [usize; 3],
    backbone: ResnetBackbone,
    fc1: Dense,
    fc2: Dense,
}

impl FusedUnimodal {
    fn new(m: &ResnetUnimodal, input: UnimodalInput) -> Self {
        Self {
            planes: match input {
                UnimodalInput::Rgb => [channel::R, channel::G, channel::B],
                UnimodalInput::Rgd => [channel::R, channel::G, channel::DEPTH],
            },
            backbone: ResnetBackbone::new(&m.backbone),
            fc1: dense(&m.fc1),
            fc2: dense(&m.fc2),
        }
    }

    fn forward(&self, input: &[f32], batch: usize, side: usize) -> ModelOutput {
        let f = self
            .backbone
            .forward(PlanarInput::new(input, batch, side, &self.planes));
        let h = self.fc1.forward(&f, batch, true);
        ModelOutput::Regression {
            batch,
            values: self.fc2.forward(&h, batch, false),
        }
    }
}

/// Each row minus its mean, over the root mean square of what is left (clamped at 1e-6): the
/// multi-modal network's fusion, `resnet_regress::standardise_rows`.
fn standardise_rows(x: &mut [f32], batch: usize) {
    let d = (x.len() / batch.max(1)).max(1);
    for row in x.chunks_mut(d) {
        let mean = row.iter().sum::<f32>() / d as f32;
        row.iter_mut().for_each(|v| *v -= mean);
        let rms = (row.iter().map(|v| v * v).sum::<f32>() / d as f32)
            .sqrt()
            .max(1e-6);
        row.iter_mut().for_each(|v| *v /= rms);
    }
}

#[derive(Debug, Clone)]
pub struct FusedMultimodal {
    rgb: ResnetBackbone,
    depth: ResnetBackbone,
    fc: [Dense; 3],
}

impl FusedMultimodal {
    fn new(m: &ResnetMultimodal) -> Self {
        Self {
            rgb: ResnetBackbone::new(&m.rgb),
            depth: ResnetBackbone::new(&m.depth).single_plane(),
            fc: [dense(&m.fc1), dense(&m.fc2), dense(&m.fc3)],
        }
    }

    fn forward(&self, input: &[f32], batch: usize, side: usize) -> ModelOutput {
        // The two backbones side by side, one per thread where there are two: no thread then
        // waits at the end of every small layer for the other. With one, in turn on this thread.
        let rgb = || {
            self.rgb.forward(PlanarInput::new(
                input,
                batch,
                side,
                &[channel::R, channel::G, channel::B],
            ))
        };
        let depth = || {
            self.depth
                .forward(PlanarInput::new(input, batch, side, &[channel::DEPTH]))
        };
        let (mut a, mut b) = if rayon::current_num_threads() > 1 {
            rayon::join(rgb, depth)
        } else {
            (rgb(), depth())
        };
        standardise_rows(&mut a, batch);
        standardise_rows(&mut b, batch);
        let (da, db) = (a.len() / batch, b.len() / batch);
        let mut f = Vec::with_capacity(a.len() + b.len());
        for i in 0..batch {
            f.extend_from_slice(&a[i * da..(i + 1) * da]);
            f.extend_from_slice(&b[i * db..(i + 1) * db]);
        }
        let h = self.fc[0].forward(&f, batch, true);
        let h = self.fc[1].forward(&h, batch, true);
        ModelOutput::Regression {
            batch,
            values: self.fc[2].forward(&h, batch, false),
        }
    }
}

/// SqueezeNet Fire: squeeze 1x1 + ReLU, then both expands written side by side (batch norm
/// folded into them) with ReLU.
#[derive(Debug, Clone)]
struct FusedFire {
    squeeze: Conv,
    expand1: Conv,
    expand3: Conv,
}

impl FusedFire {
    fn new(f: &Fire) -> Self {
        let mut expand1 = conv(&f.expand1);
        let mut expand3 = conv(&f.expand3);
        if let Some(bn) = &f.bn {
            let a = affine(bn);
            let half = expand1.out_channels;
            let part = |r: std::ops::Range<usize>| Affine {
                scale: a.scale[r.clone()].to_vec(),
                shift: a.shift[r].to_vec(),
            };
            expand1.fold_affine(&part(0..half));
            expand3.fold_affine(&part(half..a.scale.len()));
        }
        Self {
            squeeze: conv(&f.squeeze),
            expand1,
            expand3,
        }
    }

    fn out_channels(&self) -> usize {
        self.expand1.out_channels + self.expand3.out_channels
    }

    fn forward(&self, x: View) -> Maps {
        let s = self.squeeze.forward(&[x], true);
        let mut out = Maps::to_overwrite(s.batch, s.height, s.width, self.out_channels());
        for (c, offset) in [
            (&self.expand1, 0),
            (&self.expand3, self.expand1.out_channels),
        ] {
            c.run(
                &[s.view()],
                Target {
                    maps: &mut out,
                    offset,
                },
                None,
                true,
            );
        }
        out
    }
}

/// Dilated Dense Fire: two Fires, their sum, and the compressing dilated 3x3 convolution reading
/// the input and all three in place of a concatenation.
#[derive(Debug, Clone)]
struct FusedDenseFire {
    fire1: FusedFire,
    fire2: FusedFire,
    compress: Conv,
}

impl FusedDenseFire {
    fn new(d: &DenseFire) -> Self {
        Self {
            fire1: FusedFire::new(&d.fire1),
            fire2: FusedFire::new(&d.fire2),
            compress: conv(&d.compress),
        }
    }

    fn forward(&self, h: &Maps) -> Maps {
        let x1 = self.fire1.forward(h.view());
        let x2 = self.fire2.forward(x1.view());
        let mut sum = x1.clone();
        sum.add(&x2);
        self.compress
            .forward(&[h.view(), x1.view(), x2.view(), sum.view()], true)
    }
}

#[derive(Debug, Clone)]
pub struct FusedGraspNet {
    stem: Stem,
    pool2: [usize; 3],
    ddf: Vec<FusedDenseFire>,
    score: [Conv; 3],
    up: [Deconv; 3],
}

impl FusedGraspNet {
    fn new(m: &GraspNet) -> Self {
        Self {
            stem: Stem::new(conv_bn(&m.conv1), &m.pool1),
            pool2: pool_shape(&m.pool2),
            ddf: m.ddf.iter().map(FusedDenseFire::new).collect(),
            score: [conv(&m.score1), conv(&m.score2), conv(&m.score4)],
            up: [deconv(&m.up4), deconv(&m.up2), deconv(&m.up1)],
        }
    }

    fn forward(&self, input: &[f32], batch: usize, side: usize) -> ModelOutput {
        let pool = |m: &Maps| max_pool(m, self.pool2[0], self.pool2[1], self.pool2[2]);
        let h = self.stem.forward(PlanarInput::new(
            input,
            batch,
            side,
            &[channel::R, channel::G, channel::B, channel::DEPTH],
        ));
        let d1 = self.ddf[0].forward(&h);
        let d2 = self.ddf[1].forward(&pool(&d1));
        let d3 = self.ddf[2].forward(&pool(&d2));
        let d4 = self.ddf[3].forward(&d3);
        let score = |i: usize, m: &Maps| self.score[i].forward(&[m.view()], false);
        let s = self.up[0].forward(&score(2, &d4));
        let s = self.up[1].forward(&Maps::add_centred(&s, &score(1, &d2)));
        let s = self.up[2].forward(&Maps::add_centred(&s, &score(0, &d1)));
        let logits = s.crop_centre(side, side);
        // Softmax over two classes: the graspable one's probability is a sigmoid of the margin.
        let probability = logits
            .data
            .chunks(2)
            .map(|l| 1.0 / (1.0 + (l[0] - l[1]).exp()))
            .collect();
        ModelOutput::Affordance {
            batch,
            side: logits.height,
            probability,
        }
    }
}

/// A network compiled for the fused path.
// One per loaded bundle, so the size difference between variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum FusedModel {
    ResnetGrid(FusedGrid),
    ResnetUnimodal(FusedUnimodal),
    ResnetMultimodal(FusedMultimodal),
    Graspnet(FusedGraspNet),
}

impl FusedModel {
    /// Compiles `model` (folded or not: batch norms are folded here either way).
    pub fn compile(model: &GraspModel) -> Self {
        match model {
            GraspModel::ResnetGrid(m) => Self::ResnetGrid(FusedGrid::new(m)),
            GraspModel::ResnetUnimodal(m, input) => {
                Self::ResnetUnimodal(FusedUnimodal::new(m, *input))
            }
            GraspModel::ResnetMultimodal(m) => Self::ResnetMultimodal(FusedMultimodal::new(m)),
            GraspModel::Graspnet(m) => Self::Graspnet(FusedGraspNet::new(m)),
        }
    }

    /// The same contract as [`GraspModel::forward`]: standardised planar seven-channel inputs
    /// `[batch, 7, side, side]` in, plain numbers out.
    pub fn forward(&self, input: &[f32], batch: usize, side: usize) -> ModelOutput {
        assert_eq!(
            input.len(),
            batch * INPUT_CHANNELS * side * side,
            "fused forward: input size"
        );
        // The pass runs on this thread with helpers spinning for each next layer
        // (`with_team`): no thread sleeps between layers or waits for a wake-up at the pass's
        // start and end. The multi-modal network's two backbones run side by side instead,
        // one per thread, on one of rayon's threads: a layer's parallel loop started from
        // outside the pool waits on a lock for its end (about 9 us a layer on this machine, 2
        // us from inside); `scope` runs in place when already on the pool. With one thread
        // there is nothing to share: everything runs here, without handing the pass to the
        // pool's one worker and waiting for it to wake.
        match self {
            Self::ResnetGrid(m) => with_team(|| {
                let planes: [usize; INPUT_CHANNELS] = std::array::from_fn(|c| c);
                m.forward(PlanarInput::new(input, batch, side, &planes))
            }),
            Self::ResnetUnimodal(m) => with_team(|| m.forward(input, batch, side)),
            Self::ResnetMultimodal(m) if rayon::current_num_threads() > 1 => {
                rayon::scope(|_| m.forward(input, batch, side))
            }
            Self::ResnetMultimodal(m) => m.forward(input, batch, side),
            Self::Graspnet(m) => with_team(|| m.forward(input, batch, side)),
        }
    }
}
