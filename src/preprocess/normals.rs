use super::PlanarImage;
use crate::frame::{DepthImage, Intrinsics};
use multiversion::multiversion;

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
/// Compiled also for AVX2 and AVX-512 (picked at run time): without fused multiply-adds, so the
/// numbers are the same on every CPU.
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
pub(super) fn surface_normals_into(d: &[f32], w: usize, h: usize, k: &Intrinsics, out: &mut [f32]) {
    let n = w * h;
    assert_eq!(d.len(), n, "a w x h depth image");
    assert_eq!(out.len(), 3 * n, "three planes of normals");
    if w < 2 || h < 2 {
        out[..2 * n].fill(0.0);
        out[2 * n..].fill(-1.0);
        return;
    }
    // A pixel (u, v) at depth z back-projects to (ax[u] z, ay[v] z, z), so the tangents come
    // straight from the neighbours' depths: no per-pixel division and no point planes.
    let ax: Vec<f64> = (0..w).map(|u| (u as f64 - k.cx) / k.fx).collect();
    let ay: Vec<f64> = (0..h).map(|v| (v as f64 - k.cy) / k.fy).collect();
    let (nx, rest) = out.split_at_mut(n);
    let (ny, nz) = rest.split_at_mut(n);
    for y in 0..h {
        // Rows above and below; one-sided at the top and bottom.
        let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let (above, row, below) = (&d[yu * w..][..w], &d[y * w..][..w], &d[yd * w..][..w]);
        let ays = [ay[yu], ay[y], ay[yd]];
        let (ox, oy, oz) = (
            &mut nx[y * w..][..w],
            &mut ny[y * w..][..w],
            &mut nz[y * w..][..w],
        );
        // The borders, pixel `x` from its left/right neighbours `l`, `r` in this row.
        let border = |x: usize, l: usize, r: usize| {
            pixel_normal(
                [row[l], row[r], above[x], below[x]],
                [ax[l], ax[r], ax[x]],
                ays,
            )
        };
        [ox[0], oy[0], oz[0]] = border(0, 0, 1);
        [ox[w - 1], oy[w - 1], oz[w - 1]] = border(w - 1, w - 2, w - 1);
        // In between, slices of one length, so the loop runs without bounds checks.
        let m = w - 2;
        let (zl, zr, zu, zd) = (&row[..m], &row[2..], &above[1..][..m], &below[1..][..m]);
        let (axl, axr, axc) = (&ax[..m], &ax[2..], &ax[1..][..m]);
        let (ox, oy, oz) = (&mut ox[1..][..m], &mut oy[1..][..m], &mut oz[1..][..m]);
        for i in 0..m {
            [ox[i], oy[i], oz[i]] =
                pixel_normal([zl[i], zr[i], zu[i], zd[i]], [axl[i], axr[i], axc[i]], ays);
        }
    }
}

/// A pixel's normal from the depths of its left, right, upper and lower neighbours, the
/// back-projection factors of its left, right and own columns, and of the rows above, its own
/// and below: the tangents are the differences of the neighbours' back-projected points.
#[inline(always)]
fn pixel_normal(
    [l, r, up, down]: [f32; 4],
    [ax_l, ax_r, ax_c]: [f64; 3],
    [ay_up, ay_row, ay_down]: [f64; 3],
) -> [f32; 3] {
    let (l, r, up, down) = (f64::from(l), f64::from(r), f64::from(up), f64::from(down));
    let du = [ax_r * r - ax_l * l, ay_row * (r - l), r - l];
    let dv = [ax_c * (down - up), ay_down * down - ay_up * up, down - up];
    facing_normal(du, dv)
}

/// The unit normal of tangents `du`, `dv` turned to face the camera (Nz <= 0); straight at the
/// camera where they are degenerate. The cross product in `f64` (tangents cancel), its length
/// and scaling in `f32`, the precision of the result (twice the lanes of `f64`).
#[inline(always)]
fn facing_normal(du: [f64; 3], dv: [f64; 3]) -> [f32; 3] {
    let nrm = [
        du[1] * dv[2] - du[2] * dv[1],
        du[2] * dv[0] - du[0] * dv[2],
        du[0] * dv[1] - du[1] * dv[0],
    ];
    let flip = if nrm[2] > 0.0 { -1.0 } else { 1.0 };
    let len2 = nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2];
    let ok = len2 > 0.0 && len2.is_finite();
    // Unit length in f32: the squared length fits f32 wherever the normal can be scaled (a
    // length outside f32's range is degenerate here anyway).
    let nrm = nrm.map(|c| c as f32);
    let scale = flip / (len2 as f32).sqrt();
    let unit = nrm.map(|c| c * scale);
    if ok && scale.is_finite() && scale != 0.0 {
        unit
    } else {
        [0.0, 0.0, -1.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    /// The normals straight from back-projected points (each pixel's neighbours deprojected with
    /// `Intrinsics::deproject`), as the factored tangents must reproduce.
    fn from_points(d: &DepthImage, k: &Intrinsics) -> Vec<[f32; 3]> {
        let (w, h) = (d.width() as i64, d.height() as i64);
        let p = |x: i64, y: i64| {
            let (x, y) = (x.clamp(0, w - 1), y.clamp(0, h - 1));
            k.deproject(
                x as f64,
                y as f64,
                f64::from(d.get_pixel(x as u32, y as u32).0[0]),
            )
        };
        let mut out = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let (l, r) = (p(x - 1, y), p(x + 1, y));
                let (u, dn) = (p(x, y - 1), p(x, y + 1));
                let du = [r[0] - l[0], r[1] - l[1], r[2] - l[2]];
                let dv = [dn[0] - u[0], dn[1] - u[1], dn[2] - u[2]];
                out.push(facing_normal(du, dv));
            }
        }
        out
    }

    #[test]
    fn normals_match_those_of_back_projected_points() {
        let k = Intrinsics {
            fx: 520.0,
            fy: 515.0,
            cx: 14.5,
            cy: 9.0,
        };
        // A tilted, bumpy surface, with a step and a flat patch (degenerate only where flat
        // tangents meet the borders' one-sided differences).
        let d = DepthImage::from_fn(31, 19, |u, v| {
            let (x, y) = (f64::from(u), f64::from(v));
            let z = 0.7 + 0.01 * x + 0.004 * y + 0.003 * (0.9 * x).sin() * (1.3 * y).cos();
            Luma([(z + if u > 20 { 0.05 } else { 0.0 }) as f32])
        });
        let n = surface_normals(&d, &k);
        let (w, h) = (31, 19);
        for (i, e) in from_points(&d, &k).iter().enumerate() {
            let (x, y) = (i % w, i / w);
            for (c, e) in e.iter().enumerate() {
                let got = n.at(c, x, y);
                assert!(
                    (got - e).abs() < 1e-5,
                    "channel {c} at ({x}, {y}): {got} vs {e}"
                );
            }
        }
        assert_eq!(n.data.len(), 3 * w * h);
    }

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
