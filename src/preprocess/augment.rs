use super::{ChannelStats, CropWarp, PlanarImage, PreparedFrame, StatsError};
use crate::geometry::GraspRect;
use rand::seq::SliceRandom;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The first paper's on-line augmentation (section III-C), defaults as published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Rotation drawn from U(-max, max), degrees.
    pub max_rotation_deg: f64,
    /// Side of the square crop taken around the image centre, source pixels.
    pub crop_size: f64,
    /// Largest shift of the crop from the image centre in x and in y, source pixels.
    pub max_shift: f64,
    /// Side of the network input after the bilinear resize.
    pub output_size: u32,
    /// Brightness, contrast and saturation blends drawn from U(lo, hi).
    pub jitter: [f32; 2],
    /// Standard deviation of the Fancy-PCA coefficients.
    pub pca_std: f32,
    /// The crop's side times a factor drawn log-uniformly from `[lo, hi]`: objects seen nearer
    /// (below 1) or farther (above 1) than the camera put them. `[1, 1]`, the paper's fixed
    /// crop, by default.
    pub scale: [f64; 2],
    /// Each colour channel times its own gain from U(1 - tint, 1 + tint): light of another
    /// colour. 0 (off) by default.
    pub tint: f32,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            max_rotation_deg: 15.0,
            crop_size: 320.0,
            max_shift: 50.0,
            output_size: 224,
            jitter: [0.6, 1.4],
            pca_std: 0.1,
            scale: [1.0, 1.0],
            tint: 0.0,
        }
    }
}

impl AugmentConfig {
    /// No randomness: the centre crop at inference.
    pub fn none(crop_size: f64, output_size: u32) -> Self {
        Self {
            max_rotation_deg: 0.0,
            crop_size,
            max_shift: 0.0,
            output_size,
            jitter: [1.0, 1.0],
            pca_std: 0.0,
            scale: [1.0, 1.0],
            tint: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), AugmentError> {
        let ok = self.max_rotation_deg.is_finite()
            && self.max_rotation_deg >= 0.0
            && self.crop_size.is_finite()
            && self.crop_size > 0.0
            && self.max_shift.is_finite()
            && self.max_shift >= 0.0
            && self.output_size > 0
            && self.jitter.iter().all(|j| j.is_finite() && *j >= 0.0)
            && self.jitter[0] <= self.jitter[1]
            && self.pca_std.is_finite()
            && self.pca_std >= 0.0
            && self.scale.iter().all(|s| s.is_finite() && *s > 0.0)
            && self.scale[0] <= self.scale[1]
            && self.tint.is_finite()
            && (0.0..1.0).contains(&self.tint);
        if ok {
            Ok(())
        } else {
            Err(AugmentError::Settings(Box::new(self.clone())))
        }
    }
}

/// Augmentation settings or input statistics an [`Augmenter`] cannot use.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AugmentError {
    #[error("invalid augmentation settings: {0:?}")]
    Settings(Box<AugmentConfig>),
    #[error(transparent)]
    Stats(#[from] StatsError),
}

/// One augmented training input and its rectangles in input pixels.
#[derive(Debug, Clone)]
pub struct Augmented {
    pub input: PlanarImage,
    pub rects: Vec<GraspRect>,
    pub warp: CropWarp,
}

/// Applies, in the paper's order: rotation, shifted centre crop, bilinear resize (one warp, so the
/// pixels are resampled once), colour jitter on RGB, then standardisation of all seven channels and
/// Fancy-PCA lighting on all of them. The paper lists standardisation first; it is linear, so doing
/// it after the warp is the same, and after the jitter keeps the jitter in colour units.
#[derive(Debug, Clone)]
pub struct Augmenter {
    config: AugmentConfig,
    stats: ChannelStats,
}

impl Augmenter {
    pub fn new(config: AugmentConfig, stats: ChannelStats) -> Result<Self, AugmentError> {
        config.validate()?;
        stats.validate()?;
        Ok(Self { config, stats })
    }

    pub fn config(&self) -> &AugmentConfig {
        &self.config
    }

    /// Draws the geometric part for a `width` x `height` frame, around its centre.
    pub fn sample_warp(&self, width: u32, height: u32, rng: &mut impl Rng) -> CropWarp {
        let centre = [
            (f64::from(width) - 1.0) / 2.0,
            (f64::from(height) - 1.0) / 2.0,
        ];
        let view = CropWarp::crop(centre, self.config.crop_size, self.config.output_size);
        self.sample_warp_in(&view, rng)
    }

