//! Strided tiles: how a convolution's output is cut into tiles for the micro-kernels
//! ([`packed::strided_tile`]) that read the input in place, one strided block per kernel row or
//! tap, with row segments where a tap enters or leaves the image so that no tile reads padding;
//! and the work units (tiles by channel group, the reduction in parts that stay in cache) they
//! run in.

use crate::packed::{
    self, Block, PackedWeights, Tile, MAX_FOUR_PANEL_ROWS, MAX_ONE_PANEL_ROWS, MAX_TWO_PANEL_ROWS,
};
use crate::parallel::{SyncMut, SyncPtr};
use crate::{Conv, Maps, View};
use std::cell::RefCell;
use std::ops::Range;

thread_local! {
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
pub(crate) struct Output {
    pub(crate) data: SyncMut,
    pub(crate) channels: usize,
    pub(crate) offset: usize,
    pub(crate) residual: Option<(SyncPtr, usize)>,
    pub(crate) relu: bool,
}

impl Output {
    /// Channels `offset..` of `maps`, plus `residual` (whose pixels are read at its stride).
    pub(crate) fn new(maps: &mut Maps, offset: usize, residual: Option<View>, relu: bool) -> Self {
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
pub(crate) struct TileTarget<'a> {
    pub(crate) weights: &'a PackedWeights,
    pub(crate) k: usize,
    pub(crate) out: Output,
}

impl TileTarget<'_> {
    /// The tile of `blocks` for output pixel `row` on, its rows `rows_apart` output pixels
    /// apart, writing `width` channels from `col`.
    pub(crate) fn tile(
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
pub(crate) fn tile_shape(panels: usize, two_as_one: bool) -> (usize, usize) {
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
pub(crate) struct StridedLayer<'a> {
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
    pub(crate) groups: usize,
    pub(crate) chunks: usize,
    /// Consecutive units share a channel group (its weights stay in cache), not a chunk of
    /// tiles (whose input does).
    weights_major: bool,
}

impl<'a> StridedLayer<'a> {
    pub(crate) fn new(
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
    pub(crate) fn run_unit(&self, u: usize) {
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
