//! Which images a run scores: all of them, or the test images of one cross-validation fold, made
//! exactly as training makes its folds (`Folds::image_wise` / `Folds::object_wise` with the same
//! count and seed), so that a model is scored on images it never trained on.

use super::EvalError;
use crate::data::{object_ids, Folds, GraspDataset, SplitKind};
use serde::{Deserialize, Serialize};

/// One fold of one split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FoldChoice {
    pub kind: SplitKind,
    /// Fold whose test images are scored, `0..folds`.
    pub fold: usize,
    pub folds: usize,
    /// Seed of the fold shuffle.
    pub seed: u64,
}

/// Indices of the images to score: fold `choice.fold`'s test images, or every image when `None`.
/// The object split needs the data set's object map and fails, naming an image without one,
/// rather than falling back to an image split (that would score seen objects).
pub fn test_indices(
    data: &dyn GraspDataset,
    choice: Option<&FoldChoice>,
) -> Result<Vec<usize>, EvalError> {
    let Some(c) = choice else {
        return Ok((0..data.len()).collect());
    };
    if c.fold >= c.folds {
        return Err(EvalError::Split(format!(
            "fold {} does not exist: with {} folds they are numbered 0 to {}",
            c.fold,
            c.folds,
            c.folds.saturating_sub(1)
        )));
    }
    let folds = match c.kind {
        SplitKind::Image => Folds::image_wise(data.len(), c.folds, c.seed)?,
        SplitKind::Object => {
            let ids = object_ids(data).ok_or_else(|| {
                let missing = (0..data.len())
                    .find(|&i| data.object_id(i).is_none())
                    .map_or("?", |i| data.name(i));
                EvalError::Split(format!(
                    "the object-wise split needs the data set's object map, and image `{missing}` \
                     has no object id (Cornell: cgd_objects.txt beside the images)"
                ))
            })?;
            Folds::object_wise(&ids, c.folds, c.seed)?
        }
    };
    Ok(folds.test(c.fold).to_vec())
}
