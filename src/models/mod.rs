//! The grasp networks in burn, behind one enum: [`ModelKind`] names them, [`ModelConfig`] sizes
//! them (the papers' full presets and small ones that train on 2 CPU cores), [`GraspModel`] runs
//! them on a batch of standardised seven-channel inputs and returns a [`ModelOutput`] of plain
//! numbers for `decode`. Only this room (and training) sees burn's tensors.

pub mod batch_norm_op;
pub mod blocks;
pub mod bundle;
pub mod conv_op;
mod flex_data;
pub mod fused;
pub mod graspnet;
pub mod max_pool_op;
pub mod resnet_grid;
pub mod resnet_regress;

pub use bundle::{
    shipped_bundle_path, ModelBundle, ModelError, BUNDLE_VERSION, DEFAULT_MODEL, WEIGHTS_DIR_ENV,
};
pub use graspnet::{BlobGraspConfig, GraspNet, GraspNetConfig};
pub use resnet_grid::{RectanglesFrom, ResnetGrid, ResnetGridConfig};
pub use resnet_regress::{
    ResnetMultimodal, ResnetMultimodalConfig, ResnetUnimodal, ResnetUnimodalConfig, UnimodalInput,
};

use crate::names::UnknownName;
use crate::preprocess::channel;
use burn::module::Module;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Channels of the standard input: RGB, depth, normals.
pub const INPUT_CHANNELS: usize = channel::COUNT;
/// Channels GraspNet reads: RGB and depth.
pub const INPUT_CHANNELS_RGBD: usize = 4;

/// The networks, selectable by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    ResnetGrid,
    ResnetUnimodal,
    ResnetMultimodal,
    Graspnet,
}

impl ModelKind {
    pub const ALL: [ModelKind; 4] = [
        Self::ResnetGrid,
        Self::ResnetUnimodal,
        Self::ResnetMultimodal,
        Self::Graspnet,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::ResnetGrid => "resnet_grid",
            Self::ResnetUnimodal => "resnet_unimodal",
            Self::ResnetMultimodal => "resnet_multimodal",
            Self::Graspnet => "graspnet",
        }
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ModelKind {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
                UnknownName::new("model", s, format!("one of {}", names.join(", ")))
            })
    }
}

/// Size presets of every network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The paper's size.
    Full,
    /// Trains on 2 CPU cores; what the shipped models use.
    Small,
    /// Seconds to train; for tests.
    Tiny,
}

impl Preset {
    pub const ALL: [Preset; 3] = [Self::Full, Self::Small, Self::Tiny];

    pub fn name(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Small => "small",
            Self::Tiny => "tiny",
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| UnknownName::new("preset", s, "full, small or tiny"))
    }
}

/// A network config that cannot be built; the message names the model and the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelConfigError {
    #[error("resnet_grid: sizes must be positive and the input at least 32: {0:?}")]
    GridSizes(Box<ResnetGridConfig>),
    #[error("{model}: sizes must be positive and the input at least 32")]
    Sizes { model: &'static str },
    #[error("{model}: every stage needs at least one block")]
    NoBlocks { model: &'static str },
    #[error("{model}: dropout must be in [0, 1), not {value}")]
    Dropout { model: &'static str, value: f64 },
    /// `what`: the hidden layer or layers.
    #[error("{model}: {what} must be positive")]
    Hidden {
        model: &'static str,
        what: &'static str,
    },
    #[error("graspnet: input_size must be a multiple of 16 and at least 32, not {0}")]
    GraspnetInputSize(usize),
    #[error("graspnet: channel counts must be positive")]
    GraspnetChannels,
    #[error(
        "graspnet: need 0 < alpha <= 4 and dilation >= 1 (alpha {alpha}, dilation {dilation})"
    )]
    GraspnetShape { alpha: f64, dilation: usize },
    #[error(
        "graspnet: grasp needs opening_scale, plate_px and reference_input > 0, a finite margin and 0 <= fallback_fraction < 1: {0:?}"
    )]
    GraspnetDecoder(Box<BlobGraspConfig>),
    #[error("{what} {value} is beyond the largest supported ({max})")]
    TooLarge {
        what: &'static str,
        value: usize,
        max: usize,
    },
}

