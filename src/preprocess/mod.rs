//! From frames to network inputs: depth hole filling, surface normals, the crop-and-resize warp,
//! per-channel standardisation and the first paper's on-line augmentation.
//!
//! Inputs are planar `f32` images with the seven channels of the first paper, in this order:
//! R, G, B (0..1), depth (metres), Nx, Ny, Nz. Models take the subset they need.

mod augment;
mod holes;
mod normals;
mod standardise;
mod warp;

pub use augment::{AugmentConfig, AugmentError, Augmenter};
pub use holes::{fill_holes, has_holes};
pub use normals::surface_normals;
pub use standardise::{ChannelStats, StatsAccumulator, StatsError};
pub use warp::{warp_frame, warp_rgb_nearest, CropWarp, FilledDepth, PreparedFrame};

use crate::frame::{DepthImage, Intrinsics, RgbdFrame};

/// Channel indices of the seven-channel input.
pub mod channel {
    pub const R: usize = 0;
    pub const G: usize = 1;
    pub const B: usize = 2;
    pub const DEPTH: usize = 3;
    pub const NX: usize = 4;
    pub const NY: usize = 5;
    pub const NZ: usize = 6;
    pub const COUNT: usize = 7;
    pub const NAMES: [&str; COUNT] = ["r", "g", "b", "depth", "nx", "ny", "nz"];
}

/// A channels x height x width image of `f32`, channel-major (the layout tensors take).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarImage {
    pub channels: usize,
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl PlanarImage {
    pub fn zeros(channels: usize, width: usize, height: usize) -> Self {
        Self {
            channels,
            width,
            height,
            data: vec![0.0; channels * width * height],
        }
    }

    pub fn plane(&self, c: usize) -> &[f32] {
        let n = self.width * self.height;
        &self.data[c * n..(c + 1) * n]
    }

    pub fn plane_mut(&mut self, c: usize) -> &mut [f32] {
        let n = self.width * self.height;
        &mut self.data[c * n..(c + 1) * n]
    }

    pub fn at(&self, c: usize, x: usize, y: usize) -> f32 {
        self.data[(c * self.height + y) * self.width + x]
    }
}

/// Sets the depth and normal planes of a standardised input to zero, the training set's mean:
/// what a network sees for a frame without depth (and what training shows it for colour-only
/// samples and depth dropout), so one network serves RGB-D and RGB frames.
pub fn blank_depth_channels(input: &mut PlanarImage) {
    if input.channels == channel::COUNT {
        let n = input.width * input.height;
        input.data[channel::DEPTH * n..].fill(0.0);
    }
}

/// Intrinsics to use for normals when a frame has none: the Kinect's, scaled to the frame's width.
pub fn intrinsics_or_default(k: Option<Intrinsics>, width: u32, height: u32) -> Intrinsics {
    k.unwrap_or_else(|| {
        let s = width as f64 / 640.0;
        Intrinsics {
            fx: Intrinsics::KINECT.fx * s,
            fy: Intrinsics::KINECT.fy * s,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        }
    })
}

/// The seven channels from colour planes (0..1) and hole-free depth: RGB, depth, normals.
pub fn seven_channels(rgb: &PlanarImage, depth: &DepthImage, k: &Intrinsics) -> PlanarImage {
    let (w, h) = (rgb.width, rgb.height);
    let mut out = PlanarImage::zeros(channel::COUNT, w, h);
    out.data[..3 * w * h].copy_from_slice(&rgb.data[..3 * w * h]);
    out.plane_mut(channel::DEPTH)
        .copy_from_slice(depth.as_raw());
    add_normals(&mut out, k);
    out
}

/// Fills the normal planes of a seven-channel image from its depth plane.
pub(crate) fn add_normals(image: &mut PlanarImage, k: &Intrinsics) {
    let (w, h) = (image.width, image.height);
    let n = w * h;
    // The planes are in this order, so depth and normals are two disjoint runs.
    const _: () = assert!(channel::NX == channel::DEPTH + 1 && channel::NZ == channel::DEPTH + 3);
    let (head, normals) = image.data.split_at_mut(channel::NX * n);
    let depth = &head[channel::DEPTH * n..];
    normals::surface_normals_into(depth, w, h, k, &mut normals[..3 * n]);
}

/// A whole frame as seven channels, holes filled, without any warp.
pub fn frame_channels(frame: &RgbdFrame) -> PlanarImage {
    let (w, h) = frame.rgb.dimensions();
    let mut rgb = PlanarImage::zeros(3, w as usize, h as usize);
    for (i, p) in frame.rgb.pixels().enumerate() {
        for c in 0..3 {
            rgb.data[c * (w * h) as usize + i] = f32::from(p.0[c]) / 255.0;
        }
    }
    let depth = fill_holes(&frame.depth);
    let k = intrinsics_or_default(frame.intrinsics, w, h);
    seven_channels(&rgb, &depth, &k)
}
