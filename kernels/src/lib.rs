//! NHWC `f32` kernels of the fused inference path: convolutions on our AVX-512 micro-kernels
//! ([`packed`]) with bias, residual and ReLU applied before the one store (im2col tiles and the
//! `gemm` crate on CPUs without AVX-512), pooling without indices, dense layers, and the small
//! transposed convolutions of GraspNet's decoder.

pub mod packed;
mod planar;
mod recycle;
pub mod resample;
mod team;
#[cfg(target_arch = "x86_64")]
mod winograd;

use gemm::Parallelism;
use packed::{
    Block, PackedWeights, Tile, MAX_FOUR_PANEL_ROWS, MAX_ONE_PANEL_ROWS, MAX_TWO_PANEL_ROWS,
};
pub use planar::PlanarInput;
use rayon::prelude::*;
use std::cell::RefCell;
use std::ops::Range;
use std::sync::OnceLock;
pub use team::with_team;

/// Below this many multiply-accumulates a layer runs on one thread: waking workers costs more.
const PARALLEL_MACS: usize = 200_000;
/// Below this many values a pass that only moves or scales them (the input's interleave, an
/// affine) runs on one thread. Lower than for layers: a serial pass leaves the other threads
/// idle long enough to sleep, and the next layer then starts alone (the small grid network's
/// 56 x 56 x 24 pre-activation affines in parallel: 3.68-4.00 -> 3.47-3.85 ms over five
/// interleaved rounds at two threads; the others level).
const PARALLEL_VALUES: usize = 32 * 1024;
/// im2col scratch per tile of the fallback path, in floats (256 KB, so a tile stays in L2).
const TILE_FLOATS: usize = 64 * 1024;

/// Whether `GRASP_KERNEL_PROFILE` is set: then every convolution prints its shape and time.
fn profiling() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("GRASP_KERNEL_PROFILE").is_some())
}

/// With profiling on, prints the line `line` makes of the seconds since `started`.
fn report(started: Option<std::time::Instant>, line: impl FnOnce(f64) -> String) {
    if let Some(t) = started {
        eprintln!("{}", line(t.elapsed().as_secs_f64()));
    }
}

/// `[batch, height, width, channels]` of some maps, for profile lines.
fn shape(m: &Maps) -> [usize; 4] {
    [m.batch, m.height, m.width, m.channels]
}

/// Makes glibc's allocator keep freed memory for reuse instead of returning it to the system:
/// buffers of every size come and go each frame, and with the default thresholds most
/// of them come back as fresh pages whose faults cost as much as the small layers themselves.
/// Process-wide, so the binaries call it once at start; elsewhere it does nothing.
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; both values are within glibc's limits
    // (32 MB is the largest mmap threshold on 64-bit systems).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// ReLU by comparison (NaN gives 0, as with `f32::max`, whose NaN rules cost three times as
/// much where it runs per element).
#[inline(always)]
fn positive(y: f32) -> f32 {
    if y > 0.0 {
        y
    } else {
        0.0
    }
}

/// Output side of a convolution or pooling layer.
pub fn conv_out(n: usize, kernel: usize, stride: usize, padding: usize, dilation: usize) -> usize {
    (n + 2 * padding).saturating_sub(dilation * (kernel - 1) + 1) / stride + 1
}

/// A batch of feature maps, NHWC: the `channels` values of a pixel are contiguous.
#[derive(Debug, Clone, PartialEq)]
pub struct Maps {
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

impl Maps {
    pub fn zeros(batch: usize, height: usize, width: usize, channels: usize) -> Self {
        Self {
            batch,
            height,
            width,
            channels,
            data: vec![0.0; batch * height * width * channels],
        }
    }

    /// Maps whose every value the caller writes before any is read: a buffer an earlier
    /// layer gave back, not zeroed.
    pub fn to_overwrite(batch: usize, height: usize, width: usize, channels: usize) -> Self {
        Self {
            batch,
            height,
            width,
            channels,
            data: recycle::take(batch * height * width * channels),
        }
    }

    /// All channels.
    pub fn view(&self) -> View<'_> {
        View {
            maps: self,
            offset: 0,
            channels: self.channels,
        }
    }

