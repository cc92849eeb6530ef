//! What the sensor does to the ideal image: blur, vignetting and noise in colour; and one of four
//! depth models. Kinect (the default): noise growing with z², disparity quantisation, projector
//! shadows beside near edges, ragged edges, dropout blobs and dead bands at the borders. Gaussian:
//! plain noise growing with z, no holes. Stereo: a narrower baseline, holes where the view lacks
//! texture and on both sides of depth edges, foreground fattened over the background. Time of
//! flight: flying pixels mixing the two depths at edges, noise growing with z and on dark surfaces.

use super::camera::{HEIGHT, WIDTH};
use super::render::Render;
use super::scene::{Scene, SensorParams};
use super::texture::{gaussian, hash, hash3, unit};
use crate::frame::DepthImage;
use image::RgbImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const W: usize = WIDTH as usize;
const H: usize = HEIGHT as usize;

/// Focal length times the IR projector-camera baseline (pixels x metres): sets how wide the
/// projector shadows are and how coarse depth steps get.
const FOCAL_BASELINE: f64 = 525.0 * 0.075;
/// The Kinect reports disparity in eighths of a pixel.
const SUBPIXEL: f64 = 8.0;
/// A small stereo head (5 cm baseline) matching to a sixteenth of a pixel.
const STEREO_FOCAL_BASELINE: f64 = 525.0 * 0.05;
const STEREO_SUBPIXEL: f64 = 16.0;

/// How depth is measured, hence what goes wrong with it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthModel {
    #[default]
    Kinect,
    Gaussian,
    Stereo,
    Tof,
}

impl DepthModel {
    pub const ALL: [DepthModel; 4] = [
        DepthModel::Kinect,
        DepthModel::Gaussian,
        DepthModel::Stereo,
        DepthModel::Tof,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DepthModel::Kinect => "kinect",
            DepthModel::Gaussian => "gaussian",
            DepthModel::Stereo => "stereo",
            DepthModel::Tof => "tof",
        }
    }
}

pub fn colour_image(render: &Render, params: &SensorParams) -> RgbImage {
    let rgb = if params.blur {
        blur3(&render.rgb)
    } else {
        render.rgb.clone()
    };
    let (cx, cy) = (W as f64 / 2.0, H as f64 / 2.0);
    let r2max = cx * cx + cy * cy;
    let mut img = RgbImage::new(WIDTH, HEIGHT);
    for (i, px) in img.pixels_mut().enumerate() {
        let (u, v) = ((i % W) as f64, (i / W) as f64);
        let r2 = ((u - cx).powi(2) + (v - cy).powi(2)) / r2max;
        let gain = 1.0 - params.vignetting * r2;
        for (c, (out, value)) in px.0.iter_mut().zip(rgb[i]).enumerate() {
            let h = hash(params.noise_seed ^ ((i as u32) * 3 + c as u32));
            let value = value * gain + params.colour_noise * gaussian(h);
            *out = (value * 255.0).round().clamp(0.0, 255.0) as u8;
        }
    }
    img
}

/// A 3x3 binomial blur: the Kinect's colour camera is soft, and it hides one-ray-per-pixel aliasing.
fn blur3(rgb: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let mix = |a: [f64; 3], b: [f64; 3], c: [f64; 3]| {
        [0, 1, 2].map(|k| 0.25 * a[k] + 0.5 * b[k] + 0.25 * c[k])
    };
    let mut rows = vec![[0.0; 3]; rgb.len()];
    for v in 0..H {
        let row = &rgb[v * W..(v + 1) * W];
        for u in 0..W {
            rows[v * W + u] = mix(row[u.saturating_sub(1)], row[u], row[(u + 1).min(W - 1)]);
        }
    }
    let mut out = vec![[0.0; 3]; rgb.len()];
    for v in 0..H {
        let (up, down) = (v.saturating_sub(1), (v + 1).min(H - 1));
        for u in 0..W {
            out[v * W + u] = mix(rows[up * W + u], rows[v * W + u], rows[down * W + u]);
        }
    }
    out
}

/// Smooth noise in about -0.5..0.5 over the image, bilinear between random values on a coarse grid.
fn slow_noise(seed: u32, cell: usize) -> Vec<f64> {
    let (gw, gh) = (W / cell + 2, H / cell + 2);
    let grid: Vec<f64> = (0..gw * gh)
        .map(|i| unit(hash(seed ^ hash(i as u32))) - 0.5)
        .collect();
    let mut out = vec![0.0; W * H];
    for v in 0..H {
        let (gy, fy) = (v / cell, (v % cell) as f64 / cell as f64);
        for u in 0..W {
            let (gx, fx) = (u / cell, (u % cell) as f64 / cell as f64);
            let at = |x: usize, y: usize| grid[y * gw + x];
            let top = at(gx, gy) + (at(gx + 1, gy) - at(gx, gy)) * fx;
            let bottom = at(gx, gy + 1) + (at(gx + 1, gy + 1) - at(gx, gy + 1)) * fx;
            out[v * W + u] = top + (bottom - top) * fy;
        }
    }
    out
}

