//! Pictures of grasps: rectangles drawn over a frame, the opening edges in one colour and the plates
//! in another, as in the first paper's Figure 1.

use crate::frame::DepthImage;
use crate::geometry::GraspRect;
use image::{GrayImage, Luma, Rgb, RgbImage};
use imageproc::drawing::{draw_line_segment_mut, draw_polygon_mut};
use imageproc::point::Point;

/// Colours of one drawn rectangle.
#[derive(Debug, Clone, Copy)]
pub struct RectStyle {
    /// Edges along the gripper opening (corner 1 -> 2 and 3 -> 4).
    pub opening: Rgb<u8>,
    /// The plates (corner 2 -> 3 and 4 -> 1).
    pub plates: Rgb<u8>,
    pub thickness: u32,
}

impl RectStyle {
    /// Ground truth and best predictions: red opening, blue plates.
    pub const POSITIVE: RectStyle = RectStyle {
        opening: Rgb([230, 30, 30]),
        plates: Rgb([30, 60, 230]),
        thickness: 2,
    };
    /// Negative labels and lesser predictions: thin grey and yellow.
    pub const NEGATIVE: RectStyle = RectStyle {
        opening: Rgb([160, 160, 160]),
        plates: Rgb([220, 200, 40]),
        thickness: 1,
    };
}

fn thick_line(img: &mut RgbImage, a: [f64; 2], b: [f64; 2], colour: Rgb<u8>, thickness: u32) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy).max(1e-9);
    let (nx, ny) = (-dy / len, dx / len);
    let t = thickness.max(1) as i32;
    for k in 0..t {
        let off = f64::from(k) - f64::from(t - 1) / 2.0;
        let p = ((a[0] + nx * off) as f32, (a[1] + ny * off) as f32);
        let q = ((b[0] + nx * off) as f32, (b[1] + ny * off) as f32);
        draw_line_segment_mut(img, p, q, colour);
    }
}

/// Fills `rect` with `value` in a grey mask (an affordance mask, a training target); one that is
/// not valid, or whose first and last corners round to one pixel, is left out.
pub fn fill_rect(mask: &mut GrayImage, rect: &GraspRect, value: u8) {
    let Some(corners) = rect.drawable_corners(mask.width(), mask.height()) else {
        return;
    };
    let points: Vec<Point<i32>> = corners
        .iter()
        .map(|p| Point::new(p[0].round() as i32, p[1].round() as i32))
        .collect();
    if points.first() != points.last() {
        draw_polygon_mut(mask, &points, Luma([value]));
    }
}

/// Draws `rect` onto `img` in place.
pub fn draw_rect(img: &mut RgbImage, rect: &GraspRect, style: RectStyle) {
    let Some(c) = rect.drawable_corners(img.width(), img.height()) else {
        return;
    };
    thick_line(img, c[0], c[1], style.opening, style.thickness);
    thick_line(img, c[2], c[3], style.opening, style.thickness);
    thick_line(img, c[1], c[2], style.plates, style.thickness + 1);
    thick_line(img, c[3], c[0], style.plates, style.thickness + 1);
}

/// Depth as a grey picture (near is bright), holes black, scaled between the 2nd and 98th percentile.
pub fn depth_picture(depth: &DepthImage) -> RgbImage {
    let mut valid: Vec<f32> = depth
        .as_raw()
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .collect();
    valid.sort_by(f32::total_cmp);
    let pick = |q: f64| {
        valid
            .get(((valid.len().saturating_sub(1)) as f64 * q) as usize)
            .copied()
    };
    let (lo, hi) = (pick(0.02).unwrap_or(0.0), pick(0.98).unwrap_or(1.0));
    let span = (hi - lo).max(1e-6);
    RgbImage::from_fn(depth.width(), depth.height(), |x, y| {
        let d = depth.get_pixel(x, y).0[0];
        if d.is_finite() {
            let g = (255.0 * (1.0 - ((d - lo) / span).clamp(0.0, 1.0))) as u8;
            Rgb([g, g, g])
        } else {
            Rgb([0, 0, 0])
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opening_and_plates_get_their_colours() {
        let mut img = RgbImage::new(100, 100);
        let r = GraspRect::new(50.0, 50.0, 40.0, 20.0, 0.0);
        draw_rect(&mut img, &r, RectStyle::POSITIVE);
        // Opening edge runs along y = 40 (top), plates along x = 30 and x = 70.
        assert_eq!(*img.get_pixel(50, 40), RectStyle::POSITIVE.opening);
        assert_eq!(*img.get_pixel(70, 50), RectStyle::POSITIVE.plates);
        assert_eq!(*img.get_pixel(50, 50), Rgb([0, 0, 0]));
    }
}