/// Largest sizes a config may name. Above every preset (the full ResNet-152 has 36 blocks in a
/// stage and 512 channels before its 4x expansion) with room to spare, and small enough that
/// building a network a bundle's header describes stays cheap whatever it claims: burn allocates
/// weights lazily, but blocks, layers and running statistics are built at once.
pub const MAX_CHANNELS: usize = 4096;
/// Most residual blocks (or Fire pairs) in one stage.
pub const MAX_BLOCKS: usize = 64;
/// Largest input side.
pub const MAX_INPUT: usize = 2048;
/// Most grid cells per side, and largest hidden layer of a regression head.
pub const MAX_GRID: usize = 64;
pub const MAX_HIDDEN: usize = 16384;

/// A network's kind and shape, as kept in a bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ModelConfig {
    ResnetGrid(ResnetGridConfig),
    ResnetUnimodal(ResnetUnimodalConfig),
    ResnetMultimodal(ResnetMultimodalConfig),
    Graspnet(GraspNetConfig),
}

impl ModelConfig {
    /// Whether both build the same network (the same weights fit it), whatever their decoding
    /// settings.
    pub fn same_network(&self, other: &Self) -> bool {
        match (self, other) {
            (Self::Graspnet(a), Self::Graspnet(b)) => {
                GraspNetConfig {
                    grasp: b.grasp.clone(),
                    ..a.clone()
                } == *b
            }
            _ => self == other,
        }
    }

    pub fn preset(kind: ModelKind, preset: Preset) -> Self {
        use Preset::*;
        match kind {
            ModelKind::ResnetGrid => Self::ResnetGrid(match preset {
                Full => ResnetGridConfig::full(),
                Small => ResnetGridConfig::small(),
                Tiny => ResnetGridConfig::tiny(),
            }),
            ModelKind::ResnetUnimodal => Self::ResnetUnimodal(match preset {
                Full => ResnetUnimodalConfig::full(),
                Small => ResnetUnimodalConfig::small(),
                Tiny => ResnetUnimodalConfig::tiny(),
            }),
            ModelKind::ResnetMultimodal => Self::ResnetMultimodal(match preset {
                Full => ResnetMultimodalConfig::full(),
                Small => ResnetMultimodalConfig::small(),
                Tiny => ResnetMultimodalConfig::tiny(),
            }),
            ModelKind::Graspnet => Self::Graspnet(match preset {
                Full => GraspNetConfig::full(),
                Small => GraspNetConfig::small(),
                Tiny => GraspNetConfig::tiny(),
            }),
        }
    }

    pub fn kind(&self) -> ModelKind {
        match self {
            Self::ResnetGrid(_) => ModelKind::ResnetGrid,
            Self::ResnetUnimodal(_) => ModelKind::ResnetUnimodal,
            Self::ResnetMultimodal(_) => ModelKind::ResnetMultimodal,
            Self::Graspnet(_) => ModelKind::Graspnet,
        }
    }

    /// Side of the square input the network takes.
    pub fn input_size(&self) -> usize {
        match self {
            Self::ResnetGrid(c) => c.input_size,
            Self::ResnetUnimodal(c) => c.input_size,
            Self::ResnetMultimodal(c) => c.input_size,
            Self::Graspnet(c) => c.input_size,
        }
    }

    /// Sets the side of the square input (checked by [`Self::validate`]).
    pub fn set_input_size(&mut self, side: usize) {
        match self {
            Self::ResnetGrid(c) => c.input_size = side,
            Self::ResnetUnimodal(c) => c.input_size = side,
            Self::ResnetMultimodal(c) => c.input_size = side,
            Self::Graspnet(c) => c.input_size = side,
        }
    }

    pub fn validate(&self) -> Result<(), ModelConfigError> {
        for (what, value, max) in self.sizes() {
            if value > max {
                return Err(ModelConfigError::TooLarge { what, value, max });
            }
        }
        match self {
            Self::ResnetGrid(c) => c.validate(),
            Self::ResnetUnimodal(c) => c.validate(),
            Self::ResnetMultimodal(c) => c.validate(),
            Self::Graspnet(c) => c.validate(),
        }
    }

