//! The papers' losses, and the targets they compare against, built from rectangles in input pixels.
//!
//! - `resnet_grid`: Euclidean loss over the whole confidence map (1 at up to five cells holding a
//!   selected ground truth, 0 elsewhere), plus the Euclidean loss of the rectangles of those cells.
//! - regressors: mean squared error of (x, y, w, h, sin 2θ, cos 2θ) against one ground truth.
//! - `graspnet`: two-class cross-entropy against a mask rasterised from the positive rectangles.

use crate::decode::{grid, regression};
use crate::geometry::GraspRect;
use crate::models::{ModelConfig, ModelTensors};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use image::GrayImage;
use rand::seq::{IndexedRandom, SliceRandom};
use rand::Rng;

/// Ground truths selected per grid image (the paper: up to five).
pub const GRID_TRUTHS: usize = 5;

/// Targets of one batch, as plain numbers.
#[derive(Debug, Clone, PartialEq)]
pub enum Targets {
    Grid {
        confidence: Vec<f32>,
        rects: Vec<f32>,
        /// 1 where a cell's rectangle is trained.
        mask: Vec<f32>,
        cells: usize,
    },
    /// `truths` encoded ground truths per image (`[batch, truths, 6]`); the loss is taken against
    /// the closest of them.
    Regression { values: Vec<f32>, truths: usize },
    /// One-hot `[batch, 2, side, side]`.
    Affordance { onehot: Vec<f32>, side: usize },
}

/// The positives of one image painted into a `side` x `side` mask.
pub fn rasterise(rects: &[GraspRect], side: usize) -> GrayImage {
    let mut mask = GrayImage::new(side as u32, side as u32);
    for r in rects {
        crate::overlay::fill_rect(&mut mask, r, 1);
    }
    mask
}

/// Builds the targets of a batch from each image's rectangles (input pixels). Images without a
/// rectangle get all-background targets (grid, mask) or a zero target (regression, whose loss then
/// pulls towards nothing in particular; the loader skips such images for regressors).
pub fn targets(config: &ModelConfig, rects: &[Vec<GraspRect>], rng: &mut impl Rng) -> Targets {
    targets_with(config, rects, 1, rng)
}

/// [`targets`], with up to `regression_truths` ground truths per image for the regressors (drawn
/// at random; fewer labels are repeated): their loss is against the closest one, so a net is not
/// pulled towards the mean of an object's several grasps. 1 is the papers' one random truth.
pub fn targets_with(
    config: &ModelConfig,
    rects: &[Vec<GraspRect>],
    regression_truths: usize,
    rng: &mut impl Rng,
) -> Targets {
    let side = config.input_size();
    match config {
        ModelConfig::ResnetGrid(c) => {
            let cells = c.grid * c.grid;
            let mut confidence = vec![0.0f32; rects.len() * cells];
            let mut values = vec![0.0f32; rects.len() * cells * 6];
            let mut mask = vec![0.0f32; rects.len() * cells];
            for (b, rs) in rects.iter().enumerate() {
                let mut chosen: Vec<&GraspRect> = rs.iter().collect();
                chosen.shuffle(rng);
                for r in chosen.into_iter().take(GRID_TRUTHS) {
                    if let Some((cell, v)) = grid::encode(r, c.grid, side as f64) {
                        let i = b * cells + cell;
                        confidence[i] = 1.0;
                        mask[i] = 1.0;
                        values[i * 6..i * 6 + 6].copy_from_slice(&v);
                    }
                }
            }
            Targets::Grid {
                confidence,
                rects: values,
                mask,
                cells,
            }
        }
        ModelConfig::ResnetUnimodal(_) | ModelConfig::ResnetMultimodal(_) => {
            let k = regression_truths.max(1);
            let mut values = Vec::with_capacity(rects.len() * k * 6);
            for rs in rects {
                let mut chosen: Vec<&GraspRect> = rs.choose_multiple(rng, k).collect();
                if chosen.is_empty() {
                    values.extend(std::iter::repeat_n(0.0, k * 6));
                    continue;
                }
                for i in 0..k {
                    let r = chosen[i % chosen.len()];
                    values.extend_from_slice(&regression::encode(r, side as f64));
                }
                chosen.clear();
            }
            Targets::Regression { values, truths: k }
        }
        ModelConfig::Graspnet(_) => {
            let n = side * side;
            let mut onehot = vec![0.0f32; rects.len() * 2 * n];
            for (b, rs) in rects.iter().enumerate() {
                let mask = rasterise(rs, side);
                for (i, p) in mask.as_raw().iter().enumerate() {
                    let class = usize::from(*p > 0);
                    onehot[(b * 2 + class) * n + i] = 1.0;
                }
            }
            Targets::Affordance { onehot, side }
        }
    }
}

