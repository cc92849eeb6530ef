//! The column matrices of training's convolutions: im2col (each tap's input pixels as one row,
//! zeros where it reads padding) and col2im (the rows added back onto the image), rows any
//! stride apart so that several images can sit side by side.

use super::ConvGeometry;
use crate::phases::{split_offset, with_split_rows};

impl ConvGeometry {
    /// For tap column offset `offset` (in input pixels, may be negative) the output columns
    /// `lo..hi` whose input column lies inside the image.
    fn inside(&self, offset: isize, stride: usize, size: usize, out: usize) -> (usize, usize) {
        let s = stride as isize;
        let lo = if offset >= 0 {
            0
        } else {
            (-offset + s - 1) / s
        };
        let last = size as isize - 1 - offset;
        let hi = if last < 0 { 0 } else { last / s + 1 };
        let hi = (hi as usize).min(out);
        ((lo as usize).min(hi), hi)
    }

    /// Calls `row(tap_row, out_y, Some((lo, hi, input_offset_of_lo)))` for every output row of
    /// every tap whose input row lies inside the image, and `row(tap_row, out_y, None)` for the
    /// others.
    fn for_each_tap_row(&self, mut row: impl FnMut(usize, usize, Option<(usize, usize, usize)>)) {
        let [oh, ow] = self.out_size().expect("checked");
        let [kh, kw] = self.kernel;
        let [sh, sw] = self.stride;
        let [dh, dw] = self.dilation;
        let [top, left, _, _] = self.padding;
        for c in 0..self.in_channels {
            for ki in 0..kh {
                for kj in 0..kw {
                    let tap = (c * kh + ki) * kw + kj;
                    let col_offset = (kj * dw) as isize - left as isize;
                    let (lo, hi) = self.inside(col_offset, sw, self.width, ow);
                    for oy in 0..oh {
                        let iy = (oy * sh + ki * dh) as isize - top as isize;
                        if iy < 0 || iy >= self.height as isize || lo >= hi {
                            row(tap, oy, None);
                            continue;
                        }
                        let ix = (lo * sw) as isize + col_offset;
                        let at = (c * self.height + iy as usize) * self.width + ix as usize;
                        row(tap, oy, Some((lo, hi, at)));
                    }
                }
            }
        }
    }

    /// The column matrix `[taps, out_pixels]` of one image (zeros where a tap reads padding),
    /// its rows `stride` floats apart in `cols`.
    pub(super) fn im2col(&self, image: &[f32], cols: &mut [f32], stride: usize) {
        if self.pointwise() {
            return spread_rows(image, self.out_pixels(), cols, stride);
        }
        if self.shifts() {
            return self.im2col_shifted(image, cols, stride);
        }
        if self.stride[1] == 2 {
            return with_split_rows(image, self.width, |phases| {
                self.im2col_from_phases(phases, cols, stride)
            });
        }
        let sw = self.stride[1];
        self.fill_columns(cols, stride, |dst, at| {
            let src = &image[at..at + (dst.len() - 1) * sw + 1];
            if sw == 1 {
                dst.copy_from_slice(src)
            } else {
                for (d, s) in dst.iter_mut().zip(src.iter().step_by(sw)) {
                    *d = *s;
                }
            }
        });
    }

    /// Zeros where a tap reads padding, and `copy(row, at)` for each row's part inside the
    /// image, `at` being the input offset of its first pixel.
    fn fill_columns(&self, cols: &mut [f32], stride: usize, copy: impl Fn(&mut [f32], usize)) {
        let ow = self.out_size().expect("checked")[1];
        self.for_each_tap_row(move |tap, oy, inside| {
            let dst = &mut cols[tap * stride + oy * ow..][..ow];
            let Some((lo, hi, at)) = inside else {
                dst.fill(0.0);
                return;
            };
            dst[..lo].fill(0.0);
            dst[hi..].fill(0.0);
            copy(&mut dst[lo..hi], at)
        });
    }

    /// [`Self::im2col`] of a stride-2 layer from its image's split rows.
    fn im2col_from_phases(&self, phases: &[f32], cols: &mut [f32], stride: usize) {
        self.fill_columns(cols, stride, |dst, at| {
            let from = split_offset(at, self.width);
            dst.copy_from_slice(&phases[from..from + dst.len()]);
        });
    }

    /// Adds the column matrix `[taps, out_pixels]` (rows `stride` floats apart) back onto one
    /// image's pixels, which it overwrites; the entries of `cols` that stand for padding may be
    /// zeroed on the way.
    pub(super) fn col2im(&self, cols: &mut [f32], stride: usize, image: &mut [f32]) {
        if self.pointwise() {
            return gather_rows(cols, stride, image, self.out_pixels());
        }
        image.fill(0.0);
        if self.shifts() {
            return self.col2im_shifted(cols, stride, image);
        }
        let ow = self.out_size().expect("checked")[1];
        let sw = self.stride[1];
        self.for_each_tap_row(move |tap, oy, inside| {
            let Some((lo, hi, at)) = inside else { return };
            let src = &cols[tap * stride + oy * ow..][lo..hi];
            let dst = &mut image[at..at + (hi - lo - 1) * sw + 1];
            if sw == 1 {
                // A plain zip vectorises; `step_by` keeps it scalar.
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
            } else {
                for (d, s) in dst.iter_mut().step_by(sw).zip(src) {
                    *d += s;
                }
            }
        });
    }
}

