//! `resnet_unimodal` and `resnet_multimodal` (paper 001): a ResNet backbone regressing one grasp.
//!
//! - Uni-modal: one backbone on three channels, RGB or RGD (depth in place of blue), then two fully
//!   connected layers with ReLU and dropout after the first.
//! - Multi-modal: one backbone on RGB and one on depth repeated to three channels; their pooled
//!   features are normalised (see below) and concatenated, then three fully connected layers with
//!   ReLU and dropout after the first two.
//!
//! Choices where the paper is silent: hidden widths (full presets 1024 for the uni-modal head,
//! 1024 and 512 for the multi-modal one), dropout 0.5, and the output encoding: (x, y, w, h) over the
//! input side, then (sin 2θ, cos 2θ). The paper fine-tunes ImageNet weights; none can be had here,
//! so every preset trains from scratch (full presets: ResNet-152 uni-modal, 2 x ResNet-50 multi-modal).
//! - The multi-modal features: the paper L2-normalises each branch's pooled features. Here each
//!   branch's features are standardised over their channels instead (minus the image's mean over
//!   the channels, over the root mean square of the rest; no parameters): the same direction-only
//!   normalisation without the common offset. Post-ReLU pooled features share a large common
//!   component, and L2-normalised (even rescaled to a root mean square of 1) it kept most of
//!   `fc1`'s units below zero for every image (86 of 128 in a model trained that way), so the head
//!   lost the object's position, which a linear read-out of the backbone's features still gave.
//! - Trained from scratch, dropout in this narrow head (0.3 after `fc1` and `fc2` at 128 and 64
//!   units) kept SGD at the mean grasp for about ten epochs, with either normalisation; the shipped
//!   `resnet_multimodal` trains without it (`dropout: 0`).

use super::blocks::{Backbone, BackboneConfig, BlockKind};
use super::ModelConfigError;
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

/// Values regressed per grasp: x, y, w, h, sin 2θ, cos 2θ.
pub const GRASP_VALUES: usize = 6;

