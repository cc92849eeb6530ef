//! Feature maps: [`Maps`], a batch of NHWC `f32` maps in a recycled buffer, and [`View`], some
//! of their channels as a layer's input.

use crate::parallel::{for_each_chunk_mut, PARALLEL_VALUES};
use crate::recycle;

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
