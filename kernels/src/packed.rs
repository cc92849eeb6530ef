//! Convolution GEMM on weights packed once, in panels of 16 output channels, with AVX-512
//! micro-kernels that keep a tile of outputs in registers over the whole reduction and apply
//! bias, residual and ReLU before the one store.
//!
//! Why not the `gemm` crate here: it packs the weight matrix again on every call, which doubles
//! the memory traffic of the layers whose cost is streaming their weights (few output pixels),
//! and it needs the input as an im2col matrix, which costs more than the arithmetic for layers
//! with few channels. Here a convolution reads its input in place: output pixels along a row
//! are `stride * pixel` floats apart in the input, so every tap is a strided matrix over the
//! same rows.

/// Output channels per panel: one AVX-512 register of `f32`.
pub const LANES: usize = 16;

/// One weight row of a panel: 16 floats, one cache line, on a cache-line boundary (a load
/// across two lines costs twice, and where the heap put the buffer would decide a layer's
/// speed).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct PanelRow([f32; LANES]);

const _: () = assert!(std::mem::size_of::<PanelRow>() == LANES * std::mem::size_of::<f32>());

/// A `[k, n]` weight matrix in panels of [`LANES`] columns, each panel `k x 16` contiguous and
/// zero-padded past `n`, with the bias padded alike.
#[derive(Debug, Clone, PartialEq)]
pub struct PackedWeights {
    pub k: usize,
    pub n: usize,
    /// The panels' rows, one panel after another.
    rows: Vec<PanelRow>,
    pub bias: Vec<f32>,
}

impl PackedWeights {
    /// From row-major `[k, n]` weights and `n` biases.
    pub fn new(weights: &[f32], bias: &[f32], k: usize, n: usize) -> Self {
        assert_eq!(weights.len(), k * n, "packed weights: matrix size");
        assert_eq!(bias.len(), n, "packed weights: bias size");
        let panels = n.div_ceil(LANES);
        let mut rows = vec![PanelRow([0.0; LANES]); panels * k];
        for (p, panel) in rows.chunks_exact_mut(k.max(1)).enumerate().take(panels) {
            let (c0, c1) = (p * LANES, ((p + 1) * LANES).min(n));
            for (row, dst) in panel.iter_mut().enumerate() {
                dst.0[..c1 - c0].copy_from_slice(&weights[row * n + c0..row * n + c1]);
            }
        }
        let mut padded = vec![0.0; panels * LANES];
        padded[..n].copy_from_slice(bias);
        Self {
            k,
            n,
            rows,
            bias: padded,
        }
    }

    /// The panels, one after another.
    pub fn data(&self) -> &[f32] {
        // SAFETY: a `PanelRow` is exactly `LANES` floats (`repr(C)`, 64 bytes, no padding), so
        // the rows are `rows.len() * LANES` contiguous floats.
        unsafe { std::slice::from_raw_parts(self.rows.as_ptr().cast(), self.rows.len() * LANES) }
    }

    pub fn panels(&self) -> usize {
        self.n.div_ceil(LANES)
    }
}

/// The mask of the first `count` lanes of a register (all 16 from 16 on).
#[cfg(target_arch = "x86_64")]
pub(crate) fn lane_mask(count: usize) -> u16 {
    if count >= LANES {
        0xffff
    } else {
        (1u16 << count) - 1
    }
}

/// Whether this CPU runs the micro-kernels (checked once).
pub fn available() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            std::env::var_os("GRASP_NO_AVX512").is_none()
                && std::arch::is_x86_feature_detected!("avx512f")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    })
}

/// A run of the reduction: `kc` consecutive weight rows from `w_row`, and the strided input
/// matrix they multiply (row `i`, element `j` at `a[i * lda + j]`).
#[derive(Debug, Clone, Copy)]
pub struct Block {
    pub a: *const f32,
    pub lda: usize,
    pub kc: usize,
    pub w_row: usize,
}