    /// Every size the config names, with its bound.
    fn sizes(&self) -> Vec<(&'static str, usize, usize)> {
        let backbone = |b: &blocks::BackboneConfig| {
            let mut v = vec![("stem channels", b.stem, MAX_CHANNELS)];
            v.extend(b.widths.map(|w| ("stage width", w, MAX_CHANNELS)));
            v.extend(b.layers.map(|n| ("blocks in a stage", n, MAX_BLOCKS)));
            v
        };
        let mut v = vec![("input size", self.input_size(), MAX_INPUT)];
        match self {
            Self::ResnetGrid(c) => {
                v.push(("stem channels", c.stem, MAX_CHANNELS));
                v.extend(c.widths.map(|w| ("stage width", w, MAX_CHANNELS)));
                v.extend(c.blocks.map(|n| ("blocks in a stage", n, MAX_BLOCKS)));
                v.push(("grid cells a side", c.grid, MAX_GRID));
            }
            Self::ResnetUnimodal(c) => {
                v.extend(backbone(&c.backbone));
                v.push(("hidden width", c.hidden, MAX_HIDDEN));
            }
            Self::ResnetMultimodal(c) => {
                v.extend(backbone(&c.backbone));
                v.extend(c.hidden.map(|h| ("hidden width", h, MAX_HIDDEN)));
            }
            Self::Graspnet(c) => {
                v.push(("conv1 channels", c.conv1, MAX_CHANNELS));
                v.extend(c.depths.map(|d| ("Fire depth", d, MAX_CHANNELS)));
                v.push(("squeeze ratio", c.squeeze_ratio, MAX_CHANNELS));
                v.push(("dilation", c.dilation, MAX_INPUT));
            }
        }
        v
    }

    /// A network with fresh random weights.
    pub fn init(&self, device: &Device) -> GraspModel {
        match self {
            Self::ResnetGrid(c) => GraspModel::ResnetGrid(c.init(device)),
            Self::ResnetUnimodal(c) => GraspModel::ResnetUnimodal(c.init(device), c.input),
            Self::ResnetMultimodal(c) => GraspModel::ResnetMultimodal(c.init(device)),
            Self::Graspnet(c) => GraspModel::Graspnet(c.init(device)),
        }
    }
}

/// A network of any kind.
// One lives per loaded bundle, so the size difference between variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum GraspModel {
    ResnetGrid(ResnetGrid),
    ResnetUnimodal(ResnetUnimodal, UnimodalInput),
    ResnetMultimodal(ResnetMultimodal),
    Graspnet(GraspNet),
}

/// What a network says about a batch, as plain numbers (row-major), for decoding.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelOutput {
    /// `confidence`: `[batch, cells]`; `rects`: `[batch, cells, 6]`.
    Grid {
        batch: usize,
        grid: usize,
        confidence: Vec<f32>,
        rects: Vec<f32>,
    },
    /// `[batch, 6]`: x, y, w, h over the input side, sin 2θ, cos 2θ.
    Regression { batch: usize, values: Vec<f32> },
    /// Graspable-class probability `[batch, side, side]`.
    Affordance {
        batch: usize,
        side: usize,
        probability: Vec<f32>,
    },
}

pub(crate) fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float tensor")
}

impl GraspModel {
    pub fn kind(&self) -> ModelKind {
        match self {
            Self::ResnetGrid(_) => ModelKind::ResnetGrid,
            Self::ResnetUnimodal(..) => ModelKind::ResnetUnimodal,
            Self::ResnetMultimodal(_) => ModelKind::ResnetMultimodal,
            Self::Graspnet(_) => ModelKind::Graspnet,
        }
    }

    pub fn num_params(&self) -> usize {
        match self {
            Self::ResnetGrid(m) => m.num_params(),
            Self::ResnetUnimodal(m, _) => m.num_params(),
            Self::ResnetMultimodal(m) => m.num_params(),
            Self::Graspnet(m) => m.num_params(),
        }
    }

    /// Runs the network on standardised seven-channel inputs `[batch, 7, n, n]`, each network
    /// taking the channels it was built for.
    pub fn forward_tensor(&self, x: Tensor<4>) -> ModelTensors {
        match self {
            Self::ResnetGrid(m) => {
                let (c, r) = m.forward(x);
                ModelTensors::Grid(c, r)
            }
            Self::ResnetUnimodal(m, input) => {
                let x = match input {
                    UnimodalInput::Rgb => x.narrow(1, channel::R, 3),
                    UnimodalInput::Rgd => Tensor::cat(
                        vec![
                            x.clone().narrow(1, channel::R, 2),
                            x.narrow(1, channel::DEPTH, 1),
                        ],
                        1,
                    ),
                };
                ModelTensors::Regression(m.forward(x))
            }
            Self::ResnetMultimodal(m) => {
                let rgb = x.clone().narrow(1, channel::R, 3);
                let depth = x.narrow(1, channel::DEPTH, 1).repeat_dim(1, 3);
                ModelTensors::Regression(m.forward(rgb, depth))
            }
            Self::Graspnet(m) => {
                ModelTensors::Affordance(m.forward(x.narrow(1, channel::R, INPUT_CHANNELS_RGBD)))
            }
        }
    }

