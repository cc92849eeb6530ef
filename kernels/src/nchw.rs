//! NCHW convolutions for training: the forward pass and both gradients (input and weight) as an
//! im2col per image and one `gemm` product, for burn's layout so that no tensor is transposed.
//!
//! Why not burn-flex's own: it runs every 2D convolution as a 3D one, and its weight gradient
//! as a convolution with batch and channels swapped; im2col, layout copies and allocation were
//! about half of a small network's training step (bench/RESULTS.md). Here a column matrix is
//! built once per image into a reused per-thread buffer, rows copied as slices where the stride
//! is 1 (at stride 2 from the image's rows split into even and odd pixels), and the gradients
//! read the weights and columns through `gemm`'s strides, transposed in place.

use crate::im2col::{gemm_strided, Operand};
use crate::phases::{split_offset, with_split_rows};
use gemm::Parallelism;
use rayon::prelude::*;
use std::cell::RefCell;

thread_local! {
    static COLUMNS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// One convolution's sizes (groups 1). Padding is `[top, left, bottom, right]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    pub batch: usize,
    pub in_channels: usize,
    pub height: usize,
    pub width: usize,
    pub out_channels: usize,
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 4],
    pub dilation: [usize; 2],
}

impl ConvGeometry {
    /// Output `[height, width]`, or `None` where the kernel does not fit the padded input.
    pub fn out_size(&self) -> Option<[usize; 2]> {
        let side = |n: usize, before: usize, after: usize, k: usize, s: usize, d: usize| {
            let span = d * (k.max(1) - 1) + 1;
            (n + before + after >= span && s > 0).then(|| (n + before + after - span) / s + 1)
        };
        let [t, l, b, r] = self.padding;
        Some([
            side(
                self.height,
                t,
                b,
                self.kernel[0],
                self.stride[0],
                self.dilation[0],
            )?,
            side(
                self.width,
                l,
                r,
                self.kernel[1],
                self.stride[1],
                self.dilation[1],
            )?,
        ])
    }

    /// Rows of the column matrix: input channels times taps.
    fn taps(&self) -> usize {
        self.in_channels * self.kernel[0] * self.kernel[1]
    }

    fn out_pixels(&self) -> usize {
        self.out_size().map_or(0, |[h, w]| h * w)
    }

    /// A 1x1, stride-1, unpadded convolution: the input image is its own column matrix.
    fn pointwise(&self) -> bool {
        self.kernel == [1, 1] && self.stride == [1, 1] && self.padding == [0; 4]
    }

    pub fn input_len(&self) -> usize {
        self.batch * self.in_channels * self.height * self.width
    }

    pub fn weight_len(&self) -> usize {
        self.out_channels * self.taps()
    }

    pub fn output_len(&self) -> usize {
        self.batch * self.out_channels * self.out_pixels()
    }

    fn check(&self, input: usize, weight: usize, output: usize) {
        assert!(
            self.out_size().is_some(),
            "kernel larger than the input: {self:?}"
        );
        assert_eq!(input, self.input_len(), "input length");
        assert_eq!(weight, self.weight_len(), "weight length");
        assert_eq!(output, self.output_len(), "output length");
    }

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

