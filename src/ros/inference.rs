//! The inference thread: takes the newest frame, runs the detector on it and publishes what it
//! found (grasps, mask, pose, markers, overlay); a bad frame is refused and counted, never fatal.

use super::convert::{self, CameraInfoError, DepthMessage, InputError};
use super::markers;
use super::msgs::{CameraInfo, GraspDetections, Header, Image, MarkerArray, PoseStamped};
use super::outgoing;
use super::state::{lock, log_stats, Shared};
use crate::detector::Inputs;
use crate::frame::{FrameError, RgbdFrame};
use ros2_client::Publisher;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Seconds between two statistics lines.
const STATS_INTERVAL: Duration = Duration::from_secs(10);
/// Latencies kept for one diagnostics window at most (two minutes at 30 Hz).
const LATENCY_WINDOW: usize = 4096;

pub(super) struct Outputs {
    pub(super) grasps: Publisher<GraspDetections>,
    pub(super) affordance: Publisher<Image>,
    pub(super) pose: Publisher<PoseStamped>,
    pub(super) markers: Publisher<MarkerArray>,
    pub(super) overlay: Publisher<Image>,
}

pub(super) fn inference_loop(s: &Shared, out: &Outputs) {
    let mut last_stats = Instant::now();
    while !s.shutdown.load(Ordering::SeqCst) {
        if last_stats.elapsed() >= STATS_INTERVAL {
            log_stats(s);
            last_stats = Instant::now();
        }
        let Some((rgb, depth)) = s.frames.take(Duration::from_millis(200)) else {
            continue;
        };
        // Whatever goes wrong with one frame, the node keeps serving the next.
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| process(s, out, rgb, depth)));
        match outcome {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                s.counters.skipped.fetch_add(1, Ordering::Relaxed);
                s.warnings.warn(e.kind(), &format!("frame skipped: {e}"));
            }
            Err(_) => {
                s.counters.skipped.fetch_add(1, Ordering::Relaxed);
                s.counters.failed.fetch_add(1, Ordering::Relaxed);
                s.warnings
                    .warn("panic", "frame skipped: detection panicked");
            }
        }
    }
}

/// Why one frame produced no detections.
pub(crate) enum FrameSkip {
    Input(InputError),
    Frame(FrameError),
}

impl FrameSkip {
    pub(super) fn kind(&self) -> &'static str {
        match self {
            Self::Input(e) => e.kind(),
            Self::Frame(FrameError::Empty { .. }) => "empty",
            Self::Frame(FrameError::SizeMismatch { .. }) => "size_mismatch",
            Self::Frame(FrameError::NoValidDepth) => "no_valid_depth",
            Self::Frame(FrameError::BadIntrinsics(_)) => "intrinsics",
        }
    }
}

impl std::fmt::Display for FrameSkip {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Input(e) => e.fmt(f),
            Self::Frame(e) => e.fmt(f),
        }
    }
}

/// A received frame, and why the camera info gave it no intrinsics (if it did not).
pub(crate) struct IncomingFrame {
    pub(crate) frame: RgbdFrame,
    pub(crate) camera_info: Option<CameraInfoError>,
}

/// The frame the detector takes from an RGB image, its depth (converted as it was deserialised;
/// none: colour only) and the camera info received last.
pub(crate) fn frame_from_messages(
    rgb_msg: Image,
    depth_msg: Option<DepthMessage>,
    info: Option<&CameraInfo>,
) -> Result<IncomingFrame, FrameSkip> {
    let rgb = convert::rgb_from_msg(rgb_msg).map_err(FrameSkip::Input)?;
    // A depth image that is bad input is refused as before; only a missing one is not.
    let depth = depth_msg
        .map(|d| d.depth.map_err(FrameSkip::Input))
        .transpose()?;
    let (w, h) = rgb.dimensions();
    let (intrinsics, camera_info) =
        match info.map(|info| convert::intrinsics_from_camera_info(info, w, h)) {
            Some(Ok(k)) => (Some(k), None),
            Some(Err(e)) => (None, Some(e)),
            None => (None, None),
        };
    // No depth, or a depth image of holes only, makes a colour-only frame.
    let frame = RgbdFrame::new_or_rgb_only(rgb, depth, intrinsics).map_err(FrameSkip::Frame)?;
    Ok(IncomingFrame { frame, camera_info })
}

