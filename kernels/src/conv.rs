//! Convolutions: [`Conv`], its weights kept tap-major and packed once for the micro-kernels, and
//! the choice per layer between Winograd F(2x2, 3x3), strided tiles reading the input in place,
//! one gathered tile for outputs of a few pixels, and the im2col fallback.

use crate::packed::{self, Block, PackedWeights, MAX_ONE_PANEL_ROWS};
use crate::parallel::{for_each_unit, PARALLEL_MACS};
use crate::profile::{profiling, report};
use crate::recycle;
use crate::tiles::{Output, StridedLayer, TileTarget};
#[cfg(target_arch = "x86_64")]
use crate::winograd;
use crate::{Affine, Maps, View};
use std::sync::OnceLock;

/// Output side of a convolution or pooling layer.
pub fn conv_out(n: usize, kernel: usize, stride: usize, padding: usize, dilation: usize) -> usize {
    (n + 2 * padding).saturating_sub(dilation * (kernel - 1) + 1) / stride + 1
}

/// A 2D convolution (groups 1) with its weights packed once as a `[taps * in, out]` matrix, the
/// row of tap `(ky, kx)` and input channel `ci` at `(ky * kernel + kx) * in + ci`.
#[derive(Debug, Clone, PartialEq)]
pub struct Conv {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    pub dilation: usize,
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
    /// `weights` and `bias` in the micro-kernels' panels, made on first use.
    packed: OnceLock<PackedWeights>,
    /// `weights` transformed for Winograd F(2x2, 3x3), made on first use by a layer it fits.
    #[cfg(target_arch = "x86_64")]
    winograd: OnceLock<winograd::WinogradWeights>,
}

/// Where a convolution writes: channels `offset..offset + out_channels` of `maps`.
pub struct Target<'a> {
    pub maps: &'a mut Maps,
    pub offset: usize,
}

/// Weights whose `taps` values of each (input, output) channel pair are contiguous, the pair's
/// run at `pair(ci, co) * taps` (burn's OIHW and IOHW layouts), reordered tap-major:
/// `[taps][in][out]`.
pub(crate) fn tap_major(
    weight: &[f32],
    [in_channels, out_channels, taps]: [usize; 3],
    pair: impl Fn(usize, usize) -> usize,
) -> Vec<f32> {
    let mut out = vec![0.0; weight.len()];
    for ci in 0..in_channels {
        for co in 0..out_channels {
            let src = &weight[pair(ci, co) * taps..][..taps];
            for (t, &w) in src.iter().enumerate() {
                out[(t * in_channels + ci) * out_channels + co] = w;
            }
        }
    }
    out
}

/// Fewest 2 x 2 output blocks of a layer run as Winograd F(2x2, 3x3) (a 14 x 14 map has 49):
/// with fewer, the transforms and streaming the transformed weights (16/9 of the direct ones)
/// cost about what the arithmetic saves (two threads: 7 x 7 x 128 0.054 -> 0.072 ms, 7 x 7 x
/// 512 level, 4 x 4 x 2048 8.1 -> 9.9 ms).
const WINOGRAD_MIN_BLOCKS: usize = 32;
/// Fewest (input x output) channel pairs of a layer run as Winograd: with fewer, the
/// transforms cost more than the products save (two threads: 28 x 28 x 32 slower by a fifth,
/// 56 x 56 x 24 level; 14 x 14 x 64 and 56 x 56 x 64 faster by a fifth).
const WINOGRAD_MIN_PAIRS: usize = 64 * 64;

impl Conv {
    /// From burn's `[out, in, k, k]` weights and a bias per output channel.
    pub fn from_oihw(
        weight: &[f32],
        bias: Vec<f32>,
        [out_channels, in_channels, kernel]: [usize; 3],
        stride: usize,
        padding: usize,
        dilation: usize,
    ) -> Self {
        assert_eq!(weight.len(), out_channels * in_channels * kernel * kernel);
        assert_eq!(bias.len(), out_channels);
        let weights = tap_major(
            weight,
            [in_channels, out_channels, kernel * kernel],
            |ci, co| co * in_channels + ci,
        );
        Self {
            in_channels,
            out_channels,
            kernel,
            stride,
            padding,
            dilation,
            weights,
            bias,
            packed: OnceLock::new(),
            #[cfg(target_arch = "x86_64")]
            winograd: OnceLock::new(),
        }
    }

    /// Scales every output channel and adds `shift` to its bias (folds a following batch norm).
    pub fn fold_affine(&mut self, affine: &Affine) {
        self.packed = OnceLock::new();
        #[cfg(target_arch = "x86_64")]
        {
            self.winograd = OnceLock::new();
        }
        let n = self.out_channels;
        for row in self.weights.chunks_mut(n) {
            row.iter_mut().zip(&affine.scale).for_each(|(w, s)| *w *= s);
        }
        for ((b, s), t) in self.bias.iter_mut().zip(&affine.scale).zip(&affine.shift) {
            *b = *b * s + t;
        }
    }

