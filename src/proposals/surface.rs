//! A support surface in inverse depth over the pixel grid, shared by the object segmenter and
//! the grasp refinement.
//!
//! A plane seen by a pinhole camera has an inverse depth linear in the pixel coordinates, so a
//! table is fitted without intrinsics; quadratic terms take up the bow a real sensor's depth
//! (or a range image converted with the wrong focal length) bends a flat table into.

/// `1/z = c0 + c1 s + c2 t + c3 s² + c4 t² + c5 s t` with `(s, t) = (u, v) / scale`; a plane has
/// the quadratic terms 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    c: [f64; 6],
    scale: f64,
}

/// One depth sample of a fit: normalised pixel coordinates and inverse depth.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub s: f64,
    pub t: f64,
    pub w: f64,
}

impl Sample {
    /// Pixel (u, v) with depth `z` metres, coordinates divided by `scale`.
    pub fn at(u: f64, v: f64, z: f64, scale: f64) -> Self {
        Self {
            s: u / scale,
            t: v / scale,
            w: 1.0 / z,
        }
    }
}

/// Fewest samples a least-squares fit takes: a plane, the quadratic surface.
const PLANE_SAMPLES: usize = 12;
const QUADRATIC_SAMPLES: usize = 24;

/// The least-squares normal equations `AᵀA x = Aᵀb` of rows `(a, b)`, and how many rows there were.
fn normal_equations<const N: usize>(
    rows: impl Iterator<Item = ([f64; N], f64)>,
) -> ([[f64; N]; N], [f64; N], usize) {
    let mut ata = [[0.0; N]; N];
    let mut atb = [0.0; N];
    let mut n = 0;
    for (a, b) in rows {
        for i in 0..N {
            for j in 0..N {
                ata[i][j] += a[i] * a[j];
            }
            atb[i] += a[i] * b;
        }
        n += 1;
    }
    (ata, atb, n)
}

impl Surface {
    fn terms(s: f64, t: f64) -> [f64; 6] {
        [1.0, s, t, s * s, t * t, s * t]
    }

    fn finite(c: [f64; 6], scale: f64) -> Option<Self> {
        c.iter().all(|v| v.is_finite()).then_some(Self { c, scale })
    }

    /// The plane through three samples.
    pub fn plane_through(p: [&Sample; 3], scale: f64) -> Option<Self> {
        let m = nalgebra::Matrix3::from_fn(|i, j| Self::terms(p[i].s, p[i].t)[j]);
        let w = nalgebra::Vector3::new(p[0].w, p[1].w, p[2].w);
        let x = m.lu().solve(&w)?;
        Self::finite([x[0], x[1], x[2], 0.0, 0.0, 0.0], scale)
    }

    /// The least-squares plane through `samples`, in coordinates centred on their mean (a small
    /// patch far from the origin stays well conditioned).
    pub fn fit_plane(samples: &[Sample], scale: f64) -> Option<Self> {
        if samples.len() < PLANE_SAMPLES {
            return None;
        }
        let n = samples.len() as f64;
        let ms = samples.iter().map(|q| q.s).sum::<f64>() / n;
        let mt = samples.iter().map(|q| q.t).sum::<f64>() / n;
        let (ata, atb, _) =
            normal_equations(samples.iter().map(|q| ([1.0, q.s - ms, q.t - mt], q.w)));
        let x = nalgebra::Matrix3::<f64>::from(ata)
            .lu()
            .solve(&nalgebra::Vector3::from(atb))?;
        Self::finite(
            [x[0] - x[1] * ms - x[2] * mt, x[1], x[2], 0.0, 0.0, 0.0],
            scale,
        )
    }

