use super::{angle_difference, iou, GraspRect};
use serde::{Deserialize, Serialize};

/// IoU thresholds reported beside the papers' 25%: the stricter ones later papers use.
pub const DEFAULT_IOU_THRESHOLDS: [f64; 5] = [0.25, 0.30, 0.35, 0.40, 0.45];

/// The rectangle metric: the top-ranked prediction succeeds when, for at least one ground-truth
/// rectangle, the orientations differ by less than `max_angle` (modulo pi) and the IoU exceeds the
/// threshold. Counts successes at several IoU thresholds at once.
#[derive(Debug, Clone)]
pub struct RectangleMetric {
    max_angle: f64,
    iou_thresholds: Vec<f64>,
    successes: Vec<usize>,
    frames: usize,
}

/// Accuracy at one IoU threshold.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ThresholdAccuracy {
    pub iou_threshold: f64,
    pub successes: usize,
    pub accuracy: f64,
}

/// What a metric run found.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MetricReport {
    pub frames: usize,
    pub max_angle_deg: f64,
    pub thresholds: Vec<ThresholdAccuracy>,
}

/// The largest IoU of `prediction` with a ground truth whose orientation is within `max_angle`
/// (modulo pi); 0 when none is. A prediction succeeds at threshold `t` when this exceeds `t`.
pub fn best_iou(prediction: &GraspRect, truths: &[GraspRect], max_angle: f64) -> f64 {
    truths
        .iter()
        .filter(|t| angle_difference(prediction.angle, t.angle) < max_angle)
        .map(|t| iou(prediction, t))
        .fold(0.0, f64::max)
}

impl Default for RectangleMetric {
    fn default() -> Self {
        Self::new(30f64.to_radians(), &DEFAULT_IOU_THRESHOLDS)
    }
}

impl RectangleMetric {
    pub fn new(max_angle: f64, iou_thresholds: &[f64]) -> Self {
        Self {
            max_angle,
            iou_thresholds: iou_thresholds.to_vec(),
            successes: vec![0; iou_thresholds.len()],
            frames: 0,
        }
    }

    /// Whether `prediction` succeeds against any of `truths` at `iou_threshold`.
    pub fn succeeds(
        prediction: &GraspRect,
        truths: &[GraspRect],
        max_angle: f64,
        iou_threshold: f64,
    ) -> bool {
        best_iou(prediction, truths, max_angle) > iou_threshold
    }

    /// Scores one frame's top-ranked prediction (`None`: the model proposed nothing, a failure).
    /// Returns whether it succeeded at the first threshold.
    pub fn add(&mut self, prediction: Option<&GraspRect>, truths: &[GraspRect]) -> bool {
        self.frames += 1;
        let best = prediction.map_or(0.0, |p| best_iou(p, truths, self.max_angle));
        for (count, &t) in self.successes.iter_mut().zip(&self.iou_thresholds) {
            if best > t {
                *count += 1;
            }
        }
        self.iou_thresholds.first().is_some_and(|&t| best > t)
    }

    pub fn report(&self) -> MetricReport {
        MetricReport {
            frames: self.frames,
            // Rounded so 30 degrees given in radians reads back as 30, not 29.999999999999996.
            max_angle_deg: (self.max_angle.to_degrees() * 1e9).round() / 1e9,
            thresholds: self
                .iou_thresholds
                .iter()
                .zip(&self.successes)
                .map(|(&iou_threshold, &successes)| ThresholdAccuracy {
                    iou_threshold,
                    successes,
                    accuracy: if self.frames == 0 {
                        0.0
                    } else {
                        successes as f64 / self.frames as f64
                    },
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    #[test]
    fn angle_and_iou_both_matter() {
        let truth = GraspRect::new(100.0, 100.0, 60.0, 20.0, 0.0);
        let max = 30f64.to_radians();
        assert!(RectangleMetric::succeeds(&truth, &[truth], max, 0.25));
        // Same place, turned 40 degrees: fails on angle though IoU is large.
        let turned = GraspRect::new(100.0, 100.0, 60.0, 20.0, 40f64.to_radians());
        assert!(!RectangleMetric::succeeds(&turned, &[truth], max, 0.25));
        // Right angle, far away: fails on IoU.
        let far = truth.translated(80.0, 0.0);
        assert!(!RectangleMetric::succeeds(&far, &[truth], max, 0.25));
        // One of several truths is enough.
        assert!(RectangleMetric::succeeds(&far, &[truth, far], max, 0.25));
    }

    #[test]
    fn report_counts_each_threshold() {
        let truth = GraspRect::new(0.0, 0.0, 10.0, 10.0, 0.0);
        // IoU of a 10x10 shifted by 4: 60 / 140 = 0.4286.
        let shifted = truth.translated(4.0, 0.0);
        let mut m = RectangleMetric::default();
        assert!(m.add(Some(&shifted), &[truth]));
        assert!(!m.add(None, &[truth]));
        let r = m.report();
        assert_eq!(r.frames, 2);
        assert_eq!(r.max_angle_deg, 30.0);
        let counts: Vec<usize> = r.thresholds.iter().map(|t| t.successes).collect();
        assert_eq!(counts, vec![1, 1, 1, 1, 0]);
        assert_eq!(r.thresholds[0].accuracy, 0.5);
    }

    proptest! {
        #[test]
        fn success_does_not_depend_on_the_half_turn(
            x in 0.0..200.0f64, y in 0.0..200.0f64, w in 5.0..80.0f64, h in 5.0..40.0f64,
            a in -PI..PI, da in -0.7..0.7f64, dx in -20.0..20.0f64, k in -2i32..3,
        ) {
            let truth = GraspRect::new(x, y, w, h, a);
            let pred = GraspRect::new(x + dx, y, w, h, a + da);
            let flipped = GraspRect::new(x + dx, y, w, h, a + da + k as f64 * PI);
            let max = 30f64.to_radians();
            prop_assert_eq!(
                RectangleMetric::succeeds(&pred, &[truth], max, 0.25),
                RectangleMetric::succeeds(&flipped, &[truth], max, 0.25)
            );
        }
    }
}