pub(super) fn process(
    s: &Shared,
    out: &Outputs,
    rgb_msg: Image,
    depth_msg: Option<DepthMessage>,
) -> Result<(), FrameSkip> {
    let start = Instant::now();
    // The depth was converted as it was deserialised, on the reader's thread: counted here.
    let converted_earlier = depth_msg
        .as_ref()
        .map_or(Duration::ZERO, |d| d.converted_in);
    let header: Header = rgb_msg.header.clone();
    let paired = depth_msg.is_some();
    let IncomingFrame { frame, camera_info } =
        frame_from_messages(rgb_msg, depth_msg, lock(&s.camera_info).as_ref())?;
    if let Some(e) = camera_info {
        s.warnings
            .warn("camera_info", &format!("{e}; no 3D grasps"));
    }
    let (w, h) = frame.rgb.dimensions();
    let intrinsics_known = frame.intrinsics.is_some();
    let converted = start.elapsed() + converted_earlier;
    let (publish_overlay, publish_markers) = {
        let p = lock(&s.params);
        (p.publish_overlay, p.publish_markers)
    };
    let overlay_rgb = publish_overlay.then(|| frame.rgb.clone());
    let (mut detections, model) = {
        let detector = lock(&s.detector);
        (detector.detect(&frame, None), detector.kind().name())
    };
    if detections.inputs == Inputs::Rgb {
        s.counters.colour_only.fetch_add(1, Ordering::Relaxed);
        if paired {
            s.warnings.warn(
                "no_valid_depth",
                "the depth image has no valid pixel: frame processed as colour only, no 3D grasp",
            );
        } else {
            let timeout = lock(&s.params).depth_timeout;
            s.warnings.warn(
                "no_depth",
                &format!(
                    "no depth image within depth_timeout ({timeout} s): frame processed as \
                     colour only, no 3D grasp"
                ),
            );
        }
    }
    let publish_start = Instant::now();
    let msg = outgoing::detections_msg(&detections, &header, model, w, h);
    let publish = |r: Result<(), String>, topic: &'static str| {
        if let Err(e) = r {
            s.warnings.warn(topic, &format!("publishing {topic}: {e}"));
        }
    };
    publish(
        out.grasps.publish(msg).map_err(|e| format!("{e:?}")),
        "grasps",
    );
    publish(
        out.affordance
            .publish(outgoing::mono8_msg(
                std::mem::take(&mut detections.affordance),
                &header,
            ))
            .map_err(|e| format!("{e:?}")),
        "affordance",
    );
    if let Some(pose) = outgoing::best_pose_msg(&detections, &header) {
        publish(
            out.pose.publish(pose).map_err(|e| format!("{e:?}")),
            "grasp_pose",
        );
    }
    // Markers need metric poses: without intrinsics there is nothing to place.
    if publish_markers && intrinsics_known {
        publish(
            out.markers
                .publish(markers::gripper_markers(&detections, &header))
                .map_err(|e| format!("{e:?}")),
            "grasp_markers",
        );
    }
    if let Some(img) = overlay_rgb {
        publish(
            out.overlay
                .publish(outgoing::overlay_msg(&img, &detections, &header))
                .map_err(|e| format!("{e:?}")),
            "overlay",
        );
    }
    let t = &detections.times;
    s.counters.add_stages([
        converted,
        t.proposals,
        t.preprocess,
        t.inference,
        t.decode,
        publish_start.elapsed(),
        start.elapsed() + converted_earlier,
    ]);
    s.counters.processed.fetch_add(1, Ordering::Relaxed);
    let mut latencies = lock(&s.latencies);
    if latencies.len() < LATENCY_WINDOW {
        latencies.push((start.elapsed() + converted_earlier).as_secs_f64() * 1e3);
    }
    Ok(())
}