    /// Draws the geometric part around `view`, the square a frame is seen through unaugmented
    /// (its centre crop, or the whole image of a set that is already cropped): turned about the
    /// view's centre and shifted, the shift scaled by `view.size / crop_size`, so that a view of
    /// another size is augmented in proportion.
    pub fn sample_warp_in(&self, view: &CropWarp, rng: &mut impl Rng) -> CropWarp {
        let c = &self.config;
        let uniform = |rng: &mut dyn rand::RngCore, max: f64| {
            if max > 0.0 {
                rng.random_range(-max..=max)
            } else {
                0.0
            }
        };
        let angle = uniform(rng, c.max_rotation_deg).to_radians();
        let scale = view.size / c.crop_size;
        let shift = [
            uniform(rng, c.max_shift) * scale,
            uniform(rng, c.max_shift) * scale,
        ];
        // Drawn last and only when on, so that recipes without it see the same draws as before.
        let [lo, hi] = c.scale;
        let zoom = if hi > lo {
            rng.random_range(lo.ln()..=hi.ln()).exp()
        } else {
            lo
        };
        // Turn the image about the view's centre, then crop around centre + shift: the crop's
        // centre comes from the shift turned back into the source.
        let o = view.center;
        let (sin, cos) = angle.sin_cos();
        CropWarp {
            center: [
                o[0] + cos * shift[0] + sin * shift[1],
                o[1] - sin * shift[0] + cos * shift[1],
            ],
            size: view.size * zoom,
            angle,
            output: c.output_size,
        }
    }

    /// One augmented sample around the frame's centre crop (see [`Augmenter::augment_in`]).
    pub fn augment(
        &self,
        frame: &PreparedFrame<'_>,
        rects: &[GraspRect],
        rng: &mut impl Rng,
    ) -> Augmented {
        let warp = self.sample_warp(frame.width(), frame.height(), rng);
        self.augment_with(frame, rects, warp, rng)
    }

    /// One augmented sample around `view`. Rectangles whose centre leaves the input are dropped;
    /// a frame without depth gets its depth channels blanked.
    pub fn augment_in(
        &self,
        frame: &PreparedFrame<'_>,
        rects: &[GraspRect],
        view: &CropWarp,
        rng: &mut impl Rng,
    ) -> Augmented {
        let warp = self.sample_warp_in(view, rng);
        self.augment_with(frame, rects, warp, rng)
    }

    fn augment_with(
        &self,
        frame: &PreparedFrame<'_>,
        rects: &[GraspRect],
        warp: CropWarp,
        rng: &mut impl Rng,
    ) -> Augmented {
        let mut input = frame.warp(&warp);
        self.jitter_colour(&mut input, rng);
        self.stats.standardise(&mut input);
        if self.config.pca_std > 0.0 {
            let normal = Normal::new(0.0, self.config.pca_std).expect("validated std");
            let alphas: Vec<f32> = (0..self.stats.channels())
                .map(|_| normal.sample(rng))
                .collect();
            self.stats.add_pca_lighting(&mut input, &alphas);
        }
        if !frame.has_depth() {
            super::blank_depth_channels(&mut input);
        }
        let n = f64::from(warp.output);
        let rects = rects
            .iter()
            .map(|r| warp.rect_to_output(r))
            .filter(|r| (0.0..n).contains(&r.x) && (0.0..n).contains(&r.y))
            .collect();
        Augmented { input, rects, warp }
    }

    /// Brightness, contrast and saturation blends in random order, as fb.resnet.torch does, then
    /// the tint's per-channel gains.
    fn jitter_colour(&self, input: &mut PlanarImage, rng: &mut impl Rng) {
        self.blend_colour(input, rng);
        let tint = self.config.tint;
        if tint > 0.0 {
            let n = input.width * input.height;
            for plane in input.data[..3 * n].chunks_exact_mut(n.max(1)) {
                let gain: f32 = rng.random_range(1.0 - tint..=1.0 + tint);
                plane
                    .iter_mut()
                    .for_each(|v| *v = (*v * gain).clamp(0.0, 1.0));
            }
        }
    }

