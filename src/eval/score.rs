//! Scoring top-ranked predictions with the rectangle metric, apart from any model, so that the
//! numbers can be checked on hand-made predictions.

use crate::geometry::{GraspRect, MetricReport, RectangleMetric};

/// The rectangle metric over a prediction set: `predictions[i]` is image `i`'s top-ranked grasp
/// (`None`: nothing proposed, a failure) and `truths[i]` its positive rectangles (an image without
/// any counts as a failure, not as absent, so nothing is dropped from the denominator).
///
/// # Panics
/// When the two slices differ in length: that is a bug of the caller, not a property of the data.
pub fn score_predictions(
    predictions: &[Option<GraspRect>],
    truths: &[Vec<GraspRect>],
    max_angle: f64,
    thresholds: &[f64],
) -> MetricReport {
    assert_eq!(
        predictions.len(),
        truths.len(),
        "one prediction per image is needed"
    );
    let mut metric = RectangleMetric::new(max_angle, thresholds);
    for (p, t) in predictions.iter().zip(truths) {
        metric.add(p.as_ref(), t);
    }
    metric.report()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{best_iou, DEFAULT_IOU_THRESHOLDS};

    #[test]
    fn best_iou_ignores_truths_turned_too_far() {
        let truth = GraspRect::new(50.0, 50.0, 40.0, 20.0, 0.0);
        let turned = GraspRect::new(50.0, 50.0, 40.0, 20.0, 45f64.to_radians());
        let max = 30f64.to_radians();
        assert_eq!(best_iou(&turned, &[truth], max), 0.0);
        assert!((best_iou(&truth, &[turned, truth], max) - 1.0).abs() < 1e-9);
        assert_eq!(best_iou(&truth, &[], max), 0.0);
    }

    #[test]
    fn images_without_truths_fail() {
        let r = GraspRect::new(50.0, 50.0, 40.0, 20.0, 0.0);
        let report = score_predictions(
            &[Some(r), Some(r)],
            &[vec![r], vec![]],
            30f64.to_radians(),
            &DEFAULT_IOU_THRESHOLDS,
        );
        assert_eq!(report.frames, 2);
        assert!(report.thresholds.iter().all(|t| t.successes == 1));
    }
}