fn quantise(z: f64) -> f64 {
    quantise_disparity(z, FOCAL_BASELINE * SUBPIXEL)
}

/// Depth rounded to whole steps of disparity; `scale` is focal length x baseline x subpixel steps.
fn quantise_disparity(z: f64, scale: f64) -> f64 {
    let disparity = (scale / z).round().max(1.0);
    scale / disparity
}

pub fn depth_image(render: &Render, scene: &Scene, rng: &mut ChaCha8Rng) -> DepthImage {
    let values = match scene.sensor.depth_model {
        DepthModel::Kinect => kinect_depth(render, scene, rng),
        DepthModel::Gaussian => gaussian_depth(render, &scene.sensor),
        DepthModel::Stereo => stereo_depth(render, &scene.sensor),
        DepthModel::Tof => tof_depth(render, &scene.sensor),
    };
    DepthImage::from_raw(WIDTH, HEIGHT, values).expect("buffer has width x height values")
}

fn kinect_depth(render: &Render, scene: &Scene, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let params = &scene.sensor;
    let clean = &render.depth;
    let mut holes = vec![false; clean.len()];
    if params.depth_holes {
        projector_shadows(clean, &mut holes, FOCAL_BASELINE);
        ragged_edges(clean, &mut holes, params.noise_seed);
        dropout_blobs(scene, rng, &mut holes, params.noise_seed);
        border_bands(rng, &mut holes);
    }
    let seed = params.noise_seed ^ 0x51ed_270b;
    // Kinect errors are partly spatially correlated (speckle matching windows).
    let slow = slow_noise(seed, 18);
    clean
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            if holes[i] || !z.is_finite() {
                return f32::NAN;
            }
            let sigma = params.depth_sigma_1m * z * z;
            if sigma <= 0.0 {
                return z as f32;
            }
            let noisy = z + sigma * (0.8 * gaussian(hash(seed ^ i as u32)) + 1.2 * slow[i]);
            quantise(noisy) as f32
        })
        .collect()
}

/// Independent noise of `depth_sigma_1m` x z per pixel and nothing else: the simplest sensor.
fn gaussian_depth(render: &Render, params: &SensorParams) -> Vec<f32> {
    let seed = params.noise_seed ^ 0x2c1b_3c6d;
    render
        .depth
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            if !z.is_finite() {
                return f32::NAN;
            }
            (z + params.depth_sigma_1m * z * gaussian(hash(seed ^ i as u32))) as f32
        })
        .collect()
}

/// Whether pixel `i` has a 4-neighbour more than `jump` metres nearer or farther (or without depth).
fn at_edge(clean: &[f64], i: usize, jump: f64) -> bool {
    let (u, v) = (i % W, i / W);
    let z = clean[i];
    let mut near = [None; 4];
    if u > 0 {
        near[0] = Some(i - 1);
    }
    if u + 1 < W {
        near[1] = Some(i + 1);
    }
    if v > 0 {
        near[2] = Some(i - W);
    }
    if v + 1 < H {
        near[3] = Some(i + W);
    }
    near.iter()
        .flatten()
        .any(|&j| !clean[j].is_finite() || (clean[j] - z).abs() > jump)
}

/// Local standard deviation of luminance in a `(2r + 1)²` window, from summed-area tables.
fn local_contrast(rgb: &[[f64; 3]], r: usize) -> Vec<f64> {
    let lum: Vec<f64> = rgb
        .iter()
        .map(|c| 0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2])
        .collect();
    let (sw, sh) = (W + 1, H + 1);
    let mut s1 = vec![0.0; sw * sh];
    let mut s2 = vec![0.0; sw * sh];
    for v in 0..H {
        for u in 0..W {
            let l = lum[v * W + u];
            let k = (v + 1) * sw + u + 1;
            s1[k] = l + s1[k - 1] + s1[k - sw] - s1[k - sw - 1];
            s2[k] = l * l + s2[k - 1] + s2[k - sw] - s2[k - sw - 1];
        }
    }
    let mut out = vec![0.0; W * H];
    for v in 0..H {
        let (v0, v1) = (v.saturating_sub(r), (v + r + 1).min(H));
        for u in 0..W {
            let (u0, u1) = (u.saturating_sub(r), (u + r + 1).min(W));
            let area =
                |s: &[f64]| s[v1 * sw + u1] - s[v0 * sw + u1] - s[v1 * sw + u0] + s[v0 * sw + u0];
            let n = ((v1 - v0) * (u1 - u0)) as f64;
            let mean = area(&s1) / n;
            out[v * W + u] = (area(&s2) / n - mean * mean).max(0.0).sqrt();
        }
    }
    out
}

