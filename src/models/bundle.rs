//! A model bundle: one burnpack file holding the weights and, in its metadata, a JSON header with
//! the model kind, its config, the input statistics and the bundle format version.

use super::{GraspModel, ModelConfig, ModelConfigError, ModelKind, INPUT_CHANNELS};
use crate::files::write_atomic;
use crate::preprocess::{ChannelStats, StatsError};
use burn::prelude::*;
use burn::store::burn_pack::Reader;
use burn::store::{BurnpackStore, ModuleSnapshot};
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use thiserror::Error;

/// Version of the bundle layout this build reads and writes.
pub const BUNDLE_VERSION: u32 = 1;
const FORMAT: &str = "grasp_detector.bundle";
const HEADER_KEY: &str = "grasp_detector";

#[derive(Debug, Error)]
pub enum ModelError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a model bundle ({reason})")]
    NotABundle { path: String, reason: String },
    #[error("{path}: bundle version {found}, this build reads version {supported}")]
    Version {
        path: String,
        found: u32,
        supported: u32,
    },
    #[error("{path}: holds a `{found}` model, `{expected}` was asked for")]
    WrongKind {
        path: String,
        expected: ModelKind,
        found: ModelKind,
    },
    #[error("{path}: bad config: {reason}")]
    BadConfig { path: String, reason: String },
    #[error("{path}: weights do not fit the config: {reason}")]
    Weights { path: String, reason: String },
    #[error("cannot write bundle {path}: {reason}")]
    Save { path: String, reason: String },
    #[error(transparent)]
    Config(#[from] ModelConfigError),
    #[error(transparent)]
    Stats(#[from] StatsError),
    #[error("input statistics have {found} channels, models take {expected}")]
    StatsChannels { found: usize, expected: usize },
    #[error("cannot encode the bundle: {reason}")]
    Encode { reason: String },
}

/// Everything about a bundle but its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BundleHeader {
    pub format: String,
    pub version: u32,
    /// Free text: how the model was made.
    #[serde(default)]
    pub description: String,
    pub config: ModelConfig,
    pub stats: ChannelStats,
}

/// The shipped model used when none is named (the CLI's `--kind`, the node's `model`): the best of
/// the four on held-out synthetic data that also passes both real Cornell frames (README).
pub const DEFAULT_MODEL: ModelKind = ModelKind::ResnetGrid;

/// Environment variable naming the folder of shipped bundles, for installs outside the source tree.
pub const WEIGHTS_DIR_ENV: &str = "GRASP_WEIGHTS_DIR";

/// Where the shipped bundle of `kind` lives: `$GRASP_WEIGHTS_DIR/<kind>.bpk`, or the repository's
/// `weights/` folder when the variable is unset (see [`crate::files::in_repository`]).
pub fn shipped_bundle_path(kind: ModelKind) -> std::path::PathBuf {
    let file = format!("{}.bpk", kind.name());
    match std::env::var_os(WEIGHTS_DIR_ENV) {
        Some(dir) => std::path::PathBuf::from(dir).join(file),
        None => crate::files::in_repository(&format!("weights/{file}")),
    }
}

/// A network with the statistics its inputs are standardised with.
#[derive(Debug)]
pub struct ModelBundle {
    pub header: BundleHeader,
    pub model: GraspModel,
}

fn snapshot_into(model: &GraspModel, store: &mut BurnpackStore) -> Result<(), String> {
    let r = match model {
        GraspModel::ResnetGrid(m) => m.save_into(store),
        GraspModel::ResnetUnimodal(m, _) => m.save_into(store),
        GraspModel::ResnetMultimodal(m) => m.save_into(store),
        GraspModel::Graspnet(m) => m.save_into(store),
    };
    r.map_err(|e| format!("{e:?}"))
}

fn load_from(model: &mut GraspModel, store: &mut BurnpackStore) -> Result<(), String> {
    let result = match model {
        GraspModel::ResnetGrid(m) => m.load_from(store),
        GraspModel::ResnetUnimodal(m, _) => m.load_from(store),
        GraspModel::ResnetMultimodal(m) => m.load_from(store),
        GraspModel::Graspnet(m) => m.load_from(store),
    }
    .map_err(|e| e.to_string())?;
    if let Some(e) = result.errors.first() {
        return Err(format!("{e:?} ({} errors)", result.errors.len()));
    }
    if let Some((path, _)) = result.missing.first() {
        return Err(format!(
            "tensor `{path}` missing ({} missing)",
            result.missing.len()
        ));
    }
    if let Some(path) = result.unused.first() {
        return Err(format!(
            "unexpected tensor `{path}` ({} unused)",
            result.unused.len()
        ));
    }
    Ok(())
}

impl ModelBundle {
    /// A bundle of a freshly initialised network.
    pub fn new(
        config: ModelConfig,
        stats: ChannelStats,
        device: &Device,
    ) -> Result<Self, ModelError> {
        config.validate()?;
        stats.validate()?;
        if stats.channels() != INPUT_CHANNELS {
            return Err(ModelError::StatsChannels {
                found: stats.channels(),
                expected: INPUT_CHANNELS,
            });
        }
        Ok(Self {
            model: config.init(device),
            header: BundleHeader {
                format: FORMAT.into(),
                version: BUNDLE_VERSION,
                description: String::new(),
                config,
                stats,
            },
        })
    }

