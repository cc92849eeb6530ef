//! Grasp geometry: the oriented grasp rectangle, exact rotated IoU, the rectangle metric and NMS.
//!
//! Knows nothing of frames, ROS or tensors.

mod iou;
mod metric;
mod nms;
mod rect;

pub use iou::{angle_difference, iou};
pub use metric::{
    best_iou, MetricReport, RectangleMetric, ThresholdAccuracy, DEFAULT_IOU_THRESHOLDS,
};
pub use nms::{non_maximum_suppression, rank_key};
pub use rect::{normalize_angle, GraspRect, Point};
