//! How far scenes stray from Cornell's: the `wide` training preset, the `outside` held-out preset
//! (every setting outside `wide`'s ranges), and the looks (tables, floors, walls, mats, objects)
//! each draws.
//!
//! `Cornell` is what the generator always drew; its palettes live in `scene.rs` and `texture.rs`.

use super::sensor::DepthModel;
use super::texture::{accent_colour, hsv, object_colour, Material, Pattern, Rgb};
use super::SynthConfig;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A family of settings: Cornell-like (the defaults), widened for training, or held out of the
/// widened ranges for scoring.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variety {
    #[default]
    Cornell,
    Wide,
    Outside,
}

impl Variety {
    pub const ALL: [Variety; 3] = [Variety::Cornell, Variety::Wide, Variety::Outside];

    pub fn name(self) -> &'static str {
        match self {
            Variety::Cornell => "cornell",
            Variety::Wide => "wide",
            Variety::Outside => "outside",
        }
    }
}

impl SynthConfig {
    /// `self` with every setting a preset covers set to `variety`'s values; the rest (images, seed,
    /// multi-object, catalogue, tool share, busy tables, threads, point clouds) kept. `Cornell` restores the defaults.
    ///
    /// | setting | cornell | wide | outside |
    /// |---|---|---|---|
    /// | object_scale | 1 | 0.6-1.8 | 1.8-2.4 |
    /// | shapes, object_looks, backgrounds | cornell | wide | outside |
    /// | distractors | 0 | 0-3 | 4-6 |
    /// | camera_distance_m | 0.6-1.2 | 0.45-1.5 | 1.5-2.2 |
    /// | tilt_deg | 0-45 | 0-50 | 50-60 |
    /// | max_roll_deg | 5 | 10 | 20 |
    /// | centre_offset_px | 50 | 80 | 110 |
    /// | light_elevation_deg | 35-85 | 25-89 | 10-25 |
    /// | ambient | 0.3-0.6 | 0.15-0.65 | 0.05-0.15 |
    /// | exposure | 0.95-1.12 | 0.7-1.4 | 1.4-1.8 |
    /// | light_tint | ±0.06 | ±0.15 | 0.15-0.3 (warm) |
    /// | light_spread | 0.02-0.12 | 0.01-0.2 | 0.2-0.35 |
    /// | depth_models | kinect | kinect, gaussian, stereo | tof |
    /// | depth_sigma_1m | 1-3 mm | 0.5-5 mm | 5-10 mm |
    /// | clear_grasps | no | yes | yes |
    pub fn with_variety(self, variety: Variety) -> Self {
        let d = SynthConfig::default();
        let base = SynthConfig {
            images: self.images,
            seed: self.seed,
            multi_object: self.multi_object,
            max_objects: self.max_objects,
            write_point_clouds: self.write_point_clouds,
            catalogue_size: self.catalogue_size,
            depth_noise: self.depth_noise,
            depth_holes: self.depth_holes,
            tool_share: self.tool_share,
            busy_tables: self.busy_tables,
            threads: self.threads,
            ..d
        };
        match variety {
            Variety::Cornell => base,
            Variety::Wide => SynthConfig {
                object_scale: [0.6, 1.8],
                shapes: Variety::Wide,
                object_looks: Variety::Wide,
                backgrounds: Variety::Wide,
                distractors: [0, 3],
                camera_distance_m: [0.45, 1.5],
                tilt_deg: [0.0, 50.0],
                max_roll_deg: 10.0,
                centre_offset_px: 80.0,
                light_elevation_deg: [25.0, 89.0],
                ambient: [0.15, 0.65],
                exposure: [0.7, 1.4],
                light_tint: [-0.15, 0.15],
                light_spread: [0.01, 0.2],
                depth_models: vec![DepthModel::Kinect, DepthModel::Gaussian, DepthModel::Stereo],
                depth_sigma_1m: [0.0005, 0.005],
                clear_grasps: true,
                ..base
            },
            Variety::Outside => SynthConfig {
                object_scale: [1.8, 2.4],
                shapes: Variety::Outside,
                object_looks: Variety::Outside,
                backgrounds: Variety::Outside,
                distractors: [4, 6],
                camera_distance_m: [1.5, 2.2],
                tilt_deg: [50.0, 60.0],
                max_roll_deg: 20.0,
                centre_offset_px: 110.0,
                light_elevation_deg: [10.0, 25.0],
                ambient: [0.05, 0.15],
                exposure: [1.4, 1.8],
                light_tint: [0.15, 0.3],
                light_spread: [0.2, 0.35],
                depth_models: vec![DepthModel::Tof],
                depth_sigma_1m: [0.005, 0.01],
                clear_grasps: true,
                ..base
            },
        }
    }
}