    /// Selected planes of a planar `[batch, planes, side, side]` input, interleaved.
    pub fn from_planar(input: &[f32], batch: usize, side: usize, planes: &[usize]) -> Self {
        let total = input.len() / (batch * side * side).max(1);
        let area = side * side;
        let mut out = Self::to_overwrite(batch, side, side, planes.len());
        let np = planes.len();
        for b in 0..batch {
            let pixels = &mut out.data[b * area * np..(b + 1) * area * np];
            let src: Vec<&[f32]> = planes
                .iter()
                .map(|&plane| &input[(b * total + plane) * area..(b * total + plane + 1) * area])
                .collect();
            // Blocks of pixels written whole, in parallel; the plane count known to the
            // compiler for the networks' inputs (1, 3, 4 or 7 planes).
            const BLOCK: usize = 4096;
            let block = |i: usize, dst: &mut [f32]| match np {
                1 => interleave::<1>(dst, &src, i * BLOCK),
                3 => interleave::<3>(dst, &src, i * BLOCK),
                4 => interleave::<4>(dst, &src, i * BLOCK),
                7 => interleave::<7>(dst, &src, i * BLOCK),
                _ => {
                    for (p, px) in dst.chunks_exact_mut(np).enumerate() {
                        px.iter_mut()
                            .zip(&src)
                            .for_each(|(d, s)| *d = s[i * BLOCK + p]);
                    }
                }
            };
            let parallel = pixels.len() >= PARALLEL_VALUES;
            for_each_chunk_mut(pixels, BLOCK * np, parallel, block);
        }
        out
    }

    /// The centre `height x width` window (or the whole map along a side that is smaller).
    pub fn crop_centre(&self, height: usize, width: usize) -> Maps {
        let (h, w) = (height.min(self.height), width.min(self.width));
        if (h, w) == (self.height, self.width) {
            return self.clone();
        }
        let (y0, x0) = ((self.height - h) / 2, (self.width - w) / 2);
        let c = self.channels;
        let mut out = Maps::to_overwrite(self.batch, h, w, c);
        for b in 0..self.batch {
            for y in 0..h {
                let src = ((b * self.height + y0 + y) * self.width + x0) * c;
                let dst = (b * h + y) * w * c;
                out.data[dst..dst + w * c].copy_from_slice(&self.data[src..src + w * c]);
            }
        }
        out
    }

    /// Adds `other` (of the same shape) in place.
    pub fn add(&mut self, other: &Maps) {
        assert_eq!(
            self.data.len(),
            other.data.len(),
            "adding maps of different sizes"
        );
        self.data
            .iter_mut()
            .zip(&other.data)
            .for_each(|(a, b)| *a += b);
    }

    /// `a + b` over the common centre window of both (GraspNet's skip fusion).
    pub fn add_centred(a: &Maps, b: &Maps) -> Maps {
        let (h, w) = (a.height.min(b.height), a.width.min(b.width));
        let mut out = a.crop_centre(h, w);
        out.add(&b.crop_centre(h, w));
        out
    }
}

impl Drop for Maps {
    /// The buffer goes back for a later layer's [`Maps::to_overwrite`].
    fn drop(&mut self) {
        recycle::give(std::mem::take(&mut self.data));
    }
}

/// Pixels `start..` of `N` planes, interleaved into `dst` (as many pixels as it holds).
fn interleave<const N: usize>(dst: &mut [f32], planes: &[&[f32]], start: usize) {
    let count = dst.len() / N;
    let planes: [&[f32]; N] = std::array::from_fn(|c| &planes[c][start..start + count]);
    for (p, px) in dst.chunks_exact_mut(N).enumerate() {
        for (d, plane) in px.iter_mut().zip(&planes) {
            *d = plane[p];
        }
    }
}

/// Channels `offset..offset + channels` of every pixel of some maps.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    pub maps: &'a Maps,
    pub offset: usize,
    pub channels: usize,
}

/// Per-channel `x * scale + shift` (a batch norm in inference mode).
#[derive(Debug, Clone, PartialEq)]
pub struct Affine {
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
}

impl Affine {
    /// `max(0, x * scale + shift)` (or without the ReLU) as new maps.
    pub fn apply(&self, x: &Maps, relu: bool) -> Maps {
        assert_eq!(x.channels, self.scale.len(), "affine channel count");
        let c = x.channels;
        let mut out = Maps::to_overwrite(x.batch, x.height, x.width, c);
        let run = |(dst, src): (&mut [f32], &[f32])| {
            for (((d, v), s), t) in dst.iter_mut().zip(src).zip(&self.scale).zip(&self.shift) {
                let y = v * s + t;
                *d = if relu { positive(y) } else { y };
            }
        };
        let parallel = out.data.len() >= PARALLEL_VALUES;
        for_each_chunk_mut(&mut out.data, c * 64, parallel, |i, d| {
            let s = &x.data[i * c * 64..][..d.len()];
            d.chunks_mut(c).zip(s.chunks(c)).for_each(run);
        });
        out
    }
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

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    static UNIT_SCRATCH: RefCell<UnitScratch> = const { RefCell::new(UnitScratch::new()) };
}