    /// [`Self::forward_tensor`] on a batch given as numbers, returning numbers.
    pub fn forward(
        &self,
        input: &[f32],
        batch: usize,
        side: usize,
        device: &Device,
    ) -> ModelOutput {
        let data = TensorData::new(input.to_vec(), [batch, INPUT_CHANNELS, side, side]);
        let x = Tensor::<4>::from_data(data, device);
        match self.forward_tensor(x) {
            ModelTensors::Grid(c, r) => {
                let [_, cells] = c.dims();
                ModelOutput::Grid {
                    batch,
                    grid: (cells as f64).sqrt().round() as usize,
                    confidence: to_vec(c),
                    rects: to_vec(r),
                }
            }
            ModelTensors::Regression(v) => ModelOutput::Regression {
                batch,
                values: to_vec(v),
            },
            ModelTensors::Affordance(logits) => {
                let p = burn::tensor::activation::softmax(logits, 1).narrow(1, 1, 1);
                ModelOutput::Affordance {
                    batch,
                    side,
                    probability: to_vec(p),
                }
            }
        }
    }

    /// A copy for inference: no autodiff, batch norm and dropout in evaluation mode.
    pub fn valid(&self) -> Self {
        match self {
            Self::ResnetGrid(m) => Self::ResnetGrid(m.valid()),
            Self::ResnetUnimodal(m, i) => Self::ResnetUnimodal(m.valid(), *i),
            Self::ResnetMultimodal(m) => Self::ResnetMultimodal(m.valid()),
            Self::Graspnet(m) => Self::Graspnet(m.valid()),
        }
    }

    /// Brings every batch norm's running statistics up to date (before saving).
    pub fn sync_stats(&self) {
        match self {
            Self::ResnetGrid(m) => m.sync_stats(),
            Self::ResnetUnimodal(m, _) => m.sync_stats(),
            Self::ResnetMultimodal(m) => m.sync_stats(),
            Self::Graspnet(m) => m.sync_stats(),
        }
    }

    /// The network with batch norms folded into the convolutions that precede them (inference).
    pub fn fold(self) -> Self {
        match self {
            Self::ResnetGrid(m) => Self::ResnetGrid(m.fold()),
            Self::ResnetUnimodal(m, i) => Self::ResnetUnimodal(m.fold(), i),
            Self::ResnetMultimodal(m) => Self::ResnetMultimodal(m.fold()),
            Self::Graspnet(m) => Self::Graspnet(m.fold()),
        }
    }
}

/// Raw outputs as tensors (for training losses).
#[allow(clippy::large_enum_variant)] // short-lived, one per forward pass
pub enum ModelTensors {
    Grid(Tensor<2>, Tensor<3>),
    Regression(Tensor<2>),
    Affordance(Tensor<4>),
}

/// The CPU backends a model runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// Our fused NHWC kernels ([`fused`]), compiled from the network burn-flex loaded: the
    /// fastest here, and checked against flex by parity tests. Inference only.
    #[default]
    Fused,
    /// burn-flex: pure Rust, gemm and rayon; what training runs on.
    Flex,
    /// burn-ndarray, kept working (and checked against flex by a parity test).
    Ndarray,
}

impl BackendKind {
    /// The burn device the weights are loaded on (flex for the fused path, which compiles them).
    pub fn device(self) -> Device {
        match self {
            Self::Fused | Self::Flex => Device::flex(),
            // Upstream deprecates burn-ndarray in favour of flex; it stays selectable on purpose.
            #[allow(deprecated)]
            Self::Ndarray => Device::ndarray(),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Fused => "fused",
            Self::Flex => "flex",
            Self::Ndarray => "ndarray",
        }
    }
}

impl std::str::FromStr for BackendKind {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "fused" => Ok(Self::Fused),
            "flex" => Ok(Self::Flex),
            "ndarray" => Ok(Self::Ndarray),
            _ => Err(UnknownName::new("backend", s, "fused, flex or ndarray")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decoding_settings_leave_the_network_the_same() {
        let a = ModelConfig::preset(ModelKind::Graspnet, Preset::Small);
        let mut b = a.clone();
        if let ModelConfig::Graspnet(g) = &mut b {
            g.grasp.opening_scale = 0.7;
            g.grasp.plate_px = 18.0;
        }
        assert!(a.same_network(&b) && a != b);
        if let ModelConfig::Graspnet(g) = &mut b {
            g.conv1 += 8;
        }
        assert!(!a.same_network(&b));
        let grid = ModelConfig::preset(ModelKind::ResnetGrid, Preset::Small);
        assert!(grid.same_network(&grid.clone()) && !grid.same_network(&a));
    }
}
