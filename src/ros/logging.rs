//! Logs go through `tracing`; this layer also sends the node's own events (info and above) to
//! `/rosout`, as rclcpp nodes do, once the node exists.

use ros2_client::ros2::LogLevel;
use ros2_client::{NodeLoggingHandle, RosoutRaw};
use std::fmt::Write;
use std::sync::OnceLock;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::Context;
use tracing_subscriber::Layer;

static ROSOUT: OnceLock<NodeLoggingHandle> = OnceLock::new();

/// Starts forwarding to `/rosout` through `handle` (the first call wins).
pub fn attach_rosout(handle: NodeLoggingHandle) {
    let _ = ROSOUT.set(handle);
}

/// The log filter of `--log-level LEVEL` (default `info`) when `RUST_LOG` is unset: our level,
/// and the DDS crates kept quiet. Invalid directives are ignored (with a note on stderr).
pub fn default_filter(level: Option<&str>) -> tracing_subscriber::EnvFilter {
    let level = level.unwrap_or("info");
    // ROS's log levels name a logger and a level, nothing more. Span and field filters
    // (`target[span{field=value}]=level`) compile their values as regular expressions into a DFA,
    // which a pattern of a few hundred bytes blew up to over ten seconds (found by fuzzing
    // `ros_args`); such directives are dropped here (RUST_LOG still takes the full syntax).
    let level: String = level
        .split(',')
        .filter(|d| {
            let plain = !d.contains(['[', ']', '{', '}']);
            if !plain {
                eprintln!("--log-level: `{d}` ignored (span and field filters: use RUST_LOG)");
            }
            plain
        })
        .collect::<Vec<_>>()
        .join(",");
    tracing_subscriber::EnvFilter::new(format!(
        "{level},ros2_client=warn,ros2_client::rosout=off,rustdds=error,rustdds::network::udp_listener=off"
    ))
}

/// Forwards events of targets under `grasp_detector` to `/rosout`.
pub struct RosoutLayer;

struct MessageVisitor(String);

impl Visit for MessageVisitor {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        if !meta.target().starts_with("grasp_detector") || *meta.level() > Level::INFO {
            return;
        }
        let Some(handle) = ROSOUT.get() else {
            return;
        };
        let level = match *meta.level() {
            Level::ERROR => LogLevel::Error,
            Level::WARN => LogLevel::Warn,
            _ => LogLevel::Info,
        };
        let mut msg = MessageVisitor(String::new());
        event.record(&mut msg);
        handle.rosout_raw(
            ros2_client::builtin_interfaces::Time::now(),
            level,
            handle.base_name(),
            &msg.0,
            meta.file().unwrap_or_default(),
            meta.module_path().unwrap_or_default(),
            meta.line().unwrap_or_default(),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn span_and_field_filters_in_the_log_level_are_dropped_not_compiled() {
        // The fuzzer's input (fuzz/corpus/ros_args/timeout-a1ed0757...): over ten seconds before.
        let pattern = format!(
            "grasp_detector=trace,rustdds[qpan{{x=1edetect{}ortetor:dfccccccccpims:}}]=warn",
            ".".repeat(70)
        );
        let text = default_filter(Some(&pattern)).to_string();
        assert!(text.contains("grasp_detector=trace"), "{text}");
        assert!(!text.contains("qpan"), "{text}");
        assert!(default_filter(Some("debug")).to_string().contains("debug"));
    }
}