/// A random in-plane direction, for grain and stripes on flat surfaces.
fn flat_axis(rng: &mut ChaCha8Rng) -> [f64; 3] {
    let a = rng.random_range(0.0..PI);
    [a.cos(), a.sin(), 0.0]
}

fn darker(rng: &mut ChaCha8Rng, base: Rgb, lo: f64, hi: f64) -> Rgb {
    let f = rng.random_range(lo..hi);
    base.map(|c| c * f)
}

/// A colour of any hue, dark against a light `base` and light against a dark one.
fn contrasting(rng: &mut ChaCha8Rng, base: Rgb) -> Rgb {
    let v = if base.iter().sum::<f64>() > 1.5 {
        rng.random_range(0.02..0.2)
    } else {
        rng.random_range(0.8..1.0)
    };
    hsv(rng.random(), rng.random_range(0.0..0.8), v)
}

/// A training table top's own colour: white or grey boards, wood, coloured laminate and cloth.
fn wide_table_base(rng: &mut ChaCha8Rng) -> Rgb {
    match rng.random_range(0..100) {
        0..=29 => hsv(
            rng.random(),
            rng.random_range(0.0..0.1),
            rng.random_range(0.75..0.99),
        ),
        30..=49 => hsv(
            rng.random_range(0.04..0.12),
            rng.random_range(0.3..0.7),
            rng.random_range(0.3..0.8),
        ),
        50..=69 => hsv(
            rng.random(),
            rng.random_range(0.0..0.08),
            rng.random_range(0.3..0.75),
        ),
        _ => hsv(
            rng.random(),
            rng.random_range(0.1..0.6),
            rng.random_range(0.35..0.9),
        ),
    }
}

/// Table tops (and mats) for training: `wide_table_base`'s colours, plain or with specks,
/// blotches, grain, tiles or stripes at table scale.
fn wide_table(rng: &mut ChaCha8Rng) -> Material {
    let base = wide_table_base(rng);
    let (pattern, accent) = match rng.random_range(0..100) {
        0..=14 => (Pattern::Plain, base),
        15..=34 => (
            Pattern::Spots {
                cell: rng.random_range(0.05..0.25),
                radius: rng.random_range(0.001..0.006),
                fill: rng.random_range(0.1..0.7),
            },
            darker(rng, base, 0.6, 0.95),
        ),
        35..=54 => (
            Pattern::Noise {
                scale: rng.random_range(0.03..0.4),
            },
            darker(rng, base, 0.75, 0.97),
        ),
        55..=74 => (
            Pattern::Wood {
                axis: flat_axis(rng),
                period: rng.random_range(0.01..0.04),
                warp: rng.random_range(0.5..3.0),
            },
            darker(rng, base, 0.55, 0.9),
        ),
        75..=89 => (
            Pattern::Grid {
                cell: rng.random_range(0.05..0.3),
                line: rng.random_range(0.002..0.008),
            },
            darker(rng, base, 0.4, 0.85),
        ),
        _ => (
            Pattern::Stripes {
                axis: flat_axis(rng),
                period: rng.random_range(0.03..0.2),
                duty: rng.random_range(0.1..0.5),
            },
            if rng.random_bool(0.5) {
                darker(rng, base, 0.5, 0.85)
            } else {
                object_colour(rng)
            },
        ),
    };
    wide_table_finish(rng, base, accent, pattern)
}

/// A training table top of these colours and pattern: its grain, gloss and noise seed.
fn wide_table_finish(rng: &mut ChaCha8Rng, base: Rgb, accent: Rgb, pattern: Pattern) -> Material {
    Material {
        base,
        accent,
        pattern,
        grain: rng.random_range(0.01..0.12),
        grain_scale: rng.random_range(0.002..0.02),
        specular: rng.random_range(0.0..0.25),
        shininess: rng.random_range(4.0..40.0),
        seed: rng.random(),
    }
}