/// The loss of a batch (a scalar tensor on the outputs' device).
pub fn loss(outputs: ModelTensors, targets: &Targets, device: &Device) -> Tensor<1> {
    match (outputs, targets) {
        (
            ModelTensors::Grid(conf, rects),
            Targets::Grid {
                confidence,
                rects: t_rects,
                mask,
                cells,
            },
        ) => {
            let [batch, _] = conf.dims();
            let t_conf = Tensor::<2>::from_data(
                TensorData::new(confidence.clone(), [batch, *cells]),
                device,
            );
            let t_rects = Tensor::<3>::from_data(
                TensorData::new(t_rects.clone(), [batch, *cells, 6]),
                device,
            );
            let m =
                Tensor::<3>::from_data(TensorData::new(mask.clone(), [batch, *cells, 1]), device);
            let conf_loss = (conf - t_conf).powf_scalar(2.0).sum_dim(1).mean();
            let rect_loss = ((rects - t_rects) * m)
                .powf_scalar(2.0)
                .sum_dims(&[1, 2])
                .mean();
            conf_loss + rect_loss
        }
        (ModelTensors::Regression(v), Targets::Regression { values, truths }) => {
            let [batch, k] = v.dims();
            if *truths == 1 {
                let t = Tensor::<2>::from_data(TensorData::new(values.clone(), [batch, k]), device);
                return (v - t).powf_scalar(2.0).mean();
            }
            let t = Tensor::<3>::from_data(
                TensorData::new(values.clone(), [batch, *truths, k]),
                device,
            );
            // Mean squared error against each truth, the smallest per image, averaged.
            let errors = (v.unsqueeze_dim::<3>(1) - t).powf_scalar(2.0).mean_dim(2);
            errors.min_dim(1).mean()
        }
        (ModelTensors::Affordance(logits), Targets::Affordance { onehot, side }) => {
            let [batch, ..] = logits.dims();
            let t = Tensor::<4>::from_data(
                TensorData::new(onehot.clone(), [batch, 2, *side, *side]),
                device,
            );
            -(log_softmax(logits, 1) * t).sum_dim(1).mean()
        }
        _ => panic!("targets built for another model kind"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{ModelKind, Preset};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn grid_targets_mark_at_most_five_cells() {
        let config = ModelConfig::preset(ModelKind::ResnetGrid, Preset::Tiny);
        let side = config.input_size() as f64;
        // Seven rectangles, one in each cell of a row: five are picked.
        let rects: Vec<GraspRect> = (0..7)
            .map(|i| GraspRect::new((i as f64 + 0.5) * side / 7.0, 30.0, 10.0, 4.0, 0.2))
            .collect();
        let t = targets(&config, &[rects, vec![]], &mut ChaCha8Rng::seed_from_u64(0));
        let Targets::Grid {
            confidence,
            mask,
            cells,
            ..
        } = t
        else {
            panic!()
        };
        assert_eq!(cells, 49);
        assert_eq!(confidence[..49].iter().sum::<f32>(), 5.0);
        assert_eq!(confidence[49..].iter().sum::<f32>(), 0.0);
        assert_eq!(mask[..49], confidence[..49]);
    }

    #[test]
    fn regression_loss_takes_the_closest_truth() {
        let config = ModelConfig::preset(ModelKind::ResnetUnimodal, Preset::Tiny);
        let side = config.input_size() as f64;
        let near = GraspRect::new(20.0, 20.0, 10.0, 5.0, 0.0);
        let far = GraspRect::new(side - 10.0, side - 10.0, 30.0, 5.0, 1.2);
        let device = burn::tensor::Device::flex();
        let predicted = crate::decode::regression::encode(&near, side);
        let output = || {
            ModelTensors::Regression(Tensor::<2>::from_data(
                TensorData::new(predicted.to_vec(), [1, 6]),
                &device,
            ))
        };
        let rng = &mut ChaCha8Rng::seed_from_u64(3);
        let t = targets_with(&config, &[vec![far, near]], 2, rng);
        let l: f32 = loss(output(), &t, &device).into_scalar();
        assert!(l.abs() < 1e-9, "{l}");
        // Against the far one alone (one truth, as in the papers) the loss is large.
        let t = targets_with(&config, &[vec![far]], 1, rng);
        let l: f32 = loss(output(), &t, &device).into_scalar();
        assert!(l > 0.05, "{l}");
        // One label and two truths: repeated, the same loss as one truth.
        let t = targets_with(&config, &[vec![far]], 2, rng);
        let l2: f32 = loss(output(), &t, &device).into_scalar();
        assert!((l - l2).abs() < 1e-6);
    }

    #[test]
    fn affordance_mask_covers_the_rectangle() {
        let r = GraspRect::new(32.0, 32.0, 20.0, 10.0, 0.0);
        let m = rasterise(&[r], 64);
        assert_eq!(m.get_pixel(32, 32).0[0], 1);
        assert_eq!(m.get_pixel(32, 45).0[0], 0);
        let count = m.as_raw().iter().filter(|&&p| p > 0).count();
        assert!((180..=260).contains(&count), "{count}");
    }
}
