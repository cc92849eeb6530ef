//! The node's health on `/diagnostics`: input rates, the latency of the last window, frame
//! counters, model and backend, with a level a monitor can act on.

use super::msgs::{DiagnosticArray, DiagnosticStatus, Header, KeyValue, Time};
use std::time::Duration;

/// No RGB/depth pair (or colour-only frame) for this long is a warning.
pub const STALE_INPUT: Duration = Duration::from_secs(2);
/// More than this share of the window's frames dropped (replaced by a newer one before the
/// detector got to them) is a warning.
pub const MAX_DROPPED_SHARE: f64 = 0.10;

/// Counters since the node started; a report takes the difference of two.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Totals {
    pub rgb: u64,
    pub depth: u64,
    /// Images their publishers wrote that never reached the node (the network lost them, or
    /// a busy host let newer ones overwrite them in the reader's history).
    pub lost_rgb: u64,
    pub lost_depth: u64,
    /// Frames handed to the detector: pairs, and RGB images served alone.
    pub frames: u64,
    pub processed: u64,
    pub colour_only: u64,
    pub dropped: u64,
    /// Frames refused as bad input.
    pub refused: u64,
    /// Detections that failed inside the model (a panic caught by the node).
    pub failed: u64,
    /// RGB images given up while pairing (no depth matched and none went on alone): with
    /// those waiting to pair, rgb = processed + dropped + refused + failed + unpaired_rgb.
    pub unpaired_rgb: u64,
}

/// What one report is made of.
#[derive(Debug)]
pub struct Window<'a> {
    pub now: Totals,
    pub before: Totals,
    pub seconds: f64,
    /// In-node time of each frame processed in the window, milliseconds.
    pub latencies_ms: &'a mut [f64],
    /// Since the last frame arrived; `None` before the first.
    pub since_last_frame: Option<Duration>,
    pub model: &'a str,
    pub backend: &'a str,
}

