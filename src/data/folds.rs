//! Cross-validation folds: image-wise (a seeded shuffle of images) and object-wise (every image of an
//! object in one fold).

use super::DataError;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How images are split into folds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitKind {
    Image,
    Object,
}

impl std::str::FromStr for SplitKind {
    type Err = crate::names::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "image" => Ok(Self::Image),
            "object" => Ok(Self::Object),
            _ => Err(crate::names::UnknownName::new(
                "split",
                s,
                "`image` or `object`",
            )),
        }
    }
}

/// The test indices of each fold; the rest of the images train.
#[derive(Debug, Clone, PartialEq)]
pub struct Folds {
    folds: Vec<Vec<usize>>,
    len: usize,
}

fn check_count(k: usize, units: usize, what: &str) -> Result<(), DataError> {
    if k < 2 || k > units {
        return Err(DataError::Folds(format!(
            "cannot make {k} folds from {units} {what} (need 2 <= folds <= {what})"
        )));
    }
    Ok(())
}

impl Folds {
    /// `k` folds of a seeded shuffle of `n` images; sizes differ by at most one.
    pub fn image_wise(n: usize, k: usize, seed: u64) -> Result<Self, DataError> {
        check_count(k, n, "images")?;
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
        let mut folds = vec![Vec::new(); k];
        for (i, image) in order.into_iter().enumerate() {
            folds[i % k].push(image);
        }
        folds.iter_mut().for_each(|f| f.sort_unstable());
        Ok(Self { folds, len: n })
    }

    /// `k` folds with all images of one object in the same fold: objects are shuffled by `seed`, then
    /// each goes to the fold with the fewest images so far.
    pub fn object_wise(object_ids: &[String], k: usize, seed: u64) -> Result<Self, DataError> {
        let mut by_object: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
        for (i, id) in object_ids.iter().enumerate() {
            by_object.entry(id).or_default().push(i);
        }
        check_count(k, by_object.len(), "objects")?;
        let mut groups: Vec<Vec<usize>> = by_object.into_values().collect();
        groups.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
        let mut folds: Vec<Vec<usize>> = vec![Vec::new(); k];
        for g in groups {
            let smallest = (0..k).min_by_key(|&f| folds[f].len()).expect("k >= 2");
            folds[smallest].extend(g);
        }
        folds.iter_mut().for_each(|f| f.sort_unstable());
        Ok(Self {
            folds,
            len: object_ids.len(),
        })
    }

    pub fn count(&self) -> usize {
        self.folds.len()
    }

    /// Test images of fold `k`.
    pub fn test(&self, k: usize) -> &[usize] {
        &self.folds[k]
    }

    /// Training images of fold `k`: every image not in its test set.
    pub fn train(&self, k: usize) -> Vec<usize> {
        let test = &self.folds[k];
        (0..self.len)
            .filter(|i| test.binary_search(i).is_err())
            .collect()
    }

    pub fn sizes(&self) -> Vec<usize> {
        self.folds.iter().map(Vec::len).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_folds_partition_and_are_seeded() {
        let f = Folds::image_wise(23, 5, 7).unwrap();
        let mut all: Vec<usize> = (0..5).flat_map(|k| f.test(k).to_vec()).collect();
        all.sort_unstable();
        assert_eq!(all, (0..23).collect::<Vec<_>>());
        assert_eq!(f.sizes(), vec![5, 5, 5, 4, 4]);
        assert_eq!(f, Folds::image_wise(23, 5, 7).unwrap());
        assert_ne!(f, Folds::image_wise(23, 5, 8).unwrap());
        assert_eq!(f.train(0).len() + f.test(0).len(), 23);
    }

    #[test]
    fn object_folds_keep_objects_together() {
        let ids: Vec<String> = (0..40).map(|i| format!("obj{}", i / 3)).collect();
        let f = Folds::object_wise(&ids, 5, 1).unwrap();
        for k in 0..5 {
            for &i in f.test(k) {
                for j in f.train(k) {
                    assert_ne!(ids[i], ids[j], "object {} in test and train", ids[i]);
                }
            }
        }
        assert_eq!(f.sizes().iter().sum::<usize>(), 40);
        assert!(Folds::object_wise(&ids[..3], 5, 1).is_err());
    }
}
