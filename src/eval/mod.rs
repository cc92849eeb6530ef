//! Metric runs: the rectangle-metric accuracy of a model's top-ranked grasp on a data set, at the
//! papers' IoU 0.25 and the stricter 0.30 ... 0.45, and its speed in frames per second counted from
//! the files on disk (loading and pre-processing included), as the first paper's Tables I and II.
//!
//! Honest protocol: the detector only ever sees the frame (`Detector::detect(&frame, None)`, the
//! configured proposals, the bundle's training-set statistics); the labels are read afterwards, to
//! score. Nothing centres a crop on the ground truth. An image that cannot be read stops the run
//! with an error naming its file, since skipping it would silently change the denominator.

mod score;
mod split;

pub use crate::geometry::best_iou;
pub use score::score_predictions;
pub use split::{test_indices, FoldChoice};

use crate::data::{DataError, GraspDataset};
use crate::detector::{Detector, StageTimes};
use crate::frame::RgbdFrame;
use crate::geometry::{GraspRect, MetricReport, RectangleMetric, DEFAULT_IOU_THRESHOLDS};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum EvalError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error("{0}")]
    Split(String),
    #[error("image index {index} is out of range: the data set has {len} images")]
    Index { index: usize, len: usize },
    #[error("no images to evaluate")]
    NoImages,
}

/// How predictions are judged and timed.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Largest orientation difference (radians) of a successful grasp; the papers' 30 degrees.
    pub max_angle: f64,
    /// IoU thresholds, the first one deciding [`ImageResult::success`].
    pub iou_thresholds: Vec<f64>,
    /// Run the first frame once untimed, so lazy allocations of the backend do not count as speed.
    pub warmup: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            max_angle: 30f64.to_radians(),
            iou_thresholds: DEFAULT_IOU_THRESHOLDS.to_vec(),
            warmup: true,
        }
    }
}

/// One scored image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageResult {
    /// Index in the data set.
    pub index: usize,
    pub name: String,
    /// The top-ranked grasp, frame pixels; `None` when the detector proposed nothing.
    pub prediction: Option<GraspRect>,
    pub score: Option<f32>,
    /// IoU with the best ground truth within the angle limit (see [`best_iou`]).
    pub best_iou: f64,
    /// Success at the first IoU threshold.
    pub success: bool,
    /// Loading plus detection, milliseconds.
    pub ms: f64,
}

/// Mean milliseconds per frame of each stage; `total` is loading plus the whole detection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanTimes {
    pub load: f64,
    pub proposals: f64,
    pub preprocess: f64,
    pub inference: f64,
    pub decode: f64,
    pub total: f64,
}

/// What a metric run found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Frames, angle limit, and accuracy at each IoU threshold.
    #[serde(flatten)]
    pub metric: MetricReport,
    /// Frames per second from the file on disk to the ranked grasps.
    pub frames_per_second: f64,
    pub mean_ms: MeanTimes,
    /// Images with no readable positive rectangle: scored as failures, counted so it shows.
    pub without_positives: usize,
    pub images: Vec<ImageResult>,
}

/// Scores `detector` on images `indices` of `data`: each is loaded (timed), detected in (timed) and
/// its top grasp judged against that image's positives. `progress` gets the number of images done.
pub fn evaluate(
    detector: &Detector,
    data: &dyn GraspDataset,
    indices: &[usize],
    options: &EvalOptions,
    progress: impl FnMut(usize),
) -> Result<EvalReport, EvalError> {
    evaluate_frames(
        data,
        indices,
        options,
        |frame| {
            let d = detector.detect(frame, None);
            (d.grasps.first().map(|g| (g.rect, g.score)), d.times)
        },
        progress,
    )
}

/// The run behind [`evaluate`], for any predictor. It takes only the frame, so by its type it
/// cannot look at the labels.
pub(crate) fn evaluate_frames(
    data: &dyn GraspDataset,
    indices: &[usize],
    options: &EvalOptions,
    mut predict: impl FnMut(&RgbdFrame) -> (Option<(GraspRect, f32)>, StageTimes),
    mut progress: impl FnMut(usize),
) -> Result<EvalReport, EvalError> {
    if indices.is_empty() {
        return Err(EvalError::NoImages);
    }
    if let Some(&index) = indices.iter().find(|&&i| i >= data.len()) {
        return Err(EvalError::Index {
            index,
            len: data.len(),
        });
    }
    let mut metric = RectangleMetric::new(options.max_angle, &options.iou_thresholds);
    let mut images = Vec::with_capacity(indices.len());
    let (mut load, mut total) = (Duration::ZERO, Duration::ZERO);
    let mut stages = StageTimes::default();
    let mut without_positives = 0;
    for (done, &index) in indices.iter().enumerate() {
        let t = Instant::now();
        let sample = data.load(index)?;
        let load_time = t.elapsed();
        if done == 0 && options.warmup {
            predict(&sample.frame);
        }
        let t = Instant::now();
        let (top, times) = predict(&sample.frame);
        let frame_time = load_time + t.elapsed();

        load += load_time;
        total += frame_time;
        stages.proposals += times.proposals;
        stages.preprocess += times.preprocess;
        stages.inference += times.inference;
        stages.decode += times.decode;

        let prediction = top.map(|(r, _)| r);
        let success = metric.add(prediction.as_ref(), &sample.positives);
        without_positives += usize::from(sample.positives.is_empty());
        images.push(ImageResult {
            index,
            name: sample.name,
            prediction,
            score: top.map(|(_, s)| s),
            best_iou: prediction
                .map_or(0.0, |p| best_iou(&p, &sample.positives, options.max_angle)),
            success,
            ms: ms(frame_time),
        });
        progress(done + 1);
    }
    let n = indices.len() as f64;
    Ok(EvalReport {
        metric: metric.report(),
        frames_per_second: n / total.as_secs_f64().max(1e-9),
        mean_ms: MeanTimes {
            load: ms(load) / n,
            proposals: ms(stages.proposals) / n,
            preprocess: ms(stages.preprocess) / n,
            inference: ms(stages.inference) / n,
            decode: ms(stages.decode) / n,
            total: ms(total) / n,
        },
        without_positives,
        images,
    })
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests;
