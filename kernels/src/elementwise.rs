//! Layers of one value at a time: the per-channel [`Affine`] (a batch norm in inference mode) and
//! the ReLU the other layers apply before their store.

use crate::parallel::{for_each_chunk_mut, PARALLEL_VALUES};
use crate::Maps;

/// ReLU by comparison (NaN gives 0, as with `f32::max`, whose NaN rules cost three times as
/// much where it runs per element).
#[inline(always)]
pub(crate) fn positive(y: f32) -> f32 {
    if y > 0.0 {
        y
    } else {
        0.0
    }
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
