//! Per-layer timing lines on standard error, when `GRASP_KERNEL_PROFILE` is set.

use crate::Maps;

/// Whether `GRASP_KERNEL_PROFILE` is set: then every convolution prints its shape and time.
pub(crate) fn profiling() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("GRASP_KERNEL_PROFILE").is_some())
}

/// With profiling on, prints the line `line` makes of the seconds since `started`.
pub(crate) fn report(started: Option<std::time::Instant>, line: impl FnOnce(f64) -> String) {
    if let Some(t) = started {
        eprintln!("{}", line(t.elapsed().as_secs_f64()));
    }
}

/// `[batch, height, width, channels]` of some maps, for profile lines.
pub(crate) fn shape(m: &Maps) -> [usize; 4] {
    [m.batch, m.height, m.width, m.channels]
}
