//! `resnet_grid` (paper 000, Trottier et al.): a full pre-activation residual network on RGB, depth
//! and surface normals (7 channels) predicting a 7x7 grid of grasp rectangles with confidences.
//!
//! Choices where the paper is silent:
//! - Stem: 7x7/2 convolution with batch norm and a 3x3/2 max-pool, as in the standard ResNet.
//! - Blocks: the paper's block is BN-ReLU-conv twice plus the identity (basic blocks). Five stages,
//!   the first at stride 1 and the others at stride 2, so a 224 input ends in the paper's
//!   (1024, 7, 7) -> (2048, 4, 4) shapes with the full preset's widths. The paper gives no depth;
//!   the full preset uses one block per stage (80.5 M parameters; two per stage would be 181 M).
//! - Heads: confidences from the flattened final features (the paper's point: flattening keeps the
//!   spatial error signal), rectangles from global average pooling, each one linear layer. With
//!   `rectangles_from: flat` the rectangle layer reads the flattened features too (weight
//!   `[cells * 6, channels * side * side]` instead of `[cells * 6, channels]`): averaged-away
//!   positions left the centre's offset inside its cell near the mean offset.
//! - Output encoding per cell (row-major): confidence (linear, trained towards 1 at cells holding a
//!   selected ground truth), and (x, y) = offset of the centre inside the cell in [0, 1],
//!   (w, h) = size over the input side, then (sin 2θ, cos 2θ).

use super::blocks::{conv_out, max_pool, ConvBn, ConvSpec, PreActBlock};
use super::ModelConfigError;
use super::{batch_norm_op, max_pool_op};
use burn::module::Param;
use burn::nn::pool::MaxPool2d;
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

/// Values per grid cell for a rectangle: x, y, w, h, sin 2θ, cos 2θ.
pub const RECT_VALUES: usize = 6;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResnetGridConfig {
    /// Side of the square input.
    pub input_size: usize,
    /// Channels of the stem convolution.
    pub stem: usize,
    /// Width of each of the five stages.
    pub widths: [usize; 5],
    /// Residual blocks in each stage.
    pub blocks: [usize; 5],
    /// Cells per side of the grid (7 in the paper).
    pub grid: usize,
    /// What the rectangle layer reads (absent in a config: `pooled`, the paper's).
    #[serde(default, skip_serializing_if = "RectanglesFrom::is_pooled")]
    pub rectangles_from: RectanglesFrom,
}

/// The input of the rectangle head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RectanglesFrom {
    /// Global average pooling of the final features (the paper).
    #[default]
    Pooled,
    /// The flattened final features, as the confidence head.
    Flat,
}

impl RectanglesFrom {
    pub fn is_pooled(&self) -> bool {
        *self == Self::Pooled
    }
}

impl ResnetGridConfig {
    /// The paper's size: stage outputs (1024, 7, 7) and (2048, 4, 4) at 224.
    pub fn full() -> Self {
        Self {
            input_size: 224,
            stem: 64,
            widths: [128, 256, 512, 1024, 2048],
            blocks: [1, 1, 1, 1, 1],
            grid: 7,
            rectangles_from: RectanglesFrom::Pooled,
        }
    }

    /// Trains on 2 CPU cores in hours.
    pub fn small() -> Self {
        Self {
            input_size: 224,
            stem: 24,
            widths: [24, 32, 64, 96, 128],
            blocks: [1, 1, 1, 1, 1],
            grid: 7,
            rectangles_from: RectanglesFrom::Pooled,
        }
    }

    /// For tests and quick experiments.
    pub fn tiny() -> Self {
        Self {
            input_size: 64,
            stem: 8,
            widths: [8, 8, 16, 16, 16],
            blocks: [1, 1, 1, 1, 1],
            grid: 7,
            rectangles_from: RectanglesFrom::Pooled,
        }
    }

    pub fn validate(&self) -> Result<(), ModelConfigError> {
        if self.input_size < 32 || self.stem == 0 || self.widths.contains(&0) || self.grid == 0 {
            return Err(ModelConfigError::GridSizes(Box::new(self.clone())));
        }
        if self.blocks.contains(&0) {
            return Err(ModelConfigError::NoBlocks {
                model: "resnet_grid",
            });
        }
        Ok(())
    }

    /// Side of the final feature map.
    pub fn feature_side(&self) -> usize {
        let mut n = conv_out(self.input_size, 7, 2, 3, 1);
        n = conv_out(n, 3, 2, 1, 1);
        for _ in 1..5 {
            n = conv_out(n, 3, 2, 1, 1);
        }
        n
    }

    pub fn init(&self, device: &Device) -> ResnetGrid {
        let mut blocks = Vec::new();
        let mut channels = self.stem;
        for stage in 0..5 {
            for i in 0..self.blocks[stage] {
                let stride = if stage > 0 && i == 0 { 2 } else { 1 };
                blocks.push(PreActBlock::new(
                    channels,
                    self.widths[stage],
                    stride,
                    device,
                ));
                channels = self.widths[stage];
            }
        }
        let side = self.feature_side();
        let cells = self.grid * self.grid;
        ResnetGrid {
            stem: ConvSpec::new(super::INPUT_CHANNELS, self.stem, 7)
                .stride(2)
                .conv_bn(device),
            pool: max_pool(3, 2, 1),
            blocks,
            final_bn: BatchNormConfig::new(channels).init(device),
            confidence: LinearConfig::new(channels * side * side, cells).init(device),
            rectangles: LinearConfig::new(
                match self.rectangles_from {
                    RectanglesFrom::Pooled => channels,
                    RectanglesFrom::Flat => channels * side * side,
                },
                cells * RECT_VALUES,
            )
            .init(device),
            cells,
            rectangles_flat: self.rectangles_from == RectanglesFrom::Flat,
        }
    }
}

