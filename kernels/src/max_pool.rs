//! NCHW max pooling of training: each window's maximum and where it was, and the gradient sent
//! back to those places.
//!
//! Why not burn-flex's: it pools in 2D through its 3D kernel with `i64` indices in a tensor of
//! their own, 6-8 % of a small network's training step (bench/RESULTS.md). Ties go to the first
//! maximum in the window (rows, then columns) and a NaN wins, as in burn-flex, so that the
//! gradients agree.

use crate::phases::{split_offset, with_split_rows};
use rayon::prelude::*;

/// One max pooling's sizes. Padding is `[top/bottom, left/right]` (padded places never win).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolGeometry {
    pub batch: usize,
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 2],
}

impl PoolGeometry {
    /// Output `[height, width]` (floor mode), or `None` where the window does not fit or the
    /// padding is over half the window (as burn and PyTorch refuse).
    pub fn out_size(&self) -> Option<[usize; 2]> {
        let side = |n: usize, k: usize, s: usize, p: usize| {
            (k > 0 && s > 0 && 2 * p <= k && n + 2 * p >= k).then(|| (n + 2 * p - k) / s + 1)
        };
        Some([
            side(self.height, self.kernel[0], self.stride[0], self.padding[0])?,
            side(self.width, self.kernel[1], self.stride[1], self.padding[1])?,
        ])
    }

    fn plane(&self) -> usize {
        self.height * self.width
    }

    pub fn input_len(&self) -> usize {
        self.batch * self.channels * self.plane()
    }

    pub fn output_len(&self) -> usize {
        self.out_size()
            .map_or(0, |[h, w]| self.batch * self.channels * h * w)
    }

    /// The input rows or columns under output position `o` along a side of `n` (the tests'
    /// window scan).
    #[cfg(test)]
    fn window(o: usize, n: usize, k: usize, s: usize, p: usize) -> std::ops::Range<usize> {
        let start = o * s;
        start.saturating_sub(p)..(start + k).saturating_sub(p).min(n)
    }
}

/// `output [B, C, OH, OW]` the windows' maxima, `argmax` (same length) each one's place in its
/// input plane (`y * width + x`).
pub fn forward(g: &PoolGeometry, input: &[f32], output: &mut [f32], argmax: &mut [u32]) {
    let [oh, ow] = g.out_size().expect("window fits the padded input");
    assert_eq!(input.len(), g.input_len(), "input length");
    assert_eq!(output.len(), g.output_len(), "output length");
    assert_eq!(argmax.len(), g.output_len(), "argmax length");
    assert!(
        g.plane() <= u32::MAX as usize,
        "plane too large for u32 places"
    );
    let (plane, out_plane) = (g.plane(), oh * ow);
    output
        .par_chunks_mut(out_plane.max(1))
        .zip(argmax.par_chunks_mut(out_plane.max(1)))
        .enumerate()
        .for_each(|(i, (out, places))| pool_plane(g, &input[i * plane..][..plane], out, places));
}

/// One plane's maxima. Each output row is swept once per tap (rows, then columns), every
/// output of the row compared without a branch: the same visiting order per window as a loop
/// over each window, so ties and NaNs come out the same. A stride-2 pooling reads each row
/// split into its even and odd pixels, so that a tap's inputs are consecutive and the sweep
/// vectorises.
fn pool_plane(g: &PoolGeometry, x: &[f32], out: &mut [f32], places: &mut [u32]) {
    if g.stride[1] != 2 {
        return sweep(g, x, out, places, |at| (at, g.stride[1]));
    }
    with_split_rows(x, g.width, |phases| {
        sweep(g, phases, out, places, |at| (split_offset(at, g.width), 1))
    })
}