/// Busy training table tops (printed cloth, posters, worn boards): `wide_table_base`'s colours
/// under coarse blotches, large dots or wood grain in a contrasting colour of any hue. Never the
/// fine checks, grids or stripes that `outside_table` holds out.
fn busy_table(rng: &mut ChaCha8Rng) -> Material {
    let base = wide_table_base(rng);
    // Dark of any hue on a light top, near-white on a dark one: luma apart by 0.15 or more.
    let accent = if luma(base) > 0.45 {
        hsv(
            rng.random(),
            rng.random_range(0.0..1.0),
            rng.random_range(0.02..0.25),
        )
    } else {
        hsv(
            rng.random(),
            rng.random_range(0.0..0.3),
            rng.random_range(0.85..1.0),
        )
    };
    let pattern = match rng.random_range(0..3) {
        0 => Pattern::Noise {
            scale: rng.random_range(0.03..0.3),
        },
        1 => {
            let cell = rng.random_range(0.04..0.15);
            Pattern::Spots {
                cell,
                radius: cell * rng.random_range(0.15..0.45),
                fill: rng.random_range(0.3..0.9),
            }
        }
        _ => Pattern::Wood {
            axis: flat_axis(rng),
            period: rng.random_range(0.02..0.06),
            warp: rng.random_range(1.0..4.0),
        },
    };
    wide_table_finish(rng, base, accent, pattern)
}

fn luma(c: Rgb) -> f64 {
    0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]
}

/// Table tops no training set has: dark or vivid, with fine, high-contrast checks, grids or
/// stripes (cutting mats, graph paper, table cloth).
fn outside_table(rng: &mut ChaCha8Rng) -> Material {
    let base = if rng.random_bool(0.5) {
        hsv(
            rng.random(),
            rng.random_range(0.0..0.5),
            rng.random_range(0.04..0.28),
        )
    } else {
        hsv(
            rng.random(),
            rng.random_range(0.65..1.0),
            rng.random_range(0.45..0.95),
        )
    };
    let accent = contrasting(rng, base);
    let pattern = match rng.random_range(0..100) {
        0..=39 => Pattern::Checker {
            size: rng.random_range(0.015..0.04),
        },
        40..=69 => Pattern::Grid {
            cell: rng.random_range(0.015..0.04),
            line: rng.random_range(0.0015..0.004),
        },
        _ => Pattern::Stripes {
            axis: flat_axis(rng),
            period: rng.random_range(0.012..0.03),
            duty: rng.random_range(0.2..0.6),
        },
    };
    Material {
        base,
        accent,
        pattern,
        grain: rng.random_range(0.0..0.05),
        grain_scale: rng.random_range(0.002..0.01),
        specular: rng.random_range(0.0..0.3),
        shininess: rng.random_range(4.0..60.0),
        seed: rng.random(),
    }
}

/// The table top under `variety`'s backgrounds (not `Cornell`: `scene.rs` draws that one); under
/// `wide`, busy with probability `busy_share` (drawn only when above 0, so earlier sets stay as
/// they were).
pub fn table_material(variety: Variety, busy_share: f64, rng: &mut ChaCha8Rng) -> Material {
    match variety {
        Variety::Outside => outside_table(rng),
        _ if busy_share > 0.0 && rng.random_bool(busy_share) => busy_table(rng),
        _ => wide_table(rng),
    }
}

/// A second surface on the table (a mat, a sheet, a board), drawn with this probability.
pub fn mat_share(variety: Variety) -> f64 {
    match variety {
        Variety::Cornell => 0.0,
        Variety::Wide => 0.4,
        Variety::Outside => 0.6,
    }
}

pub fn floor_material(variety: Variety, rng: &mut ChaCha8Rng) -> Material {
    let base = match variety {
        Variety::Outside => hsv(
            rng.random(),
            rng.random_range(0.7..1.0),
            rng.random_range(0.5..1.0),
        ),
        _ => hsv(
            rng.random(),
            rng.random_range(0.0..0.6),
            rng.random_range(0.08..0.8),
        ),
    };
    let pattern = match (variety, rng.random_range(0..4)) {
        (Variety::Outside, _) => Pattern::Checker {
            size: rng.random_range(0.03..0.08),
        },
        (_, 0) => Pattern::Plain,
        (_, 1) => Pattern::Checker {
            size: rng.random_range(0.15..0.6),
        },
        (_, 2) => Pattern::Stripes {
            axis: flat_axis(rng),
            period: rng.random_range(0.1..0.5),
            duty: rng.random_range(0.2..0.6),
        },
        _ => Pattern::Noise {
            scale: rng.random_range(0.01..0.2),
        },
    };
    Material {
        base,
        accent: match variety {
            Variety::Outside => contrasting(rng, base),
            _ => darker(rng, base, 0.5, 0.9),
        },
        pattern,
        grain: rng.random_range(0.05..0.35),
        grain_scale: rng.random_range(0.002..0.01),
        specular: 0.0,
        shininess: 8.0,
        seed: rng.random(),
    }
}

