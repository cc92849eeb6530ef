//! What the node's tasks share: the parameters and the detector serving now, RGB/depth pairing,
//! the frame slot, counters and rate-limited warnings; a parameter change applied whole or not.

use super::convert::DepthMessage;
use super::diagnostics::Totals;
use super::msgs::{CameraInfo, Image};
use super::params::NodeParams;
use super::sync::{LatestSlot, Paired, StampPairer, Stamped};
use crate::detector::Detector;
use crate::models::ModelBundle;
use ros2_client::ParameterValue;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// Seconds between two warnings of one kind (the rest are counted and summarised).
const WARN_INTERVAL: Duration = Duration::from_secs(5);

impl Stamped for Image {
    fn stamp_nanos(&self) -> i64 {
        self.header.stamp.to_nanos()
    }
}

impl Stamped for DepthMessage {
    fn stamp_nanos(&self) -> i64 {
        self.header.stamp.to_nanos()
    }
}

pub(super) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere must not take the node down with a poisoned lock.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Warnings of one kind at most every `WARN_INTERVAL`, with a count of those held back.
#[derive(Default)]
pub(super) struct WarnLimiter {
    pub(super) last: Mutex<HashMap<&'static str, (Instant, u64)>>,
}

impl WarnLimiter {
    pub(super) fn warn(&self, kind: &'static str, message: &str) {
        let mut last = lock(&self.last);
        let now = Instant::now();
        match last.get_mut(kind) {
            Some((at, held)) if now.duration_since(*at) < WARN_INTERVAL => *held += 1,
            Some((at, held)) => {
                warn!(
                    kind,
                    "{message} (and {held} more like it since the last warning)"
                );
                *at = now;
                *held = 0;
            }
            None => {
                warn!(kind, "{message}");
                last.insert(kind, (now, 0));
            }
        }
    }
}

/// Counters of what happened to the frames.
#[derive(Default)]
pub(super) struct Counters {
    pub(super) rgb: AtomicU64,
    pub(super) depth: AtomicU64,
    /// Images their publishers wrote that never reached the node (`gaps::SequenceGaps`).
    pub(super) lost_rgb: AtomicU64,
    pub(super) lost_depth: AtomicU64,
    pub(super) processed: AtomicU64,
    /// Processed without depth (none paired within `depth_timeout`, or no valid pixel).
    pub(super) colour_only: AtomicU64,
    pub(super) skipped: AtomicU64,
    /// Frames handed to the detector (pairs, and RGB images that waited for depth in vain).
    pub(super) frames_in: AtomicU64,
    /// Frames whose detection panicked (counted in `skipped` too).
    pub(super) failed: AtomicU64,
    /// `~/detect` requests whose detection panicked (no frame: not in `skipped`).
    pub(super) detect_failed: AtomicU64,
    /// Microseconds summed over processed frames, per stage: image conversion, proposals,
    /// pre-processing, inference, decoding, publishing, and the whole.
    pub(super) stage_us: [AtomicU64; STAGES.len()],
}

pub(super) const STAGES: [&str; 7] = [
    "convert",
    "proposals",
    "preprocess",
    "inference",
    "decode",
    "publish",
    "total",
];

/// A camera image stream, for its counters.
#[derive(Debug, Clone, Copy)]
pub(super) enum CameraStream {
    Rgb,
    Depth,
}

impl Counters {
    /// The images of `stream` lost before the node took them.
    pub(super) fn lost(&self, stream: CameraStream) -> &AtomicU64 {
        match stream {
            CameraStream::Rgb => &self.lost_rgb,
            CameraStream::Depth => &self.lost_depth,
        }
    }

    /// The counters as reported, with the frames dropped in the slot and the RGB images given
    /// up by the pairer. Model failures are those of frames and of `~/detect` requests; bad
    /// input refused is the frames skipped but for those that failed.
    pub(super) fn totals(&self, dropped: u64, unpaired_rgb: u64) -> Totals {
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        Totals {
            rgb: get(&self.rgb),
            depth: get(&self.depth),
            lost_rgb: get(&self.lost_rgb),
            lost_depth: get(&self.lost_depth),
            frames: get(&self.frames_in),
            processed: get(&self.processed),
            colour_only: get(&self.colour_only),
            dropped,
            refused: get(&self.skipped).saturating_sub(get(&self.failed)),
            failed: get(&self.failed) + get(&self.detect_failed),
            unpaired_rgb,
        }
    }

    pub(super) fn add_stages(&self, times: [Duration; STAGES.len()]) {
        for (sum, t) in self.stage_us.iter().zip(times) {
            sum.fetch_add(t.as_micros() as u64, Ordering::Relaxed);
        }
    }
}

/// State shared by the DDS tasks, the inference thread and the parameter callbacks.
pub(super) struct Shared {
    pub(super) params: Mutex<NodeParams>,
    pub(super) detector: Mutex<Detector>,
    pub(super) pairer: Mutex<StampPairer<Image, DepthMessage>>,
    pub(super) camera_info: Mutex<Option<CameraInfo>>,
    /// The newest RGB image with its depth, or alone when no depth came within `depth_timeout`.
    pub(super) frames: LatestSlot<Paired<Image, DepthMessage>>,
    pub(super) counters: Counters,
    /// When the last frame reached the slot.
    pub(super) last_frame: Mutex<Option<Instant>>,
    /// In-node milliseconds of the frames processed since the last diagnostics report.
    pub(super) latencies: Mutex<Vec<f64>>,
    pub(super) warnings: WarnLimiter,
    pub(super) shutdown: AtomicBool,
}

