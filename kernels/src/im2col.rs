//! The im2col path: patch rows gathered from the input (zeros outside the image), multiplied
//! by the `gemm` crate in tiles on CPUs without AVX-512; the micro-kernels read such rows too
//! for layers of a few output pixels.

use crate::elementwise::positive;
use crate::parallel::{for_each_chunk_mut, SyncPtr, PARALLEL_MACS};
use crate::{Conv, Maps, View};
use gemm::Parallelism;
use std::cell::RefCell;

/// im2col scratch per tile of the fallback path, in floats (256 KB, so a tile stays in L2).
const TILE_FLOATS: usize = 64 * 1024;

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// A matrix for `gemm`: pointer, column stride, row stride (in floats); a transposed matrix is
/// the same buffer with the strides swapped.
pub(crate) type Operand = (*const f32, isize, isize);

/// `dst (m x n, rows `dst_rows` floats apart) = [dst +] lhs (m x k) x rhs (k x n)` on the `gemm`
/// crate; `accumulate` adds to what `dst` holds.
///
/// # Safety
/// The operands' strides stay inside their buffers, and `dst`'s rows are valid for writes.
pub(crate) unsafe fn gemm_strided(
    (m, n, k): (usize, usize, usize),
    (dst, dst_rows): (*mut f32, usize),
    accumulate: bool,
    lhs: Operand,
    rhs: Operand,
    threads: Parallelism,
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rows as isize,
        accumulate,
        lhs.0,
        lhs.1,
        lhs.2,
        rhs.0,
        rhs.1,
        rhs.2,
        if accumulate { 1.0 } else { 0.0 },
        1.0,
        false,
        false,
        false,
        threads,
    )
}

/// [`gemm_strided`] with every matrix row-major, its rows the given floats apart.
///
/// # Safety
/// Every row of the three matrices is valid for its reads, and `dst`'s for its writes.
pub(crate) unsafe fn gemm_rows(
    (m, n, k): (usize, usize, usize),
    dst: (*mut f32, usize),
    accumulate: bool,
    (lhs, lhs_rows): (*const f32, usize),
    (rhs, rhs_rows): (*const f32, usize),
    threads: Parallelism,
) {
    gemm_strided(
        (m, n, k),
        dst,
        accumulate,
        (lhs, 1, lhs_rows as isize),
        (rhs, 1, rhs_rows as isize),
        threads,
    )
}

impl Conv {
    /// [`Conv::run`] without the micro-kernels: im2col tiles multiplied by the `gemm` crate,
    /// then bias, residual and ReLU in one pass over each tile while it is in cache.
    pub(crate) fn run_im2col(
        &self,
        inputs: &[View],
        out: &mut Maps,
        offset: usize,
        residual: Option<View>,
        relu: bool,
        (oh, ow): (usize, usize),
    ) {
        let m = inputs[0].maps.batch * oh * ow;
        let n = self.out_channels;
        let k = self.kernel * self.kernel * self.in_channels;
        // A 1x1, stride-1 convolution of one view reads its input in place.
        let direct = self.kernel == 1 && self.stride == 1 && self.padding == 0 && inputs.len() == 1;
        // Each tile streams the whole weight matrix through the GEMM: at least 64 rows per
        // tile keep that a small part of its work.
        let tile = (TILE_FLOATS / k).clamp(64, 1024).min(m);
        let tiles = m.div_ceil(tile);
        let threads = rayon::current_num_threads();
        let macs = m * n * k;
        let parallel_tiles = macs >= PARALLEL_MACS && threads > 1 && tiles >= 2 * threads;
        let gemm_threads = if !parallel_tiles && macs >= 4 * PARALLEL_MACS && threads > 1 {
            Parallelism::Rayon(threads)
        } else {
            Parallelism::None
        };
        let oc = out.channels;
        let weights = SyncPtr(self.weights.as_ptr());
        let work = |t: usize, rows: &mut [f32]| {
            let r0 = t * tile;
            let count = rows.len() / oc;
            let dst = rows.as_mut_ptr();
            let gemm_at = |lhs: *const f32, lhs_rs: usize| unsafe {
                // SAFETY: lhs holds `count` rows of `k` values at stride `lhs_rs`, the weights
                // `k x n`, and `rows` `count` rows of `oc >= offset + n` values.
                gemm_rows(
                    (count, n, k),
                    (dst.add(offset), oc),
                    false,
                    (lhs, lhs_rs),
                    (weights.get(), n),
                    gemm_threads,
                )
            };
            if direct {
                let v = inputs[0];
                let start = r0 * v.maps.channels + v.offset;
                gemm_at(v.maps.data[start..].as_ptr(), v.maps.channels);
            } else {
                SCRATCH.with(|s| {
                    let mut s = s.borrow_mut();
                    s.resize(count * k, 0.0);
                    self.im2col(inputs, (r0, count, k), &mut s[..count * k], (oh, ow));
                    gemm_at(s.as_ptr(), k);
                });
            }
            // One pass over the tile while it is in cache: bias, residual, ReLU.
            for (i, row) in rows.chunks_mut(oc).enumerate() {
                let dst = &mut row[offset..offset + n];
                match residual {
                    Some(r) => {
                        let p = (r0 + i) * r.maps.channels + r.offset;
                        let skip = &r.maps.data[p..p + n];
                        for ((d, b), s) in dst.iter_mut().zip(&self.bias).zip(skip) {
                            let v = *d + b + s;
                            *d = if relu { positive(v) } else { v };
                        }
                    }
                    None => {
                        for (d, b) in dst.iter_mut().zip(&self.bias) {
                            let v = *d + b;
                            *d = if relu { positive(v) } else { v };
                        }
                    }
                }
            }
        };
        for_each_chunk_mut(&mut out.data, tile * oc, parallel_tiles, work);
    }