    /// The column matrix `[taps, out_pixels]` of one image (zeros where a tap reads padding).
    fn im2col(&self, image: &[f32], cols: &mut [f32]) {
        if self.stride[1] == 2 {
            return with_split_rows(image, self.width, |phases| {
                self.im2col_from_phases(phases, cols)
            });
        }
        let sw = self.stride[1];
        self.fill_columns(cols, |dst, at| {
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
    fn fill_columns(&self, cols: &mut [f32], copy: impl Fn(&mut [f32], usize)) {
        let ow = self.out_size().expect("checked")[1];
        let pixels = self.out_pixels();
        self.for_each_tap_row(move |tap, oy, inside| {
            let dst = &mut cols[tap * pixels + oy * ow..][..ow];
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
    fn im2col_from_phases(&self, phases: &[f32], cols: &mut [f32]) {
        self.fill_columns(cols, |dst, at| {
            let from = split_offset(at, self.width);
            dst.copy_from_slice(&phases[from..from + dst.len()]);
        });
    }

    /// Adds the column matrix `[taps, out_pixels]` back onto one image's pixels (zeroed first).
    fn col2im(&self, cols: &[f32], image: &mut [f32]) {
        image.fill(0.0);
        let ow = self.out_size().expect("checked")[1];
        let pixels = self.out_pixels();
        let sw = self.stride[1];
        self.for_each_tap_row(move |tap, oy, inside| {
            let Some((lo, hi, at)) = inside else { return };
            let src = &cols[tap * pixels + oy * ow..][lo..hi];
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

/// `dst (m x n, row-major) = [dst +] lhs (m x k) x rhs (k x n)`.
///
/// # Safety
/// The operands' strides stay inside their buffers, and `dst` holds `m * n` floats.
unsafe fn product(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    accumulate: bool,
    lhs: Operand,
    rhs: Operand,
    threads: Parallelism,
) {
    gemm_strided((m, n, k), (dst, n), accumulate, lhs, rhs, threads)
}

/// With the per-thread column buffer of at least `len` floats.
fn with_columns<R>(len: usize, run: impl FnOnce(&mut [f32]) -> R) -> R {
    COLUMNS.with(|cell| {
        let mut cols = cell.borrow_mut();
        if cols.len() < len {
            cols.resize(len, 0.0);
        }
        run(&mut cols[..len])
    })
}

/// Calls `run` with one image's column matrix: the image itself for a pointwise layer, else its
/// im2col in the per-thread buffer.
fn with_image_columns<R>(g: &ConvGeometry, image: &[f32], run: impl FnOnce(&[f32]) -> R) -> R {
    if g.pointwise() {
        run(image)
    } else {
        with_columns(g.taps() * g.out_pixels(), |cols| {
            g.im2col(image, cols);
            run(cols)
        })
    }
}

/// Images run in parallel when there are at least as many as threads; otherwise one after
/// another, each product over all threads.
fn per_image_threads(batch: usize) -> (bool, Parallelism) {
    let threads = rayon::current_num_threads();
    if threads < 2 {
        (false, Parallelism::None)
    } else if batch >= threads {
        (true, Parallelism::None)
    } else {
        (false, Parallelism::Rayon(threads))
    }
}

fn for_each_image(
    out: &mut [f32],
    per_image: usize,
    parallel: bool,
    run: impl Fn(usize, &mut [f32]) + Sync + Send,
) {
    if parallel {
        out.par_chunks_mut(per_image)
            .enumerate()
            .for_each(|(b, o)| run(b, o));
    } else {
        out.chunks_mut(per_image)
            .enumerate()
            .for_each(|(b, o)| run(b, o));
    }
}

/// `output [B, O, OH, OW] = conv(input [B, C, H, W], weight [O, C, KH, KW])`, no bias.
pub fn forward(g: &ConvGeometry, input: &[f32], weight: &[f32], output: &mut [f32]) {
    g.check(input.len(), weight.len(), output.len());
    let (k, pixels, o) = (g.taps(), g.out_pixels(), g.out_channels);
    let image_len = g.in_channels * g.height * g.width;
    let (parallel, threads) = per_image_threads(g.batch);
    for_each_image(output, o * pixels, parallel, |b, out| {
        let image = &input[b * image_len..][..image_len];
        let out = out.as_mut_ptr();
        let run = |cols: &[f32]| unsafe {
            product(
                (o, pixels, k),
                out,
                false,
                (weight.as_ptr(), 1, k as isize),
                (cols.as_ptr(), 1, pixels as isize),
                threads,
            )
        };
        with_image_columns(g, image, run)
    });
}

/// The input's gradient `[B, C, H, W]` from the output's `[B, O, OH, OW]`.
pub fn input_grad(g: &ConvGeometry, weight: &[f32], output_grad: &[f32], input_grad: &mut [f32]) {
    g.check(input_grad.len(), weight.len(), output_grad.len());
    let (k, pixels, o) = (g.taps(), g.out_pixels(), g.out_channels);
    let image_len = g.in_channels * g.height * g.width;
    let (parallel, threads) = per_image_threads(g.batch);
    for_each_image(input_grad, image_len, parallel, |b, image| {
        let grad = &output_grad[b * o * pixels..][..o * pixels];
        // columns [K, P] = weight^T [K, O] x grad [O, P]
        let run = |cols: *mut f32| unsafe {
            product(
                (k, pixels, o),
                cols,
                false,
                (weight.as_ptr(), k as isize, 1),
                (grad.as_ptr(), 1, pixels as isize),
                threads,
            )
        };
        if g.pointwise() {
            run(image.as_mut_ptr())
        } else {
            with_columns(k * pixels, |cols| {
                run(cols.as_mut_ptr());
                g.col2im(cols, image)
            })
        }
    });
}

/// The weight's gradient `[O, C, KH, KW]`: the sum over the batch of `grad [O, P] x columns^T`.
pub fn weight_grad(g: &ConvGeometry, input: &[f32], output_grad: &[f32], weight_grad: &mut [f32]) {
    g.check(input.len(), weight_grad.len(), output_grad.len());
    let (k, pixels, o) = (g.taps(), g.out_pixels(), g.out_channels);
    let image_len = g.in_channels * g.height * g.width;
    // Sums of `images` consecutive images into `dst`.
    let partial = |first: usize, images: usize, dst: &mut [f32], threads: Parallelism| {
        let dst = dst.as_mut_ptr();
        for b in first..first + images {
            let image = &input[b * image_len..][..image_len];
            let grad = &output_grad[b * o * pixels..][..o * pixels];
            let run = |cols: &[f32]| unsafe {
                product(
                    (o, k, pixels),
                    dst,
                    b > first,
                    (grad.as_ptr(), 1, pixels as isize),
                    (cols.as_ptr(), pixels as isize, 1),
                    threads,
                )
            };
            with_image_columns(g, image, run)
        }
    };
    let (parallel, threads) = per_image_threads(g.batch);
    if !parallel || g.batch == 0 {
        if g.batch == 0 {
            weight_grad.fill(0.0);
        } else {
            partial(0, g.batch, weight_grad, threads);
        }
        return;
    }
    // One partial sum per thread's share of the images, then their sum.
    let shares = rayon::current_num_threads().min(g.batch);
    let per_share = g.batch.div_ceil(shares);
    let mut sums = vec![0.0f32; (shares - 1) * weight_grad.len()];
    let mut parts: Vec<&mut [f32]> = std::iter::once(&mut *weight_grad)
        .chain(sums.chunks_mut(o * k))
        .collect();
    parts.par_iter_mut().enumerate().for_each(|(s, dst)| {
        let first = s * per_share;
        let images = per_share.min(g.batch.saturating_sub(first));
        if images == 0 {
            dst.fill(0.0);
        } else {
            partial(first, images, &mut dst[..], Parallelism::None);
        }
    });
    for part in sums.chunks(o * k) {
        for (d, s) in weight_grad.iter_mut().zip(part) {
            *d += s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_values::values;

    /// Direct loops: the definition the fast paths are checked against.
    fn naive(g: &ConvGeometry, x: &[f32], w: &[f32]) -> Vec<f32> {
        let [oh, ow] = g.out_size().unwrap();
        let [kh, kw] = g.kernel;
        let mut y = vec![0.0; g.output_len()];
        for b in 0..g.batch {
            for o in 0..g.out_channels {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut s = 0.0;
                        for c in 0..g.in_channels {
                            for ki in 0..kh {
                                for kj in 0..kw {
                                    let iy = (oy * g.stride[0] + ki * g.dilation[0]) as isize
                                        - g.padding[0] as isize;
                                    let ix = (ox * g.stride[1] + kj * g.dilation[1]) as isize
                                        - g.padding[1] as isize;
                                    if iy < 0
                                        || ix < 0
                                        || iy >= g.height as isize
                                        || ix >= g.width as isize
                                    {
                                        continue;
                                    }
                                    let xi = ((b * g.in_channels + c) * g.height + iy as usize)
                                        * g.width
                                        + ix as usize;
                                    let wi = ((o * g.in_channels + c) * kh + ki) * kw + kj;
                                    s += x[xi] * w[wi];
                                }
                            }
                        }
                        y[((b * g.out_channels + o) * oh + oy) * ow + ox] = s;
                    }
                }
            }
        }
        y
    }

    fn close(a: &[f32], b: &[f32]) {
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        let d = a
            .iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(d / scale < 1e-5, "relative difference {}", d / scale);
    }

    fn geometries() -> Vec<ConvGeometry> {
        let base = ConvGeometry {
            batch: 3,
            in_channels: 4,
            height: 9,
            width: 11,
            out_channels: 5,
            kernel: [3, 3],
            stride: [1, 1],
            padding: [1, 1, 1, 1],
            dilation: [1, 1],
        };
        vec![
            base,
            ConvGeometry {
                kernel: [1, 1],
                padding: [0; 4],
                ..base
            },
            ConvGeometry {
                kernel: [1, 1],
                padding: [0; 4],
                stride: [2, 2],
                ..base
            },
            ConvGeometry {
                kernel: [7, 7],
                stride: [2, 2],
                padding: [3, 3, 3, 3],
                in_channels: 3,
                height: 19,
                width: 21,
                ..base
            },
            ConvGeometry {
                stride: [2, 2],
                width: 10,
                ..base
            },
            ConvGeometry {
                dilation: [2, 3],
                padding: [2, 3, 2, 3],
                ..base
            },
            ConvGeometry {
                kernel: [4, 2],
                stride: [1, 3],
                padding: [2, 0, 1, 3],
                batch: 1,
                ..base
            },
            ConvGeometry {
                kernel: [3, 3],
                padding: [0; 4],
                height: 3,
                width: 3,
                ..base
            },
        ]
    }

    #[test]
    fn forward_matches_direct_loops() {
        for (i, g) in geometries().iter().enumerate() {
            let x = values(g.input_len(), 1 + i as u32);
            let w = values(g.weight_len(), 100 + i as u32);
            let mut y = vec![f32::NAN; g.output_len()];
            forward(g, &x, &w, &mut y);
            close(&y, &naive(g, &x, &w));
        }
    }

    /// The gradients are the adjoints of the forward map: for random `x`, `w` and output
    /// weights `r`, `<r, conv(x, w)>` = `<input_grad(r), x>` = `<weight_grad(r), w>`, and each
    /// gradient is checked element by element against the forward map's linearity.
    #[test]
    fn gradients_are_the_forward_maps_adjoints() {
        for (i, g) in geometries().iter().enumerate() {
            let x = values(g.input_len(), 7 + i as u32);
            let w = values(g.weight_len(), 70 + i as u32);
            let r = values(g.output_len(), 700 + i as u32);
            let mut gx = vec![f32::NAN; g.input_len()];
            input_grad(g, &w, &r, &mut gx);
            let mut gw = vec![f32::NAN; g.weight_len()];
            weight_grad(g, &x, &r, &mut gw);
            // d<r, conv(x, w)>/dx_j = <r, conv(e_j, w)>: a few unit inputs, all weights.
            for j in (0..g.input_len()).step_by(g.input_len() / 7 + 1) {
                let mut e = vec![0.0; g.input_len()];
                e[j] = 1.0;
                let y = naive(g, &e, &w);
                let want: f32 = y.iter().zip(&r).map(|(a, b)| a * b).sum();
                assert!(
                    (gx[j] - want).abs() < 1e-4,
                    "{g:?} input {j}: {} {want}",
                    gx[j]
                );
            }
            for j in 0..g.weight_len() {
                let mut e = vec![0.0; g.weight_len()];
                e[j] = 1.0;
                let y = naive(g, &x, &e);
                let want: f32 = y.iter().zip(&r).map(|(a, b)| a * b).sum();
                assert!(
                    (gw[j] - want).abs() < 1e-4 * want.abs().max(1.0),
                    "{g:?} weight {j}: {} {want}",
                    gw[j]
                );
            }
        }
    }

    #[test]
    fn a_kernel_larger_than_the_input_has_no_output_size() {
        let g = ConvGeometry {
            batch: 1,
            in_channels: 1,
            height: 2,
            width: 5,
            out_channels: 1,
            kernel: [3, 3],
            stride: [1, 1],
            padding: [0; 4],
            dilation: [1, 1],
        };
        assert_eq!(g.out_size(), None);
        assert_eq!(
            ConvGeometry {
                padding: [1, 0, 0, 0],
                ..g
            }
            .out_size(),
            Some([1, 3])
        );
    }
}
