//! Pooling: max pooling (AVX-512 where the CPU has it) without the indices training would need,
//! and the global mean.

use crate::conv::conv_out;
use crate::packed;
use crate::parallel::{for_each_chunk_mut, PARALLEL_MACS};
use crate::profile::{profiling, report, shape};
use crate::Maps;
use std::ops::Range;

/// Output size and window of a max pool.
struct PoolShape {
    kernel: usize,
    stride: usize,
    padding: usize,
    oh: usize,
    ow: usize,
}

impl PoolShape {
    /// The input positions under output position `o` along a side of `n` (padding left out).
    fn window(&self, o: usize, n: usize) -> Range<usize> {
        let start = o * self.stride;
        start.saturating_sub(self.padding)
            ..(start + self.kernel).saturating_sub(self.padding).min(n)
    }
}

/// [`pool_row`] on AVX-512: sixteen channels per register, the last block masked.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn pool_row_avx512(x: &Maps, shape: &PoolShape, r: usize, dst: &mut [f32]) {
    use std::arch::x86_64::*;
    let c = x.channels;
    assert_eq!(dst.len(), shape.ow * c, "one output row");
    let (b, oy) = (r / shape.oh, r % shape.oh);
    let rows = shape.window(oy, x.height);
    for ox in 0..shape.ow {
        let cols = shape.window(ox, x.width);
        // A whole 3 x 3 window (the ResNets' 3x3/2 pool, all but its borders): nine loads at
        // fixed offsets, not nested loops of unknown length.
        if shape.kernel == 3 && rows.len() == 3 && cols.len() == 3 {
            let (row, pixel) = (x.width * c, c);
            let corner = ((b * x.height + rows.start) * x.width + cols.start) * c;
            for c0 in (0..c).step_by(16) {
                let mask = packed::lane_mask(c - c0);
                // SAFETY: the window's nine pixels are inside the input, `width` channels
                // from `c0` inside each pixel.
                let p = x.data.as_ptr().add(corner + c0);
                let mut acc = _mm512_set1_ps(f32::NEG_INFINITY);
                for dy in 0..3 {
                    for dx in 0..3 {
                        let v = _mm512_maskz_loadu_ps(mask, p.add(dy * row + dx * pixel));
                        // As below: NaN never wins.
                        acc = _mm512_max_ps(v, acc);
                    }
                }
                _mm512_mask_storeu_ps(dst.as_mut_ptr().add(ox * c + c0), mask, acc);
            }
            continue;
        }
        for c0 in (0..c).step_by(16) {
            let width = (c - c0).min(16);
            let mask = packed::lane_mask(width);
            let mut acc = _mm512_set1_ps(f32::NEG_INFINITY);
            for y in rows.clone() {
                let line = (b * x.height + y) * x.width;
                for xx in cols.clone() {
                    // SAFETY: pixel (b, y, xx) is inside the input; `width` channels from
                    // `c0` are inside the pixel.
                    let v = _mm512_maskz_loadu_ps(mask, x.data.as_ptr().add((line + xx) * c + c0));
                    // `v` where it is larger, else the maximum so far (NaN never wins).
                    acc = _mm512_max_ps(v, acc);
                }
            }
            // SAFETY: output pixel `ox` is inside the row.
            _mm512_mask_storeu_ps(dst.as_mut_ptr().add(ox * c + c0), mask, acc);
        }
    }
}

/// Output row `r` (batch-major) of a max pool, by comparison (`f32::max`'s NaN rules cost three
/// times as much).
fn pool_row(x: &Maps, shape: &PoolShape, r: usize, dst: &mut [f32]) {
    let c = x.channels;
    let (b, oy) = (r / shape.oh, r % shape.oh);
    let rows = shape.window(oy, x.height);
    for ox in 0..shape.ow {
        let cols = shape.window(ox, x.width);
        let px = &mut dst[ox * c..(ox + 1) * c];
        px.fill(f32::NEG_INFINITY);
        for y in rows.clone() {
            let line = (b * x.height + y) * x.width;
            for src in x.data[(line + cols.start) * c..(line + cols.end) * c].chunks_exact(c) {
                for (m, &v) in px.iter_mut().zip(src) {
                    *m = if v > *m { v } else { *m };
                }
            }
        }
    }
}

/// Max pooling (padding never wins), without the indices training would need.
pub fn max_pool(x: &Maps, kernel: usize, stride: usize, padding: usize) -> Maps {
    let started = profiling().then(std::time::Instant::now);
    let oh = conv_out(x.height, kernel, stride, padding, 1);
    let ow = conv_out(x.width, kernel, stride, padding, 1);
    let c = x.channels;
    let mut out = Maps::to_overwrite(x.batch, oh, ow, c);
    let window = PoolShape {
        kernel,
        stride,
        padding,
        oh,
        ow,
    };
    let row = |r: usize, dst: &mut [f32]| {
        #[cfg(target_arch = "x86_64")]
        if packed::available() {
            // SAFETY: the CPU has AVX-512F.
            return unsafe { pool_row_avx512(x, &window, r, dst) };
        }
        pool_row(x, &window, r, dst);
    };
    let parallel = out.data.len() * kernel * kernel >= PARALLEL_MACS;
    for_each_chunk_mut(&mut out.data, ow * c, parallel, row);
    report(started, |dt| {
        format!(
            "max pool {kernel}x{kernel}/{stride}: {:?} -> {:?}: {:.3} ms",
            shape(x),
            shape(&out),
            dt * 1e3
        )
    });
    out
}

/// Mean over each map: `[batch, channels]`.
pub fn mean_pool(x: &Maps) -> Vec<f32> {
    let area = x.height * x.width;
    let c = x.channels;
    let mut out = vec![0.0f32; x.batch * c];
    for b in 0..x.batch {
        let acc = &mut out[b * c..(b + 1) * c];
        for px in x.data[b * area * c..(b + 1) * area * c].chunks(c) {
            acc.iter_mut().zip(px).for_each(|(a, v)| *a += v);
        }
        acc.iter_mut().for_each(|a| *a /= area as f32);
    }
    out
}