    /// Sums the weights over the input channels: the same layer for an input whose channels
    /// are all one plane repeated (the multi-modal network's depth branch).
    pub fn sum_inputs(&self) -> Self {
        let (cin, n) = (self.in_channels, self.out_channels);
        let taps = self.kernel * self.kernel;
        let mut weights = vec![0.0; taps * n];
        for t in 0..taps {
            for ci in 0..cin {
                let row = &self.weights[(t * cin + ci) * n..(t * cin + ci + 1) * n];
                weights[t * n..(t + 1) * n]
                    .iter_mut()
                    .zip(row)
                    .for_each(|(w, v)| *w += v);
            }
        }
        Self {
            in_channels: 1,
            weights,
            packed: OnceLock::new(),
            #[cfg(target_arch = "x86_64")]
            winograd: OnceLock::new(),
            ..self.clone()
        }
    }

    pub fn output_side(&self, n: usize) -> usize {
        conv_out(n, self.kernel, self.stride, self.padding, self.dilation)
    }

    /// The convolution of `inputs` (their channels concatenated), plus bias, with ReLU.
    pub fn forward(&self, inputs: &[View], relu: bool) -> Maps {
        self.forward_with(inputs, None, relu)
    }

    /// [`Conv::forward`] plus `residual` (of the output's shape) before the ReLU.
    pub fn forward_with(&self, inputs: &[View], residual: Option<View>, relu: bool) -> Maps {
        let first = inputs[0].maps;
        let (oh, ow) = (
            self.output_side(first.height),
            self.output_side(first.width),
        );
        let mut out = Maps::to_overwrite(first.batch, oh, ow, self.out_channels);
        self.run(
            inputs,
            Target {
                maps: &mut out,
                offset: 0,
            },
            residual,
            relu,
        );
        out
    }

    /// Writes `relu?(conv(inputs) + bias + residual)` into `target`.
    pub fn run(&self, inputs: &[View], target: Target, residual: Option<View>, relu: bool) {
        let started = profiling().then(std::time::Instant::now);
        let first = inputs[0].maps;
        let cin: usize = inputs.iter().map(|v| v.channels).sum();
        assert_eq!(cin, self.in_channels, "convolution input channels");
        for v in inputs {
            assert_eq!(
                (v.maps.batch, v.maps.height, v.maps.width),
                (first.batch, first.height, first.width),
                "convolution inputs of different sizes"
            );
        }
        let (ih, iw) = (first.height, first.width);
        let (oh, ow) = (self.output_side(ih), self.output_side(iw));
        let out = target.maps;
        assert_eq!(
            (out.batch, out.height, out.width),
            (first.batch, oh, ow),
            "convolution output size"
        );
        assert!(target.offset + self.out_channels <= out.channels);
        if let Some(r) = residual {
            assert_eq!(
                (r.maps.height, r.maps.width, r.channels),
                (oh, ow, self.out_channels)
            );
        }
        let m = first.batch * oh * ow;
        let n = self.out_channels;
        let k = self.kernel * self.kernel * cin;
        if m == 0 {
            return;
        }
        if packed::available() {
            let winograd = self.run_micro(inputs, out, target.offset, residual, relu, (oh, ow));
            self.report(started, m, n, k, if winograd { " winograd" } else { "" });
            return;
        }
        self.run_im2col(inputs, out, target.offset, residual, relu, (oh, ow));
        self.report(started, m, n, k, "");
    }

    /// The profile line of one run (when `GRASP_KERNEL_PROFILE` is set); `how` names the
    /// algorithm where it is not the direct one.
    pub(crate) fn report(
        &self,
        started: Option<std::time::Instant>,
        m: usize,
        n: usize,
        k: usize,
        how: &str,
    ) {
        report(started, |dt| {
            format!(
                "conv {}x{}/{} dilation {}{how}: {m} x {n} x {k} (pixels x out x taps*in): {:.3} ms, {:.1} GMAC/s (direct MACs)",
                self.kernel,
                self.kernel,
                self.stride,
                self.dilation,
                dt * 1e3,
                (m * n * k) as f64 / dt / 1e9
            )
        });
    }

    /// The weights in panels for the micro-kernels (packed on first use, then kept).
    fn packed_weights(&self) -> &PackedWeights {
        self.packed.get_or_init(|| {
            let k = self.kernel * self.kernel * self.in_channels;
            PackedWeights::new(&self.weights, &self.bias, k, self.out_channels)
        })
    }