/// A work unit's tiles (output index, pixels, output pixels between them, their blocks in
/// `all`), the first block of each not yet finished, and the blocks of one part: kept per
/// thread, not allocated per unit.
struct UnitScratch {
    tiles: Vec<(usize, usize, usize, Range<usize>)>,
    all: Vec<Block>,
    cursors: Vec<usize>,
    blocks: Vec<Block>,
}

impl UnitScratch {
    const fn new() -> Self {
        Self {
            tiles: Vec::new(),
            all: Vec::new(),
            cursors: Vec::new(),
            blocks: Vec::new(),
        }
    }
}

struct SyncPtr(*const f32);
// The pointers are only read, and the buffers they point into outlive the parallel loop.
unsafe impl Sync for SyncPtr {}
unsafe impl Send for SyncPtr {}

impl SyncPtr {
    // A method, so that closures capture the wrapper and not the bare pointer.
    fn get(&self) -> *const f32 {
        self.0
    }
}

/// The output of a convolution whose parallel units write disjoint parts of it.
struct SyncMut(*mut f32);
// Every unit writes only its own rows and columns, and the buffer outlives the loop.
unsafe impl Sync for SyncMut {}
unsafe impl Send for SyncMut {}

impl SyncMut {
    fn get(&self) -> *mut f32 {
        self.0
    }
}

/// Weights whose `taps` values of each (input, output) channel pair are contiguous, the pair's
/// run at `pair(ci, co) * taps` (burn's OIHW and IOHW layouts), reordered tap-major:
/// `[taps][in][out]`.
fn tap_major(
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

/// `dst (m x n) = [dst +] lhs (m x k) x rhs (k x n)` on the `gemm` crate, every matrix
/// row-major with its rows the given floats apart; `accumulate` adds to what `dst` holds.
///
/// # Safety
/// Every row of the three matrices is valid for its reads, and `dst`'s for its writes.
unsafe fn gemm_rows(
    (m, n, k): (usize, usize, usize),
    (dst, dst_rows): (*mut f32, usize),
    accumulate: bool,
    (lhs, lhs_rows): (*const f32, usize),
    (rhs, rhs_rows): (*const f32, usize),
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
        lhs,
        1,
        lhs_rows as isize,
        rhs,
        1,
        rhs_rows as isize,
        if accumulate { 1.0 } else { 0.0 },
        1.0,
        false,
        false,
        false,
        threads,
    )
}

/// Runs `unit` on `0..units`, spread over the pass's team ([`with_team`]) or else rayon's
/// threads when `parallel` and there are several (with one, a loop handed to the pool from
/// outside it would wait for its worker to wake, about a layer's worth of time here).
fn for_each_unit(units: usize, parallel: bool, unit: impl Fn(usize) + Sync + Send) {
    if !parallel || rayon::current_num_threads() < 2 {
        (0..units).for_each(unit);
    } else if !team::run_units(units, &unit) {
        (0..units).into_par_iter().for_each(unit);
    }
}

/// Runs `run` on each `chunk`-float piece of `data` (the last may be shorter) with its index,
/// as [`for_each_unit`] does.
fn for_each_chunk_mut(
    data: &mut [f32],
    chunk: usize,
    parallel: bool,
    run: impl Fn(usize, &mut [f32]) + Sync + Send,
) {
    let (len, base) = (data.len(), SyncMut(data.as_mut_ptr()));
    for_each_unit(len.div_ceil(chunk.max(1)), parallel, |i| {
        let start = i * chunk;
        // SAFETY: the pieces `start..start + chunk` of distinct units are disjoint and inside
        // `data`, which the caller lends for the whole loop.
        let piece = unsafe {
            std::slice::from_raw_parts_mut(base.get().add(start), chunk.min(len - start))
        };
        run(i, piece);
    });
}

/// A tile of a strided convolution: `count` output pixels of image `b` from (`oy`, `ox`),
/// along the row or, for `down`, down the column, all in row segment `si`.
#[derive(Clone, Copy)]
struct LayerTile {
    b: usize,
    oy: usize,
    ox: usize,
    si: usize,
    count: usize,
    down: bool,
}

/// Tiles per work unit of a strided convolution: enough that the weights of a part, brought
/// into cache by the first, serve several.
const TILES_PER_UNIT: usize = 8;

