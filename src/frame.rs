//! The RGB-D frame every source turns into, and the pinhole camera model.

use crate::geometry::GraspRect;
use image::{ImageBuffer, Luma, RgbImage};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Depth in metres, one `f32` per pixel; holes are NaN.
pub type DepthImage = ImageBuffer<Luma<f32>, Vec<f32>>;

/// Whether a depth reading is a real distance: positive and finite (holes are NaN, zero or
/// infinite). Two comparisons, no classification, so that loops over frames vectorise.
#[inline(always)]
pub fn is_valid_depth(d: f32) -> bool {
    d > 0.0 && d < f32::INFINITY
}

#[derive(Debug, Error, PartialEq)]
pub enum FrameError {
    #[error("frame is empty ({width}x{height})")]
    Empty { width: u32, height: u32 },
    #[error("RGB is {rgb_w}x{rgb_h} but depth is {depth_w}x{depth_h}")]
    SizeMismatch {
        rgb_w: u32,
        rgb_h: u32,
        depth_w: u32,
        depth_h: u32,
    },
    #[error("depth has no valid pixel")]
    NoValidDepth,
    #[error("bad intrinsics: {0}")]
    BadIntrinsics(String),
}

/// Pinhole intrinsics of the camera (pixels), as in `sensor_msgs/CameraInfo`'s K matrix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The Kinect v1 colour camera that Cornell was recorded with (approximate, 640x480).
    pub const KINECT: Intrinsics = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };

    pub fn validate(&self) -> Result<(), FrameError> {
        let ok = [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0;
        if ok {
            Ok(())
        } else {
            Err(FrameError::BadIntrinsics(format!("{self:?}")))
        }
    }

    /// Pixel (u, v) at depth `z` (metres along the optical axis) -> point in the optical frame
    /// (x right, y down, z forward).
    pub fn deproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// Point in the optical frame -> pixel; `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        (p[2] > 0.0).then(|| {
            [
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            ]
        })
    }

    /// The intrinsics after cropping at (x0, y0) and scaling the crop by `scale`.
    pub fn cropped_scaled(&self, x0: f64, y0: f64, scale: f64) -> Self {
        Self {
            fx: self.fx * scale,
            fy: self.fy * scale,
            cx: (self.cx - x0) * scale,
            cy: (self.cy - y0) * scale,
        }
    }
}

/// A grasp in the camera's optical frame (x right, y down, z forward), metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspPose {
    /// Grasp centre on the surface seen at the rectangle's centre.
    pub position: [f64; 3],
    /// Rotation about the optical axis by the grasp angle, as a quaternion (x, y, z, w): the
    /// gripper's x axis runs along the opening, its z axis along the optical axis.
    pub orientation: [f64; 4],
    /// Gripper opening in metres at that depth.
    pub opening_m: f64,
    /// Plate length in metres at that depth.
    pub plate_m: f64,
}

/// One RGB-D frame: colour, registered depth in metres (NaN holes), optional intrinsics.
#[derive(Debug, Clone)]
pub struct RgbdFrame {
    pub rgb: RgbImage,
    pub depth: DepthImage,
    pub intrinsics: Option<Intrinsics>,
}

impl RgbdFrame {
    /// A checked frame: non-empty, RGB and depth of one size, at least one finite depth pixel.
    pub fn new(
        rgb: RgbImage,
        depth: DepthImage,
        intrinsics: Option<Intrinsics>,
    ) -> Result<Self, FrameError> {
        Self::checked(rgb, depth, intrinsics, true)
    }

    /// A colour-only frame (no depth sensor, or every depth pixel a hole): depth is all holes,
    /// models see RGB alone and no grasp gets a 3D pose.
    pub fn rgb_only(rgb: RgbImage, intrinsics: Option<Intrinsics>) -> Result<Self, FrameError> {
        Self::new_or_rgb_only(rgb, None, intrinsics)
    }

    /// [`RgbdFrame::new`], but no depth image, or one of the right size without one valid pixel,
    /// makes a colour-only frame instead of an error.
    pub fn new_or_rgb_only(
        rgb: RgbImage,
        depth: Option<DepthImage>,
        intrinsics: Option<Intrinsics>,
    ) -> Result<Self, FrameError> {
        let (w, h) = rgb.dimensions();
        let depth = depth.unwrap_or_else(|| DepthImage::from_pixel(w, h, Luma([f32::NAN])));
        Self::checked(rgb, depth, intrinsics, false)
    }

    /// The checks of [`RgbdFrame::new`], the valid-depth one only when `depth_required`.
    fn checked(
        rgb: RgbImage,
        depth: DepthImage,
        intrinsics: Option<Intrinsics>,
        depth_required: bool,
    ) -> Result<Self, FrameError> {
        let (w, h) = rgb.dimensions();
        if w == 0 || h == 0 {
            return Err(FrameError::Empty {
                width: w,
                height: h,
            });
        }
        if depth.dimensions() != (w, h) {
            return Err(FrameError::SizeMismatch {
                rgb_w: w,
                rgb_h: h,
                depth_w: depth.width(),
                depth_h: depth.height(),
            });
        }
        let frame = Self {
            rgb,
            depth,
            intrinsics,
        };
        if depth_required && !frame.has_depth() {
            return Err(FrameError::NoValidDepth);
        }
        if let Some(k) = &frame.intrinsics {
            k.validate()?;
        }
        Ok(frame)
    }

