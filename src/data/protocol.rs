//! The fixed object-wise protocol for Cornell-derived sets: an image whose object id % 5 is 0 is
//! a test image (never trained on, never used for a choice), 1 a validation image, the rest train.

use super::{DataError, GraspDataset};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// One part of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    Train,
    Val,
    Test,
}

impl Part {
    pub const ALL: [Part; 3] = [Self::Train, Self::Val, Self::Test];

    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Val => "val",
            Self::Test => "test",
        }
    }

    /// The part of an object id; `None` when the id is not a number.
    pub fn of_object(id: &str) -> Option<Self> {
        Some(match id.parse::<u64>().ok()? % 5 {
            0 => Self::Test,
            1 => Self::Val,
            _ => Self::Train,
        })
    }
}

impl std::str::FromStr for Part {
    type Err = crate::names::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| crate::names::UnknownName::new("part", s, "train, val or test"))
    }
}

/// Indices of the images of `part`. Fails, naming the image, when one has no numeric object id.
pub fn part_indices(data: &dyn GraspDataset, part: Part) -> Result<Vec<usize>, DataError> {
    let mut out = Vec::new();
    for i in 0..data.len() {
        let p = data
            .object_id(i)
            .and_then(Part::of_object)
            .ok_or_else(|| DataError::Format {
                path: PathBuf::from(data.name(i)),
                message: "the object-wise protocol needs a numeric object id for every image \
                          (Cornell: cgd_objects.txt)"
                    .into(),
            })?;
        if p == part {
            out.push(i);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_follow_the_object_id_modulo_five() {
        assert_eq!(Part::of_object("0"), Some(Part::Test));
        assert_eq!(Part::of_object("145"), Some(Part::Test));
        assert_eq!(Part::of_object("6"), Some(Part::Val));
        assert_eq!(Part::of_object("7"), Some(Part::Train));
        assert_eq!(Part::of_object("9"), Some(Part::Train));
        assert_eq!(Part::of_object("obj3"), None);
        assert_eq!("val".parse::<Part>(), Ok(Part::Val));
        assert!("dev".parse::<Part>().is_err());
    }
}