/// Weights of one part of a strided convolution's reduction, in floats: 256 KB, which stay in
/// L2 while every tile of a unit uses them. Parts of 32 KB (in L1) made each tile store and
/// reload its accumulators four to eight times as often, which cost more: ResNet-152's sum of
/// per-layer fastest times 62.2 -> 58.5 ms with these, its 14 x 14 layers 4-11 % faster, the
/// multi-modal ResNet-50 pair 3-5 %, the rest level (two threads, interleaved).
const PART_FLOATS: usize = 64 * 1024;
/// Most reduction rows of one part (a part of one panel would otherwise be 4096 rows long).
const PART_ROWS: usize = 1024;
/// Fewest 2 x 2 output blocks of a layer run as Winograd F(2x2, 3x3) (a 14 x 14 map has 49):
/// with fewer, the transforms and streaming the transformed weights (16/9 of the direct ones)
/// cost about what the arithmetic saves (two threads: 7 x 7 x 128 0.054 -> 0.072 ms, 7 x 7 x
/// 512 level, 4 x 4 x 2048 8.1 -> 9.9 ms).
const WINOGRAD_MIN_BLOCKS: usize = 32;
/// Fewest (input x output) channel pairs of a layer run as Winograd: with fewer, the
/// transforms cost more than the products save (two threads: 28 x 28 x 32 slower by a fifth,
/// 56 x 56 x 24 level; 14 x 14 x 64 and 56 x 56 x 64 faster by a fifth).
const WINOGRAD_MIN_PAIRS: usize = 64 * 64;

/// The kernel taps `t` whose input position `o * stride + t * dilation - padding` along one
/// side lies inside `0..n`: always one run.
fn taps_inside(
    o: usize,
    n: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
) -> Range<usize> {
    let pos = o * stride;
    let lo = padding.saturating_sub(pos).div_ceil(dilation).min(kernel);
    let hi = (n + padding)
        .saturating_sub(pos)
        .div_ceil(dilation)
        .min(kernel);
    lo..hi.max(lo)
}

/// Output columns `start..end` whose kernel columns inside the input are the same `taps`.
struct Segment {
    start: usize,
    end: usize,
    taps: Range<usize>,
}

/// The output row `0..ow` cut where a kernel column enters or leaves the input (width `iw`):
/// a tile within one segment reads no padding, and skips the taps outside for all its pixels.
/// Only the borders are worked out pixel by pixel: in between every tap is inside.
fn row_segments(
    ow: usize,
    iw: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
) -> Vec<Segment> {
    let taps = |ox: usize| taps_inside(ox, iw, kernel, stride, padding, dilation);
    let mut segments: Vec<Segment> = Vec::new();
    let push = |segments: &mut Vec<Segment>, range: Range<usize>, taps: Range<usize>| match segments
        .last_mut()
    {
        Some(last) if last.taps == taps => last.end = range.end,
        _ => segments.push(Segment {
            start: range.start,
            end: range.end,
            taps,
        }),
    };
    // The taps inside shrink at both ends only (they are an interval sliding with `ox`).
    let mut left = 0;
    while left < ow && taps(left) != (0..kernel) {
        push(&mut segments, left..left + 1, taps(left));
        left += 1;
    }
    let mut right = ow;
    while right > left && taps(right - 1) != (0..kernel) {
        right -= 1;
    }
    if left < right {
        push(&mut segments, left..right, 0..kernel);
    }
    for ox in right.max(left)..ow {
        push(&mut segments, ox..ox + 1, taps(ox));
    }
    segments
}

/// Where a convolution writes: `relu?(sum + bias + residual)` into channels `offset..` of
/// `data` (`channels` floats a pixel), the residual's pixels `stride` floats apart.
struct Output {
    data: SyncMut,
    channels: usize,
    offset: usize,
    residual: Option<(SyncPtr, usize)>,
    relu: bool,
}

impl Output {
    /// Channels `offset..` of `maps`, plus `residual` (whose pixels are read at its stride).
    fn new(maps: &mut Maps, offset: usize, residual: Option<View>, relu: bool) -> Self {
        Self {
            data: SyncMut(maps.data.as_mut_ptr()),
            channels: maps.channels,
            offset,
            residual: residual
                .map(|r| (SyncPtr(r.maps.data[r.offset..].as_ptr()), r.maps.channels)),
            relu,
        }
    }
}

/// Where a convolution's tiles write, and the packed weights (`k` rows) they multiply.
struct TileTarget<'a> {
    weights: &'a PackedWeights,
    k: usize,
    out: Output,
}

