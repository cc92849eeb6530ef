//! Object proposals: the square crops of a frame a network looks at.
//!
//! - `center`: the Cornell-style square crop around the image centre (320 px at 640x480);
//! - `full`: one square covering the whole frame (the short side padded by repeating the edge);
//! - `depth_segment`: the supporting plane is fitted to the depth, and each connected region
//!   standing above it becomes a square crop around it with a margin (see [`segment`]).

mod segment;
mod surface;

pub use segment::{segment_objects, SegmentConfig};
pub use surface::{robust_deviation, Sample, Surface};

use crate::frame::{is_valid_depth, RgbdFrame};
use crate::preprocess::CropWarp;
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProposalMode {
    #[default]
    Center,
    Full,
    DepthSegment,
}

impl ProposalMode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Center => "center",
            Self::Full => "full",
            Self::DepthSegment => "depth_segment",
        }
    }
}

impl std::str::FromStr for ProposalMode {
    type Err = crate::names::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "center" => Ok(Self::Center),
            "full" => Ok(Self::Full),
            "depth_segment" => Ok(Self::DepthSegment),
            _ => Err(crate::names::UnknownName::new(
                "proposal mode",
                s,
                "center, full or depth_segment",
            )),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProposalConfig {
    pub mode: ProposalMode,
    /// Side of the `center` crop, pixels of a 640x480 frame; scaled with the frame's width.
    /// `depth_segment` crops are never smaller (nearer than `crop_depth`), so objects keep the
    /// scale the networks learnt.
    pub crop_size: f64,
    /// `depth_segment`: an object's least crop, `crop_size`, shrinks by `crop_depth / depth`
    /// where the median depth around it is farther than this (metres), to a quarter at most, so
    /// a far object fills its crop as one at this depth does; 0 never shrinks. The centre crop
    /// keeps its size: it is not centred on an object, and a smaller one would miss more.
    pub crop_depth: f64,
    /// Settings of `depth_segment`.
    pub segment: SegmentConfig,
}

impl Default for ProposalConfig {
    fn default() -> Self {
        Self {
            mode: ProposalMode::Center,
            crop_size: 320.0,
            crop_depth: 0.0,
            segment: SegmentConfig::default(),
        }
    }
}

/// Proposal or segmentation settings that cannot be used; the message names the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ProposalError {
    #[error("crop_size must be at least 8 px, not {0}")]
    CropSize(f64),
    #[error("crop_depth must be 0 (off) or a positive number of metres, not {0}")]
    CropDepth(f64),
    #[error("{name} must be a positive number, not {value}")]
    NotPositive { name: &'static str, value: f64 },
    #[error("{name} must be in {range}, not {value}")]
    OutOfRange {
        name: &'static str,
        range: &'static str,
        value: f64,
    },
    #[error("{0} must be at least 1")]
    Zero(&'static str),
}

impl ProposalConfig {
    pub fn validate(&self) -> Result<(), ProposalError> {
        if !(self.crop_size.is_finite() && self.crop_size >= 8.0) {
            return Err(ProposalError::CropSize(self.crop_size));
        }
        if !(self.crop_depth.is_finite() && self.crop_depth >= 0.0) {
            return Err(ProposalError::CropDepth(self.crop_depth));
        }
        self.segment.validate()
    }
}

/// A square region of a frame (pixels), centre and side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Proposal {
    pub center: [f64; 2],
    pub size: f64,
}

impl Proposal {
    /// The warp that turns this region into a `side` x `side` network input.
    pub fn warp(&self, side: u32) -> CropWarp {
        CropWarp::crop(self.center, self.size, side)
    }

    /// Whether the point `(x, y)` lies inside the square.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let half = self.size / 2.0;
        (x - self.center[0]).abs() < half && (y - self.center[1]).abs() < half
    }