    /// The least-squares quadratic surface through `samples`.
    pub fn fit<'a>(samples: impl Iterator<Item = &'a Sample>, scale: f64) -> Option<Self> {
        let (ata, atb, n) = normal_equations(samples.map(|q| (Self::terms(q.s, q.t), q.w)));
        if n < QUADRATIC_SAMPLES {
            return None;
        }
        let x = nalgebra::Matrix6::<f64>::from(ata)
            .lu()
            .solve(&nalgebra::Vector6::from(atb))?;
        Self::finite([x[0], x[1], x[2], x[3], x[4], x[5]], scale)
    }

    /// Inverse depth at normalised coordinates (s, t).
    pub fn inverse(&self, s: f64, t: f64) -> f64 {
        let c = &self.c;
        c[0] + s * (c[1] + c[3] * s + c[5] * t) + t * (c[2] + c[4] * t)
    }

    /// How far `q` lies in front of the surface, in inverse depth (positive: nearer the camera).
    pub fn residual(&self, q: &Sample) -> f64 {
        q.w - self.inverse(q.s, q.t)
    }

    /// Depth of the surface under pixel (u, v), metres; `None` where it is behind the camera.
    pub fn depth_at(&self, u: f64, v: f64) -> Option<f64> {
        let inv = self.inverse(u / self.scale, v / self.scale);
        (inv > 1e-6).then(|| 1.0 / inv)
    }

    /// Whether `q` lies within `band` metres of the surface (to first order: a depth error dz is
    /// an inverse-depth error w² dz).
    pub fn holds(&self, q: &Sample, band: f64) -> bool {
        self.residual(q).abs() < band * q.w * q.w
    }

    /// Whether `q` lies within `band` metres of the surface, or within `noise_band` of it in
    /// inverse depth: a sensor whose noise grows as z² (structured light, stereo) has the same
    /// noise at every depth in inverse depth, so one band there fits the near and the far table.
    pub fn holds_within(&self, q: &Sample, band: f64, noise_band: f64) -> bool {
        self.residual(q).abs() < (band * q.w * q.w).max(noise_band)
    }
}

/// The deviation of Gaussian noise from its absolute deviations `off`: 1.4826 times their
/// (upper) median, which a few outliers (edges, other surfaces) do not move; `None` when empty.
/// Reorders `off`.
pub fn robust_deviation(off: &mut [f64]) -> Option<f64> {
    if off.is_empty() {
        return None;
    }
    let mid = off.len() / 2;
    Some(1.4826 * *off.select_nth_unstable_by(mid, f64::total_cmp).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(inverse: impl Fn(f64, f64) -> f64, x0: f64, y0: f64, side: f64) -> Vec<Sample> {
        let mut out = Vec::new();
        for j in 0..10 {
            for i in 0..10 {
                let (u, v) = (
                    x0 + side * f64::from(i) / 9.0,
                    y0 + side * f64::from(j) / 9.0,
                );
                out.push(Sample::at(u, v, 1.0 / inverse(u, v), 640.0));
            }
        }
        out
    }

    #[test]
    fn a_plane_on_a_small_patch_far_from_the_origin_is_recovered() {
        let plane = |u: f64, v: f64| 1.25 + 2e-4 * u - 1e-4 * v;
        let fit = Surface::fit_plane(&samples(plane, 560.0, 420.0, 20.0), 640.0).unwrap();
        for (u, v) in [(560.0, 420.0), (100.0, 50.0)] {
            let z = fit.depth_at(u, v).unwrap();
            assert!((z - 1.0 / plane(u, v)).abs() < 1e-9, "{z} at ({u}, {v})");
        }
    }

    #[test]
    fn a_bowed_surface_needs_the_quadratic_terms() {
        let bowed = |u: f64, v: f64| 1.25 + 1e-6 * ((u - 320.0).powi(2) + (v - 240.0).powi(2));
        let all = samples(bowed, 0.0, 0.0, 480.0);
        let quadratic = Surface::fit(all.iter(), 640.0).unwrap();
        let plane = Surface::fit_plane(&all, 640.0).unwrap();
        assert!(all.iter().all(|q| quadratic.holds(q, 1e-6)));
        assert!(!all.iter().all(|q| plane.holds(q, 0.01)));
    }

    #[test]
    fn too_few_samples_give_no_fit() {
        let flat = samples(|_, _| 1.0, 0.0, 0.0, 100.0);
        assert!(Surface::fit_plane(&flat[..PLANE_SAMPLES - 1], 640.0).is_none());
        assert!(Surface::fit(flat[..QUADRATIC_SAMPLES - 1].iter(), 640.0).is_none());
        let s = flat[0];
        assert!(Surface::plane_through([&s, &s, &s], 640.0).is_none());
    }
}
