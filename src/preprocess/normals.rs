use super::PlanarImage;
use crate::frame::{DepthImage, Intrinsics};

/// Surface normals (Nx, Ny, Nz) in the camera's optical frame from hole-free depth: the cross
/// product of the central-difference tangents of the back-projected points, turned to face the
/// camera (Nz <= 0). Border pixels use one-sided differences.
pub fn surface_normals(depth: &DepthImage, k: &Intrinsics) -> PlanarImage {
    let (w, h) = (depth.width() as usize, depth.height() as usize);
    let mut out = PlanarImage::zeros(3, w, h);
    surface_normals_into(depth.as_raw(), w, h, k, &mut out.data);
    out
}

/// [`surface_normals`] of a `w x h` depth image into three planes (`out`, `3 * w * h`).
pub(super) fn surface_normals_into(d: &[f32], w: usize, h: usize, k: &Intrinsics, out: &mut [f32]) {
    let n = w * h;
    assert_eq!(out.len(), 3 * n, "three planes of normals");
    if w < 2 || h < 2 {
        out[..2 * n].fill(0.0);
        out[2 * n..].fill(-1.0);
        return;
    }
    // Every pixel back-projected once (each is a neighbour of four others).
    let mut points = Vec::with_capacity(n);
    for (y, row) in d.chunks_exact(w).enumerate() {
        points.extend(
            row.iter()
                .enumerate()
                .map(|(x, &z)| k.deproject(x as f64, y as f64, f64::from(z))),
        );
    }
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let (nx, rest) = out.split_at_mut(n);
    let (ny, nz) = rest.split_at_mut(n);
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let du = sub(points[y * w + x1], points[y * w + x0]);
            let dv = sub(points[y1 * w + x], points[y0 * w + x]);
            let mut nrm = [
                du[1] * dv[2] - du[2] * dv[1],
                du[2] * dv[0] - du[0] * dv[2],
                du[0] * dv[1] - du[1] * dv[0],
            ];
            let len = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
            if len > 0.0 && len.is_finite() {
                let flip = if nrm[2] > 0.0 { -1.0 } else { 1.0 };
                nrm = nrm.map(|c| flip * c / len);
            } else {
                nrm = [0.0, 0.0, -1.0];
            }
            let i = y * w + x;
            nx[i] = nrm[0] as f32;
            ny[i] = nrm[1] as f32;
            nz[i] = nrm[2] as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    #[test]
    fn fronto_parallel_plane_faces_the_camera() {
        let d = DepthImage::from_pixel(20, 10, Luma([0.8]));
        let n = surface_normals(&d, &Intrinsics::KINECT);
        assert!((n.at(2, 5, 5) + 1.0).abs() < 1e-6);
        assert!(n.at(0, 5, 5).abs() < 1e-6);
    }

    #[test]
    fn tilted_plane_normal_matches_its_geometry() {
        // Plane z = 1 + 0.5 x (metres, optical frame): normal ~ (0.5, 0, -1) / |.|.
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 20.0,
            cy: 20.0,
        };
        let d = DepthImage::from_fn(41, 41, |u, _| {
            // Solve z = 1 + 0.5 * (u - cx) z / fx for z.
            let a = (u as f64 - k.cx) / k.fx;
            Luma([(1.0 / (1.0 - 0.5 * a)) as f32])
        });
        let n = surface_normals(&d, &k);
        let expect = [0.5 / 1.25f64.sqrt(), 0.0, -1.0 / 1.25f64.sqrt()];
        for (c, e) in expect.iter().enumerate() {
            assert!((f64::from(n.at(c, 20, 20)) - e).abs() < 1e-3, "channel {c}");
        }
    }
}