/// One tile of output pixels (rows) by one to four panels of output channels.
///
/// The reduction is the `block_count` blocks at `blocks`, in turn (those it leaves out are
/// zeros: taps outside the image).
pub struct Tile {
    pub blocks: *const Block,
    pub block_count: usize,
    /// The first panel's row 0; the next panel is `panel_stride` floats on.
    pub b: *const f32,
    pub panel_stride: usize,
    /// Row 0, first column of the tile's outputs; rows `ldc` apart.
    pub c: *mut f32,
    pub ldc: usize,
    /// Padded bias of the first panel.
    pub bias: *const f32,
    /// Residual of row 0 (null for none); rows `residual_stride` apart.
    pub residual: *const f32,
    pub residual_stride: usize,
    pub relu: bool,
    /// Columns written (1 to 16 per panel).
    pub width: usize,
    /// Adds to the outputs already there (a later part of the reduction).
    pub accumulate: bool,
    /// The reduction's last part: bias, residual and ReLU are applied.
    pub last: bool,
    /// Prefetch the weights ahead (the first tile to read a part of them streams it from
    /// memory; the others find it in cache).
    pub prefetch: bool,
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{lane_mask, Block, Tile, LANES};
    use std::arch::x86_64::*;

    /// How far ahead of the packed kernel's weights to prefetch.
    const PREFETCH_FLOATS: usize = 1024;

    fn masks<const NV: usize>(width: usize) -> [u16; NV] {
        let mut masks = [0xffffu16; NV];
        masks[NV - 1] = lane_mask(width - LANES * (NV - 1));
        masks
    }

    /// The outputs so far (zero for the reduction's first part).
    #[inline(always)]
    unsafe fn start<const R: usize, const NV: usize>(t: &Tile) -> [[__m512; NV]; R] {
        let mut acc = [[_mm512_setzero_ps(); NV]; R];
        if t.accumulate {
            let masks = masks::<NV>(t.width);
            for (i, row) in acc.iter_mut().enumerate() {
                for v in 0..NV {
                    row[v] = _mm512_maskz_loadu_ps(masks[v], t.c.add(i * t.ldc + v * LANES));
                }
            }
        }
        acc
    }

    /// The masked store of a tile's accumulators, after the last part with bias, residual
    /// and ReLU.
    #[inline(always)]
    unsafe fn finish<const R: usize, const NV: usize>(t: &Tile, acc: &[[__m512; NV]; R]) {
        let masks = masks::<NV>(t.width);
        let bias: [__m512; NV] = std::array::from_fn(|v| _mm512_loadu_ps(t.bias.add(v * LANES)));
        let zero = _mm512_setzero_ps();
        for (i, row) in acc.iter().enumerate() {
            for v in 0..NV {
                let mut x = row[v];
                if t.last {
                    x = _mm512_add_ps(x, bias[v]);
                    if !t.residual.is_null() {
                        let r = t.residual.add(i * t.residual_stride + v * LANES);
                        x = _mm512_add_ps(x, _mm512_maskz_loadu_ps(masks[v], r));
                    }
                    if t.relu {
                        x = _mm512_max_ps(x, zero);
                    }
                }
                _mm512_mask_storeu_ps(t.c.add(i * t.ldc + v * LANES), masks[v], x);
            }
        }
    }