    pub fn kind(&self) -> ModelKind {
        self.header.config.kind()
    }

    /// This bundle's network grown into `to`, computing the same function, for training on
    /// (see `ResnetGrid::deepened`; only `resnet_grid` grows). `None` when `to` is not this
    /// network with more blocks.
    pub fn deepened(self, to: &ModelConfig, device: &Device) -> Option<Self> {
        let (
            ModelConfig::ResnetGrid(from),
            ModelConfig::ResnetGrid(wanted),
            GraspModel::ResnetGrid(m),
        ) = (&self.header.config, to, self.model)
        else {
            return None;
        };
        let model = GraspModel::ResnetGrid(m.deepened(from, wanted, device)?);
        let header = BundleHeader {
            config: to.clone(),
            ..self.header
        };
        Some(Self { header, model })
    }

    /// The bundle as bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let encode = |reason: String| ModelError::Encode { reason };
        let header = serde_json::to_string(&self.header).map_err(|e| encode(e.to_string()))?;
        let mut store = BurnpackStore::from_bytes(None).metadata(HEADER_KEY, header);
        self.model.sync_stats();
        snapshot_into(&self.model, &mut store).map_err(encode)?;
        let bytes = store.get_bytes().map_err(|e| encode(format!("{e:?}")))?;
        Ok(bytes.to_vec())
    }

    /// Writes the bundle atomically.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let err = |reason: String| ModelError::Save {
            path: path.display().to_string(),
            reason,
        };
        let bytes = self.to_bytes().map_err(|e| err(e.to_string()))?;
        write_atomic(path, |w| w.write_all(&bytes)).map_err(|e| err(e.to_string()))
    }

    /// Reads only the header of a bundle.
    pub fn read_header(path: &Path) -> Result<BundleHeader, ModelError> {
        let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::header_of(&bytes, &path.display().to_string())
    }

    fn header_of(bytes: &[u8], path: &str) -> Result<BundleHeader, ModelError> {
        let not = |reason: String| ModelError::NotABundle {
            path: path.to_owned(),
            reason,
        };
        let reader = Reader::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| not(format!("{e:?}")))?;
        let text = reader
            .metadata()
            .get(HEADER_KEY)
            .ok_or_else(|| not("no grasp_detector header in the burnpack metadata".into()))?;
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| not(format!("header is not JSON: {e}")))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
            return Err(not(format!("header format is not `{FORMAT}`")));
        }
        let version = value.get("version").and_then(|v| v.as_u64()).unwrap_or(0) as u32;
        if version != BUNDLE_VERSION {
            return Err(ModelError::Version {
                path: path.to_owned(),
                found: version,
                supported: BUNDLE_VERSION,
            });
        }
        let header: BundleHeader =
            serde_json::from_value(value).map_err(|e| ModelError::BadConfig {
                path: path.to_owned(),
                reason: e.to_string(),
            })?;
        let bad = |reason: String| ModelError::BadConfig {
            path: path.to_owned(),
            reason,
        };
        header.config.validate().map_err(|e| bad(e.to_string()))?;
        header.stats.validate().map_err(|e| bad(e.to_string()))?;
        if header.stats.channels() != INPUT_CHANNELS {
            return Err(bad(format!(
                "input statistics have {} channels, models take {INPUT_CHANNELS}",
                header.stats.channels()
            )));
        }
        Ok(header)
    }

    /// Loads a bundle for training or further saving (batch norms kept).
    pub fn load(
        path: &Path,
        expected: Option<ModelKind>,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
            path: p.clone(),
            source,
        })?;
        Self::from_bytes(&bytes, &p, expected, device)
    }

    /// Loads a bundle for inference: batch norms folded into the convolutions.
    pub fn load_for_inference(
        path: &Path,
        expected: Option<ModelKind>,
        device: &Device,
    ) -> Result<Self, ModelError> {
        Ok(Self::load(path, expected, device)?.for_inference())
    }

    /// The bundle as inference runs it: batch norms folded into the convolutions.
    pub fn for_inference(self) -> Self {
        Self {
            header: self.header,
            model: self.model.fold(),
        }
    }

    pub fn from_bytes(
        bytes: &[u8],
        path: &str,
        expected: Option<ModelKind>,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let header = Self::header_of(bytes, path)?;
        let found = header.config.kind();
        if let Some(expected) = expected {
            if expected != found {
                return Err(ModelError::WrongKind {
                    path: path.to_owned(),
                    expected,
                    found,
                });
            }
        }
        let mut model = header.config.init(device);
        let mut store = BurnpackStore::from_bytes(Some(Bytes::from_bytes_vec(bytes.to_vec())))
            .validate(true)
            .allow_partial(false);
        load_from(&mut model, &mut store).map_err(|reason| ModelError::Weights {
            path: path.to_owned(),
            reason,
        })?;
        Ok(Self { header, model })
    }
}
