//! Averaged bundles (a uniform "model soup"): the mean of every weight and batch-norm statistic of
//! bundles of one network fine-tuned from a common start, which tends to generalise better than
//! each of them (Wortsman et al., 2022); `grasp average` writes one.

use crate::models::{GraspModel, ModelBundle};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum AverageError {
    #[error("averaging needs at least two bundles, got {0}")]
    TooFew(usize),
    #[error("bundle {index} ({name}) differs from the first in its {what}: only bundles of one network with the same input statistics average")]
    Differs {
        index: usize,
        name: String,
        what: &'static str,
    },
}

/// The mean of `bundles` (named by `names`, for errors), with the first one's header.
pub fn average(
    mut bundles: Vec<ModelBundle>,
    names: &[String],
) -> Result<ModelBundle, AverageError> {
    if bundles.len() < 2 {
        return Err(AverageError::TooFew(bundles.len()));
    }
    let first = &bundles[0].header;
    for (index, b) in bundles.iter().enumerate().skip(1) {
        let differs = |what| AverageError::Differs {
            index,
            name: names.get(index).cloned().unwrap_or_default(),
            what,
        };
        if b.header.config != first.config {
            return Err(differs("network config"));
        }
        if b.header.stats != first.stats {
            return Err(differs("input statistics"));
        }
    }
    let count = bundles.len();
    let mut sums: Vec<Vec<f64>> = Vec::new();
    for b in &bundles {
        let mut values = Values(Vec::new());
        visit(&b.model, &mut values);
        if sums.is_empty() {
            sums = values.0.iter().map(|v| vec![0.0; v.len()]).collect();
        }
        // The configs are equal, so the tensors come in the same order with the same sizes.
        for (sum, v) in sums.iter_mut().zip(&values.0) {
            sum.iter_mut().zip(v).for_each(|(s, x)| *s += f64::from(*x));
        }
    }
    let means = sums
        .into_iter()
        .map(|s| s.into_iter().map(|x| (x / count as f64) as f32).collect())
        .collect::<Vec<Vec<f32>>>()
        .into_iter();
    let mut averaged = bundles.swap_remove(0);
    averaged.model = map(averaged.model, &mut Replace(means));
    averaged.header.description = format!("the mean of {count} bundles: {}", names.join(", "));
    Ok(averaged)
}

/// Every float tensor of a network in visiting order (weights, biases, batch-norm statistics).
struct Values(Vec<Vec<f32>>);

impl ModuleVisitor for Values {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let data = param.val().into_data().convert::<f32>();
        self.0
            .push(data.try_into_vec::<f32>().expect("converted to f32"));
    }
}

/// Replaces each float tensor, in visiting order, by the next of the means.
struct Replace(std::vec::IntoIter<Vec<f32>>);

impl ModuleMapper for Replace {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, _) = param.consume();
        let mean = self.0.next().expect("one mean per tensor");
        let data = TensorData::new(mean, tensor.shape());
        Param::initialized(id, Tensor::from_data(data, &tensor.device()))
    }
}

fn visit(model: &GraspModel, v: &mut impl ModuleVisitor) {
    match model {
        GraspModel::ResnetGrid(m) => m.visit(v),
        GraspModel::ResnetUnimodal(m, _) => m.visit(v),
        GraspModel::ResnetMultimodal(m) => m.visit(v),
        GraspModel::Graspnet(m) => m.visit(v),
    }
}

fn map(model: GraspModel, m: &mut impl ModuleMapper) -> GraspModel {
    match model {
        GraspModel::ResnetGrid(n) => GraspModel::ResnetGrid(n.map(m)),
        GraspModel::ResnetUnimodal(n, input) => GraspModel::ResnetUnimodal(n.map(m), input),
        GraspModel::ResnetMultimodal(n) => GraspModel::ResnetMultimodal(n.map(m)),
        GraspModel::Graspnet(n) => GraspModel::Graspnet(n.map(m)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{ModelConfig, ModelKind, Preset};
    use crate::preprocess::{channel, ChannelStats};

    fn bundle(seed: u64, preset: Preset, device: &Device) -> ModelBundle {
        device.seed(seed);
        ModelBundle::new(
            ModelConfig::preset(ModelKind::ResnetGrid, preset),
            ChannelStats::identity(channel::COUNT),
            device,
        )
        .unwrap()
    }

    fn values(b: &ModelBundle) -> Vec<Vec<f32>> {
        let mut v = Values(Vec::new());
        visit(&b.model, &mut v);
        v.0
    }

    #[test]
    fn the_average_is_the_mean_of_every_tensor_and_refuses_other_networks() {
        let device = Device::flex();
        let (a, b) = (
            bundle(1, Preset::Tiny, &device),
            bundle(2, Preset::Tiny, &device),
        );
        let (va, vb) = (values(&a), values(&b));
        let names = ["a".to_owned(), "b".to_owned()];
        let mean = average(vec![a, b], &names).unwrap();
        let vm = values(&mean);
        assert_eq!(vm.len(), va.len());
        let mut differing = 0;
        for ((m, x), y) in vm.iter().zip(&va).zip(&vb) {
            for ((m, x), y) in m.iter().zip(x).zip(y) {
                assert!((m - (x + y) / 2.0).abs() <= 1e-6 * (1.0 + x.abs() + y.abs()));
                differing += usize::from(x != y);
            }
        }
        // Random weights differ, so the check above saw real means, not copies.
        assert!(differing > 1000, "{differing}");
        assert!(mean.header.description.contains("a, b"));
        // The averaged bundle survives its own format.
        let bytes = mean.to_bytes().unwrap();
        let back = ModelBundle::from_bytes(&bytes, "mean", None, &device).unwrap();
        assert_eq!(values(&back), vm);

        let small = bundle(3, Preset::Small, &device);
        let tiny = bundle(4, Preset::Tiny, &device);
        let err = average(vec![tiny, small], &names).unwrap_err();
        assert!(
            matches!(err, AverageError::Differs { index: 1, .. }),
            "{err}"
        );
        let mut other_stats = bundle(5, Preset::Tiny, &device);
        other_stats.header.stats.mean[0] = 0.5;
        let err = average(vec![bundle(6, Preset::Tiny, &device), other_stats], &names).unwrap_err();
        assert!(err.to_string().contains("input statistics"), "{err}");
        let one = average(vec![bundle(7, Preset::Tiny, &device)], &names);
        assert_eq!(one.unwrap_err(), AverageError::TooFew(1));
    }
}
