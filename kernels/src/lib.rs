//! NHWC `f32` kernels of the fused inference path: convolutions, pooling, dense layers and the
//! small transposed convolutions of GraspNet's decoder; and, apart from them, the NCHW
//! convolutions, batch normalisation and max pooling of training with their gradients
//! ([`nchw`], [`batch_norm`], [`max_pool`]).
//!
//! # Design
//!
//! - **Maps.** A layer's input and output are [`Maps`], `[batch, height, width, channels]` with
//!   a pixel's channels contiguous; a layer reads some channels of one or several maps as
//!   [`View`]s (a concatenation never copies) and may write into channels of a larger map
//!   ([`Target`]). Every layer writes all of its output, so outputs take a buffer an earlier
//!   layer gave back, not a zeroed one (`recycle`).
//! - **Packing.** A [`Conv`] keeps its weights tap-major, `[taps * in, out]`, and packs them on
//!   first use into panels of 16 output channels ([`packed`]). AVX-512 micro-kernels keep a
//!   tile of outputs in 24 registers (24 pixels x 1 panel, 12 x 2 or 6 x 4) over the whole
//!   reduction and add bias and residual and apply the ReLU before the one store.
//! - **Tiles.** A convolution reads its input in place: output pixels along a row are
//!   `stride` pixels apart in the input, so each kernel row (or tap) is a strided matrix over
//!   the same rows. Each output row is cut where a tap enters or leaves the image, so no tile
//!   reads padding and taps outside are skipped; border pixels are tiled down their column;
//!   the reduction runs in parts whose weights stay in L2 while every tile of a work unit uses
//!   them (`tiles`).
//! - **Dispatch.** [`Conv::run`] picks per layer: 3x3 stride-1 layers large enough run as
//!   Winograd F(2x2, 3x3) (16 products per channel pair instead of 36); outputs of at most 24
//!   pixels (where streaming the weights is the cost) gather their patches into one tile, so
//!   each weight is read once; the rest run as strided tiles. A network's first convolution
//!   reads its planar input directly ([`PlanarInput`]). Without AVX-512, convolutions run as
//!   im2col tiles on the `gemm` crate (`im2col`).
//! - **Threads.** Layers below a size threshold run on one thread (waking others costs more);
//!   larger ones are cut into work units run by the pass's thread team ([`with_team`]: the
//!   caller plus helpers that spin between layers instead of sleeping) or else rayon's pool
//!   (`parallel`, `team`).
//!
//! `GRASP_KERNEL_PROFILE` prints every layer's shape and time; `GRASP_NO_WINOGRAD` turns the
//! Winograd path off. Why each of these choices, with the measurements behind them: the
//! repository's `docs/kernels.md`.

pub mod batch_norm;
mod conv;
mod deconv;
mod dense;
mod elementwise;
mod im2col;
mod maps;
pub mod max_pool;
pub mod nchw;
pub mod packed;
mod parallel;
mod phases;
mod planar;
mod pool;
mod profile;
mod recycle;
pub mod resample;
mod team;
#[cfg(test)]
mod test_values;
mod tiles;
#[cfg(target_arch = "x86_64")]
mod winograd;

pub use conv::{conv_out, Conv, Target};
pub use deconv::Deconv;
pub use dense::Dense;
pub use elementwise::Affine;
pub use maps::{Maps, View};
pub use planar::PlanarInput;
pub use pool::{max_pool, mean_pool};
pub use recycle::{limit_arenas, release_freed_memory, retain_freed_memory};
pub use team::with_team;
