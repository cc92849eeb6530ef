//! Test inputs shared by the training kernels' unit tests: reproducible values in [-1, 1].

/// `n` values in [-1, 1] in steps of 0.001 from an xorshift sequence seeded by `seed`.
pub(crate) fn values(n: usize, seed: u32) -> Vec<f32> {
    let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    (0..n)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state % 2001) as f32 / 1000.0 - 1.0
        })
        .collect()
}
