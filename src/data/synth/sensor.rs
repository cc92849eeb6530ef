//! What a Kinect does to the ideal image: blur, vignetting and noise in colour; depth noise growing
//! with z², disparity quantisation, projector shadows beside near edges, ragged edges, dropout
//! blobs and dead bands at the borders.

use super::camera::{HEIGHT, WIDTH};
use super::render::Render;
use super::scene::{Scene, SensorParams};
use super::texture::{gaussian, hash, hash3, unit};
use crate::frame::DepthImage;
use image::RgbImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

const W: usize = WIDTH as usize;
const H: usize = HEIGHT as usize;

/// Focal length times the IR projector-camera baseline (pixels x metres): sets how wide the
/// projector shadows are and how coarse depth steps get.
const FOCAL_BASELINE: f64 = 525.0 * 0.075;
/// The Kinect reports disparity in eighths of a pixel.
const SUBPIXEL: f64 = 8.0;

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
    let disparity = (FOCAL_BASELINE * SUBPIXEL / z).round().max(1.0);
    FOCAL_BASELINE * SUBPIXEL / disparity
}

pub fn depth_image(render: &Render, scene: &Scene, rng: &mut ChaCha8Rng) -> DepthImage {
    let params = &scene.sensor;
    let clean = &render.depth;
    let mut holes = vec![false; clean.len()];
    if params.depth_holes {
        projector_shadows(clean, &mut holes);
        ragged_edges(clean, &mut holes, params.noise_seed);
        dropout_blobs(scene, rng, &mut holes, params.noise_seed);
        border_bands(rng, &mut holes);
    }
    let seed = params.noise_seed ^ 0x51ed_270b;
    // Kinect errors are partly spatially correlated (speckle matching windows).
    let slow = slow_noise(seed, 18);
    let values = clean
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
        .collect();
    DepthImage::from_raw(WIDTH, HEIGHT, values).expect("buffer has width x height values")
}

/// The IR projector sits beside the IR camera, so a near surface hides the pattern from a strip of
/// the far surface on one side of it (here, the left): those pixels get no depth.
fn projector_shadows(clean: &[f64], holes: &mut [bool]) {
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
                    && (k as f64) <= FOCAL_BASELINE * (1.0 / near - 1.0 / z)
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
