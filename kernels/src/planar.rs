//! A network's first convolution read straight from its planar (plane-major) input, with 16
//! neighbouring output pixels in the vector lanes and, per output channel, one to three
//! accumulators (16 to 48 pixels).
//!
//! Why: the channel-lane micro-kernels compute whole panels of 16 output channels, so the small
//! grid network's 24-channel stem (more than half of that network's arithmetic) multiplied a
//! third of its lanes by zero padding, and tiles of one or two panels take an input broadcast
//! per multiply-add or two; here every lane is an output, and eight channels by three registers
//! of pixels share each load. The input is first split into its stride phases (every
//! `stride`-th column, zero outside the image), so that each tap of 16 output pixels is one
//! contiguous load; the interleaving of the planes into channels-last maps that the other path
//! needs first is not done at all. Each tile's accumulators are gathered into channels-last
//! pixels once, at the store.

#[cfg(target_arch = "x86_64")]
use crate::parallel::{for_each_unit, SyncMut, PARALLEL_MACS};
#[cfg(target_arch = "x86_64")]
use crate::recycle;
use crate::{packed, Conv, Maps};

/// Output pixels of one register: one AVX-512 register of `f32`.
#[cfg(target_arch = "x86_64")]
const LANES: usize = 16;
/// Most registers of pixels per tile (with eight channels a group: 24 accumulators).
#[cfg(target_arch = "x86_64")]
const MAX_TILE_REGISTERS: usize = 3;

/// Selected planes of a planar `[batch, planes, side, side]` input.
#[derive(Debug, Clone, Copy)]
pub struct PlanarInput<'a> {
    pub data: &'a [f32],
    pub batch: usize,
    pub side: usize,
    /// The planes the convolution reads, in its input channels' order.
    pub planes: &'a [usize],
}

impl<'a> PlanarInput<'a> {
    pub fn new(data: &'a [f32], batch: usize, side: usize, planes: &'a [usize]) -> Self {
        Self {
            data,
            batch,
            side,
            planes,
        }
    }

    /// Row `y` of plane `plane` of image `b`.
    #[cfg(target_arch = "x86_64")]
    fn row(&self, b: usize, plane: usize, y: usize) -> &[f32] {
        let area = self.side * self.side;
        let total = self.data.len() / (self.batch * area).max(1);
        let start = (b * total + plane) * area + y * self.side;
        &self.data[start..start + self.side]
    }
}

/// Sizes of the phase planes and of the convolution reading them.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
struct Phases {
    channels: usize,
    stride: usize,
    padding: usize,
    kernel: usize,
    /// Input rows (the image's; rows outside it are skipped taps, not stored).
    rows: usize,
    /// Floats per phase row: every tile's 16 lanes of every tap inside it.
    width: usize,
}

#[cfg(target_arch = "x86_64")]
impl Phases {
    /// Start of row `y` of phase `q` of input channel `c` of image `b`.
    fn row_start(&self, b: usize, c: usize, q: usize, y: usize) -> usize {
        (((b * self.channels + c) * self.stride + q) * self.rows + y) * self.width
    }
}

impl Conv {
    /// Whether [`Conv::forward_planar`] runs on the pixel-lane kernels: AVX-512, no dilation,
    /// and 8, 16, 24 or 32 output channels, whose channel-lane tiles of one panel take a
    /// broadcast per multiply-add (two threads, interleaved: the small uni-modal network
    /// 1.32-1.36 -> 1.27-1.31 ms with its 3 -> 16 stem here, also from not interleaving its
    /// input first; small GraspNet's 4 -> 32 stem 4.81-5.03 -> 4.65-4.93 ms).
    pub fn pixel_lanes_fit(&self) -> bool {
        packed::available()
            && self.dilation == 1
            && self.stride <= 2
            && self.padding < self.kernel
            && matches!(self.out_channels, 8 | 16 | 24 | 32)
    }