/// Passive stereo: matching fails on blank surfaces and beside depth edges (the two views see
/// different things there), and the matching window drags the near surface over the far one.
fn stereo_depth(render: &Render, params: &SensorParams) -> Vec<f32> {
    let clean = &render.depth;
    let seed = params.noise_seed ^ 0x6a09_e667;
    let mut holes = vec![false; clean.len()];
    if params.depth_holes {
        projector_shadows(clean, &mut holes, STEREO_FOCAL_BASELINE);
        let contrast = local_contrast(&render.rgb, 4);
        let blotches = slow_noise(seed ^ 0x0bb6_7ae8, 40);
        // How little texture matching survives varies from image to image.
        let floor = 0.0015 + 0.006 * unit(hash(seed ^ 0x3c6e_f372));
        for i in 0..clean.len() {
            let blank = contrast[i] < floor && blotches[i] > 0.1;
            let edge = at_edge(clean, i, 0.01 + 0.01 * clean[i])
                && unit(hash(seed ^ 0x7f4a_7c15 ^ i as u32)) < 0.7;
            holes[i] |= blank || edge;
        }
    }
    // Foreground fattening: up to two pixels beside a nearer surface take its depth.
    let mut z = clean.clone();
    for v in 0..H {
        for u in 0..W {
            let i = v * W + u;
            if !clean[i].is_finite() {
                continue;
            }
            let reach = 1 + (hash(seed ^ 0x510e_527f ^ i as u32) % 2) as usize;
            for k in 1..=reach {
                for j in [u.checked_sub(k), Some(u + k).filter(|&x| x < W)]
                    .into_iter()
                    .flatten()
                {
                    let near = clean[v * W + j];
                    if near.is_finite() && near < z[i] - 0.015 {
                        z[i] = near;
                    }
                }
            }
        }
    }
    let slow = slow_noise(seed, 24);
    z.iter()
        .enumerate()
        .map(|(i, &z)| {
            if holes[i] || !z.is_finite() {
                return f32::NAN;
            }
            let sigma = params.depth_sigma_1m * z * z;
            let noisy = z + sigma * (0.6 * gaussian(hash(seed ^ i as u32)) + 1.6 * slow[i]);
            quantise_disparity(noisy, STEREO_FOCAL_BASELINE * STEREO_SUBPIXEL) as f32
        })
        .collect()
}

/// Time of flight: a pixel straddling a depth edge averages the two returns (flying pixels), noise
/// grows with z, with darkness (less light comes back) and towards the corners; black surfaces drop
/// out. No projector, so no shadows, and no disparity steps.
fn tof_depth(render: &Render, params: &SensorParams) -> Vec<f32> {
    let clean = &render.depth;
    let seed = params.noise_seed ^ 0x9b05_688c;
    let (cx, cy) = (W as f64 / 2.0, H as f64 / 2.0);
    let r2max = cx * cx + cy * cy;
    (0..clean.len())
        .map(|i| {
            let z = clean[i];
            if !z.is_finite() {
                return f32::NAN;
            }
            let c = render.rgb[i];
            let lum = 0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2];
            if params.depth_holes && lum < 0.02 && unit(hash(seed ^ 0x1f83_d9ab ^ i as u32)) < 0.7 {
                return f32::NAN;
            }
            let mut z = z;
            if at_edge(clean, i, 0.03) && unit(hash(seed ^ 0x5be0_cd19 ^ i as u32)) < 0.6 {
                // Mix with the farthest-off finite neighbour.
                let (u, v) = (i % W, i / W);
                let far = [
                    (u > 0).then(|| i - 1),
                    (u + 1 < W).then(|| i + 1),
                    (v > 0).then(|| i - W),
                    (v + 1 < H).then(|| i + W),
                ]
                .into_iter()
                .flatten()
                .map(|j| clean[j])
                .filter(|d| d.is_finite())
                .max_by(|a, b| (a - z).abs().total_cmp(&(b - z).abs()));
                if let Some(d) = far {
                    z += (d - z) * unit(hash(seed ^ 0x3c6e_f372 ^ i as u32));
                }
            }
            let (u, v) = ((i % W) as f64, (i / W) as f64);
            let r2 = ((u - cx).powi(2) + (v - cy).powi(2)) / r2max;
            let dark = 1.0 - (lum / 0.5).clamp(0.0, 1.0);
            let sigma = params.depth_sigma_1m * z * (1.0 + 1.5 * dark) * (1.0 + 0.8 * r2);
            (z + sigma * gaussian(hash(seed ^ i as u32))) as f32
        })
        .collect()
}