/// The row sweeps of [`pool_plane`] over `src`, the plane or its split rows: `locate(at)` gives
/// where in `src` the inputs of a tap whose first pixel is plane offset `at` start, and their
/// step.
fn sweep(
    g: &PoolGeometry,
    src: &[f32],
    out: &mut [f32],
    places: &mut [u32],
    locate: impl Fn(usize) -> (usize, usize),
) {
    let [oh, ow] = g.out_size().expect("window fits the padded input");
    let ([kh, kw], [sh, sw], [ph, pw]) = (g.kernel, g.stride, g.padding);
    out.fill(f32::NEG_INFINITY);
    places.fill(u32::MAX);
    for (oy, (out_row, place_row)) in out
        .chunks_exact_mut(ow)
        .zip(places.chunks_exact_mut(ow))
        .take(oh)
        .enumerate()
    {
        for ky in 0..kh {
            let Some(iy) = (oy * sh + ky).checked_sub(ph).filter(|&iy| iy < g.height) else {
                continue;
            };
            for kx in 0..kw {
                // Outputs whose tap `kx` reads inside the row: 0 <= ox * sw + kx - pw < width.
                let lo = pw.saturating_sub(kx).div_ceil(sw);
                let hi = if g.width + pw > kx {
                    ((g.width + pw - kx - 1) / sw + 1).min(ow)
                } else {
                    0
                };
                if lo >= hi {
                    continue;
                }
                let first = lo * sw + kx - pw;
                let (start, step) = locate(iy * g.width + first);
                let base = (iy * g.width + first) as u32;
                let (best, place) = (&mut out_row[lo..hi], &mut place_row[lo..hi]);
                if step == 1 {
                    update_run(&src[start..][..hi - lo], best, place, base, sw as u32);
                } else {
                    let taps = src[start..].iter().step_by(step);
                    for (j, ((v, b), p)) in taps.zip(best).zip(place).enumerate() {
                        if wins(*v, *b, *p) {
                            (*b, *p) = (*v, base + (j * sw) as u32);
                        }
                    }
                }
            }
        }
    }
}

/// A tap wins an output that has no maximum yet, that it exceeds, or if it is NaN.
#[inline(always)]
fn wins(v: f32, best: f32, place: u32) -> bool {
    // `|`, not `||`: no branches, so a run of outputs compares in vector lanes.
    (place == u32::MAX) | (v > best) | v.is_nan()
}

/// One tap over consecutive inputs: output `j`'s running maximum and place updated by
/// `taps[j]`, at place `base + j * stride`.
fn update_run(taps: &[f32], best: &mut [f32], place: &mut [u32], base: u32, stride: u32) {
    let n = taps.len().min(best.len()).min(place.len());
    let (taps, best, place) = (&taps[..n], &mut best[..n], &mut place[..n]);
    for j in 0..n {
        let (v, b, p) = (taps[j], best[j], place[j]);
        // Selects as bit masks, which vectorise where `if` became a store per lane.
        let take = 0u32.wrapping_sub(u32::from(wins(v, b, p)));
        best[j] = f32::from_bits((v.to_bits() & take) | (b.to_bits() & !take));
        place[j] = ((base + j as u32 * stride) & take) | (p & !take);
    }
}