    /// One reduction step of a strided tile: element `j` of every row times weight row `b`.
    #[inline(always)]
    unsafe fn strided_step<const R: usize, const NV: usize, const PREFETCH: bool>(
        acc: &mut [[__m512; NV]; R],
        a: *const f32,
        lda: usize,
        b: *const f32,
        panel_stride: usize,
    ) {
        if PREFETCH {
            for v in 0..NV {
                let ahead = b.wrapping_add(v * panel_stride + PREFETCH_FLOATS);
                _mm_prefetch::<_MM_HINT_T0>(ahead as *const i8);
            }
        }
        let w: [__m512; NV] = std::array::from_fn(|v| _mm512_loadu_ps(b.add(v * panel_stride)));
        for (i, row) in acc.iter_mut().enumerate() {
            let x = _mm512_set1_ps(*a.add(i * lda));
            for v in 0..NV {
                row[v] = _mm512_fmadd_ps(x, w[v], row[v]);
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    unsafe fn strided<const R: usize, const NV: usize, const PREFETCH: bool>(t: &Tile) {
        let mut acc = start::<R, NV>(t);
        let ps = t.panel_stride;
        for blk in 0..t.block_count {
            let Block { a, lda, kc, w_row } = *t.blocks.add(blk);
            let b = t.b.add(w_row * LANES);
            // Four steps per iteration: the rows' addresses are computed once for all four.
            let mut j = 0;
            while j + 4 <= kc {
                let (a, b) = (a.add(j), b.add(j * LANES));
                strided_step::<R, NV, PREFETCH>(&mut acc, a, lda, b, ps);
                strided_step::<R, NV, PREFETCH>(&mut acc, a.add(1), lda, b.add(LANES), ps);
                strided_step::<R, NV, PREFETCH>(&mut acc, a.add(2), lda, b.add(2 * LANES), ps);
                strided_step::<R, NV, PREFETCH>(&mut acc, a.add(3), lda, b.add(3 * LANES), ps);
                j += 4;
            }
            while j < kc {
                strided_step::<R, NV, PREFETCH>(&mut acc, a.add(j), lda, b.add(j * LANES), ps);
                j += 1;
            }
        }
        finish(t, &acc);
    }

    macro_rules! dispatch {
        ($rows:expr, [$($r:literal),*], |$n:ident| $call:expr) => {
            match $rows {
                $($r => { const $n: usize = $r; $call })*
                r => panic!("micro-kernel: {r} rows"),
            }
        };
    }

    /// # Safety
    /// AVX-512F present; every address the tile describes valid for its reads and writes;
    /// `nv` 1 to 4, `1 <= rows <=` [`MAX_ONE_PANEL_ROWS`], [`MAX_TWO_PANEL_ROWS`] or
    /// [`MAX_FOUR_PANEL_ROWS`] for it.
    pub unsafe fn run_strided(rows: usize, nv: usize, t: &Tile) {
        match (nv, t.prefetch) {
            (1, false) => dispatch!(
                rows,
                [
                    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22,
                    23, 24
                ],
                |R| strided::<R, 1, false>(t)
            ),
            (1, true) => dispatch!(
                rows,
                [
                    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22,
                    23, 24
                ],
                |R| strided::<R, 1, true>(t)
            ),
            (2, false) => dispatch!(rows, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12], |R| {
                strided::<R, 2, false>(t)
            }),
            (2, true) => dispatch!(rows, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12], |R| {
                strided::<R, 2, true>(t)
            }),
            (3, false) => dispatch!(rows, [1, 2, 3, 4, 5, 6], |R| strided::<R, 3, false>(t)),
            (3, true) => dispatch!(rows, [1, 2, 3, 4, 5, 6], |R| strided::<R, 3, true>(t)),
            (_, false) => dispatch!(rows, [1, 2, 3, 4, 5, 6], |R| strided::<R, 4, false>(t)),
            (_, true) => dispatch!(rows, [1, 2, 3, 4, 5, 6], |R| strided::<R, 4, true>(t)),
        }
    }
}

/// Most rows of a tile of three or four panels (6 x 4 registers of accumulators).
pub const MAX_FOUR_PANEL_ROWS: usize = 6;
/// Most rows of a tile of two panels (12 x 2 registers of accumulators).
pub const MAX_TWO_PANEL_ROWS: usize = 12;
/// Most rows of a tile of one panel (24 accumulators: each weight is loaded
/// once per 24 output pixels).
pub const MAX_ONE_PANEL_ROWS: usize = 24;

/// Runs one strided tile of `rows` rows and `nv` panels.
///
/// # Safety
/// [`available`] is true and the tile's addresses are valid (see [`Tile`]).
pub unsafe fn strided_tile(rows: usize, nv: usize, t: &Tile) {
    #[cfg(target_arch = "x86_64")]
    avx512::run_strided(rows, nv, t);
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (rows, nv, t);
}

/// `count` items split into the fewest tiles of at most `max`, sizes differing by at most one.
pub fn balanced_tiles(count: usize, max: usize) -> impl Iterator<Item = (usize, usize)> {
    let tiles = count.div_ceil(max).max(1);
    let (base, extra) = (count / tiles, count % tiles);
    (0..tiles).map(move |t| {
        let start = t * base + t.min(extra);
        (start, base + usize::from(t < extra))
    })
}