/// The IR projector (or a stereo head's second camera) sits beside the camera, so a near surface
/// hides a strip of the far surface on one side of it (here, the left): those pixels get no depth.
/// `focal_baseline` is focal length x baseline (pixels x metres).
fn projector_shadows(clean: &[f64], holes: &mut [bool], focal_baseline: f64) {
    const MAX_SHADOW: usize = 16;
    for v in 0..H {
        let row = &clean[v * W..(v + 1) * W];
        for u in 0..W {
            let z = row[u];
            if !z.is_finite() {
                continue;
            }
            for k in 1..=MAX_SHADOW.min(W - 1 - u) {
                let near = row[u + k];
                if near.is_finite()
                    && near < z - 0.01
                    && (k as f64) <= focal_baseline * (1.0 / near - 1.0 / z)
                {
                    holes[v * W + u] = true;
                    break;
                }
            }
        }
    }
}

/// Depth jumps read unreliably: pixels beside one drop out now and then.
fn ragged_edges(clean: &[f64], holes: &mut [bool], seed: u32) {
    for v in 1..H - 1 {
        for u in 1..W - 1 {
            let i = v * W + u;
            let z = clean[i];
            if !z.is_finite() {
                continue;
            }
            let jump = [i - 1, i + 1, i - W, i + W]
                .iter()
                .any(|&j| !clean[j].is_finite() || (clean[j] - z).abs() > 0.015 + 0.01 * z);
            if jump && unit(hash(seed ^ 0x7f4a_7c15 ^ (i as u32))) < 0.45 {
                holes[i] = true;
            }
        }
    }
}

/// Patches where the speckle pattern is lost (glare, dark or shiny spots), often on the objects.
fn dropout_blobs(scene: &Scene, rng: &mut ChaCha8Rng, holes: &mut [bool], seed: u32) {
    let count = rng.random_range(0..=6);
    for b in 0..count {
        let (cu, cv) = match scene
            .objects
            .get(rng.random_range(0..scene.objects.len().max(1)))
        {
            Some(o) if rng.random_bool(0.5) => {
                let bb = o.bbox;
                (
                    rng.random_range(bb[0]..=bb[2]),
                    rng.random_range(bb[1]..=bb[3]),
                )
            }
            _ => (
                rng.random_range(0.0..W as f64),
                rng.random_range(0.0..H as f64),
            ),
        };
        let (ru, rv) = (rng.random_range(1.5..12.0), rng.random_range(1.5..12.0));
        let (u0, u1) = (
            (cu - ru - 3.0).max(0.0) as usize,
            ((cu + ru + 3.0) as usize).min(W - 1),
        );
        let (v0, v1) = (
            (cv - rv - 3.0).max(0.0) as usize,
            ((cv + rv + 3.0) as usize).min(H - 1),
        );
        for v in v0..=v1 {
            for u in u0..=u1 {
                let r = ((u as f64 - cu) / ru).powi(2) + ((v as f64 - cv) / rv).powi(2);
                let wobble = 0.4 * (unit(hash3(seed, u as i32, v as i32, b)) - 0.5);
                if r + wobble < 1.0 {
                    holes[v * W + u] = true;
                }
            }
        }
    }
}

/// Registration leaves a dead band on the left, and sometimes a few dead rows or columns elsewhere.
fn border_bands(rng: &mut ChaCha8Rng, holes: &mut [bool]) {
    let band = |holes: &mut [bool], u0: usize, u1: usize, v0: usize, v1: usize| {
        for v in v0..v1 {
            for u in u0..u1 {
                holes[v * W + u] = true;
            }
        }
    };
    if rng.random_bool(0.35) {
        let w = rng.random_range(4..16);
        band(holes, 0, w, 0, H);
    }
    if rng.random_bool(0.15) {
        let w = rng.random_range(2..8);
        band(holes, W - w, W, 0, H);
    }
    if rng.random_bool(0.1) {
        let h = rng.random_range(2..8);
        band(holes, 0, W, 0, h);
    }
    if rng.random_bool(0.1) {
        let h = rng.random_range(2..8);
        band(holes, 0, W, H - h, H);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantisation_steps_grow_with_depth() {
        assert!((quantise(1.0) - 1.0).abs() < 0.002);
        let levels = |z0: f64| {
            let mut q: Vec<f64> = (0..200).map(|i| quantise(z0 + i as f64 * 1e-4)).collect();
            q.dedup();
            q.len()
        };
        assert!(levels(0.6) > levels(1.4));
    }
}
