//! Surface colour: hashed value noise and the procedural patterns objects and surfaces wear.
//!
//! Everything here is a pure function of a seed and a point, so textures cost no RNG draws per pixel
//! and a render is reproducible whatever order pixels are visited in.

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub type Rgb = [f64; 3];

/// A 32-bit integer mixer (lowbias32): cheap, and good enough that neighbouring inputs look unrelated.
pub fn hash(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// A hash of a lattice point: the coordinates spread by large odd multipliers, then mixed.
pub fn hash3(seed: u32, a: i32, b: i32, c: i32) -> u32 {
    let spread = (a as u32).wrapping_mul(0x8da6_b343)
        ^ (b as u32).wrapping_mul(0xd816_3841)
        ^ (c as u32).wrapping_mul(0xcb1a_b31f);
    hash(seed ^ hash(spread))
}

/// A hash as a number in [0, 1).
pub fn unit(h: u32) -> f64 {
    (h >> 8) as f64 / (1u32 << 24) as f64
}

/// A roughly standard normal number from a hash: the Irwin-Hall sum of its four bytes as uniforms.
pub fn gaussian(h: u32) -> f64 {
    let s: u32 = h.to_le_bytes().iter().map(|&b| u32::from(b)).sum();
    // Four uniforms on (0, 1) sum to mean 2, variance 1/3.
    ((s as f64 + 2.0) / 256.0 - 2.0) * 3f64.sqrt()
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Value noise in [0, 1] on a unit lattice, smoothly interpolated. Plain floats: this runs for
/// most pixels, and the crate builds at a low optimisation level.
pub fn value_noise(seed: u32, p: &Vector3<f64>) -> f64 {
    let (x, y, z) = (p.x, p.y, p.z);
    let (fx, fy, fz) = (x.floor(), y.floor(), z.floor());
    let (ix, iy, iz) = (fx as i32, fy as i32, fz as i32);
    let (tx, ty, tz) = (smooth(x - fx), smooth(y - fy), smooth(z - fz));
    let mut layers = [0.0; 2];
    for (dz, layer) in layers.iter_mut().enumerate() {
        // Flat surfaces sit on a lattice plane: skip the layer that carries no weight.
        if (dz == 0 && tz > 1.0 - 1e-12) || (dz == 1 && tz < 1e-12) {
            continue;
        }
        let k = iz + dz as i32;
        let a = unit(hash3(seed, ix, iy, k));
        let b = unit(hash3(seed, ix + 1, iy, k));
        let c = unit(hash3(seed, ix, iy + 1, k));
        let d = unit(hash3(seed, ix + 1, iy + 1, k));
        let near = a + (b - a) * tx;
        let far = c + (d - c) * tx;
        *layer = near + (far - near) * ty;
    }
    layers[0] + (layers[1] - layers[0]) * tz
}

/// Two octaves of value noise, centred on zero (about -0.5..0.5).
pub fn fbm(seed: u32, p: &Vector3<f64>) -> f64 {
    value_noise(seed, p) * 0.65 + value_noise(seed ^ 0x5bd1_e995, &(p * 2.13)) * 0.35 - 0.5
}

/// How the accent colour is laid over the base colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    Plain,
    /// Bands across `axis` (unit, in the surface's own frame), `duty` of each period in accent.
    Stripes {
        axis: [f64; 3],
        period: f64,
        duty: f64,
    },
    Checker {
        size: f64,
    },
    /// Blotches mixing base and accent.
    Noise {
        scale: f64,
    },
    /// Round dots of `radius`, one per lattice cell of side `cell`, present with probability `fill`.
    Spots {
        cell: f64,
        radius: f64,
        fill: f64,
    },
    /// Wood grain: dark rings across `axis` every `period`, bent by noise of amplitude `warp`
    /// (in periods).
    Wood {
        axis: [f64; 3],
        period: f64,
        warp: f64,
    },
    /// Lines of width `line` every `cell` along the surface's own x and y: tiles, graph paper.
    Grid {
        cell: f64,
        line: f64,
    },
}

/// A Lambertian surface with an optional glossy highlight.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    pub base: Rgb,
    pub accent: Rgb,
    pub pattern: Pattern,
    /// Amplitude of the fine brightness noise every surface has (paper fibres, plastic grain).
    pub grain: f64,
    /// Lattice size of that noise, metres.
    pub grain_scale: f64,
    pub specular: f64,
    pub shininess: f64,
    pub seed: u32,
}