impl TileTarget<'_> {
    /// The tile of `blocks` for output pixel `row` on, its rows `rows_apart` output pixels
    /// apart, writing `width` channels from `col`.
    fn tile(
        &self,
        blocks: &[Block],
        row: usize,
        rows_apart: usize,
        col: usize,
        width: usize,
    ) -> Tile {
        let (k, out) = (self.k, &self.out);
        let oc = out.channels;
        let (residual, residual_stride) = match &out.residual {
            // SAFETY (here and below): the callers keep `row` inside the output's pixels and
            // `col` inside its channels.
            Some((r, stride)) => (
                unsafe { r.get().add(row * stride + col) },
                stride * rows_apart,
            ),
            None => (std::ptr::null(), 0),
        };
        Tile {
            blocks: blocks.as_ptr(),
            block_count: blocks.len(),
            b: unsafe {
                self.weights
                    .data()
                    .as_ptr()
                    .add((col / packed::LANES) * k * packed::LANES)
            },
            panel_stride: k * packed::LANES,
            c: unsafe { out.data.get().add(row * oc + out.offset + col) },
            ldc: oc * rows_apart,
            bias: unsafe { self.weights.bias.as_ptr().add(col) },
            residual,
            residual_stride,
            relu: out.relu,
            width,
            accumulate: false,
            last: true,
            prefetch: false,
        }
    }
}

/// Panels per tile and most rows of a tile, for `panels` panels of outputs: a tile's
/// accumulators fill 24 registers (24 pixels x 1 panel, 12 x 2, 6 x 3 or 4). Four panels per
/// tile load four weight vectors and broadcast six inputs per step, the fewest loads and
/// address computations for 24 multiply-adds; two panels run as one-panel tiles of twice the
/// pixels where `two_as_one` (the caller's measured cases).
fn tile_shape(panels: usize, two_as_one: bool) -> (usize, usize) {
    match panels {
        1 => (1, MAX_ONE_PANEL_ROWS),
        2 if two_as_one => (1, MAX_ONE_PANEL_ROWS),
        2 => (2, MAX_TWO_PANEL_ROWS),
        3 => (3, MAX_FOUR_PANEL_ROWS),
        _ => (4, MAX_FOUR_PANEL_ROWS),
    }
}

/// Every tile of a strided convolution's output (`batch` images of `oh` rows cut into
/// `segments`, kernel rows `row_taps[oy]` inside per output row, tiles of at most `max_rows`),
/// row by row; but the few pixels of a border segment would be tiles of one pixel (one chain of
/// dependent multiply-adds, a quarter of the speed), so in the rows where every kernel row is
/// inside, border pixels are tiles down their column, `stride * width` pixels apart in the input.
fn layer_tiles(
    batch: usize,
    oh: usize,
    segments: &[Segment],
    row_taps: &[Range<usize>],
    kernel: usize,
    max_rows: usize,
) -> Vec<LayerTile> {
    let interior = |oy: usize| row_taps[oy] == (0..kernel);
    let by_column = |sg: &Segment| sg.taps != (0..kernel);
    let mut tiles = Vec::new();
    for b in 0..batch {
        for oy in 0..oh {
            for (si, sg) in segments.iter().enumerate() {
                if interior(oy) && by_column(sg) {
                    continue;
                }
                for (x0, count) in packed::balanced_tiles(sg.end - sg.start, max_rows) {
                    let (ox, down) = (sg.start + x0, false);
                    tiles.push(LayerTile {
                        b,
                        oy,
                        ox,
                        si,
                        count,
                        down,
                    });
                }
            }
        }
        // The interior rows are one run (the taps inside shrink at both ends only).
        let first = (0..oh).find(|&oy| interior(oy)).unwrap_or(oh);
        let rows = (first..oh).take_while(|&oy| interior(oy)).count();
        if rows == 0 {
            continue;
        }
        for (si, sg) in segments.iter().enumerate().filter(|(_, sg)| by_column(sg)) {
            for ox in sg.start..sg.end {
                for (y0, count) in packed::balanced_tiles(rows, max_rows) {
                    let (oy, down) = (first + y0, true);
                    tiles.push(LayerTile {
                        b,
                        oy,
                        ox,
                        si,
                        count,
                        down,
                    });
                }
            }
        }
    }
    tiles
}

