//! 3x3 stride-1 convolutions as Winograd F(2x2, 3x3): each 2 x 2 block of output pixels from
//! the 4 x 4 input patch around it, with 16 multiplications per (input, output) channel pair
//! where the direct convolution has 36.
//!
//! Why: the 3x3 stride-1 layers are 33-87 % of the full-size networks' arithmetic, and the
//! direct kernels already run them near this CPU's multiply-add peak, so only less arithmetic
//! makes them faster. The patch of every block is transformed (`V = Bᵀ d B`, additions only),
//! then each of the 16 transform points is one matrix product of the blocks' transformed
//! inputs and that point's transformed weights (`U = G g Gᵀ`, made once), on the same
//! micro-kernels as a 1x1 convolution; the output transform (`Y = Aᵀ M A`) adds the bias and
//! residual and applies the ReLU before the one store. The transforms' entries are 0, ±1 and
//! ±1/2, so the result differs from the direct sum only by float rounding.

use crate::packed::{self, Block, PackedWeights};
use crate::parallel::{for_each_unit, SyncMut, SyncPtr};
use crate::recycle;
use crate::tiles::{tile_shape, Output, TileTarget};
use crate::{Conv, View};
use std::arch::x86_64::*;
use std::ops::Range;

/// Transform points of F(2x2, 3x3): the 4 x 4 patch.
const POINTS: usize = 16;
/// Channels of one transform step: one AVX-512 register.
const LANES: usize = packed::LANES;
/// Channels per work unit of the two transforms, so that a map of few blocks still gives every
/// thread several units.
const UNIT_CHANNELS: usize = 64;
/// Most transformed weights (floats) of a layer run in chunks: every chunk reads all of them,
/// so they must stay in L2 (1 MB; 28 x 28 x 256, 4 MB, ran 1.9 -> 2.8 ms in chunks).
const CHUNK_WEIGHT_FLOATS: usize = 256 * 1024;
/// Floats of one chunk's transformed inputs and products together (256 KB: they stay in L2
/// beside the transformed weights).
const CHUNK_FLOATS: usize = 64 * 1024;

/// The transformed weights of one 3x3 convolution: per transform point, a `[in, out]` matrix
/// in the micro-kernels' panels (with zero bias: the output transform adds the layer's).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct WinogradWeights {
    points: Vec<PackedWeights>,
}

impl WinogradWeights {
    /// `U = G g Gᵀ` of every (input, output) channel pair of `conv`'s tap-major weights.
    pub(crate) fn new(conv: &Conv) -> Self {
        assert_eq!(conv.kernel, 3, "Winograd F(2x2, 3x3) needs a 3x3 kernel");
        let (cin, n) = (conv.in_channels, conv.out_channels);
        let mut points = vec![vec![0.0f32; cin * n]; POINTS];
        // G = [1 0 0; 1/2 1/2 1/2; 1/2 -1/2 1/2; 0 0 1], applied to three taps.
        let g = |[a, b, c]: [f64; 3]| [a, (a + b + c) / 2.0, (a - b + c) / 2.0, c];
        for ci in 0..cin {
            for co in 0..n {
                let tap = |ky: usize, kx: usize| {
                    f64::from(conv.weights[((ky * 3 + kx) * cin + ci) * n + co])
                };
                // G along the kernel's columns (each of its three columns), then along its rows.
                let columns: [[f64; 4]; 3] =
                    std::array::from_fn(|kx| g([tap(0, kx), tap(1, kx), tap(2, kx)]));
                for i in 0..4 {
                    let row = g([columns[0][i], columns[1][i], columns[2][i]]);
                    for (j, u) in row.into_iter().enumerate() {
                        points[i * 4 + j][ci * n + co] = u as f32;
                    }
                }
            }
        }
        let zero = vec![0.0; n];
        Self {
            points: points
                .iter()
                .map(|u| PackedWeights::new(u, &zero, cin, n))
                .collect(),
        }
    }
}