#[derive(Module, Debug)]
pub struct ResnetGrid {
    pub stem: ConvBn,
    pub pool: MaxPool2d,
    pub blocks: Vec<PreActBlock>,
    pub final_bn: BatchNorm,
    pub confidence: Linear,
    pub rectangles: Linear,
    pub cells: usize,
    /// The rectangle layer reads the flattened features (`RectanglesFrom::Flat`), not the pooled.
    pub rectangles_flat: bool,
}

impl ResnetGrid {
    /// `[batch, 7, n, n]` -> confidences `[batch, cells]` and rectangles `[batch, cells, 6]`.
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<2>, Tensor<3>) {
        let mut h = max_pool_op::forward(&self.pool, relu(self.stem.forward(x)));
        for b in &self.blocks {
            h = b.forward(h);
        }
        let h = relu(batch_norm_op::forward(&self.final_bn, h));
        let [batch, ..] = h.dims();
        let flat: Tensor<2> = h.clone().flatten(1, 3);
        let confidence = self.confidence.forward(flat.clone());
        let features = if self.rectangles_flat {
            flat
        } else {
            h.mean_dims(&[2, 3]).flatten(1, 3)
        };
        let rects = self
            .rectangles
            .forward(features)
            .reshape([batch, self.cells, RECT_VALUES]);
        (confidence, rects)
    }

    /// The network of `to` computing the same function as this one of `from`: each stage keeps its
    /// trained blocks first and gets the added blocks after them as identities (their second
    /// convolution zero, so `x + 0`), to be trained from there. `None` when `to` is not `from`
    /// with at least as many blocks in every stage.
    pub fn deepened(
        self,
        from: &ResnetGridConfig,
        to: &ResnetGridConfig,
        device: &Device,
    ) -> Option<Self> {
        let same_but_blocks = ResnetGridConfig {
            blocks: from.blocks,
            ..to.clone()
        } == *from;
        if !same_but_blocks || from.blocks.iter().zip(&to.blocks).any(|(f, t)| t < f) {
            return None;
        }
        let mut grown = to.init(device).blocks.into_iter();
        let mut trained = self.blocks.into_iter();
        let mut blocks = Vec::new();
        for (&kept, &wanted) in from.blocks.iter().zip(&to.blocks) {
            blocks.extend(trained.by_ref().take(kept));
            // The grown stage's first `kept` blocks are replaced by the trained ones.
            for mut added in grown.by_ref().take(wanted).skip(kept) {
                let shape = added.conv2.weight.dims();
                added.conv2.weight = Param::from_tensor(Tensor::zeros(shape, device));
                blocks.push(added);
            }
        }
        Some(Self { blocks, ..self })
    }

    pub fn sync_stats(&self) {
        self.stem.sync_stats();
        self.blocks.iter().for_each(PreActBlock::sync_stats);
        super::blocks::sync_batch_norm(&self.final_bn);
    }

    pub fn fold(self) -> Self {
        Self {
            stem: self.stem.fold(),
            blocks: self.blocks.into_iter().map(PreActBlock::fold).collect(),
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_deepened_network_computes_the_same_and_only_grows() {
        let device = burn::tensor::Device::flex();
        device.seed(3);
        let from = ResnetGridConfig::tiny();
        let to = ResnetGridConfig {
            blocks: [1, 2, 1, 3, 2],
            ..from.clone()
        };
        let x = Tensor::<4>::random(
            [2, super::super::INPUT_CHANNELS, 64, 64],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let net = from.init(&device);
        let (c0, r0) = net.forward(x.clone());
        let deeper = net.clone().deepened(&from, &to, &device).unwrap();
        assert_eq!(deeper.blocks.len(), 9);
        let (c1, r1) = deeper.forward(x);
        c1.into_data()
            .assert_approx_eq::<f32>(&c0.into_data(), Default::default());
        r1.into_data()
            .assert_approx_eq::<f32>(&r0.into_data(), Default::default());
        // Fewer blocks, or any other difference, is not growing.
        let fewer = ResnetGridConfig {
            blocks: [1, 1, 1, 1, 0],
            ..from.clone()
        };
        assert!(net.clone().deepened(&from, &fewer, &device).is_none());
        let wider = ResnetGridConfig {
            stem: 16,
            ..to.clone()
        };
        assert!(net.deepened(&from, &wider, &device).is_none());
    }

    #[test]
    fn flat_rectangle_head_reads_every_position() {
        let device = burn::tensor::Device::flex();
        let pooled = ResnetGridConfig::tiny();
        let flat = ResnetGridConfig {
            rectangles_from: RectanglesFrom::Flat,
            ..pooled.clone()
        };
        let side = pooled.feature_side();
        let channels = pooled.widths[4];
        let (p, f) = (pooled.init(&device), flat.init(&device));
        assert_eq!(p.rectangles.weight.dims(), [channels, 49 * RECT_VALUES]);
        assert_eq!(
            f.rectangles.weight.dims(),
            [channels * side * side, 49 * RECT_VALUES]
        );
        let x = Tensor::<4>::ones([2, super::super::INPUT_CHANNELS, 64, 64], &device);
        let (c, r) = f.forward(x);
        assert_eq!((c.dims(), r.dims()), ([2, 49], [2, 49, RECT_VALUES]));
        // Absent from a config it means the paper's pooled head, and pooled is not written out.
        let json = serde_json::to_value(&pooled).unwrap();
        assert!(json.get("rectangles_from").is_none());
        let back: ResnetGridConfig = serde_json::from_value(json).unwrap();
        assert_eq!(back, pooled);
        let json = serde_json::to_value(&flat).unwrap();
        assert_eq!(json["rectangles_from"], "flat");
    }
}