    /// `relu?(conv(x) + bias)` of selected planes of a planar input, channels-last out.
    pub fn forward_planar(&self, x: PlanarInput, relu: bool) -> Maps {
        assert_eq!(x.planes.len(), self.in_channels, "planar input channels");
        assert_eq!(
            x.data.len() % (x.batch * x.side * x.side).max(1),
            0,
            "planar input size"
        );
        #[cfg(target_arch = "x86_64")]
        if self.pixel_lanes_fit() {
            return self.forward_pixel_lanes(x, relu);
        }
        let maps = Maps::from_planar(x.data, x.batch, x.side, x.planes);
        self.forward(&[maps.view()], relu)
    }
}

#[cfg(target_arch = "x86_64")]
impl Conv {
    /// [`Conv::forward_planar`] on the pixel-lane kernels ([`Conv::pixel_lanes_fit`]).
    fn forward_pixel_lanes(&self, x: PlanarInput, relu: bool) -> Maps {
        let started = crate::profile::profiling().then(std::time::Instant::now);
        let (n, side) = (self.out_channels, self.output_side(x.side));
        let mut out = Maps::to_overwrite(x.batch, side, side, n);
        if out.data.is_empty() {
            return out;
        }
        let phases = Phases {
            channels: self.in_channels,
            stride: self.stride,
            padding: self.padding,
            kernel: self.kernel,
            rows: x.side,
            width: side.div_ceil(LANES) * LANES + (self.kernel - 1) / self.stride,
        };
        let k = self.kernel * self.kernel * self.in_channels;
        let parallel = out.data.len() * k >= PARALLEL_MACS && rayon::current_num_threads() > 1;
        let split = split_phases(&x, &phases, parallel);
        let offsets: Vec<usize> = (0..self.kernel)
            .flat_map(|kx| (0..self.in_channels).map(move |c| (kx, c)))
            .map(|(kx, c)| phases.row_start(0, c, kx % self.stride, 0) + kx / self.stride)
            .collect();
        let layer = PixelLayer {
            phases: &phases,
            split: &split,
            offsets: &offsets,
            weights: &self.weights,
            bias: &self.bias,
            relu,
        };
        // The kernels for this channel count, one per tile width of one to three registers
        // of pixels. The stride is in the taps' table (`offsets`): a division and remainder
        // per tap were 8-9 % of the stem (0.67 -> 0.61 ms at 112 px, 1.40 -> 1.29 ms at 224
        // on two threads).
        let (tiles, max_registers): ([Tile; MAX_TILE_REGISTERS], usize) = match n {
            8 => (
                [tile::<8, 8, 1>, tile::<8, 8, 2>, tile::<8, 8, 3>],
                MAX_TILE_REGISTERS,
            ),
            16 => (
                [tile::<16, 8, 1>, tile::<16, 8, 2>, tile::<16, 8, 3>],
                MAX_TILE_REGISTERS,
            ),
            24 => ([tile::<24, 24, 1>; MAX_TILE_REGISTERS], 1),
            32 => (
                [tile::<32, 8, 1>, tile::<32, 8, 2>, tile::<32, 8, 3>],
                MAX_TILE_REGISTERS,
            ),
            _ => unreachable!("pixel lanes: 8, 16, 24 or 32 output channels"),
        };
        let data = SyncMut(out.data.as_mut_ptr());
        let registers = side.div_ceil(LANES);
        for_each_unit(x.batch * side, parallel, |unit| {
            let (b, oy) = (unit / side, unit % side);
            for (first, count) in packed::balanced_tiles(registers, max_registers) {
                let x0 = first * LANES;
                // SAFETY: AVX-512F checked by `pixel_lanes_fit`; the tile writes pixels
                // `x0..x0 + valid` of output row `(b, oy)` (this unit's alone) and reads phase
                // rows inside `split` (`Phases::width` covers every lane of every register of
                // pixels up to `registers`, and so every tap of every tile).
                unsafe {
                    let dst = data.get().add(((b * side + oy) * side + x0) * n);
                    tiles[count - 1](&layer, (b, oy), x0, dst, (side - x0).min(count * LANES));
                }
            }
        });
        recycle::give(split);
        self.report(started, out.data.len() / n, n, k, " planar");
        out
    }
}