/// `Bᵀ x` for `Bᵀ = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1]`.
#[inline(always)]
unsafe fn bt(x: [__m512; 4]) -> [__m512; 4] {
    [
        _mm512_sub_ps(x[0], x[2]),
        _mm512_add_ps(x[1], x[2]),
        _mm512_sub_ps(x[2], x[1]),
        _mm512_sub_ps(x[1], x[3]),
    ]
}

/// `Aᵀ x` for `Aᵀ = [1 1 1 0; 0 1 -1 -1]`.
#[inline(always)]
unsafe fn at(x: [__m512; 4]) -> [__m512; 2] {
    [
        _mm512_add_ps(_mm512_add_ps(x[0], x[1]), x[2]),
        _mm512_sub_ps(_mm512_sub_ps(x[1], x[2]), x[3]),
    ]
}

/// One run's (or chunk's) transformed inputs and products, point-major, in recycled buffers
/// (not zeroed: every value the products and the output transform read is written first),
/// given back when dropped.
struct Scratch {
    transformed: Vec<f32>,
    products: Vec<f32>,
    cin: usize,
    n: usize,
}

impl Scratch {
    /// Room for the rows of `rows` blocks, `cin` and `n` floats a row, each buffer with a
    /// cache line to spare for alignment.
    fn new(rows: usize, (cin, n): (usize, usize)) -> Self {
        Self {
            transformed: recycle::take(POINTS * rows * cin + LANES),
            products: recycle::take(POINTS * rows * n + LANES),
            cin,
            n,
        }
    }

    /// The rows of blocks `first..first + rows` in the two buffers.
    fn rows(&mut self, first: usize, rows: usize) -> (PointRows, PointRows) {
        let v = PointRows {
            base: line_aligned(&mut self.transformed),
            first,
            rows,
            width: self.cin,
        };
        let m = PointRows {
            base: line_aligned(&mut self.products),
            width: self.n,
            ..v
        };
        (v, m)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        recycle::give(std::mem::take(&mut self.transformed));
        recycle::give(std::mem::take(&mut self.products));
    }
}

/// The first cache-line boundary in `buffer` (which has 16 floats to spare): every row of
/// the point-major buffers starts on one, so that no 64-byte load or store spans two lines.
fn line_aligned(buffer: &mut [f32]) -> *mut f32 {
    let skip = buffer.as_ptr().align_offset(64);
    assert!(skip < LANES, "f32 buffers are 4-byte aligned");
    buffer[skip..].as_mut_ptr()
}

/// Transformed inputs or products of a run of consecutive blocks, point-major: block `i`'s
/// row of point `p` at `(p * rows + i - first) * width` floats from `base`.
#[derive(Clone, Copy)]
struct PointRows {
    base: *mut f32,
    first: usize,
    rows: usize,
    width: usize,
}

impl PointRows {
    /// Where block `block`'s row of `point` starts.
    fn at(&self, point: usize, block: usize) -> *mut f32 {
        self.base
            .wrapping_add((point * self.rows + block - self.first) * self.width)
    }
}

/// One run of a convolution as Winograd F(2x2, 3x3): its input, output, blocks and the tile
/// shape of its products.
struct Layer<'a> {
    conv: &'a Conv,
    weights: &'a WinogradWeights,
    source: SyncPtr,
    /// Input height, width and floats per pixel.
    ih: usize,
    iw: usize,
    pixel: usize,
    oh: usize,
    ow: usize,
    /// Blocks of 2 x 2 output pixels per image: rows and columns of them.
    block_rows: usize,
    block_columns: usize,
    output: &'a Output,
    /// Panels per product tile and its most rows.
    group_panels: usize,
    max_rows: usize,
}