/// The input's gradient: each output's gradient added at its window's maximum.
pub fn backward(g: &PoolGeometry, argmax: &[u32], output_grad: &[f32], input_grad: &mut [f32]) {
    let [oh, ow] = g.out_size().expect("window fits the padded input");
    assert_eq!(argmax.len(), g.output_len(), "argmax length");
    assert_eq!(output_grad.len(), g.output_len(), "output gradient length");
    assert_eq!(input_grad.len(), g.input_len(), "input gradient length");
    let (plane, out_plane) = (g.plane(), oh * ow);
    input_grad
        .par_chunks_mut(plane.max(1))
        .enumerate()
        .for_each(|(i, dst)| {
            dst.fill(0.0);
            let places = &argmax[i * out_plane..][..out_plane];
            let grads = &output_grad[i * out_plane..][..out_plane];
            for (&at, &d) in places.iter().zip(grads) {
                dst[at as usize] += d;
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(height: usize, width: usize, k: usize, s: usize, p: usize) -> PoolGeometry {
        PoolGeometry {
            batch: 2,
            channels: 3,
            height,
            width,
            kernel: [k, k],
            stride: [s, s],
            padding: [p, p],
        }
    }

    /// The networks' poolings (3x3/2 padded, 2x2/2) on odd and even sides, and others.
    fn geometries() -> [PoolGeometry; 6] {
        [
            geometry(7, 9, 3, 2, 1),
            geometry(8, 8, 2, 2, 0),
            geometry(9, 7, 2, 2, 0),
            geometry(5, 6, 3, 1, 0),
            geometry(6, 5, 3, 1, 1),
            geometry(10, 11, 3, 3, 1),
        ]
    }

    #[test]
    fn maxima_and_their_places() {
        for g in geometries() {
            let x: Vec<f32> = (0..g.input_len())
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 10.0)
                .collect();
            let mut y = vec![0.0; g.output_len()];
            let mut at = vec![0; g.output_len()];
            forward(&g, &x, &mut y, &mut at);
            let [oh, ow] = g.out_size().unwrap();
            for plane in 0..g.batch * g.channels {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut want = f32::NEG_INFINITY;
                        for ky in 0..g.kernel[0] {
                            for kx in 0..g.kernel[1] {
                                let iy = (oy * g.stride[0] + ky) as isize - g.padding[0] as isize;
                                let ix = (ox * g.stride[1] + kx) as isize - g.padding[1] as isize;
                                if (0..g.height as isize).contains(&iy)
                                    && (0..g.width as isize).contains(&ix)
                                {
                                    let v = x[plane * g.height * g.width
                                        + iy as usize * g.width
                                        + ix as usize];
                                    want = want.max(v);
                                }
                            }
                        }
                        let o = (plane * oh + oy) * ow + ox;
                        assert_eq!(y[o], want, "{g:?} {plane} {oy} {ox}");
                        assert_eq!(x[plane * g.height * g.width + at[o] as usize], want);
                    }
                }
            }
        }
    }

    #[test]
    fn ties_go_to_the_first_and_gradients_add_up() {
        // A zero plane (as after a ReLU): every window's first place wins.
        let g = geometry(4, 4, 3, 1, 0);
        let x = vec![0.0; g.input_len()];
        let mut y = vec![1.0; g.output_len()];
        let mut at = vec![9; g.output_len()];
        forward(&g, &x, &mut y, &mut at);
        assert_eq!(&at[..4], &[0, 1, 4, 5]);
        let grad = vec![1.0; g.output_len()];
        let mut dx = vec![5.0; g.input_len()];
        backward(&g, &at, &grad, &mut dx);
        assert_eq!(
            &dx[..16],
            &[1., 1., 0., 0., 1., 1., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0.]
        );
        let total: f32 = dx.iter().sum();
        assert_eq!(total, g.output_len() as f32);
    }

    /// Each window scanned rows then columns, the first maximum kept and any NaN taken: the
    /// rule burn-flex follows, which the row sweeps must give place for place.
    fn window_places(g: &PoolGeometry, x: &[f32]) -> Vec<u32> {
        let [oh, ow] = g.out_size().unwrap();
        let mut places = Vec::new();
        for plane in x.chunks_exact(g.height * g.width) {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut best = (f32::NEG_INFINITY, u32::MAX);
                    for iy in
                        PoolGeometry::window(oy, g.height, g.kernel[0], g.stride[0], g.padding[0])
                    {
                        for ix in PoolGeometry::window(
                            ox,
                            g.width,
                            g.kernel[1],
                            g.stride[1],
                            g.padding[1],
                        ) {
                            let v = plane[iy * g.width + ix];
                            if best.1 == u32::MAX || v > best.0 || v.is_nan() {
                                best = (v, (iy * g.width + ix) as u32);
                            }
                        }
                    }
                    places.push(best.1);
                }
            }
        }
        places
    }

    #[test]
    fn ties_and_nans_land_where_a_window_scan_puts_them() {
        for g in geometries() {
            // Few distinct values, so windows tie, and a NaN in every 23 places.
            let x: Vec<f32> = (0..g.input_len())
                .map(|i| {
                    if i % 23 == 7 {
                        f32::NAN
                    } else {
                        ((i * 7) % 3) as f32
                    }
                })
                .collect();
            let mut y = vec![0.0; g.output_len()];
            let mut at = vec![0; g.output_len()];
            forward(&g, &x, &mut y, &mut at);
            assert_eq!(at, window_places(&g, &x), "{g:?}");
            let plane = g.height * g.width;
            for (o, (&v, &place)) in y.iter().zip(&at).enumerate() {
                let want = x[o / (y.len() / (g.batch * g.channels)) * plane + place as usize];
                assert!(v == want || (v.is_nan() && want.is_nan()), "{g:?} {o}");
            }
        }
    }

    #[test]
    fn windows_that_do_not_fit_have_no_output_size() {
        assert!(geometry(2, 2, 3, 1, 0).out_size().is_none());
        assert!(
            geometry(4, 4, 2, 1, 2).out_size().is_none(),
            "padding over half the window"
        );
        assert_eq!(geometry(4, 4, 3, 2, 1).out_size(), Some([2, 2]));
    }
}
