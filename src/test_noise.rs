//! Gaussian pixel noise for the depth tests (refinement, segmentation): the same on every run.

/// Gaussian noise of deviation 1 for pixel (x, y).
pub fn gaussian(x: u32, y: u32) -> f32 {
    let mut h = (x as u64) << 32 | y as u64;
    let mut unit = || {
        h = h
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(0x6a09_e667_f3bc_c909);
        ((h >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let (a, b) = (unit(), unit());
    ((-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()) as f32
}