    /// Rows `r0..r0 + count` of the patch matrix, `stride` floats apart in `out`: per output
    /// pixel, for each tap, the input channels of every view in turn (zeros outside the image).
    pub(crate) fn im2col(
        &self,
        inputs: &[View],
        (r0, count, stride): (usize, usize, usize),
        out: &mut [f32],
        (oh, ow): (usize, usize),
    ) {
        let first = inputs[0].maps;
        let (ih, iw) = (first.height as isize, first.width as isize);
        let cin = self.in_channels;
        let (s, p, d) = (
            self.stride as isize,
            self.padding as isize,
            self.dilation as isize,
        );
        let taps = self.kernel;
        let span = taps * cin;
        // One view holding all of its maps' channels, taps one pixel apart: a kernel row of
        // taps is one contiguous run of the input row.
        let whole = inputs.len() == 1 && first.channels == cin && d == 1;
        // Output pixel of the first row, then stepped along without divisions.
        let (mut b, mut oy, mut ox) = (r0 / (oh * ow), (r0 / ow) % oh, r0 % ow);
        for row in out.chunks_exact_mut(stride).take(count) {
            let row = &mut row[..taps * span];
            let ix0 = (ox as isize) * s - p;
            let iy0 = (oy as isize) * s - p;
            for ky in 0..taps {
                let iy = iy0 + ky as isize * d;
                let seg = &mut row[ky * span..(ky + 1) * span];
                if iy < 0 || iy >= ih {
                    seg.fill(0.0);
                    continue;
                }
                let line = (b * first.height + iy as usize) * first.width;
                if whole && ix0 >= 0 && ix0 + taps as isize <= iw {
                    let src = (line + ix0 as usize) * cin;
                    copy(seg, &first.data[src..src + span]);
                    continue;
                }
                for kx in 0..taps {
                    let ix = ix0 + kx as isize * d;
                    let dst = &mut seg[kx * cin..(kx + 1) * cin];
                    if ix < 0 || ix >= iw {
                        dst.fill(0.0);
                        continue;
                    }
                    gather_pixel(inputs, line + ix as usize, dst);
                }
            }
            ox += 1;
            if ox == ow {
                ox = 0;
                oy += 1;
                if oy == oh {
                    oy = 0;
                    b += 1;
                }
            }
        }
    }
}

/// The channels of every view at `pixel`, side by side, into `dst`.
#[inline(always)]
fn gather_pixel(inputs: &[View], pixel: usize, dst: &mut [f32]) {
    let mut at = 0;
    for v in inputs {
        let src = pixel * v.maps.channels + v.offset;
        copy(
            &mut dst[at..at + v.channels],
            &v.maps.data[src..src + v.channels],
        );
        at += v.channels;
    }
}

/// `dst.copy_from_slice(src)` for the short runs im2col copies, in fixed-size pieces: LLVM turns
/// a plain copy loop into a `memcpy` call, which costs more than the copy at these lengths.
#[inline(always)]
fn copy(dst: &mut [f32], src: &[f32]) {
    let n = dst.len();
    if n > 128 {
        dst.copy_from_slice(src);
        return;
    }
    let src = &src[..n];
    let mut i = 0;
    while i + 16 <= n {
        dst[i..i + 16].copy_from_slice(&src[i..i + 16]);
        i += 16;
    }
    if i + 8 <= n {
        dst[i..i + 8].copy_from_slice(&src[i..i + 8]);
        i += 8;
    }
    if i + 4 <= n {
        dst[i..i + 4].copy_from_slice(&src[i..i + 4]);
        i += 4;
    }
    match n - i {
        3 => dst[i..i + 3].copy_from_slice(&src[i..i + 3]),
        2 => dst[i..i + 2].copy_from_slice(&src[i..i + 2]),
        1 => dst[i] = src[i],
        _ => {}
    }
}