/// One run of a strided convolution, worked out before its work units run: the tiles of its
/// output, the taps inside per row and segment, its input views and how its reduction and
/// channels are cut.
struct StridedLayer<'a> {
    conv: &'a Conv,
    target: &'a TileTarget<'a>,
    /// Input and output sides (a 1x1 stride-1 layer as one long row of the whole batch).
    ih: usize,
    iw: usize,
    oh: usize,
    ow: usize,
    segments: Vec<Segment>,
    row_taps: Vec<Range<usize>>,
    /// Per view: its first channel, pixel stride, channels and first row of the reduction.
    views: Vec<(SyncPtr, usize, usize, usize)>,
    /// A kernel row's taps are one contiguous run of one whole view.
    whole_rows: bool,
    tiles: Vec<LayerTile>,
    /// Panels per tile, reduction rows per part and the part count.
    group_panels: usize,
    kc_max: usize,
    parts: usize,
    groups: usize,
    chunks: usize,
    /// Consecutive units share a channel group (its weights stay in cache), not a chunk of
    /// tiles (whose input does).
    weights_major: bool,
}

impl<'a> StridedLayer<'a> {
    fn new(
        conv: &'a Conv,
        inputs: &[View],
        target: &'a TileTarget<'a>,
        (oh, ow): (usize, usize),
    ) -> Self {
        let pw = target.weights;
        let first = inputs[0].maps;
        let (batch, ih, iw) = (first.batch, first.height, first.width);
        let (cin, n, kk, k) = (conv.in_channels, conv.out_channels, conv.kernel, target.k);
        let (s, p, d) = (conv.stride, conv.padding, conv.dilation);
        let panels = pw.panels();
        // A 1x1, stride-1 convolution without padding steps one pixel at a time over the
        // whole batch: one long row of output pixels.
        let (batch, ih, iw, oh, ow) = if kk == 1 && s == 1 && p == 0 {
            let pixels = batch * oh * ow;
            (1, 1, pixels, 1, pixels)
        } else {
            (batch, ih, iw, oh, ow)
        };
        let segments = row_segments(ow, iw, kk, s, p, d);
        let row_taps: Vec<Range<usize>> =
            (0..oh).map(|oy| taps_inside(oy, ih, kk, s, p, d)).collect();
        let mut views = Vec::with_capacity(inputs.len());
        let mut row0 = 0;
        for v in inputs {
            views.push((
                SyncPtr(v.maps.data[v.offset..].as_ptr()),
                v.maps.channels,
                v.channels,
                row0,
            ));
            row0 += v.channels;
        }
        // A kernel row's taps are one contiguous run of one whole view when they are one
        // pixel apart; else every tap of every view is a block.
        let whole_rows = inputs.len() == 1 && first.channels == cin && d == 1;
        // Two panels of outputs over short blocks (a stem's few input channels), or of a
        // spatial kernel over rows long enough for one-panel tiles of 16 pixels or more,
        // run faster as one-panel tiles of twice the pixels (7x7x7 -> 24: 2.6 -> 2.2 ms;
        // 56x56x24 3x3: 0.37 -> 0.30 ms; not 28 wide, nor 1x1 layers).
        let block = if whole_rows { kk * cin } else { cin };
        let longest = segments
            .iter()
            .map(|sg| sg.end - sg.start)
            .max()
            .unwrap_or(0);
        let one_panel_tile = longest / longest.div_ceil(MAX_ONE_PANEL_ROWS).max(1);
        let (group_panels, max_rows) =
            tile_shape(panels, block < 64 || (kk > 1 && one_panel_tile >= 16));
        // The reduction in parts whose weights stay in cache while every tile of a unit
        // uses them.
        let kc_max = (PART_FLOATS / (group_panels * packed::LANES)).min(PART_ROWS);
        let tiles = layer_tiles(batch, oh, &segments, &row_taps, kk, max_rows);
        // Units of a few consecutive tiles (so that a part's weights serve them all while
        // in cache) by one channel group; a long 1x1 row is cut like any other.
        let chunks = tiles.len().div_ceil(TILES_PER_UNIT);
        Self {
            conv,
            target,
            ih,
            iw,
            oh,
            ow,
            segments,
            row_taps,
            views,
            whole_rows,
            tiles,
            group_panels,
            kc_max,
            parts: k.div_ceil(kc_max),
            groups: panels.div_ceil(group_panels),
            chunks,
            // Consecutive units (one thread's share) keep the larger of the weights and the
            // input in cache: the units of one channel group in turn when its weights are
            // larger, else all groups of one chunk of tiles.
            weights_major: k * n > batch * ih * iw * cin,
        }
    }

