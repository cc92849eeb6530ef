//! Transposed convolutions (GraspNet's upsampling decoder): each output pixel gathers the input
//! pixels whose footprint covers it.

use crate::conv::tap_major;
use crate::parallel::{for_each_chunk_mut, PARALLEL_MACS};
use crate::profile::{profiling, report, shape};
use crate::Maps;

/// A kernel offset and the input position it reads, for one output position of a transposed
/// convolution along one side.
type Source = (usize, usize);

/// A transposed convolution (groups 1, no output padding), its weights kept tap-major:
/// `[ky][kx][in][out]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Deconv {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    pub taps: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Deconv {
    /// From burn's `[in, out, k, k]` weights and a bias per output channel.
    pub fn from_iokk(
        weight: &[f32],
        bias: Vec<f32>,
        [in_channels, out_channels, kernel]: [usize; 3],
        stride: usize,
        padding: usize,
    ) -> Self {
        assert_eq!(weight.len(), in_channels * out_channels * kernel * kernel);
        assert_eq!(bias.len(), out_channels);
        let taps = tap_major(
            weight,
            [in_channels, out_channels, kernel * kernel],
            |ci, co| ci * out_channels + co,
        );
        Self {
            in_channels,
            out_channels,
            kernel,
            stride,
            padding,
            taps,
            bias,
        }
    }

    /// Each output pixel gathers the input pixels whose stride-spaced footprint covers it, so
    /// that output rows are independent (and run in parallel).
    pub fn forward(&self, x: &Maps) -> Maps {
        let started = profiling().then(std::time::Instant::now);
        assert_eq!(x.channels, self.in_channels, "transposed convolution input");
        let side =
            |n: usize| ((n - 1) * self.stride + self.kernel).saturating_sub(2 * self.padding);
        let (oh, ow) = (side(x.height), side(x.width));
        let (ci_n, co_n, k, s) = (
            self.in_channels,
            self.out_channels,
            self.kernel,
            self.stride,
        );
        let mut out = Maps::to_overwrite(x.batch, oh, ow, co_n);
        // The kernel offsets `kk` and input positions `i` with `i * s + kk - padding == o`, per
        // output position along each side: worked out once, not per pixel and tap.
        let sources = |n_out: usize, n: usize| -> Vec<Vec<Source>> {
            (0..n_out)
                .map(|o| {
                    let shifted = o + self.padding;
                    (0..k)
                        .filter_map(|kk| {
                            let t = shifted.checked_sub(kk)?;
                            (t % s == 0 && t / s < n).then_some((kk, t / s))
                        })
                        .collect()
                })
                .collect()
        };
        let (rows, cols) = (sources(oh, x.height), sources(ow, x.width));
        let row = |r: usize, dst: &mut [f32]| {
            let (b, oy) = (r / oh, r % oh);
            let sources = (&rows[oy][..], &cols[..]);
            // GraspNet's upsampling has two classes in and out: sizes known to the compiler,
            // so each pixel's few products are unrolled (7x faster than loops of two).
            if (ci_n, co_n) == (2, 2) {
                self.output_row::<2>(x, b, sources, dst);
            } else {
                self.output_row::<0>(x, b, sources, dst);
            }
        };
        let parallel = out.data.len() * ci_n * k * k / (s * s) >= PARALLEL_MACS;
        for_each_chunk_mut(&mut out.data, ow * co_n, parallel, row);
        report(started, |dt| {
            let k = self.kernel;
            format!(
                "transposed conv {k}x{k}/{s}: {:?} -> {:?}: {:.3} ms",
                shape(x),
                shape(&out),
                dt * 1e3
            )
        });
        out
    }

    /// One row of outputs: per pixel the bias plus its source taps (`ky`, input row) x (`kx`,
    /// input column). `CHANNELS` > 0 fixes both channel counts to it at compile time.
    fn output_row<const CHANNELS: usize>(
        &self,
        x: &Maps,
        b: usize,
        (rows, cols): (&[Source], &[Vec<Source>]),
        dst: &mut [f32],
    ) {
        let (ci_n, co_n) = match CHANNELS {
            0 => (self.in_channels, self.out_channels),
            c => (c, c),
        };
        let k = self.kernel;
        for (px, col) in dst.chunks_exact_mut(co_n).zip(cols) {
            px.copy_from_slice(&self.bias[..co_n]);
            for &(ky, iy) in rows {
                for &(kx, ix) in col {
                    let at = ((b * x.height + iy) * x.width + ix) * ci_n;
                    let tap = &self.taps[(ky * k + kx) * ci_n * co_n..][..ci_n * co_n];
                    for (&v, w) in x.data[at..at + ci_n].iter().zip(tap.chunks_exact(co_n)) {
                        px.iter_mut().zip(w).for_each(|(d, w)| *d += v * w);
                    }
                }
            }
        }
    }
}