impl Material {
    pub fn plain(base: Rgb, seed: u32) -> Self {
        Self {
            base,
            accent: base,
            pattern: Pattern::Plain,
            grain: 0.0,
            grain_scale: 0.01,
            specular: 0.0,
            shininess: 16.0,
            seed,
        }
    }

    /// The same look on an object `s` times the size: every pattern length scales with it.
    pub fn scaled(&self, s: f64) -> Self {
        let pattern = match self.pattern {
            Pattern::Plain => Pattern::Plain,
            Pattern::Stripes { axis, period, duty } => Pattern::Stripes {
                axis,
                period: period * s,
                duty,
            },
            Pattern::Checker { size } => Pattern::Checker { size: size * s },
            Pattern::Noise { scale } => Pattern::Noise { scale: scale * s },
            Pattern::Spots { cell, radius, fill } => Pattern::Spots {
                cell: cell * s,
                radius: radius * s,
                fill,
            },
            Pattern::Wood { axis, period, warp } => Pattern::Wood {
                axis,
                period: period * s,
                warp,
            },
            Pattern::Grid { cell, line } => Pattern::Grid {
                cell: cell * s,
                line: line * s,
            },
        };
        Self {
            pattern,
            grain_scale: self.grain_scale * s,
            ..self.clone()
        }
    }

    /// The albedo at `p`, a point in the surface's own frame (metres).
    pub fn albedo(&self, p: &Vector3<f64>) -> Rgb {
        let accent_weight = match self.pattern {
            Pattern::Plain => 0.0,
            Pattern::Stripes { axis, period, duty } => {
                let s = (p.x * axis[0] + p.y * axis[1] + p.z * axis[2]) / period;
                if s - s.floor() < duty {
                    1.0
                } else {
                    0.0
                }
            }
            Pattern::Checker { size } => {
                let c = (p / size).map(|v| v.floor() as i64);
                ((c.x + c.y + c.z) & 1) as f64
            }
            Pattern::Noise { scale } => {
                let n = fbm(self.seed ^ 0x2545_f491, &(p / scale)) + 0.5;
                ((n - 0.35) * 3.3).clamp(0.0, 1.0)
            }
            Pattern::Spots { cell, radius, fill } => {
                let q = p / cell;
                let c = q.map(|v| v.floor());
                let (ix, iy, iz) = (c.x as i32, c.y as i32, c.z as i32);
                let h = hash3(self.seed ^ 0x3c6e_f372, ix, iy, iz);
                if unit(h) < fill {
                    // The dot's centre keeps `radius` inside its cell, so one cell is enough to test.
                    let r = radius / cell;
                    let off = |k: u32| r + unit(hash(h ^ k)) * (1.0 - 2.0 * r).max(0.0);
                    let d = q - c - Vector3::new(off(1), off(2), off(3));
                    if d.norm_squared() < r * r {
                        1.0
                    } else {
                        0.0
                    }
                } else {
                    0.0
                }
            }
            Pattern::Wood { axis, period, warp } => {
                let s = (p.x * axis[0] + p.y * axis[1] + p.z * axis[2]) / period
                    + warp * fbm(self.seed ^ 0x1b87_3593, &(p / (4.0 * period)));
                let ring = 0.5 + 0.5 * (s * std::f64::consts::TAU).cos();
                ring * ring * ring
            }
            Pattern::Grid { cell, line } => {
                // Distance to the nearest line, in metres, along each in-plane axis.
                let off = |v: f64| {
                    let f = (v / cell).rem_euclid(1.0);
                    f.min(1.0 - f) * cell
                };
                if off(p.x).min(off(p.y)) < line / 2.0 {
                    1.0
                } else {
                    0.0
                }
            }
        };
        let grain = if self.grain > 0.0 {
            1.0 + self.grain * fbm(self.seed, &(p / self.grain_scale))
        } else {
            1.0
        };
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            let c = self.base[i] + (self.accent[i] - self.base[i]) * accent_weight;
            *o = (c * grain).clamp(0.0, 1.0);
        }
        out
    }
}