    /// A tile's blocks, whole and in reduction order: per kernel row and column inside the
    /// image, per view.
    fn tile_blocks(&self, t: &LayerTile, out: &mut Vec<Block>) {
        let c = self.conv;
        let (kk, s, p, d) = (c.kernel, c.stride, c.padding, c.dilation);
        let (ih, iw) = (self.ih, self.iw);
        let (b, oy, ox0, sg) = (t.b, t.oy, t.ox, &self.segments[t.si]);
        // Input pixels between the tile's rows.
        let lda = if t.down { s * iw } else { s };
        if self.whole_rows {
            // One block per kernel row inside, one input row apart (no dilation here): stepped,
            // not worked out again per row (this was 4-5 % of a small network's time).
            let (base, pixel, channels, _) = &self.views[0];
            let rows = self.row_taps[oy].clone();
            if rows.is_empty() || sg.taps.is_empty() {
                return; // no tap inside: the bias alone
            }
            let (kx, kc) = (sg.taps.start, sg.taps.len() * channels);
            let ix = ox0 * s + kx - p;
            let first = rows.start;
            // SAFETY: tap (first, kx) of pixel (oy, ox0) is inside the input (`row_taps`,
            // `sg.taps`), and so are the rows below it up to `rows.end`.
            let mut a = unsafe {
                base.get()
                    .add(((b * ih + oy * s + first - p) * iw + ix) * pixel)
            };
            let mut w_row = (first * kk + kx) * c.in_channels;
            for _ in rows {
                out.push(Block {
                    a,
                    lda: lda * pixel,
                    kc,
                    w_row,
                });
                a = a.wrapping_add(iw * pixel);
                w_row += kk * c.in_channels;
            }
            return;
        }
        for ky in self.row_taps[oy].clone() {
            let iy = oy * s + ky * d - p;
            for kx in sg.taps.clone() {
                let ix = ox0 * s + kx * d - p;
                for (base, pixel, channels, row0) in &self.views {
                    // SAFETY: tap (ky, kx) of pixel (oy, ox0) is inside the input
                    // (`row_taps`, `sg.taps`).
                    let a = unsafe { base.get().add(((b * ih + iy) * iw + ix) * pixel) };
                    out.push(Block {
                        a,
                        lda: lda * pixel,
                        kc: *channels,
                        w_row: (ky * kk + kx) * c.in_channels + row0,
                    });
                }
            }
        }
    }

    /// A tile's first output pixel and the output pixels from one of its rows to the next.
    fn placement(&self, t: &LayerTile) -> (usize, usize) {
        let rows_apart = if t.down { self.ow } else { 1 };
        ((t.b * self.oh + t.oy) * self.ow + t.ox, rows_apart)
    }

    /// Work unit `u`: one chunk of tiles by one channel group.
    fn run_unit(&self, u: usize) {
        let (chunk, g) = if self.weights_major {
            (u % self.chunks, u / self.chunks)
        } else {
            (u / self.groups, u % self.groups)
        };
        let end = ((chunk + 1) * TILES_PER_UNIT).min(self.tiles.len());
        let tiles = &self.tiles[chunk * TILES_PER_UNIT..end];
        let n = self.target.weights.n;
        let col = self.group_panels * g * packed::LANES;
        let width = (n - col).min(self.group_panels * packed::LANES);
        UNIT_SCRATCH.with_borrow_mut(|scratch| {
            if self.parts == 1 {
                self.run_whole(tiles, scratch, col, width);
            } else {
                self.run_in_parts(tiles, scratch, col, width);
            }
        });
    }

    /// One part: each tile's blocks are built and run at once.
    fn run_whole(&self, tiles: &[LayerTile], scratch: &mut UnitScratch, col: usize, width: usize) {
        let nv = width.div_ceil(packed::LANES);
        for (i, tile) in tiles.iter().enumerate() {
            scratch.blocks.clear();
            self.tile_blocks(tile, &mut scratch.blocks);
            let (output, rows_apart) = self.placement(tile);
            let mut t = self
                .target
                .tile(&scratch.blocks, output, rows_apart, col, width);
            t.prefetch = i == 0;
            // SAFETY: as in `run_in_parts`.
            unsafe { packed::strided_tile(tile.count, nv, &t) };
        }
    }