    /// Integer bounds (x, y, width, height) clipped to a `w` x `h` frame, as `RegionOfInterest` has.
    pub fn bounds(&self, w: u32, h: u32) -> (u32, u32, u32, u32) {
        let half = self.size / 2.0;
        let x0 = (self.center[0] - half + 0.5)
            .round()
            .clamp(0.0, f64::from(w)) as u32;
        let y0 = (self.center[1] - half + 0.5)
            .round()
            .clamp(0.0, f64::from(h)) as u32;
        let x1 = (self.center[0] + half + 0.5)
            .round()
            .clamp(0.0, f64::from(w)) as u32;
        let y1 = (self.center[1] + half + 0.5)
            .round()
            .clamp(0.0, f64::from(h)) as u32;
        (x0, y0, x1 - x0, y1 - y0)
    }
}

/// A far crop shrinks to no less than this share of its side.
const LEAST_SHRINK: f64 = 0.25;

/// The share of its side a crop of `side` px around `center` keeps under `crop_depth`: 1 up to
/// that depth, then `crop_depth / depth` of the median valid depth in the square; 1 without depth.
fn depth_shrink(frame: &RgbdFrame, center: [f64; 2], side: f64, crop_depth: f64) -> f64 {
    if crop_depth <= 0.0 {
        return 1.0;
    }
    let (w, h) = (frame.width(), frame.height());
    let half = side / 2.0;
    let clip = |v: f64, n: u32| v.round().clamp(0.0, f64::from(n)) as u32;
    let (x0, x1) = (clip(center[0] - half, w), clip(center[0] + half, w));
    let (y0, y1) = (clip(center[1] - half, h), clip(center[1] + half, h));
    // About a thousand samples are plenty for a median.
    let area = f64::from(x1 - x0) * f64::from(y1 - y0);
    let stride = ((area / 1000.0).sqrt().floor() as usize).max(1);
    let mut depths: Vec<f32> = (y0..y1)
        .step_by(stride)
        .flat_map(|y| (x0..x1).step_by(stride).map(move |x| (x, y)))
        .map(|(x, y)| frame.depth.get_pixel(x, y).0[0])
        .filter(|&d| is_valid_depth(d))
        .collect();
    if depths.is_empty() {
        return 1.0;
    }
    let mid = depths.len() / 2;
    let (_, median, _) = depths.select_nth_unstable_by(mid, f32::total_cmp);
    (crop_depth / f64::from(*median)).clamp(LEAST_SHRINK, 1.0)
}