/// Runs `conv` (3x3, stride 1, no dilation) on `input` through its transformed `weights`.
///
/// Maps of many blocks for their channels (more transformed values than weights, and weights
/// that fit in L2) run in chunks of blocks, each chunk's three steps one after another on one
/// thread, so that its transformed inputs and products stay in L2 (56 x 56 x 64 -> 128: the
/// point-major buffers of the whole map are 9.6 MB); the others run each step over the whole
/// map in turn, every thread computing some points' products, so that each reads only its
/// share of the weights.
pub(crate) fn run(
    conv: &Conv,
    weights: &WinogradWeights,
    input: &View,
    (oh, ow): (usize, usize),
    output: &Output,
    parallel: bool,
) {
    let (cin, n) = (conv.in_channels, conv.out_channels);
    // Tile shapes as for a 1x1 convolution (see `StridedLayer::new`).
    let (group_panels, max_rows) = tile_shape(n.div_ceil(LANES), cin < 64);
    let layer = Layer {
        conv,
        weights,
        source: SyncPtr(input.maps.data[input.offset..].as_ptr()),
        ih: input.maps.height,
        iw: input.maps.width,
        pixel: input.maps.channels,
        oh,
        ow,
        block_rows: oh.div_ceil(2),
        block_columns: ow.div_ceil(2),
        output,
        group_panels,
        max_rows,
    };
    let count = input.maps.batch * layer.block_rows * layer.block_columns;
    if count * (cin + n) > cin * n && POINTS * cin * n <= CHUNK_WEIGHT_FLOATS {
        layer.run_in_chunks(count, parallel);
    } else {
        layer.run_in_steps(count, parallel);
    }
}