    /// The reduction part by part, every tile of the unit through each part while its
    /// weights are in cache.
    fn run_in_parts(
        &self,
        unit_tiles: &[LayerTile],
        scratch: &mut UnitScratch,
        col: usize,
        width: usize,
    ) {
        let nv = width.div_ceil(packed::LANES);
        let (k, kc_max) = (self.target.k, self.kc_max);
        let UnitScratch {
            tiles,
            all,
            cursors,
            blocks,
        } = scratch;
        // Every tile of the unit (output index, pixels) with its blocks, whole and in
        // reduction order, worked out once for all parts.
        tiles.clear();
        all.clear();
        for tile in unit_tiles {
            let start = all.len();
            self.tile_blocks(tile, all);
            let (output, rows_apart) = self.placement(tile);
            tiles.push((output, tile.count, rows_apart, start..all.len()));
        }
        // Per tile, its first block not yet finished by the parts before.
        cursors.clear();
        cursors.extend(tiles.iter().map(|t| t.3.start));
        for part in 0..self.parts {
            let part_rows = part * kc_max..((part + 1) * kc_max).min(k);
            let last = part + 1 == self.parts;
            let mut first = true;
            for ((output, count, rows_apart, range), cursor) in tiles.iter().zip(cursors.iter_mut())
            {
                blocks.clear();
                while *cursor < range.end && all[*cursor].w_row < part_rows.end {
                    let blk = all[*cursor];
                    let lo = blk.w_row.max(part_rows.start);
                    let hi = (blk.w_row + blk.kc).min(part_rows.end);
                    // SAFETY: `lo - w_row < kc`, inside the block's run.
                    let a = unsafe { blk.a.add(lo - blk.w_row) };
                    blocks.push(Block {
                        a,
                        kc: hi - lo,
                        w_row: lo,
                        ..blk
                    });
                    if blk.w_row + blk.kc > part_rows.end {
                        break;
                    }
                    *cursor += 1;
                }
                if blocks.is_empty() && !last {
                    continue;
                }
                let mut t = self.target.tile(blocks, *output, *rows_apart, col, width);
                // Whether an earlier part of the reduction wrote this tile.
                t.accumulate = !range.is_empty() && all[range.start].w_row < part_rows.start;
                t.last = last;
                t.prefetch = first;
                first = false;
                // SAFETY: the blocks are inside the inputs, the tile's outputs this unit's own.
                unsafe { packed::strided_tile(*count, nv, &t) };
            }
        }
    }
}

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
        let offset = target.offset;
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
        self.report(started, m, n, k, "");
    }

    /// The profile line of one run (when `GRASP_KERNEL_PROFILE` is set); `how` names the
    /// algorithm where it is not the direct one.
    fn report(&self, started: Option<std::time::Instant>, m: usize, n: usize, k: usize, how: &str) {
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

    /// Rows `r0..r0 + count` of the patch matrix, `stride` floats apart in `out`: per output
    /// pixel, for each tap, the input channels of every view in turn (zeros outside the image).
    fn im2col(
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

/// A fully connected layer, `y = x W + b` with `W` as `[inputs, outputs]` (burn's layout).
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Dense {
    /// `[batch, outputs]` from `[batch, inputs]`.
    pub fn forward(&self, x: &[f32], batch: usize, relu: bool) -> Vec<f32> {
        assert_eq!(x.len(), batch * self.inputs, "dense layer input size");
        let n = self.outputs;
        let mut out: Vec<f32> = (0..batch).flat_map(|_| self.bias.iter().copied()).collect();
        let macs = batch * self.inputs * n;
        // Large layers in column blocks, one per unit of the pass's team or rayon's threads
        // (the gemm crate's own threads would be rayon's, woken from outside the team).
        let parallel = macs >= 4 * PARALLEL_MACS && rayon::current_num_threads() > 1;
        let columns = if parallel {
            n.div_ceil(4 * rayon::current_num_threads())
                .next_multiple_of(16)
        } else {
            n.max(1)
        };
        let (dst, x, w) = (
            SyncMut(out.as_mut_ptr()),
            SyncPtr(x.as_ptr()),
            SyncPtr(self.weights.as_ptr()),
        );
        let inputs = self.inputs;
        if batch > 0 {
            for_each_unit(n.div_ceil(columns), parallel, |u| {
                let (c0, width) = (u * columns, columns.min(n - u * columns));
                // SAFETY: x is `batch x inputs`, weights `inputs x outputs`, out `batch x
                // outputs`, all row-major and contiguous; this unit writes columns
                // `c0..c0 + width` of `out` alone.
                unsafe {
                    gemm_rows(
                        (batch, width, inputs),
                        (dst.get().add(c0), n),
                        true,
                        (x.get(), inputs),
                        (w.get().add(c0), n),
                        Parallelism::None,
                    )
                };
            });
        }
        if relu {
            out.iter_mut().for_each(|v| *v = positive(*v));
        }
        out
    }
}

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