/// The input's phase planes: phase `q` of a row holds its columns `stride * j + q - padding`,
/// zero outside the image.
#[cfg(target_arch = "x86_64")]
fn split_phases(x: &PlanarInput, p: &Phases, parallel: bool) -> Vec<f32> {
    let rows = x.batch * p.channels * p.stride * p.rows;
    let mut split = recycle::take(rows * p.width);
    let data = SyncMut(split.as_mut_ptr());
    for_each_unit(rows, parallel, |r| {
        let (y, q) = (r % p.rows, (r / p.rows) % p.stride);
        let (c, b) = (
            (r / (p.rows * p.stride)) % p.channels,
            r / (p.rows * p.stride * p.channels),
        );
        let src = x.row(b, x.planes[c], y);
        // SAFETY: row `r` of `split` is this unit's alone.
        let dst = unsafe { std::slice::from_raw_parts_mut(data.get().add(r * p.width), p.width) };
        phase_row(src, dst, p.stride, q, p.padding);
    });
    split
}

/// `dst[j] = src[stride * j + q - padding]`, zero where that is outside `src`.
#[cfg(target_arch = "x86_64")]
fn phase_row(src: &[f32], dst: &mut [f32], stride: usize, q: usize, padding: usize) {
    // The columns inside: j from `first` while `stride * j + q - padding < src.len()`.
    let first = padding.saturating_sub(q).div_ceil(stride);
    let end = (src.len() + padding - q).div_ceil(stride).min(dst.len());
    let (head, rest) = dst.split_at_mut(first.min(dst.len()));
    head.fill(0.0);
    if first >= end {
        rest.fill(0.0);
        return;
    }
    let (inside, tail) = rest.split_at_mut(end - first);
    tail.fill(0.0);
    let src = &src[stride * first + q - padding..];
    match stride {
        1 => inside.copy_from_slice(&src[..inside.len()]),
        // SAFETY: the pixel-lane path runs only where AVX-512F is present.
        2 => unsafe { even_lanes(src, inside) },
        _ => unreachable!("pixel lanes: stride 1 or 2"),
    }
}

/// `dst[i] = src[2 * i]`, 16 at a time from two loads and one permute.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn even_lanes(src: &[f32], dst: &mut [f32]) {
    use std::arch::x86_64::*;
    let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    let mut i = 0;
    while i + LANES <= dst.len() && 2 * i + 2 * LANES <= src.len() {
        let a = _mm512_loadu_ps(src.as_ptr().add(2 * i));
        let b = _mm512_loadu_ps(src.as_ptr().add(2 * i + LANES));
        _mm512_storeu_ps(dst.as_mut_ptr().add(i), _mm512_permutex2var_ps(a, even, b));
        i += LANES;
    }
    for (j, d) in dst.iter_mut().enumerate().skip(i) {
        *d = src[2 * j];
    }
}

/// What every tile of one pixel-lane convolution reads: the phase planes, the weights
/// (tap-major rows of one value per output channel), the biases and whether ReLU follows.
#[cfg(target_arch = "x86_64")]
struct PixelLayer<'a> {
    phases: &'a Phases,
    split: &'a [f32],
    /// Per tap of a kernel row and input channel (`kx * channels + c`, the weights' order):
    /// where its lanes start, from the start of phase 0 of channel 0 of the same input row.
    offsets: &'a [usize],
    weights: &'a [f32],
    bias: &'a [f32],
    relu: bool,
}

/// A tile kernel: layer, (image, output row), first pixel, where its pixels go, how many.
#[cfg(target_arch = "x86_64")]
type Tile = unsafe fn(&PixelLayer, (usize, usize), usize, *mut f32, usize);