/// A colour from hue (0..1), saturation and value.
pub fn hsv(h: f64, s: f64, v: f64) -> Rgb {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let i = h6.floor();
    let f = h6 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i as u32 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// A random object colour: dark, white, saturated, muted or pastel, in the proportions of a drawer
/// of household things (black remotes and white boxes included, so some objects barely stand out).
pub fn object_colour(rng: &mut ChaCha8Rng) -> Rgb {
    let h = rng.random::<f64>();
    match rng.random_range(0..100) {
        0..=19 => {
            let v = rng.random_range(0.04..0.18);
            hsv(h, rng.random_range(0.0..0.4), v)
        }
        20..=29 => {
            let v = rng.random_range(0.82..0.97);
            hsv(h, rng.random_range(0.0..0.08), v)
        }
        30..=69 => hsv(h, rng.random_range(0.5..1.0), rng.random_range(0.45..0.95)),
        70..=89 => hsv(h, rng.random_range(0.15..0.5), rng.random_range(0.3..0.8)),
        _ => hsv(h, rng.random_range(0.1..0.35), rng.random_range(0.75..0.95)),
    }
}

/// A random pattern for an object of size `size` (metres), in the object's frame.
pub fn object_pattern(rng: &mut ChaCha8Rng, size: f64) -> Pattern {
    let size = size.max(0.02);
    match rng.random_range(0..100) {
        0..=34 => Pattern::Plain,
        35..=49 => {
            let axis = match rng.random_range(0..3) {
                0 => [1.0, 0.0, 0.0],
                1 => [0.0, 1.0, 0.0],
                _ => {
                    let a = rng.random_range(0.0..std::f64::consts::PI);
                    [a.cos(), a.sin(), 0.0]
                }
            };
            Pattern::Stripes {
                axis,
                period: size * rng.random_range(0.08..0.35),
                duty: rng.random_range(0.2..0.6),
            }
        }
        50..=59 => Pattern::Checker {
            size: size * rng.random_range(0.08..0.25),
        },
        60..=84 => Pattern::Noise {
            scale: size * rng.random_range(0.05..0.3),
        },
        _ => {
            let cell = size * rng.random_range(0.1..0.3);
            Pattern::Spots {
                cell,
                radius: cell * rng.random_range(0.15..0.4),
                fill: rng.random_range(0.4..1.0),
            }
        }
    }
}

/// An accent colour for `base`: a contrasting or a related shade.
pub fn accent_colour(rng: &mut ChaCha8Rng, base: Rgb) -> Rgb {
    if rng.random_bool(0.5) {
        object_colour(rng)
    } else {
        let f = if rng.random_bool(0.5) {
            rng.random_range(0.4..0.75)
        } else {
            rng.random_range(1.3..2.0)
        };
        base.map(|c| (c * f + 0.03).clamp(0.0, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_and_continuous() {
        let p = Vector3::new(0.31, 7.2, -2.5);
        let n = value_noise(7, &p);
        assert!((0.0..=1.0).contains(&n));
        let q = p + Vector3::new(1e-4, 0.0, 0.0);
        assert!((value_noise(7, &q) - n).abs() < 1e-2);
        let g: f64 = (0..4000u32)
            .map(|i| gaussian(hash(i)))
            .map(|v| v * v)
            .sum::<f64>()
            / 4000.0;
        assert!((g - 1.0).abs() < 0.1, "variance {g}");
    }

    #[test]
    fn patterns_mix_base_and_accent() {
        let mut m = Material::plain([0.1, 0.1, 0.1], 3);
        m.accent = [0.9, 0.9, 0.9];
        m.pattern = Pattern::Checker { size: 1.0 };
        assert_eq!(m.albedo(&Vector3::new(0.5, 0.5, 0.5)), [0.1; 3]);
        assert_eq!(m.albedo(&Vector3::new(1.5, 0.5, 0.5)), [0.9; 3]);
        assert_eq!(hsv(0.0, 1.0, 1.0), [1.0, 0.0, 0.0]);
        m.pattern = Pattern::Grid {
            cell: 1.0,
            line: 0.1,
        };
        assert_eq!(m.albedo(&Vector3::new(0.02, 0.5, 0.0)), [0.9; 3]);
        assert_eq!(m.albedo(&Vector3::new(0.5, 0.5, 0.0)), [0.1; 3]);
        m.pattern = Pattern::Wood {
            axis: [1.0, 0.0, 0.0],
            period: 1.0,
            warp: 0.0,
        };
        assert_eq!(m.albedo(&Vector3::new(0.0, 0.3, 0.0)), [0.9; 3]);
        assert!(m.albedo(&Vector3::new(0.5, 0.3, 0.0))[0] < 0.11);
    }
}