/// Loads the bundle `params` name and builds a detector with their settings.
pub(super) fn load_detector(params: &NodeParams) -> Result<Detector, String> {
    let path = params.bundle_path();
    let device = params.backend.device();
    let bundle = ModelBundle::load_for_inference(&path, Some(params.model), &device)
        .map_err(|e| e.to_string())?;
    Detector::with_backend(bundle, params.backend, params.detector_config())
        .map_err(|e| e.to_string())
}

impl Shared {
    pub(super) fn take_rgb(&self, msg: Image) {
        self.counters.rgb.fetch_add(1, Ordering::Relaxed);
        let pair = lock(&self.pairer).push_a(msg, Instant::now());
        if let Some(pair) = pair {
            self.offer(pair);
        }
    }

    pub(super) fn take_depth(&self, msg: DepthMessage) {
        self.counters.depth.fetch_add(1, Ordering::Relaxed);
        let pair = lock(&self.pairer).push_b(msg, Instant::now());
        if let Some(pair) = pair {
            self.offer(pair);
        }
    }

    /// Hands a frame to the inference thread (replacing one it has not taken yet).
    pub(super) fn offer(&self, frame: Paired<Image, DepthMessage>) {
        self.counters.frames_in.fetch_add(1, Ordering::Relaxed);
        *lock(&self.last_frame) = Some(Instant::now());
        self.frames.put(frame);
    }

    pub(super) fn totals(&self) -> Totals {
        self.counters
            .totals(self.frames.dropped(), lock(&self.pairer).unmatched_a)
    }

    /// The parameters now and with `name` set to `value`; refused when the value is bad or the
    /// parameter can only change at start-up.
    pub(super) fn changed_params(
        &self,
        name: &str,
        value: &ParameterValue,
    ) -> Result<(NodeParams, NodeParams), String> {
        let current = lock(&self.params).clone();
        let next = current.changed(name, value)?;
        Ok((current, next))
    }

    /// Applies one parameter change: a new network is loaded beside the old one and swapped in
    /// only once it loaded; any failure leaves the node as it was and is reported to the caller.
    pub(super) fn apply(&self, name: &str, value: &ParameterValue) -> Result<(), String> {
        let (current, next) = self.changed_params(name, value)?;
        if next == current {
            return Ok(());
        }
        let reload = next.model != current.model
            || next.weights != current.weights
            || next.backend != current.backend;
        if reload {
            let detector = load_detector(&next).map_err(|e| {
                warn!(
                    "refused {name} = {value:?}: {e}; {} keeps serving",
                    current.model.name()
                );
                e
            })?;
            *lock(&self.detector) = detector;
            info!(
                "now serving {} from {}",
                next.model.name(),
                next.bundle_path().display()
            );
        } else {
            lock(&self.detector)
                .set_config(next.detector_config())
                .map_err(|e| e.to_string())?;
        }
        {
            let mut pairer = lock(&self.pairer);
            pairer.set_slop(next.sync_slop());
            pairer.set_alone_after(next.depth_timeout());
        }
        *lock(&self.params) = next;
        Ok(())
    }
}

pub(super) fn log_stats(s: &Shared) {
    let c = &s.counters;
    let processed = c.processed.load(Ordering::Relaxed);
    let mean_ms = |i: usize| match processed {
        0 => 0.0,
        n => c.stage_us[i].load(Ordering::Relaxed) as f64 / n as f64 / 1000.0,
    };
    let stages: Vec<String> = STAGES
        .iter()
        .enumerate()
        .take(STAGES.len() - 1)
        .map(|(i, name)| format!("{name} {:.1}", mean_ms(i)))
        .collect();
    let (unmatched, waiting) = {
        let pairer = lock(&s.pairer);
        (pairer.unmatched, pairer.waiting_a())
    };
    info!(
        "frames: rgb {} depth {} processed {} (colour only {}) dropped {} unpaired {} waiting {} skipped {} lost rgb {} depth {}; mean detection {:.1} ms ({} ms)",
        c.rgb.load(Ordering::Relaxed),
        c.depth.load(Ordering::Relaxed),
        processed,
        c.colour_only.load(Ordering::Relaxed),
        s.frames.dropped(),
        unmatched,
        waiting,
        c.skipped.load(Ordering::Relaxed),
        c.lost_rgb.load(Ordering::Relaxed),
        c.lost_depth.load(Ordering::Relaxed),
        mean_ms(STAGES.len() - 1),
        stages.join(", ")
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_detect_request_is_a_model_failure_not_a_refused_frame() {
        let c = Counters::default();
        c.detect_failed.fetch_add(1, Ordering::Relaxed);
        let t = c.totals(0, 0);
        assert_eq!((t.refused, t.failed), (0, 1), "{t:?}");
        // A frame that panicked is skipped and failed; a bad frame only skipped.
        c.skipped.fetch_add(2, Ordering::Relaxed);
        c.failed.fetch_add(1, Ordering::Relaxed);
        let t = c.totals(3, 4);
        assert_eq!(
            (t.refused, t.failed, t.dropped, t.unpaired_rgb),
            (1, 2, 3, 4)
        );
    }
}