impl ConvGeometry {
    /// Stride 1 and the output as wide as the input (padding as wide as the kernel's reach
    /// along a row): each tap's column block is then the image plane shifted by one offset,
    /// copied in one piece instead of a row at a time (rows of 7-28 pixels cost more in calls
    /// than in copying).
    fn shifts(&self) -> bool {
        let reach = self.dilation[1] * (self.kernel[1].max(1) - 1);
        self.stride == [1, 1]
            && self.padding[1] + self.padding[3] == reach
            && self.out_size().is_some_and(|[_, ow]| ow == self.width)
    }

    /// For each tap of a [`Self::shifts`] layer: `(tap, rows, shift, dx)`, the output rows
    /// `rows` reading inside the image, their pixels read `shift` floats on in the input plane
    /// (`dx` of it along the row: that many pixels at a row's end, or `-dx` at its start, wrap
    /// around to a neighbouring row and stand for padding).
    fn for_each_shifted_tap(&self, mut tap: impl FnMut(usize, (usize, usize), isize, isize)) {
        let [oh, _] = self.out_size().expect("checked");
        let [kh, kw] = self.kernel;
        let [dh, dw] = self.dilation;
        let (h, w) = (self.height as isize, self.width as isize);
        for ki in 0..kh {
            let dy = (ki * dh) as isize - self.padding[0] as isize;
            let first = (-dy).clamp(0, oh as isize) as usize;
            let end = (h - dy).clamp(first as isize, oh as isize) as usize;
            for kj in 0..kw {
                let dx = (kj * dw) as isize - self.padding[1] as isize;
                tap(ki * kw + kj, (first, end), dy * w + dx, dx);
            }
        }
    }

    /// The part `lo..hi` of a flat run of `len` output pixels from `start` whose input
    /// `start + shift + i` lies inside a plane of `plane` floats.
    fn inside_plane(start: usize, len: usize, shift: isize, plane: usize) -> (usize, usize) {
        let from = start as isize + shift;
        let lo = (-from).clamp(0, len as isize) as usize;
        let hi = (plane as isize - from).clamp(lo as isize, len as isize) as usize;
        (lo, hi)
    }

    fn im2col_shifted(&self, image: &[f32], cols: &mut [f32], stride: usize) {
        let w = self.width;
        let plane = self.height * w;
        let taps = self.kernel[0] * self.kernel[1];
        let pixels = self.out_pixels();
        self.for_each_shifted_tap(|t, (first, end), shift, dx| {
            for c in 0..self.in_channels {
                let src = &image[c * plane..][..plane];
                let dst = &mut cols[(c * taps + t) * stride..][..pixels];
                dst[..first * w].fill(0.0);
                dst[end * w..].fill(0.0);
                let run = &mut dst[first * w..end * w];
                let (lo, hi) = Self::inside_plane(first * w, run.len(), shift, plane);
                if lo < hi {
                    let from = ((first * w + lo) as isize + shift) as usize;
                    run[lo..hi].copy_from_slice(&src[from..from + hi - lo]);
                }
                run[..lo].fill(0.0);
                run[hi..].fill(0.0);
                zero_wrapped(run, w, dx);
            }
        });
    }

    fn col2im_shifted(&self, cols: &mut [f32], stride: usize, image: &mut [f32]) {
        let w = self.width;
        let plane = self.height * w;
        let taps = self.kernel[0] * self.kernel[1];
        self.for_each_shifted_tap(|t, (first, end), shift, dx| {
            for c in 0..self.in_channels {
                let dst = &mut image[c * plane..][..plane];
                let run = &mut cols[(c * taps + t) * stride + first * w..][..(end - first) * w];
                zero_wrapped(run, w, dx);
                let (lo, hi) = Self::inside_plane(first * w, run.len(), shift, plane);
                if lo == hi {
                    continue;
                }
                let to = ((first * w + lo) as isize + shift) as usize;
                dst[to..to + hi - lo]
                    .iter_mut()
                    .zip(&run[lo..hi])
                    .for_each(|(d, s)| *d += s);
            }
        });
    }
}

/// Zeros, in each row of `width` pixels of `run`, the pixels a shift of `dx` along the row
/// wrapped around from a neighbouring row.
fn zero_wrapped(run: &mut [f32], width: usize, dx: isize) {
    let n = dx.unsigned_abs().min(width);
    if n == 0 {
        return;
    }
    for row in run.chunks_exact_mut(width) {
        if dx > 0 {
            row[width - n..].fill(0.0);
        } else {
            row[..n].fill(0.0);
        }
    }
}

/// Copies the rows of `len` floats of `src` to rows `stride` floats apart in `dst`.
pub(super) fn spread_rows(src: &[f32], len: usize, dst: &mut [f32], stride: usize) {
    if len == 0 {
        return;
    }
    for (i, row) in src.chunks_exact(len).enumerate() {
        dst[i * stride..][..len].copy_from_slice(row);
    }
}

/// The inverse of [`spread_rows`]: rows `stride` floats apart in `src` packed into `dst`.
fn gather_rows(src: &[f32], stride: usize, dst: &mut [f32], len: usize) {
    if len == 0 {
        return;
    }
    for (i, row) in dst.chunks_exact_mut(len).enumerate() {
        row.copy_from_slice(&src[i * stride..][..len]);
    }
}
