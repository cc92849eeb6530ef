//! Data sets: Cornell, Cornell-crops and Jacquard readers, the synthetic generator, and cross-validation folds.
//!
//! Every source becomes [`Sample`]s: an [`RgbdFrame`] with its labelled rectangles.

pub mod cornell;
pub mod cornell_crops;
mod depth_io;
pub mod folds;
pub mod jacquard;
pub(crate) mod pcd;
pub mod protocol;
mod rgb_io;
pub mod synth;

pub use depth_io::{decode_depth_tiff, read_depth_tiff, write_depth_tiff};
pub use folds::{Folds, SplitKind};
pub use protocol::{part_indices, Part};
pub use rgb_io::{decode_rgb, read_rgb};

use crate::frame::{FrameError, RgbdFrame};
use crate::geometry::GraspRect;
use crate::proposals::ProposalMode;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Frame { path: PathBuf, source: FrameError },
    #[error("{0}")]
    Folds(String),
}

impl DataError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn parse(path: &Path, line: usize, message: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub(crate) fn format(path: &Path, message: impl std::fmt::Display) -> Self {
        Self::Format {
            path: path.to_path_buf(),
            message: message.to_string(),
        }
    }
}

/// One labelled frame of a data set.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The image's name in its data set (Cornell: `pcd0100`).
    pub name: String,
    pub frame: RgbdFrame,
    pub positives: Vec<GraspRect>,
    pub negatives: Vec<GraspRect>,
    /// Labelled rectangles dropped on reading because a corner was NaN.
    pub skipped_rects: usize,
}

/// A data set on disk: a list of images, read one at a time.
pub trait GraspDataset: Send + Sync {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Name of image `index`.
    fn name(&self, index: usize) -> &str;
    /// Object shown in image `index`, for object-wise folds; `None` when the set has no object map.
    fn object_id(&self, index: usize) -> Option<&str>;
    fn load(&self, index: usize) -> Result<Sample, DataError>;
    /// Which reader this is ("cornell", "cornell_crops", "jacquard").
    fn kind(&self) -> &'static str;
    /// How the network views an image of this set: the centre crop of a camera frame, or the
    /// whole image of a set that is already cropped.
    fn view(&self) -> ProposalMode {
        ProposalMode::Center
    }
}

/// Opens a Cornell or Jacquard data set, telling them apart by their file names.
pub fn open_dataset(root: &Path) -> Result<Box<dyn GraspDataset>, DataError> {
    if !root.is_dir() {
        return Err(DataError::format(root, "not a directory"));
    }
    let crops = cornell_crops::CornellCropsDataset::open(root)?;
    if !crops.is_empty() {
        return Ok(Box::new(crops));
    }
    let cornell = cornell::CornellDataset::open(root)?;
    if !cornell.is_empty() {
        return Ok(Box::new(cornell));
    }
    let jacquard = jacquard::JacquardDataset::open(root)?;
    if !jacquard.is_empty() {
        return Ok(Box::new(jacquard));
    }
    Err(DataError::format(
        root,
        "no Cornell (pcdXXXXr.png), Cornell crops (pcdXXXXr_preprocessed_K.png) or Jacquard \
         (*_RGB.png) images found",
    ))
}

/// Object ids of every image, or an error when the data set has no object map.
pub fn object_ids(data: &dyn GraspDataset) -> Option<Vec<String>> {
    (0..data.len())
        .map(|i| data.object_id(i).map(str::to_owned))
        .collect()
}
