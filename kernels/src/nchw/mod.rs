//! NCHW convolutions for training: the forward pass and both gradients (input and weight) as an
//! im2col per image and one `gemm` product, for burn's layout so that no tensor is transposed.
//!
//! Why not burn-flex's own: it runs every 2D convolution as a 3D one, and its weight gradient
//! as a convolution with batch and channels swapped; im2col, layout copies and allocation were
//! about half of a small network's training step (bench/RESULTS.md). Here a column matrix is
//! built once per image into a reused per-thread buffer, rows copied as slices where the stride
//! is 1 (at stride 2 from the image's rows split into even and odd pixels), and the gradients
//! read the weights and columns through `gemm`'s strides, transposed in place. For images of few
//! output pixels the gradients multiply several images' columns side by side in one product.

mod columns;

use crate::im2col::{gemm_strided, Operand};
use columns::spread_rows;
use gemm::Parallelism;
use rayon::prelude::*;
use std::cell::RefCell;
use std::thread::LocalKey;

thread_local! {
    static COLUMNS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    static GRADS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    static SUMS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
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

/// `run` with the per-thread buffer `key`, at least `len` floats of it; a fresh vector where
/// the buffer is in use (a rayon thread waiting on a parallel loop may run another task).
fn with_buffer<R>(
    key: &'static LocalKey<RefCell<Vec<f32>>>,
    len: usize,
    run: impl FnOnce(&mut [f32]) -> R,
) -> R {
    key.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buffer) => {
            if buffer.len() < len {
                buffer.resize(len, 0.0);
            }
            run(&mut buffer[..len])
        }
        Err(_) => run(&mut vec![0.0; len]),
    })
}

/// Calls `run` with one image's column matrix: the image itself for a pointwise layer, else its
/// im2col in the per-thread buffer.
fn with_image_columns<R>(g: &ConvGeometry, image: &[f32], run: impl FnOnce(&[f32]) -> R) -> R {
    if g.pointwise() {
        run(image)
    } else {
        let pixels = g.out_pixels();
        with_buffer(&COLUMNS, g.taps() * pixels, |cols| {
            g.im2col(image, cols, pixels);
            run(cols)
        })
    }
}

/// Calls `run` with the images' gradients `[n, O, P]` side by side as one matrix `[O, n * P]`:
/// in place for one image, else spread into the per-thread buffer.
fn with_grads_side_by_side<R>(
    grads: &[f32],
    n: usize,
    pixels: usize,
    run: impl FnOnce(&[f32]) -> R,
) -> R {
    if n == 1 {
        return run(grads);
    }
    let width = n * pixels;
    with_buffer(&GRADS, grads.len(), |side| {
        for (j, grad) in grads.chunks_exact(grads.len() / n).enumerate() {
            spread_rows(grad, pixels, &mut side[j * pixels..], width);
        }
        run(side)
    })
}

/// Products narrower than this many columns take several images side by side: on one image of
/// a layer of few output pixels, `gemm` repacks the whole weight matrix for a product a few
/// dozen columns wide, and the gradients ran at half the forward's speed (ResNet-152's 7x7 and
/// 4x4 stages, bench/RESULTS.md).
const MIN_PRODUCT_COLUMNS: usize = 256;

/// The input gradient groups images only into products at least this wide (4x4 layers at
/// batch 8 ran slower in groups of 4).
const MIN_GROUPED_INPUT_GRAD: usize = 128;

/// How a batch is cut into products: `group` images each (the last group may be smaller),
/// groups in parallel when each thread gets one, else one after another with each product over
/// all threads.
struct Batching {
    group: usize,
    parallel: bool,
    threads: Parallelism,
}

impl Batching {
    /// Groups of images up to [`MIN_PRODUCT_COLUMNS`] wide, as many groups as threads at least;
    /// one image a product where a group would be narrower than `narrowest` columns.
    fn new(batch: usize, pixels: usize, narrowest: usize) -> Self {
        Self::on_threads(batch, pixels, narrowest, rayon::current_num_threads())
    }

    fn on_threads(batch: usize, pixels: usize, narrowest: usize, threads: usize) -> Self {
        let wanted = MIN_PRODUCT_COLUMNS.div_ceil(pixels.max(1));
        let most = batch.div_ceil(threads).max(1);
        let groups = batch.div_ceil(wanted.min(most)).max(1);
        let group = batch.div_ceil(groups).max(1);
        let group = if group * pixels < narrowest { 1 } else { group };
        Self::of(batch, group, threads)
    }

    /// One image per product.
    fn per_image(batch: usize) -> Self {
        Self::of(batch, 1, rayon::current_num_threads())
    }