    fn blend_colour(&self, input: &mut PlanarImage, rng: &mut impl Rng) {
        let [lo, hi] = self.config.jitter;
        if lo == 1.0 && hi == 1.0 {
            return;
        }
        let mut order = [0u8, 1, 2];
        order.shuffle(rng);
        let n = input.width * input.height;
        let (rgb, _) = input.data.split_at_mut(3 * n);
        for op in order {
            let alpha: f32 = if hi > lo {
                rng.random_range(lo..=hi)
            } else {
                lo
            };
            let gray = |rgb: &[f32], i: usize| {
                0.299 * rgb[i] + 0.587 * rgb[n + i] + 0.114 * rgb[2 * n + i]
            };
            match op {
                0 => rgb.iter_mut().for_each(|v| *v *= alpha),
                1 => {
                    let mean = (0..n).map(|i| gray(rgb, i)).sum::<f32>() / n.max(1) as f32;
                    rgb.iter_mut().for_each(|v| *v = mean + alpha * (*v - mean));
                }
                _ => {
                    for i in 0..n {
                        let g = gray(rgb, i);
                        for c in 0..3 {
                            let v = &mut rgb[c * n + i];
                            *v = g + alpha * (*v - g);
                        }
                    }
                }
            }
            rgb.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{DepthImage, Intrinsics, RgbdFrame};
    use image::{Luma, Rgb, RgbImage};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A gray frame with one red rectangle painted where it is labelled.
    fn labelled_frame() -> (RgbdFrame, GraspRect) {
        let rect = GraspRect::new(340.0, 220.0, 90.0, 40.0, 0.6);
        let corners = rect.corners();
        let inside = |x: f64, y: f64| {
            // Inside a convex quad: same side of all four edges.
            (0..4).all(|i| {
                let a = corners[i];
                let b = corners[(i + 1) % 4];
                (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]) >= 0.0
            })
        };
        let rgb = RgbImage::from_fn(640, 480, |x, y| {
            if inside(f64::from(x), f64::from(y)) {
                Rgb([255, 0, 0])
            } else {
                Rgb([90, 90, 90])
            }
        });
        let depth = DepthImage::from_pixel(640, 480, Luma([0.7]));
        let frame = RgbdFrame::new(rgb, depth, Some(Intrinsics::KINECT)).unwrap();
        (frame, rect)
    }

    #[test]
    fn labels_stay_on_the_pixels_they_labelled() {
        let (frame, rect) = labelled_frame();
        let frame = PreparedFrame::new(&frame);
        let geometric_only = AugmentConfig {
            jitter: [1.0, 1.0],
            pca_std: 0.0,
            ..AugmentConfig::default()
        };
        let aug = Augmenter::new(geometric_only, ChannelStats::identity(7)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let out = aug.augment(&frame, &[rect], &mut rng);
            assert_eq!(out.rects.len(), 1);
            let r = out.rects[0];
            let red = |x: f64, y: f64| {
                let (xi, yi) = (x.round() as usize, y.round() as usize);
                out.input.at(0, xi, yi) > 0.9 && out.input.at(1, xi, yi) < 0.1
            };
            // Points well inside the moved rectangle are red, points well outside are not.
            let (sin, cos) = r.angle.sin_cos();
            for (a, b) in [(0.0, 0.0), (0.4, 0.3), (-0.4, -0.3), (0.4, -0.3)] {
                let x = r.x + a * r.width * cos - b * r.height * sin;
                let y = r.y + a * r.width * sin + b * r.height * cos;
                assert!(
                    red(x, y),
                    "inside point ({x:.1}, {y:.1}) of {r:?} is not red"
                );
            }
            for (a, b) in [(0.65, 0.0), (-0.65, 0.0), (0.0, 0.8), (0.0, -0.8)] {
                let x = r.x + a * r.width * cos - b * r.height * sin;
                let y = r.y + a * r.width * sin + b * r.height * cos;
                assert!(!red(x, y), "outside point ({x:.1}, {y:.1}) of {r:?} is red");
            }
            assert!((r.width - rect.width * 224.0 / 320.0).abs() < 1e-6);
        }
    }

    #[test]
    fn seeded_and_reproducible() {
        let (frame, rect) = labelled_frame();
        let frame = PreparedFrame::new(&frame);
        let stats = ChannelStats {
            pca_eigenvalues: vec![1.0; 7],
            ..ChannelStats::identity(7)
        };
        let aug = Augmenter::new(AugmentConfig::default(), stats).unwrap();
        let a = aug.augment(&frame, &[rect], &mut ChaCha8Rng::seed_from_u64(9));
        let b = aug.augment(&frame, &[rect], &mut ChaCha8Rng::seed_from_u64(9));
        let c = aug.augment(&frame, &[rect], &mut ChaCha8Rng::seed_from_u64(10));
        assert_eq!(a.input, b.input);
        assert_eq!(a.rects, b.rects);
        assert_ne!(a.input, c.input);
        assert_eq!(a.input.width, 224);
    }

    #[test]
    fn rotation_and_shift_stay_in_range() {
        let aug = Augmenter::new(AugmentConfig::default(), ChannelStats::identity(7)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let w = aug.sample_warp(640, 480, &mut rng);
            assert!(w.angle.abs() <= 15f64.to_radians() + 1e-12);
            let d = (w.center[0] - 319.5).hypot(w.center[1] - 239.5);
            assert!(d <= 50.0 * 2f64.sqrt() + 1e-9);
        }
        for bad in [
            AugmentConfig {
                jitter: [1.4, 0.6],
                ..AugmentConfig::default()
            },
            AugmentConfig {
                scale: [0.0, 1.2],
                ..AugmentConfig::default()
            },
            AugmentConfig {
                scale: [1.2, 0.8],
                ..AugmentConfig::default()
            },
            AugmentConfig {
                tint: 1.0,
                ..AugmentConfig::default()
            },
            AugmentConfig {
                tint: -0.1,
                ..AugmentConfig::default()
            },
        ] {
            assert!(
                Augmenter::new(bad.clone(), ChannelStats::identity(7)).is_err(),
                "{bad:?} was accepted"
            );
        }
    }

    #[test]
    fn zoomed_crops_keep_labels_on_their_pixels_and_their_size_in_range() {
        let (frame, rect) = labelled_frame();
        let frame = PreparedFrame::new(&frame);
        let zoomed = AugmentConfig {
            max_rotation_deg: 0.0,
            max_shift: 0.0,
            jitter: [1.0, 1.0],
            pca_std: 0.0,
            scale: [0.8, 1.25],
            ..AugmentConfig::default()
        };
        let aug = Augmenter::new(zoomed, ChannelStats::identity(7)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (mut smallest, mut largest) = (f64::MAX, 0.0f64);
        for _ in 0..100 {
            let out = aug.augment(&frame, &[rect], &mut rng);
            let zoom = out.warp.size / 320.0;
            assert!((0.8 - 1e-9..=1.25 + 1e-9).contains(&zoom), "zoom {zoom}");
            (smallest, largest) = (smallest.min(zoom), largest.max(zoom));
            let r = out.rects[0];
            assert!((r.width - rect.width * 224.0 / out.warp.size).abs() < 1e-6);
            // The moved rectangle's centre is still on the red paint.
            let (xi, yi) = (r.x.round() as usize, r.y.round() as usize);
            assert!(out.input.at(0, xi, yi) > 0.9 && out.input.at(1, xi, yi) < 0.1);
        }
        assert!(smallest < 0.85 && largest > 1.2, "{smallest}..{largest}");
    }

    #[test]
    fn tint_scales_each_colour_channel_by_its_own_gain_in_range() {
        let rgb = RgbImage::from_pixel(64, 48, Rgb([128, 128, 128]));
        let depth = DepthImage::from_pixel(64, 48, Luma([0.7]));
        let frame = RgbdFrame::new(rgb, depth, Some(Intrinsics::KINECT)).unwrap();
        let frame = PreparedFrame::new(&frame);
        let tinted = |tint: f32| AugmentConfig {
            crop_size: 48.0,
            output_size: 16,
            max_rotation_deg: 0.0,
            max_shift: 0.0,
            jitter: [1.0, 1.0],
            pca_std: 0.0,
            tint,
            ..AugmentConfig::default()
        };
        let gray = 128.0 / 255.0;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let plain = Augmenter::new(tinted(0.0), ChannelStats::identity(7)).unwrap();
        let out = plain.augment(&frame, &[], &mut rng);
        assert!(out.input.data[..3 * 256]
            .iter()
            .all(|v| (v - gray).abs() < 1e-6));
        let aug = Augmenter::new(tinted(0.3), ChannelStats::identity(7)).unwrap();
        let mut spread = 0.0f32;
        for _ in 0..50 {
            let out = aug.augment(&frame, &[], &mut rng);
            let gains: Vec<f32> = (0..3).map(|c| out.input.at(c, 8, 8) / gray).collect();
            for (c, g) in gains.iter().enumerate() {
                assert!((0.7 - 1e-4..=1.3 + 1e-4).contains(g), "gain {g}");
                // One gain over the whole channel.
                assert!((out.input.at(c, 0, 0) - out.input.at(c, 15, 15)).abs() < 1e-6);
            }
            spread = spread.max(gains[0] - gains[2]).max(gains[2] - gains[0]);
        }
        assert!(
            spread > 0.2,
            "the channels never differed by more than {spread}"
        );
    }
}