/// The three channels a uni-modal network sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UnimodalInput {
    Rgb,
    /// Red, green and depth.
    Rgd,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResnetUnimodalConfig {
    pub input_size: usize,
    pub input: UnimodalInput,
    pub backbone: BackboneConfig,
    pub hidden: usize,
    pub dropout: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResnetMultimodalConfig {
    pub input_size: usize,
    pub backbone: BackboneConfig,
    pub hidden: [usize; 2],
    pub dropout: f64,
}

fn small_backbone() -> BackboneConfig {
    BackboneConfig {
        block: BlockKind::Basic,
        layers: [1, 1, 1, 1],
        widths: [16, 32, 64, 128],
        stem: 16,
    }
}

fn tiny_backbone() -> BackboneConfig {
    BackboneConfig {
        block: BlockKind::Basic,
        layers: [1, 1, 1, 1],
        widths: [8, 8, 16, 16],
        stem: 8,
    }
}

fn check(
    input_size: usize,
    backbone: &BackboneConfig,
    dropout: f64,
    model: &'static str,
) -> Result<(), ModelConfigError> {
    if input_size < 32 || backbone.widths.contains(&0) || backbone.stem == 0 {
        return Err(ModelConfigError::Sizes { model });
    }
    if backbone.layers.contains(&0) {
        return Err(ModelConfigError::NoBlocks { model });
    }
    if !(0.0..1.0).contains(&dropout) {
        return Err(ModelConfigError::Dropout {
            model,
            value: dropout,
        });
    }
    Ok(())
}

impl ResnetUnimodalConfig {
    pub fn full() -> Self {
        Self {
            input_size: 224,
            input: UnimodalInput::Rgd,
            backbone: BackboneConfig::resnet(152).expect("152 is a ResNet depth"),
            hidden: 1024,
            dropout: 0.5,
        }
    }

    pub fn small() -> Self {
        Self {
            input_size: 224,
            input: UnimodalInput::Rgd,
            backbone: small_backbone(),
            hidden: 128,
            dropout: 0.3,
        }
    }

    pub fn tiny() -> Self {
        Self {
            input_size: 64,
            input: UnimodalInput::Rgd,
            backbone: tiny_backbone(),
            hidden: 32,
            dropout: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), ModelConfigError> {
        check(
            self.input_size,
            &self.backbone,
            self.dropout,
            "resnet_unimodal",
        )?;
        if self.hidden == 0 {
            return Err(ModelConfigError::Hidden {
                model: "resnet_unimodal",
                what: "hidden width",
            });
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> ResnetUnimodal {
        ResnetUnimodal {
            backbone: self.backbone.init(3, device),
            fc1: LinearConfig::new(self.backbone.features(), self.hidden).init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
            fc2: LinearConfig::new(self.hidden, GRASP_VALUES).init(device),
        }
    }
}

impl ResnetMultimodalConfig {
    pub fn full() -> Self {
        Self {
            input_size: 224,
            backbone: BackboneConfig::resnet(50).expect("50 is a ResNet depth"),
            hidden: [1024, 512],
            dropout: 0.5,
        }
    }

    pub fn small() -> Self {
        Self {
            input_size: 224,
            backbone: small_backbone(),
            hidden: [128, 64],
            dropout: 0.3,
        }
    }

    pub fn tiny() -> Self {
        Self {
            input_size: 64,
            backbone: tiny_backbone(),
            hidden: [32, 16],
            dropout: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), ModelConfigError> {
        check(
            self.input_size,
            &self.backbone,
            self.dropout,
            "resnet_multimodal",
        )?;
        if self.hidden.contains(&0) {
            return Err(ModelConfigError::Hidden {
                model: "resnet_multimodal",
                what: "hidden widths",
            });
        }
        Ok(())
    }

    pub fn init(&self, device: &Device) -> ResnetMultimodal {
        let f = self.backbone.features();
        ResnetMultimodal {
            rgb: self.backbone.init(3, device),
            depth: self.backbone.init(3, device),
            fc1: LinearConfig::new(2 * f, self.hidden[0]).init(device),
            fc2: LinearConfig::new(self.hidden[0], self.hidden[1]).init(device),
            fc3: LinearConfig::new(self.hidden[1], GRASP_VALUES).init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
        }
    }
}

#[derive(Module, Debug)]
pub struct ResnetUnimodal {
    pub backbone: Backbone,
    pub fc1: Linear,
    pub dropout: Dropout,
    pub fc2: Linear,
}

impl ResnetUnimodal {
    /// Three channels `[batch, 3, n, n]` -> one grasp per image `[batch, 6]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let h = relu(self.fc1.forward(self.backbone.forward(x)));
        self.fc2.forward(self.dropout.forward(h))
    }

    pub fn sync_stats(&self) {
        self.backbone.sync_stats();
    }

    pub fn fold(self) -> Self {
        Self {
            backbone: self.backbone.fold(),
            ..self
        }
    }
}

#[derive(Module, Debug)]
pub struct ResnetMultimodal {
    pub rgb: Backbone,
    pub depth: Backbone,
    pub fc1: Linear,
    pub fc2: Linear,
    pub fc3: Linear,
    pub dropout: Dropout,
}

/// Each row standardised over its entries: minus the row's mean, over the root mean square of what
/// is left (clamped at 1e-6), so zero mean and root mean square 1 per row (see the module doc).
pub fn standardise_rows(x: Tensor<2>) -> Tensor<2> {
    let centred = x.clone() - x.mean_dim(1);
    let rms = centred
        .clone()
        .powf_scalar(2.0)
        .mean_dim(1)
        .sqrt()
        .clamp_min(1e-6);
    centred / rms
}

impl ResnetMultimodal {
    /// RGB `[batch, 3, n, n]` and depth repeated to `[batch, 3, n, n]` -> `[batch, 6]`.
    pub fn forward(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<2> {
        let f = Tensor::cat(
            vec![
                standardise_rows(self.rgb.forward(rgb)),
                standardise_rows(self.depth.forward(depth)),
            ],
            1,
        );
        let h = self.dropout.forward(relu(self.fc1.forward(f)));
        let h = self.dropout.forward(relu(self.fc2.forward(h)));
        self.fc3.forward(h)
    }

    pub fn sync_stats(&self) {
        self.rgb.sync_stats();
        self.depth.sync_stats();
    }

    pub fn fold(self) -> Self {
        Self {
            rgb: self.rgb.fold(),
            depth: self.depth.fold(),
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardised_rows_have_zero_mean_and_unit_rms() {
        let device = burn::tensor::Device::flex();
        let x = Tensor::<2>::from_data([[0.5f32, 0.7, 0.9, 2.0], [3.0, 3.0, 3.0, 3.0]], &device);
        let v: Vec<f32> = standardise_rows(x)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let row = &v[..4];
        let mean = row.iter().sum::<f32>() / 4.0;
        let rms = (row.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / 4.0).sqrt();
        assert!(mean.abs() < 1e-5 && (rms - 1.0).abs() < 1e-4, "{row:?}");
        // A constant row has nothing to standardise: zeros, not NaN.
        assert!(v[4..].iter().all(|a| *a == 0.0), "{v:?}");
    }
}