/// The proposals of `frame` under `config`.
pub fn propose(frame: &RgbdFrame, config: &ProposalConfig) -> Vec<Proposal> {
    let (w, h) = (f64::from(frame.width()), f64::from(frame.height()));
    let center = [(w - 1.0) / 2.0, (h - 1.0) / 2.0];
    let centre_crop = Proposal {
        center,
        size: (config.crop_size * w / 640.0).min(w.min(h)),
    };
    match config.mode {
        ProposalMode::Center => vec![centre_crop],
        ProposalMode::Full => vec![Proposal {
            center,
            size: w.max(h),
        }],
        ProposalMode::DepthSegment => {
            // Without depth there is nothing to segment.
            let objects: Vec<Proposal> = if frame.has_depth() {
                segment_objects(&frame.depth, &config.segment)
                    .into_iter()
                    .map(|o| {
                        let least = centre_crop.size
                            * depth_shrink(frame, o.center, centre_crop.size, config.crop_depth);
                        Proposal {
                            center: o.center,
                            size: (o.size * (1.0 + 2.0 * config.segment.margin)).max(least),
                        }
                    })
                    .collect()
            } else {
                Vec::new()
            };
            if objects.is_empty() {
                // No depth, or nothing stands out of it (a flat object, a noisy sensor): the
                // centre crop instead.
                vec![centre_crop]
            } else {
                objects
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::DepthImage;
    use image::{Luma, RgbImage};

    #[test]
    fn center_and_full_crops() {
        let frame = RgbdFrame::new(
            RgbImage::new(640, 480),
            DepthImage::from_pixel(640, 480, Luma([1.0])),
            None,
        )
        .unwrap();
        let c = propose(&frame, &ProposalConfig::default());
        assert_eq!(c[0].size, 320.0);
        assert_eq!(c[0].bounds(640, 480), (160, 80, 320, 320));
        let f = propose(
            &frame,
            &ProposalConfig {
                mode: ProposalMode::Full,
                ..Default::default()
            },
        );
        assert_eq!(f[0].size, 640.0);
        assert_eq!(f[0].bounds(640, 480), (0, 0, 640, 480));
    }

    /// Beyond `crop_depth` a crop shrinks with its median depth (f32 depths: to 1e-6), to a
    /// quarter at most; nearer, without depth, or with `crop_depth` 0 it keeps its size. The
    /// centre crop never shrinks.
    #[test]
    fn far_crops_shrink_with_their_depth() {
        let flat_at = |z: f32| {
            RgbdFrame::new(
                RgbImage::new(640, 480),
                DepthImage::from_pixel(640, 480, Luma([z])),
                None,
            )
            .unwrap()
        };
        let shrink = |frame: &RgbdFrame, crop_depth: f64| {
            depth_shrink(frame, [319.5, 239.5], 320.0, crop_depth)
        };
        assert!((shrink(&flat_at(2.0), 1.2) - 0.6).abs() < 1e-6);
        assert_eq!(shrink(&flat_at(9.0), 1.2), LEAST_SHRINK);
        assert_eq!(shrink(&flat_at(0.8), 1.2), 1.0);
        assert_eq!(shrink(&flat_at(2.0), 0.0), 1.0);
        let colour_only = RgbdFrame::rgb_only(RgbImage::new(640, 480), None).unwrap();
        assert_eq!(shrink(&colour_only, 1.2), 1.0);
        // Holes do not count: the median is of the valid pixels only.
        let mut holes = DepthImage::from_pixel(640, 480, Luma([2.4]));
        for y in 0..480 {
            for x in 0..400 {
                holes.put_pixel(x, y, Luma([0.0]));
            }
        }
        let holes = RgbdFrame::new(RgbImage::new(640, 480), holes, None).unwrap();
        assert!((shrink(&holes, 1.2) - 0.5).abs() < 1e-6);
        let centre = ProposalConfig {
            crop_depth: 1.2,
            ..Default::default()
        };
        assert_eq!(propose(&flat_at(2.0), &centre)[0].size, 320.0);
        let bad = ProposalConfig {
            crop_depth: -1.0,
            ..Default::default()
        };
        assert_eq!(bad.validate(), Err(ProposalError::CropDepth(-1.0)));
    }

    /// A table with nothing on it, like a frame without depth, is looked at through the centre crop.
    #[test]
    fn depth_segment_with_nothing_standing_out_looks_at_the_centre() {
        let segment = ProposalConfig {
            mode: ProposalMode::DepthSegment,
            ..Default::default()
        };
        let flat = RgbdFrame::new(
            RgbImage::new(640, 480),
            DepthImage::from_pixel(640, 480, Luma([0.8])),
            None,
        )
        .unwrap();
        let colour_only = RgbdFrame::rgb_only(RgbImage::new(640, 480), None).unwrap();
        let centre = propose(&flat, &ProposalConfig::default());
        for frame in [&flat, &colour_only] {
            assert_eq!(propose(frame, &segment), centre);
        }
        // A block 6 cm tall off the centre is cropped where it stands instead.
        let mut depth = DepthImage::from_pixel(640, 480, Luma([0.8]));
        for y in 300..360 {
            for x in 450..530 {
                depth.put_pixel(x, y, Luma([0.74]));
            }
        }
        let block = RgbdFrame::new(RgbImage::new(640, 480), depth, None).unwrap();
        let found = propose(&block, &segment);
        assert_eq!(found.len(), 1);
        assert!((found[0].center[0] - 489.5).abs() < 10.0, "{:?}", found[0]);
        assert!((found[0].center[1] - 329.5).abs() < 10.0, "{:?}", found[0]);
        assert_eq!(found[0].size, 320.0);
        // Its table twice as far as `crop_depth`: the least crop is half as wide.
        let nearer = ProposalConfig {
            crop_depth: 0.4,
            ..segment
        };
        assert!((propose(&block, &nearer)[0].size - 160.0).abs() < 1e-3);
    }
}
