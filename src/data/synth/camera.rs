//! The synthetic Kinect: a pinhole camera with Cornell's intrinsics, posed above the table.
//!
//! World frame: the table top is z = 0, z up. Camera frame: the optical frame of `frame.rs` (x right,
//! y down, z forward), so pixels, depths and rectangles mean what they mean for real frames.

use crate::frame::Intrinsics;
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

type V3 = Vector3<f64>;

pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 480;

#[derive(Debug, Clone)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    /// Centre of projection, world frame.
    pub position: V3,
    /// Columns are the camera's x, y, z axes in the world frame.
    pub axes: Matrix3<f64>,
}

impl Camera {
    /// A camera `distance` metres from `target` along its optical axis, the axis `tilt` radians from
    /// straight down, leaning towards `heading` (the direction, in the table plane, that image-up
    /// points to), turned by `roll` about the optical axis.
    pub fn looking_at(target: V3, distance: f64, tilt: f64, heading: f64, roll: f64) -> Self {
        let h = V3::new(heading.cos(), heading.sin(), 0.0);
        let up = V3::z();
        let forward = h * tilt.sin() - up * tilt.cos();
        // Image down points back towards the camera's foot on a tilted view.
        let down = -(h * tilt.cos() + up * tilt.sin());
        let right = down.cross(&forward);
        let spin = Rotation3::from_axis_angle(&Unit::new_normalize(forward), roll);
        let axes = Matrix3::from_columns(&[spin * right, spin * down, forward]);
        Self {
            intrinsics: Intrinsics::KINECT,
            position: target - forward * distance,
            axes,
        }
    }

    /// World direction of the ray through pixel (u, v), scaled so that the ray parameter is depth
    /// along the optical axis.
    pub fn ray(&self, u: f64, v: f64) -> V3 {
        let k = &self.intrinsics;
        self.axes * V3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0)
    }

    /// World point -> camera optical frame.
    pub fn to_camera(&self, p: &V3) -> V3 {
        self.axes.transpose() * (p - self.position)
    }

    /// World point -> pixel; `None` behind the camera.
    pub fn project(&self, p: &V3) -> Option<[f64; 2]> {
        let c = self.to_camera(p);
        (c.z > 1e-6)
            .then(|| self.intrinsics.project([c.x, c.y, c.z]))
            .flatten()
    }

    /// Where the ray through pixel (u, v) meets the plane z = `height`, if in front of the camera.
    pub fn on_plane(&self, u: f64, v: f64, height: f64) -> Option<V3> {
        let d = self.ray(u, v);
        if d.z.abs() < 1e-12 {
            return None;
        }
        let t = (height - self.position.z) / d.z;
        (t > 0.0).then(|| self.position + d * t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_projects_to_the_principal_point() {
        let cam = Camera::looking_at(V3::new(0.1, -0.2, 0.0), 1.0, 0.7, 0.4, 0.05);
        let [u, v] = cam.project(&V3::new(0.1, -0.2, 0.0)).unwrap();
        assert!((u - 319.5).abs() < 1e-9 && (v - 239.5).abs() < 1e-9);
        assert!((cam.to_camera(&V3::new(0.1, -0.2, 0.0)).z - 1.0).abs() < 1e-12);
        // A right-handed frame with y down: image down points away from the heading.
        assert!((cam.axes.determinant() - 1.0).abs() < 1e-9);
        let far = cam.project(&V3::new(
            0.1 + 0.4f64.cos() * 0.2,
            -0.2 + 0.4f64.sin() * 0.2,
            0.0,
        ));
        assert!(far.unwrap()[1] < 239.5);
        let p = cam.on_plane(100.0, 400.0, 0.0).unwrap();
        let back = cam.project(&p).unwrap();
        assert!((back[0] - 100.0).abs() < 1e-6 && (back[1] - 400.0).abs() < 1e-6);
        let d = cam.ray(100.0, 400.0);
        assert!((cam.to_camera(&(cam.position + d * 0.9)).z - 0.9).abs() < 1e-12);
    }
}