impl Layer<'_> {
    /// Each step over the whole map: the input transform per block row and channel group, the
    /// products per point and channel group, the output transform.
    fn run_in_steps(&self, count: usize, parallel: bool) {
        let (cin, n) = (self.conv.in_channels, self.conv.out_channels);
        let mut scratch = Scratch::new(count, (cin, n));
        let (v, m) = scratch.rows(0, count);
        let (v, m) = (SyncRows(v), SyncRows(m));
        let block_rows = count / self.block_columns;
        let groups = |c: usize| c.div_ceil(UNIT_CHANNELS);
        let channels = |g: usize, c: usize| g * UNIT_CHANNELS..((g + 1) * UNIT_CHANNELS).min(c);
        let row_blocks = |r: usize| r * self.block_columns..(r + 1) * self.block_columns;
        for_each_unit(block_rows * groups(cin), parallel, |u| {
            let (r, g) = (u / groups(cin), u % groups(cin));
            // SAFETY: AVX-512F is present (the caller's `packed::available`); the unit reads
            // the input inside its maps and writes only its own blocks' channels.
            unsafe { self.transform_inputs(row_blocks(r), channels(g, cin), v.get()) };
        });
        // One unit per point and channel group, over every tile: the weights (the larger
        // operand here) come from L3 once, for the first tile, and from L2 for the others
        // (units of eight tiles read them twice for 49 blocks, the second time for one tile).
        let tiles: Vec<(usize, usize)> = packed::balanced_tiles(count, self.max_rows).collect();
        let product_groups = n.div_ceil(self.group_panels * LANES);
        for_each_unit(POINTS * product_groups, parallel, |u| {
            let (point, group) = (u / product_groups, u % product_groups);
            // SAFETY: the unit writes its own rows and columns of this point's products.
            unsafe { self.products(point, group, &tiles, v.get(), m.get()) };
        });
        for_each_unit(block_rows * groups(n), parallel, |u| {
            let (r, g) = (u / groups(n), u % groups(n));
            // SAFETY: as above; each unit writes only its blocks' pixels and channels.
            unsafe { self.transform_outputs(row_blocks(r), channels(g, n), m.get()) };
        });
    }

    /// All three steps per chunk of blocks, on one thread, in buffers of that thread.
    fn run_in_chunks(&self, count: usize, parallel: bool) {
        let (cin, n) = (self.conv.in_channels, self.conv.out_channels);
        // Chunks of at most `most` blocks, at least two per thread where they run in parallel,
        // of sizes differing by one at most (49 blocks were 32 + 17: one thread did twice the
        // other's work).
        let most = (CHUNK_FLOATS / (POINTS * (cin + n))).max(1);
        let least_chunks = if parallel {
            2 * rayon::current_num_threads()
        } else {
            1
        };
        let chunks = count.div_ceil(most).max(least_chunks).min(count);
        let sizes: Vec<(usize, usize)> =
            packed::balanced_tiles(count, count.div_ceil(chunks)).collect();
        for_each_unit(sizes.len(), parallel, |u| {
            let (first, rows) = sizes[u];
            let blocks = first..first + rows;
            let mut scratch = Scratch::new(rows, (cin, n));
            let (v, m) = scratch.rows(first, rows);
            let tiles: Vec<(usize, usize)> = packed::balanced_tiles(rows, self.max_rows)
                .map(|(r0, count)| (blocks.start + r0, count))
                .collect();
            // SAFETY: AVX-512F is present; the unit reads the input inside its maps, writes its
            // own buffers and its own blocks' output pixels.
            unsafe {
                self.transform_inputs(blocks.clone(), 0..cin, v);
                for point in 0..POINTS {
                    for group in 0..n.div_ceil(self.group_panels * LANES) {
                        self.products(point, group, &tiles, v, m);
                    }
                }
                self.transform_outputs(blocks, 0..n, m);
            }
        });
    }

    /// Image, block row and block column of block `block` (image-major).
    fn place(&self, block: usize) -> (usize, usize, usize) {
        let per_image = self.block_rows * self.block_columns;
        let (b, rest) = (block / per_image, block % per_image);
        (b, rest / self.block_columns, rest % self.block_columns)
    }

    /// `Bᵀ d B` of the 4 x 4 input patch of each of `blocks`, for `channels`, into `v`.
    #[target_feature(enable = "avx512f")]
    unsafe fn transform_inputs(&self, blocks: Range<usize>, channels: Range<usize>, v: PointRows) {
        let (ih, iw, pixel, padding) = (self.ih, self.iw, self.pixel, self.conv.padding);
        let zero = _mm512_setzero_ps();
        // Bᵀ along each row of the patch, then down each column.
        for block in blocks {
            let (b, by, bx) = self.place(block);
            // The patch's input rows and columns (none where outside the image: zeros).
            let rows: [Option<usize>; 4] = std::array::from_fn(|i| {
                (2 * by + i)
                    .checked_sub(padding)
                    .filter(|&y| y < ih)
                    .map(|y| b * ih + y)
            });
            let columns: [Option<usize>; 4] =
                std::array::from_fn(|j| (2 * bx + j).checked_sub(padding).filter(|&x| x < iw));
            for c0 in channels.clone().step_by(LANES) {
                let mask = packed::lane_mask(channels.end - c0);
                // Each row of the patch (zeros outside the image) through Bᵀ as it is loaded.
                let row = |y: Option<usize>| match y {
                    Some(y) => {
                        let line = self.source.get().add(y * iw * pixel + c0);
                        let value = |x: Option<usize>| match x {
                            Some(x) => _mm512_maskz_loadu_ps(mask, line.add(x * pixel)),
                            None => zero,
                        };
                        bt([
                            value(columns[0]),
                            value(columns[1]),
                            value(columns[2]),
                            value(columns[3]),
                        ])
                    }
                    None => [zero; 4],
                };
                let e = [row(rows[0]), row(rows[1]), row(rows[2]), row(rows[3])];
                // Down column `j` of the row transforms: transform point (i, j).
                let column = |j: usize| bt([e[0][j], e[1][j], e[2][j], e[3][j]]);
                let transformed = [column(0), column(1), column(2), column(3)];
                for (j, column) in transformed.into_iter().enumerate() {
                    for (i, value) in column.into_iter().enumerate() {
                        _mm512_mask_storeu_ps(v.at(i * 4 + j, block).add(c0), mask, value);
                    }
                }
            }
        }
    }

    /// Point `point`'s products of `tiles` (first block, blocks), channel group `group`:
    /// the transformed inputs `v` times the point's weights, into `m`.
    ///
    /// # Safety
    /// AVX-512F; `v` holds the tiles' rows of the point, `m` has room for them.
    unsafe fn products(
        &self,
        point: usize,
        group: usize,
        tiles: &[(usize, usize)],
        v: PointRows,
        m: PointRows,
    ) {
        let (cin, n) = (self.conv.in_channels, self.conv.out_channels);
        let col = group * self.group_panels * LANES;
        let width = (n - col).min(self.group_panels * LANES);
        let target = TileTarget {
            weights: &self.weights.points[point],
            k: cin,
            out: Output {
                data: SyncMut(m.at(point, m.first)),
                channels: n,
                offset: 0,
                residual: None,
                relu: false,
            },
        };
        for (i, &(first, rows)) in tiles.iter().enumerate() {
            let block = Block {
                a: v.at(point, first),
                lda: cin,
                kc: cin,
                w_row: 0,
            };
            let mut tile =
                target.tile(std::slice::from_ref(&block), first - m.first, 1, col, width);
            tile.prefetch = i == 0;
            packed::strided_tile(rows, width.div_ceil(LANES), &tile);
        }
    }

    /// `Aᵀ M A` of each of `blocks` for `channels`, plus bias (and residual), ReLU, stored into
    /// the block's output pixels inside the map.
    #[target_feature(enable = "avx512f")]
    unsafe fn transform_outputs(&self, blocks: Range<usize>, channels: Range<usize>, m: PointRows) {
        let (oh, ow, output) = (self.oh, self.ow, self.output);
        let bias = &self.conv.bias;
        let zero = _mm512_setzero_ps();
        for block in blocks {
            let (b, by, bx) = self.place(block);
            for c0 in channels.clone().step_by(LANES) {
                let mask = packed::lane_mask(channels.end - c0);
                let load = |i: usize| {
                    let point =
                        |j: usize| _mm512_maskz_loadu_ps(mask, m.at(i * 4 + j, block).add(c0));
                    at([point(0), point(1), point(2), point(3)])
                };
                // Along each row of the patch, then down the two columns left: `y[c][r]` is
                // output pixel (r, c) of the block.
                let rows = [load(0), load(1), load(2), load(3)];
                let column = |c: usize| at([rows[0][c], rows[1][c], rows[2][c], rows[3][c]]);
                let y = [column(0), column(1)];
                let bias = _mm512_maskz_loadu_ps(mask, bias.as_ptr().add(c0));
                for r in (0..2).take_while(|r| 2 * by + r < oh) {
                    for (c, column) in y.iter().enumerate().take_while(|(c, _)| 2 * bx + c < ow) {
                        let pixel = (b * oh + 2 * by + r) * ow + 2 * bx + c;
                        let mut value = _mm512_add_ps(column[r], bias);
                        if let Some((residual, stride)) = &output.residual {
                            let skip = residual.get().add(pixel * stride + c0);
                            value = _mm512_add_ps(value, _mm512_maskz_loadu_ps(mask, skip));
                        }
                        if output.relu {
                            value = _mm512_max_ps(value, zero);
                        }
                        let dst = output
                            .data
                            .get()
                            .add(pixel * output.channels + output.offset);
                        _mm512_mask_storeu_ps(dst.add(c0), mask, value);
                    }
                }
            }
        }
    }
}

/// [`PointRows`] shared by the units of a parallel loop, each writing only its own rows.
struct SyncRows(PointRows);
// The units write disjoint rows and columns, and the buffers outlive the loop.
unsafe impl Sync for SyncRows {}
unsafe impl Send for SyncRows {}

impl SyncRows {
    // A method, so that closures capture the wrapper and not the bare pointer.
    fn get(&self) -> PointRows {
        self.0
    }
}