    /// Whether any depth pixel is valid (else the frame is colour only).
    pub fn has_depth(&self) -> bool {
        self.depth.as_raw().iter().any(|&d| is_valid_depth(d))
    }

    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    pub fn height(&self) -> u32 {
        self.rgb.height()
    }

    /// Median of the valid depths within `radius` pixels of (x, y): robust to holes and to the
    /// odd outlier at an edge. `None` when the window holds no valid depth.
    pub fn depth_near(&self, x: f64, y: f64, radius: u32) -> Option<f32> {
        let (w, h) = self.depth.dimensions();
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        let r = i64::from(radius);
        let mut values: Vec<f32> = Vec::new();
        for yy in (cy - r).max(0)..=(cy + r).min(i64::from(h) - 1) {
            for xx in (cx - r).max(0)..=(cx + r).min(i64::from(w) - 1) {
                let d = self.depth.get_pixel(xx as u32, yy as u32).0[0];
                if is_valid_depth(d) {
                    values.push(d);
                }
            }
        }
        if values.is_empty() {
            return None;
        }
        let mid = values.len() / 2;
        Some(*values.select_nth_unstable_by(mid, f32::total_cmp).1)
    }

    /// The 3D grasp of a rectangle: depth near its centre through the intrinsics gives the
    /// position, the grasp angle about the optical axis the orientation, and the same projection
    /// the opening and plate in metres. `None` without intrinsics or valid depth nearby.
    pub fn grasp_pose(&self, rect: &GraspRect) -> Option<GraspPose> {
        let k = self.intrinsics?;
        let radius = (rect.width.min(rect.height) / 4.0).clamp(2.0, 15.0) as u32;
        let z = f64::from(self.depth_near(rect.x, rect.y, radius)?);
        let (s, c) = (rect.angle / 2.0).sin_cos();
        Some(GraspPose {
            position: k.deproject(rect.x, rect.y, z),
            orientation: [0.0, 0.0, s, c],
            opening_m: rect.width * z / k.fx,
            plate_m: rect.height * z / k.fy,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_deproject() {
        let k = Intrinsics::KINECT;
        let p = k.deproject(100.0, 400.0, 0.7);
        let uv = k.project(p).unwrap();
        assert!((uv[0] - 100.0).abs() < 1e-9 && (uv[1] - 400.0).abs() < 1e-9);
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
    }

    #[test]
    fn grasp_pose_at_the_table() {
        let mut depth = DepthImage::from_pixel(640, 480, Luma([0.8]));
        depth.put_pixel(320, 240, Luma([f32::NAN]));
        let frame =
            RgbdFrame::new(RgbImage::new(640, 480), depth, Some(Intrinsics::KINECT)).unwrap();
        let r = GraspRect::new(320.0, 240.0, 52.5, 21.0, std::f64::consts::FRAC_PI_2);
        let p = frame.grasp_pose(&r).unwrap();
        assert!((p.position[2] - 0.8).abs() < 1e-6 && p.position[0].abs() < 1e-3);
        assert!((p.opening_m - 0.08).abs() < 1e-6);
        let half = std::f64::consts::FRAC_PI_4;
        assert!(
            (p.orientation[2] - half.sin()).abs() < 1e-9
                && (p.orientation[3] - half.cos()).abs() < 1e-9
        );
        let no_k = RgbdFrame {
            intrinsics: None,
            ..frame
        };
        assert!(no_k.grasp_pose(&r).is_none());
    }

    #[test]
    fn bad_frames_are_refused() {
        let rgb = RgbImage::new(4, 3);
        let nan = DepthImage::from_pixel(4, 3, Luma([f32::NAN]));
        assert_eq!(
            RgbdFrame::new(rgb.clone(), nan, None).unwrap_err(),
            FrameError::NoValidDepth
        );
        let small = DepthImage::from_pixel(2, 3, Luma([1.0]));
        assert!(matches!(
            RgbdFrame::new(rgb.clone(), small, None),
            Err(FrameError::SizeMismatch { .. })
        ));
        let empty = RgbdFrame::new(RgbImage::new(0, 0), DepthImage::new(0, 0), None);
        assert!(matches!(empty, Err(FrameError::Empty { .. })));
        let good = DepthImage::from_pixel(4, 3, Luma([0.7]));
        assert!(RgbdFrame::new(rgb.clone(), good, Some(Intrinsics::KINECT)).is_ok());
        assert!(matches!(
            RgbdFrame::rgb_only(RgbImage::new(0, 3), None),
            Err(FrameError::Empty { .. })
        ));
    }

    #[test]
    fn colour_only_frames_have_no_depth_and_no_pose() {
        let holes = DepthImage::from_pixel(4, 3, Luma([f32::NAN]));
        let frame =
            RgbdFrame::new_or_rgb_only(RgbImage::new(4, 3), Some(holes), Some(Intrinsics::KINECT))
                .unwrap();
        assert!(!frame.has_depth());
        let r = GraspRect::new(2.0, 1.0, 2.0, 1.0, 0.0);
        assert!(frame.grasp_pose(&r).is_none());
        let wrong_size = DepthImage::from_pixel(2, 3, Luma([f32::NAN]));
        assert!(matches!(
            RgbdFrame::new_or_rgb_only(RgbImage::new(4, 3), Some(wrong_size), None),
            Err(FrameError::SizeMismatch { .. })
        ));
        let with_depth = DepthImage::from_pixel(4, 3, Luma([0.7]));
        assert!(
            RgbdFrame::new_or_rgb_only(RgbImage::new(4, 3), Some(with_depth), None)
                .unwrap()
                .has_depth()
        );
    }
}