    /// [`Conv::run`] on the micro-kernels. Outputs of more than 24 pixels read every view of
    /// the input in place as strided matrices, one per kernel row or tap, in tiles along a row
    /// cut where a tap enters or leaves the image (border pixels in tiles down their column),
    /// so that no tile reads padding and taps outside are skipped, not multiplied by zeros
    /// (most of a dilated layer on a small map); the reduction runs in parts whose weights stay
    /// in L2 while the tiles of a work unit use them. Up to 24 pixels (where streaming the
    /// weights is the cost) gather their patches into one tile, so each weight is read once.
    /// 3x3 stride-1 layers that fit run as Winograd F(2x2, 3x3) instead: returns whether.
    fn run_micro(
        &self,
        inputs: &[View],
        out: &mut Maps,
        offset: usize,
        residual: Option<View>,
        relu: bool,
        (oh, ow): (usize, usize),
    ) -> bool {
        let first = inputs[0].maps;
        let k = self.kernel * self.kernel * self.in_channels;
        let macs = first.batch * oh * ow * self.out_channels * k;
        let parallel = macs >= PARALLEL_MACS && rayon::current_num_threads() > 1;
        let output = Output::new(out, offset, residual, relu);
        // Before the direct panels are made: a Winograd layer never needs them.
        #[cfg(target_arch = "x86_64")]
        if self.winograd_fits(inputs, first.batch, (oh, ow)) {
            let weights = self
                .winograd
                .get_or_init(|| winograd::WinogradWeights::new(self));
            winograd::run(self, weights, &inputs[0], (oh, ow), &output, parallel);
            return true;
        }
        let target = TileTarget {
            weights: self.packed_weights(),
            k,
            out: output,
        };
        if first.batch * oh * ow > MAX_ONE_PANEL_ROWS {
            self.run_strided(inputs, &target, (oh, ow), parallel);
        } else {
            self.run_gathered(inputs, &target, (oh, ow), parallel);
        }
        false
    }

    /// Whether [`Conv::run`] on `inputs` runs as Winograd F(2x2, 3x3) (see `winograd.rs`).
    pub fn runs_as_winograd(&self, inputs: &[View]) -> bool {
        let first = inputs[0].maps;
        let (oh, ow) = (
            self.output_side(first.height),
            self.output_side(first.width),
        );
        #[cfg(target_arch = "x86_64")]
        return packed::available() && self.winograd_fits(inputs, first.batch, (oh, ow));
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (oh, ow);
            false
        }
    }

    /// Whether [`Conv::run_micro`] runs this layer as Winograd F(2x2, 3x3) (`winograd.rs`): a
    /// 3x3 stride-1 undilated convolution of one view, unless `GRASP_NO_WINOGRAD` is set.
    #[cfg(target_arch = "x86_64")]
    fn winograd_fits(&self, inputs: &[View], batch: usize, (oh, ow): (usize, usize)) -> bool {
        static OFF: OnceLock<bool> = OnceLock::new();
        let off = *OFF.get_or_init(|| std::env::var_os("GRASP_NO_WINOGRAD").is_some());
        let blocks = batch * oh.div_ceil(2) * ow.div_ceil(2);
        !off && self.kernel == 3
            && self.stride == 1
            && self.dilation == 1
            && inputs.len() == 1
            && blocks >= WINOGRAD_MIN_BLOCKS
            && self.in_channels * self.out_channels >= WINOGRAD_MIN_PAIRS
    }

    /// [`Conv::run_micro`] for outputs of more than 24 pixels: strided tiles reading the input
    /// in place.
    fn run_strided(
        &self,
        inputs: &[View],
        target: &TileTarget,
        (oh, ow): (usize, usize),
        parallel: bool,
    ) {
        let layer = StridedLayer::new(self, inputs, target, (oh, ow));
        for_each_unit(layer.chunks * layer.groups, parallel, |u| layer.run_unit(u));
    }

    /// [`Conv::run_micro`] for at most 24 output pixels: one tile per panel over every
    /// pixel's patch (im2col rows read as a strided matrix), so that each weight is read once.
    fn run_gathered(
        &self,
        inputs: &[View],
        target: &TileTarget,
        (oh, ow): (usize, usize),
        parallel: bool,
    ) {
        let (n, k) = (self.out_channels, target.k);
        let m = inputs[0].maps.batch * oh * ow;
        // Rows a multiple of 4 KB apart would all fall in one L1 set (every step reads one
        // value of each): those are moved a cache line apart.
        let lda = if k % 1024 == 0 { k + 16 } else { k };
        // Every element a tile reads is written by im2col (padding as zeros): a recycled
        // buffer, not zeroed.
        let mut patches = recycle::take(m * lda);
        self.im2col(inputs, (0, m, lda), &mut patches, (oh, ow));
        let unit = |panel: usize| {
            let col = panel * packed::LANES;
            let width = (n - col).min(packed::LANES);
            let block = Block {
                a: patches.as_ptr(),
                lda,
                kc: k,
                w_row: 0,
            };
            let mut tile = target.tile(std::slice::from_ref(&block), 0, 1, col, width);
            // Each panel's weights are read by this tile alone: stream them.
            tile.prefetch = true;
            // SAFETY: the tile's `m <= 24` rows are `patches`' rows, one panel, its own
            // output columns.
            unsafe { packed::strided_tile(m, 1, &tile) };
        };
        for_each_unit(target.weights.panels(), parallel, unit);
        recycle::give(patches);
    }
}