/// The `q` quantile (0..1) of `values`, sorted in place; `None` when empty.
pub fn quantile(values: &mut [f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let i = ((values.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    Some(values[i])
}

/// One status for the node named `node` (its fully qualified name).
pub fn report(node: &str, w: Window<'_>, stamp: Time) -> DiagnosticArray {
    let d = |f: fn(&Totals) -> u64| f(&w.now).saturating_sub(f(&w.before));
    let seconds = w.seconds.max(1e-3);
    let rate = |n: u64| format!("{:.1}", n as f64 / seconds);
    let (frames, dropped, failed) = (d(|t| t.frames), d(|t| t.dropped), d(|t| t.failed));
    let lost = d(|t| t.lost_rgb) + d(|t| t.lost_depth);
    let p50 = quantile(w.latencies_ms, 0.5);
    let p99 = quantile(w.latencies_ms, 0.99);
    let ms = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2}"));
    let dropped_share = if frames == 0 {
        0.0
    } else {
        dropped as f64 / frames as f64
    };
    let stale = w.since_last_frame.is_none_or(|t| t >= STALE_INPUT);
    let (level, message) = if failed > 0 {
        (
            DiagnosticStatus::ERROR,
            format!("the model failed on {failed} frames in the last {seconds:.1} s"),
        )
    } else if stale {
        (
            DiagnosticStatus::WARN,
            match w.since_last_frame {
                Some(t) => format!("no camera frame for {:.1} s", t.as_secs_f64()),
                None => "no camera frame yet".into(),
            },
        )
    } else if dropped_share > MAX_DROPPED_SHARE {
        (
            DiagnosticStatus::WARN,
            format!(
                "{:.0} % of the frames dropped (the detector is slower than the camera)",
                100.0 * dropped_share
            ),
        )
    } else if lost > 0 {
        (
            DiagnosticStatus::WARN,
            format!(
                "{lost} camera images lost before reaching the node in the last {seconds:.1} s (the network, or a host too busy to read them)"
            ),
        )
    } else {
        (DiagnosticStatus::OK, "detecting".into())
    };
    let kv = |key: &str, value: String| KeyValue {
        key: key.into(),
        value,
    };
    let values = vec![
        kv("rgb rate (Hz)", rate(d(|t| t.rgb))),
        kv("depth rate (Hz)", rate(d(|t| t.depth))),
        kv("processed rate (Hz)", rate(d(|t| t.processed))),
        kv("latency p50 (ms)", ms(p50)),
        kv("latency p99 (ms)", ms(p99)),
        kv("received rgb", w.now.rgb.to_string()),
        kv("received depth", w.now.depth.to_string()),
        kv("lost rgb", w.now.lost_rgb.to_string()),
        kv("lost depth", w.now.lost_depth.to_string()),
        kv("processed", w.now.processed.to_string()),
        kv("colour only", w.now.colour_only.to_string()),
        kv("dropped", w.now.dropped.to_string()),
        kv("refused", w.now.refused.to_string()),
        kv("model failures", w.now.failed.to_string()),
        kv("unpaired rgb", w.now.unpaired_rgb.to_string()),
        kv("model", w.model.into()),
        kv("backend", w.backend.into()),
    ];
    DiagnosticArray {
        header: Header {
            stamp,
            frame_id: String::new(),
        },
        status: vec![DiagnosticStatus {
            level,
            name: format!("{}: grasp detection", node.trim_start_matches('/')),
            message,
            hardware_id: node.into(),
            values,
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn window<'a>(now: Totals, latencies: &'a mut [f64], since: Option<f64>) -> Window<'a> {
        Window {
            now,
            before: Totals::default(),
            seconds: 1.0,
            latencies_ms: latencies,
            since_last_frame: since.map(Duration::from_secs_f64),
            model: "resnet_grid",
            backend: "fused",
        }
    }

    fn value<'a>(a: &'a DiagnosticArray, key: &str) -> &'a str {
        let s = &a.status[0];
        &s.values.iter().find(|v| v.key == key).unwrap().value
    }

    #[test]
    fn a_steady_stream_is_ok_with_its_rates_and_latency() {
        let now = Totals {
            rgb: 30,
            depth: 30,
            frames: 30,
            processed: 29,
            dropped: 1,
            unpaired_rgb: 2,
            ..Default::default()
        };
        let mut lat: Vec<f64> = (1..=29).map(f64::from).collect();
        let a = report(
            "/grasp_detector",
            window(now, &mut lat, Some(0.03)),
            Time::now(),
        );
        assert_eq!(a.status[0].level, DiagnosticStatus::OK, "{a:?}");
        assert_eq!(a.status[0].name, "grasp_detector: grasp detection");
        assert_eq!(value(&a, "rgb rate (Hz)"), "30.0");
        assert_eq!(value(&a, "latency p50 (ms)"), "15.00");
        assert_eq!(value(&a, "latency p99 (ms)"), "29.00");
        assert_eq!(value(&a, "dropped"), "1");
        assert_eq!(value(&a, "unpaired rgb"), "2");
    }

    #[test]
    fn silence_drops_and_failures_raise_the_level() {
        let mut none: Vec<f64> = vec![];
        let a = report(
            "/n",
            window(Totals::default(), &mut none, None),
            Time::now(),
        );
        assert_eq!(a.status[0].level, DiagnosticStatus::WARN);
        assert_eq!(value(&a, "latency p50 (ms)"), "-");
        let a = report(
            "/n",
            window(Totals::default(), &mut none, Some(2.5)),
            Time::now(),
        );
        assert_eq!(a.status[0].level, DiagnosticStatus::WARN);
        let dropping = Totals {
            frames: 30,
            processed: 20,
            dropped: 10,
            ..Default::default()
        };
        let a = report("/n", window(dropping, &mut none, Some(0.1)), Time::now());
        assert_eq!(a.status[0].level, DiagnosticStatus::WARN);
        assert!(a.status[0].message.contains("33 %"), "{a:?}");
        let losing = Totals {
            frames: 30,
            processed: 30,
            lost_depth: 2,
            ..Default::default()
        };
        let a = report("/n", window(losing, &mut none, Some(0.1)), Time::now());
        assert_eq!(a.status[0].level, DiagnosticStatus::WARN);
        assert!(
            a.status[0].message.starts_with("2 camera images lost"),
            "{a:?}"
        );
        assert_eq!(value(&a, "lost depth"), "2");
        let failing = Totals {
            frames: 3,
            failed: 1,
            ..Default::default()
        };
        let a = report("/n", window(failing, &mut none, Some(0.1)), Time::now());
        assert_eq!(a.status[0].level, DiagnosticStatus::ERROR);
        // Only what changed in the window counts: an old failure is not an error now.
        let w = Window {
            before: failing,
            ..window(failing, &mut none, Some(0.1))
        };
        assert_eq!(
            report("/n", w, Time::now()).status[0].level,
            DiagnosticStatus::OK
        );
    }

    #[test]
    fn quantiles_of_a_window() {
        assert_eq!(quantile(&mut [], 0.5), None);
        assert_eq!(quantile(&mut [3.0, 1.0, 2.0], 0.5), Some(2.0));
        assert_eq!(quantile(&mut [3.0, 1.0, 2.0], 1.0), Some(3.0));
    }
}