pub fn wall_material(variety: Variety, rng: &mut ChaCha8Rng) -> Material {
    let base = match variety {
        Variety::Outside => hsv(
            rng.random(),
            rng.random_range(0.7..1.0),
            rng.random_range(0.4..1.0),
        ),
        _ => hsv(
            rng.random(),
            rng.random_range(0.0..0.6),
            rng.random_range(0.15..0.97),
        ),
    };
    let mut m = Material::plain(base, rng.random());
    m.grain = rng.random_range(0.01..0.12);
    m.grain_scale = 0.02;
    // Panelling, shelves, posters: horizontal bands (stripes across world z).
    let striped = match variety {
        Variety::Outside => 1.0,
        _ => 0.25,
    };
    if rng.random_bool(striped) {
        m.pattern = Pattern::Stripes {
            axis: [0.0, 0.0, 1.0],
            period: rng.random_range(0.05..0.4),
            duty: rng.random_range(0.2..0.7),
        };
        m.accent = match variety {
            Variety::Outside => contrasting(rng, base),
            _ => darker(rng, base, 0.6, 0.9),
        };
    }
    m
}

/// A catalogue object's looks under `variety` (`Wide` or `Outside`), for an object `size` metres
/// long. `Wide`: the Cornell colours and patterns plus any colour, grain and grids, patterns from
/// 4 % of the size up, gloss up to 0.7. `Outside`: black, chrome-grey or fluorescent, patterns
/// checks and stripes of 2.5-5.5 % of the size (`Wide` ones start at 6 %), glare (specular 0.7-1.2).
pub fn object_material(variety: Variety, rng: &mut ChaCha8Rng, size: f64) -> Material {
    let size = size.max(0.02);
    if variety == Variety::Outside {
        let base = match rng.random_range(0..10) {
            0..=3 => hsv(
                rng.random(),
                rng.random_range(0.0..0.5),
                rng.random_range(0.01..0.05),
            ),
            4..=6 => hsv(
                rng.random(),
                rng.random_range(0.0..0.05),
                rng.random_range(0.5..0.8),
            ),
            _ => hsv(
                rng.random(),
                rng.random_range(0.9..1.0),
                rng.random_range(0.9..1.0),
            ),
        };
        let pattern = match rng.random_range(0..10) {
            0..=4 => Pattern::Checker {
                size: size * rng.random_range(0.025..0.055),
            },
            5..=7 => Pattern::Stripes {
                axis: flat_axis(rng),
                period: size * rng.random_range(0.025..0.055),
                duty: rng.random_range(0.3..0.6),
            },
            _ => Pattern::Plain,
        };
        return Material {
            base,
            accent: contrasting(rng, base),
            pattern,
            grain: rng.random_range(0.0..0.1),
            grain_scale: rng.random_range(0.002..0.01),
            specular: rng.random_range(0.7..1.2),
            shininess: rng.random_range(120.0..400.0),
            seed: rng.random(),
        };
    }
    let base = if rng.random_bool(0.8) {
        object_colour(rng)
    } else {
        hsv(rng.random(), rng.random(), rng.random_range(0.03..1.0))
    };
    let pattern = match rng.random_range(0..100) {
        0..=24 => Pattern::Plain,
        25..=39 => Pattern::Stripes {
            axis: if rng.random_bool(0.5) {
                flat_axis(rng)
            } else {
                [0.0, 0.0, 1.0]
            },
            period: size * rng.random_range(0.06..0.4),
            duty: rng.random_range(0.15..0.6),
        },
        40..=49 => Pattern::Checker {
            size: size * rng.random_range(0.06..0.3),
        },
        50..=64 => Pattern::Noise {
            scale: size * rng.random_range(0.04..0.35),
        },
        65..=74 => {
            let cell = size * rng.random_range(0.1..0.3);
            Pattern::Spots {
                cell,
                radius: cell * rng.random_range(0.15..0.4),
                fill: rng.random_range(0.3..1.0),
            }
        }
        75..=87 => Pattern::Wood {
            axis: flat_axis(rng),
            period: size * rng.random_range(0.04..0.12),
            warp: rng.random_range(0.3..2.0),
        },
        _ => {
            let cell = size * rng.random_range(0.1..0.35);
            Pattern::Grid {
                cell,
                line: cell * rng.random_range(0.05..0.2),
            }
        }
    };
    let accent = accent_colour(rng, base);
    Material {
        base,
        accent,
        pattern,
        grain: rng.random_range(0.0..0.3),
        grain_scale: rng.random_range(0.002..0.012),
        specular: if rng.random_bool(0.6) {
            rng.random_range(0.05..0.7)
        } else {
            0.0
        },
        shininess: rng.random_range(8.0..100.0),
        seed: rng.random(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_keep_the_set_and_cornell_restores_the_defaults() {
        let mine = SynthConfig {
            images: 7,
            seed: 3,
            multi_object: true,
            ..SynthConfig::default()
        };
        for v in Variety::ALL {
            let c = mine.clone().with_variety(v);
            assert_eq!((c.images, c.seed, c.multi_object), (7, 3, true));
            assert!(c.validate().is_ok(), "{}: {:?}", v.name(), c.validate());
        }
        let back = mine.clone().with_variety(Variety::Wide);
        let back = back.with_variety(Variety::Cornell);
        assert_eq!(
            serde_json::to_string(&back).unwrap(),
            serde_json::to_string(&mine).unwrap()
        );
        // Configs written before these settings existed read as the defaults.
        let old: SynthConfig =
            serde_json::from_str(r#"{"images": 7, "seed": 3, "multi_object": true}"#).unwrap();
        assert_eq!(
            serde_json::to_string(&old).unwrap(),
            serde_json::to_string(&mine).unwrap()
        );
        let wide: SynthConfig =
            serde_json::from_str(r#"{"shapes": "wide", "depth_models": ["stereo", "tof"]}"#)
                .unwrap();
        assert_eq!(wide.shapes, Variety::Wide);
        assert_eq!(wide.depth_models, [DepthModel::Stereo, DepthModel::Tof]);
    }

    /// Busy tops are blotches, dots or grain (never outside's checks, grids or stripes), their
    /// accent well apart from the base; a share of 0 draws exactly the tables drawn before.
    #[test]
    fn busy_tables_contrast_with_coarse_patterns_only_and_cost_nothing_when_off() {
        use rand::SeedableRng;
        let mut kinds = std::collections::HashSet::new();
        for seed in 0..400 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let m = table_material(Variety::Wide, 1.0, &mut rng);
            match m.pattern {
                Pattern::Noise { .. } => kinds.insert("noise"),
                Pattern::Spots { cell, radius, .. } => {
                    assert!(cell >= 0.04 && radius < cell / 2.0, "{cell} {radius}");
                    kinds.insert("spots")
                }
                Pattern::Wood { period, .. } => {
                    assert!(period >= 0.02, "{period}");
                    kinds.insert("wood")
                }
                other => panic!("seed {seed}: {other:?}"),
            };
            let gap = (luma(m.base) - luma(m.accent)).abs();
            assert!(gap >= 0.15, "seed {seed}: {:?} {:?}", m.base, m.accent);
            let mut off = ChaCha8Rng::seed_from_u64(seed);
            let mut before = ChaCha8Rng::seed_from_u64(seed);
            assert_eq!(
                table_material(Variety::Wide, 0.0, &mut off),
                wide_table(&mut before)
            );
            assert_eq!(off.random::<u64>(), before.random::<u64>());
        }
        assert_eq!(kinds.len(), 3);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let held_out = table_material(Variety::Outside, 1.0, &mut rng);
        assert!(matches!(
            held_out.pattern,
            Pattern::Checker { .. } | Pattern::Grid { .. } | Pattern::Stripes { .. }
        ));
    }

    /// Every range of `outside` lies outside `wide`'s (touching at most at an end).
    #[test]
    fn outside_ranges_avoid_the_wide_ones() {
        let w = SynthConfig::default().with_variety(Variety::Wide);
        let o = SynthConfig::default().with_variety(Variety::Outside);
        let apart = |a: [f64; 2], b: [f64; 2]| a[1] <= b[0] || b[1] <= a[0];
        for (name, a, b) in [
            ("object_scale", w.object_scale, o.object_scale),
            (
                "camera_distance_m",
                w.camera_distance_m,
                o.camera_distance_m,
            ),
            ("tilt_deg", w.tilt_deg, o.tilt_deg),
            (
                "light_elevation_deg",
                w.light_elevation_deg,
                o.light_elevation_deg,
            ),
            ("ambient", w.ambient, o.ambient),
            ("exposure", w.exposure, o.exposure),
            ("light_tint", w.light_tint, o.light_tint),
            ("light_spread", w.light_spread, o.light_spread),
            ("depth_sigma_1m", w.depth_sigma_1m, o.depth_sigma_1m),
        ] {
            assert!(apart(a, b), "{name}: {a:?} and {b:?} overlap");
        }
        assert!(o.distractors[0] > w.distractors[1]);
        assert!(o.depth_models.iter().all(|m| !w.depth_models.contains(m)));
    }
}