/// Output pixels `x0..x0 + 16 * P` of row `oy` of image `b`, all `N` channels, `G` channels at
/// a time: every tap inside the image multiplies `16 * P` phase-plane values by each channel's
/// weight, then bias and ReLU, and the `valid` first pixels are stored channels-last at `dst`.
///
/// Eight channels by three registers of pixels (24 accumulators) take three input loads and
/// eight weight broadcasts per tap and input channel for 24 multiply-adds, where a channel-lane
/// tile of one 16-channel panel takes a broadcast per multiply-add: the 3 -> 16 stem at 224 px,
/// one thread, 0.90-0.93 ms at the median there, 0.76 here. The grid network's 24 channels run
/// as one group of one register (6 % faster there than three groups of eight by three: 1.40
/// against 1.49 ms, two threads).
///
/// # Safety
/// AVX-512F present; `dst` valid for `valid * N` floats.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tile<const N: usize, const G: usize, const P: usize>(
    layer: &PixelLayer,
    (b, oy): (usize, usize),
    x0: usize,
    dst: *mut f32,
    valid: usize,
) {
    use std::arch::x86_64::*;
    let PixelLayer {
        phases: p,
        split,
        offsets,
        weights,
        bias,
        relu,
    } = *layer;
    let (k, cin) = (p.kernel, p.channels);
    let top = p.stride * oy;
    // Kernel rows over image rows: `top + ky - padding` in `0..rows`.
    let ky_first = p.padding.saturating_sub(top);
    let ky_end = (p.rows + p.padding).saturating_sub(top).min(k);
    assert!(weights.len() >= k * k * cin * N && bias.len() >= N && offsets.len() == k * cin);
    if ky_first < ky_end {
        // The last lane read, of the last kernel row's farthest tap, is inside the buffer.
        let last_row = p.row_start(b, 0, 0, top + ky_end - 1 - p.padding);
        let farthest = offsets.iter().max().copied().unwrap_or(0);
        assert!(last_row + x0 + farthest + P * LANES <= split.len());
    }
    // The channels of the tile's pixels, one row of `16 * P` lanes per channel.
    #[repr(C, align(64))]
    struct Lanes<const N: usize, const P: usize>([[[f32; LANES]; P]; N]);
    // Every lane is written below before the gather reads it: not cleared first (that was
    // 48 stores a tile).
    let mut lanes = std::mem::MaybeUninit::<Lanes<N, P>>::uninit();
    let lane_rows = lanes.as_mut_ptr().cast::<f32>();
    let zero = _mm512_setzero_ps();
    for g in (0..N).step_by(G) {
        let mut acc = [[zero; P]; G];
        for ky in ky_first..ky_end {
            let y = top + ky - p.padding;
            let row = split.as_ptr().add(p.row_start(b, 0, 0, y) + x0);
            let w = weights.as_ptr().add(ky * k * cin * N + g);
            // One loop over the kernel row's taps and channels, their lanes found in a table.
            for (t, &offset) in offsets.iter().enumerate() {
                let a = row.add(offset);
                let v: [__m512; P] = std::array::from_fn(|i| _mm512_loadu_ps(a.add(i * LANES)));
                let w = w.add(t * N);
                for (o, acc) in acc.iter_mut().enumerate() {
                    let wo = _mm512_set1_ps(*w.add(o));
                    for (acc, v) in acc.iter_mut().zip(&v) {
                        *acc = _mm512_fmadd_ps(*v, wo, *acc);
                    }
                }
            }
        }
        // Bias and ReLU into the channels' lanes.
        for (o, acc) in acc.iter().enumerate() {
            let bias = _mm512_set1_ps(bias[g + o]);
            for (i, acc) in acc.iter().enumerate() {
                let mut y = _mm512_add_ps(*acc, bias);
                if relu {
                    y = _mm512_max_ps(y, zero);
                }
                _mm512_store_ps(lane_rows.add(((g + o) * P + i) * LANES), y);
            }
        }
    }
    // The channels of each pixel gathered from the lanes.
    let channel = _mm512_mullo_epi32(
        _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
        _mm512_set1_epi32((P * LANES) as i32),
    );
    let base = lane_rows.cast_const();
    for i in 0..valid {
        let index = _mm512_add_epi32(channel, _mm512_set1_epi32(i as i32));
        for c0 in (0..N).step_by(LANES) {
            let mask = packed::lane_mask(N - c0);
            let v = _mm512_mask_i32gather_ps::<4>(zero, mask, index, base.add(c0 * P * LANES));
            _mm512_mask_storeu_ps(dst.add(i * N + c0), mask, v);
        }
    }
}