    fn of(batch: usize, group: usize, threads: usize) -> Self {
        let (parallel, threads) = if threads < 2 {
            (false, Parallelism::None)
        } else if batch.div_ceil(group) >= threads {
            (true, Parallelism::None)
        } else {
            (false, Parallelism::Rayon(threads))
        };
        Self {
            group,
            parallel,
            threads,
        }
    }

    /// `run(first_image, images)` for each group's part of `out` (`per_image` floats an image).
    fn for_each_group(
        &self,
        out: &mut [f32],
        per_image: usize,
        run: impl Fn(usize, &mut [f32]) + Sync + Send,
    ) {
        let chunk = self.group * per_image;
        if self.parallel {
            out.par_chunks_mut(chunk)
                .enumerate()
                .for_each(|(i, o)| run(i * self.group, o));
        } else {
            out.chunks_mut(chunk)
                .enumerate()
                .for_each(|(i, o)| run(i * self.group, o));
        }
    }
}

/// `output [B, O, OH, OW] = conv(input [B, C, H, W], weight [O, C, KH, KW])`, no bias.
pub fn forward(g: &ConvGeometry, input: &[f32], weight: &[f32], output: &mut [f32]) {
    g.check(input.len(), weight.len(), output.len());
    let (k, pixels, o) = (g.taps(), g.out_pixels(), g.out_channels);
    let image_len = g.in_channels * g.height * g.width;
    // The forward keeps to one image a product: its weights are packed as rows, at full
    // speed on narrow images too.
    let plan = Batching::per_image(g.batch);
    plan.for_each_group(output, o * pixels, |b, out| {
        let image = &input[b * image_len..][..image_len];
        let out = out.as_mut_ptr();
        let run = |cols: &[f32]| unsafe {
            product(
                (o, pixels, k),
                out,
                false,
                (weight.as_ptr(), 1, k as isize),
                (cols.as_ptr(), 1, pixels as isize),
                plan.threads,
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
    // Narrower groups lose to one image a product here: `gemm` then reads the transposed
    // weights in place rather than repacking them for every group.
    let plan = Batching::new(g.batch, pixels, MIN_GROUPED_INPUT_GRAD);
    plan.for_each_group(input_grad, image_len, |first, images| {
        let n = images.len() / image_len;
        let width = n * pixels;
        let grads = &output_grad[first * o * pixels..][..n * o * pixels];
        with_grads_side_by_side(grads, n, pixels, |grads| {
            // columns [K, n P] = weight^T [K, O] x grads [O, n P]
            let run = |cols: *mut f32| unsafe {
                product(
                    (k, width, o),
                    cols,
                    false,
                    (weight.as_ptr(), k as isize, 1),
                    (grads.as_ptr(), 1, width as isize),
                    plan.threads,
                )
            };
            if n == 1 && g.pointwise() {
                return run(images.as_mut_ptr());
            }
            with_buffer(&COLUMNS, k * width, |cols| {
                run(cols.as_mut_ptr());
                for (j, image) in images.chunks_exact_mut(image_len).enumerate() {
                    g.col2im(&mut cols[j * pixels..], width, image)
                }
            })
        })
    });
}

/// The weight's gradient `[O, C, KH, KW]`: the sum over the batch of `grad [O, P] x columns^T`.
pub fn weight_grad(g: &ConvGeometry, input: &[f32], output_grad: &[f32], weight_grad: &mut [f32]) {
    g.check(input.len(), weight_grad.len(), output_grad.len());
    let (k, pixels, o) = (g.taps(), g.out_pixels(), g.out_channels);
    let image_len = g.in_channels * g.height * g.width;
    let plan = Batching::new(g.batch, pixels, 0);
    // Sums of the images `first..first + images` into `dst`, `plan.group` a product.
    let partial = |first: usize, images: usize, dst: &mut [f32], threads: Parallelism| {
        let dst = dst.as_mut_ptr();
        for start in (first..first + images).step_by(plan.group) {
            let n = plan.group.min(first + images - start);
            let width = n * pixels;
            let grads = &output_grad[start * o * pixels..][..n * o * pixels];
            let run = |cols: &[f32], grads: &[f32]| unsafe {
                product(
                    (o, k, width),
                    dst,
                    start > first,
                    (grads.as_ptr(), 1, width as isize),
                    (cols.as_ptr(), width as isize, 1),
                    threads,
                )
            };
            with_grads_side_by_side(grads, n, pixels, |grads| {
                if n == 1 {
                    let image = &input[start * image_len..][..image_len];
                    return with_image_columns(g, image, |cols| run(cols, grads));
                }
                with_buffer(&COLUMNS, k * width, |cols| {
                    let images = &input[start * image_len..][..n * image_len];
                    for (j, image) in images.chunks_exact(image_len).enumerate() {
                        g.im2col(image, &mut cols[j * pixels..], width);
                    }
                    run(cols, grads)
                })
            })
        }
    };
    if !plan.parallel || g.batch == 0 {
        if g.batch == 0 {
            weight_grad.fill(0.0);
        } else {
            partial(0, g.batch, weight_grad, plan.threads);
        }
        return;
    }
    // One partial sum per thread's share of the groups, then their sum. Each share's first
    // product overwrites its part, so the extra sums need no zeroing.
    let groups = g.batch.div_ceil(plan.group);
    let shares = rayon::current_num_threads().min(groups);
    let per_share = groups.div_ceil(shares) * plan.group;
    with_buffer(&SUMS, (shares - 1) * weight_grad.len(), |sums| {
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
        // The sums are gigabytes a step for the full presets: added on all threads.
        const CHUNK: usize = 16 * 1024;
        weight_grad
            .par_chunks_mut(CHUNK)
            .enumerate()
            .for_each(|(c, dst)| {
                for part in sums.chunks(o * k) {
                    let src = &part[c * CHUNK..][..dst.len()];
                    dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
                }
            });
    })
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
            // Taps whose rows all fall outside the image, and a shift past the row's width.
            ConvGeometry {
                height: 2,
                width: 3,
                dilation: [2, 4],
                padding: [2, 4, 2, 4],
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

    /// Images multiplied side by side give what each image gives alone, ragged last group
    /// included.
    #[test]
    fn images_side_by_side_match_one_image_at_a_time() {
        // 3x3, stride 1, padding 1.
        let one = ConvGeometry {
            batch: 1,
            in_channels: 6,
            height: 4,
            width: 4,
            ..geometries()[0]
        };
        for g in [
            ConvGeometry { batch: 5, ..one },
            ConvGeometry {
                batch: 7,
                kernel: [1, 1],
                padding: [0; 4],
                ..one
            },
            // A weight of several chunks of the threads' sum.
            ConvGeometry {
                batch: 4,
                in_channels: 64,
                out_channels: 32,
                ..one
            },
        ] {
            assert!(Batching::new(g.batch, g.out_pixels(), 0).group > 1);
            let one = ConvGeometry { batch: 1, ..g };
            let x = values(g.input_len(), 3);
            let w = values(g.weight_len(), 4);
            let r = values(g.output_len(), 5);
            let mut gx = vec![f32::NAN; g.input_len()];
            input_grad(&g, &w, &r, &mut gx);
            let mut gw = vec![f32::NAN; g.weight_len()];
            weight_grad(&g, &x, &r, &mut gw);
            let mut sum = vec![0.0; g.weight_len()];
            for b in 0..g.batch {
                let (xb, rb) = (
                    &x[b * one.input_len()..][..one.input_len()],
                    &r[b * one.output_len()..][..one.output_len()],
                );
                let mut gxb = vec![f32::NAN; one.input_len()];
                input_grad(&one, &w, rb, &mut gxb);
                close(&gx[b * one.input_len()..][..one.input_len()], &gxb);
                let mut gwb = vec![f32::NAN; one.weight_len()];
                weight_grad(&one, xb, rb, &mut gwb);
                sum.iter_mut().zip(&gwb).for_each(|(s, v)| *s += v);
            }
            close(&gw, &sum);
        }
    }

    #[test]
    fn narrow_layers_take_several_images_a_product() {
        // ResNet-152's 7x7 stage at batch 8 on two threads: a group of 4 per thread.
        let plan = Batching::on_threads(8, 49, 0, 2);
        assert_eq!((plan.group, plan.parallel), (4, true));
        // Wide layers keep one image a product.
        assert_eq!(Batching::on_threads(8, 3136, 0, 2).group, 1);
        // One thread: as wide as MIN_PRODUCT_COLUMNS asks, in even groups.
        assert_eq!(Batching::on_threads(8, 49, 0, 1).group, 4);
        assert_eq!(Batching::on_threads(8, 16, 0, 1).group, 8);
        // The input gradient's floor: 4 images of 16 pixels are under 128 columns.
        assert_eq!(
            Batching::on_threads(8, 16, MIN_GROUPED_INPUT_GRAD, 2).group,
            1
        );
        assert_eq!(
            Batching::on_threads(8, 49, MIN_GROUPED_INPUT_GRAD, 2).group,
            4
        );
        // Fewer images than threads: one group, each product over all threads.
        let plan = Batching::on_threads(1, 16, 0, 2);
        assert_eq!((plan.group, plan.parallel), (1, false));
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
