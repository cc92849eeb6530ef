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
    // Every pixel back-projected once (each is a neighbour of four others), as three planes:
    // a pixel's neighbours are then runs of each plane.
    let mut points = [vec![0.0f64; n], vec![0.0f64; n], vec![0.0f64; n]];
    for (i, &z) in d.iter().enumerate() {
        let p = k.deproject((i % w) as f64, (i / w) as f64, f64::from(z));
        for (plane, c) in points.iter_mut().zip(p) {
            plane[i] = c;
        }
    }
    let [px, py, pz] = &points;
    // The left, right, upper and lower neighbours of the interior pixels of row `r` (rows `r0`
    // above, `r1` below), `m` of them, in one plane.
    fn around(p: &[f64], [r0, r, r1, m]: [usize; 4]) -> [&[f64]; 4] {
        [
            &p[r..][..m],
            &p[r + 2..][..m],
            &p[r0 + 1..][..m],
            &p[r1 + 1..][..m],
        ]
    }
    let (nx, rest) = out.split_at_mut(n);
    let (ny, nz) = rest.split_at_mut(n);
    for y in 0..h {
        let (r0, r, r1) = (y.saturating_sub(1) * w, y * w, (y + 1).min(h - 1) * w);
        // The tangents of pixel `x` from its left/right (`a`, `b`) and upper/lower (`c`, `d`)
        // neighbours' indices; the borders with one-sided differences.
        let mut border = |x: usize, a: usize, b: usize, c: usize, d: usize| {
            let du = [px[b] - px[a], py[b] - py[a], pz[b] - pz[a]];
            let dv = [px[d] - px[c], py[d] - py[c], pz[d] - pz[c]];
            [nx[r + x], ny[r + x], nz[r + x]] = facing_normal(du, dv);
        };
        border(0, r, r + 1, r0, r1);
        border(w - 1, r + w - 2, r + w - 1, r0 + w - 1, r1 + w - 1);
        // In between, slices of one length, so the loop runs without bounds checks.
        let m = w - 2;
        let at = [r0, r, r1, m];
        let ([xl, xr, xu, xd], [yl, yr, yu, yd], [zl, zr, zu, zd]) =
            (around(px, at), around(py, at), around(pz, at));
        let (ox, oy, oz) = (
            &mut nx[r + 1..][..m],
            &mut ny[r + 1..][..m],
            &mut nz[r + 1..][..m],
        );
        for i in 0..m {
            let du = [xr[i] - xl[i], yr[i] - yl[i], zr[i] - zl[i]];
            let dv = [xd[i] - xu[i], yd[i] - yu[i], zd[i] - zu[i]];
            [ox[i], oy[i], oz[i]] = facing_normal(du, dv);
        }
    }
}

/// The unit normal of tangents `du`, `dv` turned to face the camera (Nz <= 0); straight at the
/// camera where they are degenerate.
#[inline(always)]
fn facing_normal(du: [f64; 3], dv: [f64; 3]) -> [f32; 3] {
    let nrm = [
        du[1] * dv[2] - du[2] * dv[1],
        du[2] * dv[0] - du[0] * dv[2],
        du[0] * dv[1] - du[1] * dv[0],
    ];
    let len = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
    let flip = if nrm[2] > 0.0 { -1.0 } else { 1.0 };
    let ok = len > 0.0 && len.is_finite();
    // One division for the three components.
    let scale = flip / len;
    let unit = nrm.map(|c| c * scale);
    if ok {
        unit.map(|c| c as f32)
    } else {
        [0.0, 0.0, -1.0]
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
