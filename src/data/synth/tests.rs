//! Unit tests of the synthetic generator: determinism, labels on their objects, the variety settings
//! and presets, validation, and the writer round trip.

use super::*;
use crate::data::cornell::CornellDataset;
use crate::data::GraspDataset;
use crate::geometry::normalize_angle;

fn config(images: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        images,
        seed,
        ..SynthConfig::default()
    }
}

fn multi(images: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        multi_object: true,
        max_objects: 4,
        catalogue_size: Some(12),
        ..config(images, seed)
    }
}

fn same_image(a: &SynthScene, b: &SynthScene) -> bool {
    let bits = |s: &SynthScene| {
        s.frame
            .depth
            .as_raw()
            .iter()
            .map(|d| d.to_bits())
            .collect::<Vec<_>>()
    };
    a.frame.rgb == b.frame.rgb
        && bits(a) == bits(b)
        && a.positives == b.positives
        && a.negatives == b.negatives
}

#[test]
fn renders_are_deterministic_and_seeds_matter() {
    let c = config(8, 7);
    let a = render_scene(&c, 3);
    assert!(same_image(&a, &render_scene(&c, 3)));
    assert!(!same_image(&a, &render_scene(&config(8, 8), 3)));
    assert!(!same_image(&a, &render_scene(&c, 4)));
    assert_eq!(a.frame.rgb.dimensions(), (640, 480));
    assert_eq!(a.frame.intrinsics, Some(Intrinsics::KINECT));
    let valid = a
        .frame
        .depth
        .as_raw()
        .iter()
        .filter(|d| d.is_finite())
        .count();
    assert!(valid > 640 * 480 / 2, "only {valid} valid depth pixels");
    assert!(a
        .frame
        .depth
        .as_raw()
        .iter()
        .filter(|d| d.is_finite())
        .all(|&d| (0.2..3.6).contains(&d)));
}

/// Positives sit on their object, open across the part's long axis, and single objects sit near
/// the image centre.
#[test]
fn positives_lie_on_their_object_across_its_long_axis() {
    for (c, index) in [
        (config(6, 1), 0),
        (config(6, 1), 2),
        (config(6, 1), 5),
        (multi(3, 2), 1),
    ] {
        let scene = render_scene(&c, index);
        assert!(!scene.positives.is_empty());
        assert_eq!(
            scene.positives.len(),
            scene
                .objects
                .iter()
                .map(|o| o.positives.len())
                .sum::<usize>()
        );
        for (i, object) in scene.objects.iter().enumerate() {
            assert!(
                !object.positives.is_empty(),
                "object {i} of image {index} has no positive"
            );
            for (rect, axis) in object.positives.iter().zip(&object.positive_axes) {
                let (x, y) = (rect.x.round() as u32, rect.y.round() as u32);
                assert_eq!(
                    scene.object_at(x, y),
                    Some(i),
                    "positive {rect:?} is off object {i}"
                );
                assert!(
                    (15.0..=30.0).contains(&rect.height),
                    "plate {}",
                    rect.height
                );
                assert!(
                    rect.width > 4.0 && rect.width < 250.0,
                    "opening {}",
                    rect.width
                );
                if let Some(axis) = axis {
                    let off = normalize_angle(rect.angle - axis).abs();
                    assert!(
                        off > 55f64.to_radians(),
                        "opening {off} rad off a part's axis"
                    );
                }
            }
            assert!(object.catalogue_id < c.catalogue_len());
        }
        if !c.multi_object {
            let [u, v] = scene.objects[0].centre;
            assert!(
                (u - 319.5).abs() <= 50.5 && (v - 239.5).abs() <= 50.5,
                "object at {u}, {v}"
            );
        }
    }
}

#[test]
fn negatives_are_off_the_object_or_along_it() {
    let scene = render_scene(&config(4, 3), 1);
    assert!(!scene.negatives.is_empty());
    for n in &scene.negatives {
        let on_object = scene
            .object_at(n.x.round() as u32, n.y.round() as u32)
            .is_some();
        let along = scene.objects[0]
            .positive_axes
            .iter()
            .flatten()
            .any(|axis| normalize_angle(n.angle - axis).abs() < 35f64.to_radians());
        assert!(
            !on_object || along,
            "negative {n:?} is on the object across it"
        );
    }
}

#[test]
fn multi_object_scenes_do_not_overlap() {
    let c = multi(4, 11);
    let mut shown = 0;
    for index in 0..4 {
        let scene = render_scene(&c, index);
        shown += scene.objects.len();
        let ids: Vec<usize> = scene.objects.iter().map(|o| o.catalogue_id).collect();
        assert_eq!(ids.last(), Some(&c.primary_object(index)));
        for (i, a) in scene.objects.iter().enumerate() {
            assert!(!a.positives.is_empty());
            for b in &scene.objects[i + 1..] {
                assert_ne!(a.catalogue_id, b.catalogue_id);
                let apart = a.bbox[2] < b.bbox[0]
                    || b.bbox[2] < a.bbox[0]
                    || a.bbox[3] < b.bbox[1]
                    || b.bbox[3] < a.bbox[1];
                assert!(apart, "{:?} overlaps {:?}", a.bbox, b.bbox);
            }
        }
    }
    assert!(
        shown > 4,
        "multi-object scenes showed only {shown} objects in 4 images"
    );
}

#[test]
fn catalogue_objects_keep_their_looks_across_images() {
    let c = SynthConfig {
        catalogue_size: Some(2),
        ..config(8, 5)
    };
    assert_eq!(
        (
            c.primary_object(0),
            c.primary_object(3),
            c.primary_object(4)
        ),
        (0, 0, 1)
    );
    let a = catalogue_object(&c, 1);
    assert_eq!(a, catalogue_object(&c, 1));
    let scene = render_scene(&c, 5);
    assert_eq!(scene.objects[0].catalogue_id, 1);
    assert_eq!(scene.objects[0].name, a.shape.kind.name());
}

#[test]
fn generate_round_trips_through_the_cornell_reader() {
    let c = SynthConfig {
        catalogue_size: Some(2),
        threads: 2,
        ..config(3, 9)
    };
    let dir = tempfile::tempdir().unwrap();
    let mut calls = Vec::new();
    let summary = generate(dir.path(), &c, |n| calls.push(n)).unwrap();
    assert_eq!(calls, vec![1, 2, 3]);
    assert_eq!(
        (
            summary.images,
            summary.catalogue_objects,
            summary.objects_shown
        ),
        (3, 2, 3)
    );
    let data = CornellDataset::open(dir.path()).unwrap();
    assert_eq!(data.len(), 3);
    assert!(
        dir.path().join("01/pcd0100r.png").is_file()
            && dir.path().join("01/pcd0102d.tiff").is_file()
    );
    let (mut positives, mut negatives) = (0, 0);
    for i in 0..3 {
        let scene = render_scene(&c, i);
        let sample = data.load(i).unwrap();
        assert_eq!(data.number(i), 100 + i as u32);
        assert_eq!(sample.positives.len(), scene.positives.len());
        assert_eq!(sample.negatives.len(), scene.negatives.len());
        for (a, b) in sample.positives.iter().zip(&scene.positives) {
            assert!((a.x - b.x).abs() < 0.02 && (a.width - b.width).abs() < 0.05);
        }
        let id = scene.objects.last().unwrap().catalogue_id.to_string();
        assert_eq!(data.object_id(i), Some(id.as_str()));
        // Depth survives the range <-> z conversion.
        let (d0, d1) = (
            scene.frame.depth.get_pixel(320, 300).0[0],
            sample.frame.depth.get_pixel(320, 300).0[0],
        );
        assert!(
            d0.is_nan() && d1.is_nan() || (d0 - d1).abs() < 1e-4,
            "{d0} vs {d1}"
        );
        positives += sample.positives.len();
        negatives += sample.negatives.len();
    }
    assert_eq!(
        (summary.positives, summary.negatives),
        (positives, negatives)
    );
    let map = std::fs::read_to_string(dir.path().join(OBJECT_MAP)).unwrap();
    assert_eq!(map.lines().count(), positives);
    assert!(map
        .lines()
        .all(|l| l.ends_with(" synthetic") && l.split_whitespace().count() == 4));

    // The same config writes the same bytes, whatever the thread count.
    let again = tempfile::tempdir().unwrap();
    generate(
        again.path(),
        &SynthConfig {
            threads: 1,
            ..c.clone()
        },
        |_| {},
    )
    .unwrap();
    for name in [
        "01/pcd0101r.png",
        "01/pcd0101d.tiff",
        "01/pcd0101cpos.txt",
        "01/pcd0101cneg.txt",
        OBJECT_MAP,
    ] {
        let a = std::fs::read(dir.path().join(name)).unwrap();
        assert_eq!(
            a,
            std::fs::read(again.path().join(name)).unwrap(),
            "{name} differs"
        );
    }
}

#[test]
fn bad_configs_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let bad = [
        config(0, 0),
        SynthConfig {
            max_objects: 0,
            ..config(2, 0)
        },
        SynthConfig {
            catalogue_size: Some(0),
            ..config(2, 0)
        },
        SynthConfig {
            camera_distance_m: [1.2, 0.6],
            ..config(2, 0)
        },
        SynthConfig {
            tilt_deg: [f64::NAN, 10.0],
            ..config(2, 0)
        },
        config(MAX_IMAGES + 1, 0),
    ];
    for c in &bad {
        assert!(c.validate().is_err(), "{c:?}");
        let err = generate(dir.path(), c, |_| {}).unwrap_err();
        assert!(matches!(err, DataError::Format { .. }), "{err}");
    }
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "a bad config wrote files"
    );
    // Rendering forces a bad config into range instead of panicking.
    let scene = render_scene(
        &SynthConfig {
            max_objects: 0,
            multi_object: true,
            ..config(0, 0)
        },
        0,
    );
    assert!(!scene.positives.is_empty());
}

/// FNV-1a over a scene's pixels and rectangles: a fingerprint that does not depend on any encoder.
fn fingerprint(scene: &SynthScene) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(scene.frame.rgb.as_raw());
    for d in scene.frame.depth.as_raw() {
        eat(&d.to_bits().to_le_bytes());
    }
    for r in scene.positives.iter().chain(&scene.negatives) {
        for v in [r.x, r.y, r.width, r.height, r.angle] {
            eat(&v.to_bits().to_le_bytes());
        }
    }
    h
}

/// The defaults draw exactly what the generator drew before the variety settings existed (these
/// values are the earlier generator's, checked against its files byte for byte).
#[test]
fn default_scenes_are_the_earlier_generators() {
    assert_eq!(fingerprint(&render_scene(&config(8, 3), 5)), GOLDEN_SINGLE);
    assert_eq!(fingerprint(&render_scene(&multi(6, 5), 2)), GOLDEN_MULTI);
    // Naming the Cornell preset changes nothing.
    let named = config(8, 3).with_variety(Variety::Cornell);
    assert_eq!(fingerprint(&render_scene(&named, 5)), GOLDEN_SINGLE);
}

const GOLDEN_SINGLE: u64 = 9_809_992_685_912_063_917;
const GOLDEN_MULTI: u64 = 16_107_587_400_385_642_566;

/// One non-default value per variety setting.
fn each_setting() -> Vec<(&'static str, SynthConfig)> {
    let c = || SynthConfig {
        catalogue_size: Some(4),
        ..config(4, 21)
    };
    vec![
        (
            "object_scale",
            SynthConfig {
                object_scale: [1.5, 1.8],
                ..c()
            },
        ),
        (
            "shapes",
            SynthConfig {
                shapes: Variety::Outside,
                ..c()
            },
        ),
        (
            "tool_share",
            SynthConfig {
                tool_share: 1.0,
                ..c()
            },
        ),
        (
            "object_looks",
            SynthConfig {
                object_looks: Variety::Wide,
                ..c()
            },
        ),
        (
            "distractors",
            SynthConfig {
                distractors: [2, 2],
                ..c()
            },
        ),
        (
            "backgrounds",
            SynthConfig {
                backgrounds: Variety::Wide,
                ..c()
            },
        ),
        (
            "light_elevation_deg",
            SynthConfig {
                light_elevation_deg: [10.0, 20.0],
                ..c()
            },
        ),
        (
            "ambient",
            SynthConfig {
                ambient: [0.05, 0.1],
                ..c()
            },
        ),
        (
            "exposure",
            SynthConfig {
                exposure: [1.5, 1.6],
                ..c()
            },
        ),
        (
            "light_tint",
            SynthConfig {
                light_tint: [0.2, 0.3],
                ..c()
            },
        ),
        (
            "light_spread",
            SynthConfig {
                light_spread: [0.3, 0.4],
                ..c()
            },
        ),
        (
            "depth_models gaussian",
            SynthConfig {
                depth_models: vec![DepthModel::Gaussian],
                ..c()
            },
        ),
        (
            "depth_models stereo",
            SynthConfig {
                depth_models: vec![DepthModel::Stereo],
                ..c()
            },
        ),
        (
            "depth_models tof",
            SynthConfig {
                depth_models: vec![DepthModel::Tof],
                ..c()
            },
        ),
        (
            "depth_sigma_1m",
            SynthConfig {
                depth_sigma_1m: [0.008, 0.01],
                ..c()
            },
        ),
        ("wide", c().with_variety(Variety::Wide)),
        ("outside", c().with_variety(Variety::Outside)),
    ]
}

#[test]
fn every_variety_setting_changes_the_scene_and_stays_deterministic() {
    let base = SynthConfig {
        catalogue_size: Some(4),
        ..config(4, 21)
    };
    let plain = render_scene(&base, 1);
    for (name, c) in each_setting() {
        assert!(c.validate().is_ok(), "{name}: {:?}", c.validate());
        let a = render_scene(&c, 1);
        assert!(!same_image(&a, &plain), "{name} changed nothing");
        assert!(!a.positives.is_empty(), "{name}: no positive");
        // The presets set every setting at once: a second render checks them all.
        if name == "wide" || name == "outside" {
            assert!(
                same_image(&a, &render_scene(&c, 1)),
                "{name} is not deterministic"
            );
        }
    }
}

#[test]
fn bad_variety_ranges_are_rejected_by_name() {
    let c = || config(2, 0);
    for (field, bad) in [
        (
            "object_scale",
            SynthConfig {
                object_scale: [2.0, 1.0],
                ..c()
            },
        ),
        (
            "object_scale",
            SynthConfig {
                object_scale: [0.0, 1.0],
                ..c()
            },
        ),
        (
            "light_elevation_deg",
            SynthConfig {
                light_elevation_deg: [30.0, 120.0],
                ..c()
            },
        ),
        (
            "ambient",
            SynthConfig {
                ambient: [f64::NAN, 0.5],
                ..c()
            },
        ),
        (
            "exposure",
            SynthConfig {
                exposure: [0.0, 1.0],
                ..c()
            },
        ),
        (
            "light_tint",
            SynthConfig {
                light_tint: [0.3, -0.3],
                ..c()
            },
        ),
        (
            "light_spread",
            SynthConfig {
                light_spread: [-0.1, 0.1],
                ..c()
            },
        ),
        (
            "depth_sigma_1m",
            SynthConfig {
                depth_sigma_1m: [0.0, 1.0],
                ..c()
            },
        ),
        (
            "distractors",
            SynthConfig {
                distractors: [3, 1],
                ..c()
            },
        ),
        (
            "tool_share",
            SynthConfig {
                tool_share: 1.5,
                ..c()
            },
        ),
        (
            "busy_tables",
            SynthConfig {
                busy_tables: -0.5,
                ..c()
            },
        ),
        (
            "distractors",
            SynthConfig {
                distractors: [0, MAX_DISTRACTORS + 1],
                ..c()
            },
        ),
        (
            "depth_models",
            SynthConfig {
                depth_models: Vec::new(),
                ..c()
            },
        ),
    ] {
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.starts_with(field), "{field}: {err}");
        // Rendering forces it into range instead.
        assert!(bad.sanitized().validate().is_ok(), "{field}");
    }
    let bad = SynthConfig {
        light_elevation_deg: [95.0, 120.0],
        distractors: [9, 2],
        depth_models: Vec::new(),
        ..c()
    };
    assert!(!render_scene(&bad, 0).positives.is_empty());
}

/// Mean opening and largest bounding-box side (pixels) of the primary objects of `c`'s images.
fn primary_sizes(c: &SynthConfig) -> (f64, f64) {
    let (mut widths, mut sides) = (Vec::new(), Vec::new());
    for i in 0..c.images {
        let scene = render_scene(c, i);
        let primary = scene.objects.last().unwrap();
        widths.extend(primary.positives.iter().map(|r| r.width));
        let b = primary.bbox;
        sides.push((b[2] - b[0]).max(b[3] - b[1]));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    (mean(&widths), mean(&sides))
}

#[test]
fn object_scale_sets_the_size_in_pixels() {
    let at = |s: f64| SynthConfig {
        object_scale: [s, s],
        ..config(3, 31)
    };
    let (small_w, small_side) = primary_sizes(&at(0.5));
    let (large_w, large_side) = primary_sizes(&at(2.0));
    assert!(
        small_w * 1.5 < large_w && small_side * 2.0 < large_side,
        "openings {small_w:.0} vs {large_w:.0}, sides {small_side:.0} vs {large_side:.0} px"
    );
    // Large objects still fit: the camera backs off rather than cropping them.
    assert!(large_side < 0.6 * 640.0, "side {large_side:.0} px");
}

/// Pixels showing labelled objects.
fn object_pixels(scene: &SynthScene) -> usize {
    scene
        .surface
        .as_raw()
        .iter()
        .filter(|&&c| c >= OBJECT_BASE)
        .count()
}

/// Whether a rectangle (and 3 px past each plate) covers another object than `own`.
fn covers_another(scene: &SynthScene, r: &GraspRect, own: usize) -> bool {
    let (s, c) = r.angle.sin_cos();
    (0..=8).any(|i| {
        let a = (i as f64 / 8.0 - 0.5) * (r.width + 6.0);
        (0..=4).any(|j| {
            let b = (j as f64 / 4.0 - 0.5) * r.height;
            let (x, y) = (r.x + a * c - b * s, r.y + a * s + b * c);
            x >= 0.0
                && y >= 0.0
                && scene
                    .object_at(x.round() as u32, y.round() as u32)
                    .is_some_and(|k| k != own)
        })
    })
}

#[test]
fn distractors_add_labelled_objects_clear_of_each_others_grasps() {
    let plain = SynthConfig {
        catalogue_size: Some(6),
        ..config(3, 17)
    };
    let busy = SynthConfig {
        distractors: [2, 3],
        ..plain.clone()
    };
    let (mut before, mut after, mut objects) = (0, 0, 0);
    for index in 0..3 {
        let a = render_scene(&plain, index);
        let b = render_scene(&busy, index);
        before += object_pixels(&a);
        after += object_pixels(&b);
        objects += b.objects.len();
        // The centred object is still the image's object, last as the object map wants it.
        assert_eq!(
            b.objects.last().unwrap().catalogue_id,
            plain.primary_object(index)
        );
        let [u, v] = b.objects.last().unwrap().centre;
        assert!((u - 319.5).abs() <= 50.5 && (v - 239.5).abs() <= 50.5);
        for (i, o) in b.objects.iter().enumerate() {
            assert!(!o.positives.is_empty(), "object {i} of image {index}");
            for r in &o.positives {
                assert!(
                    !covers_another(&b, r, i),
                    "{r:?} of object {i} reaches another"
                );
            }
        }
    }
    assert!(
        objects >= 3 + 2 * 3 - 1,
        "only {objects} objects in 3 images"
    );
    assert!(
        after > before + before / 2,
        "object pixels {before} -> {after}"
    );
}

/// Positives of wide, held-out and tool scenes sit on their object (centre pixel) and reach no
/// other.
#[test]
fn wide_and_outside_labels_stay_on_their_objects() {
    for (v, tool_share) in [
        (Variety::Wide, 0.0),
        (Variety::Outside, 0.0),
        (Variety::Wide, 1.0),
    ] {
        for multi_object in [false, true] {
            let c = SynthConfig {
                multi_object,
                catalogue_size: Some(6),
                tool_share,
                ..config(2, 41)
            }
            .with_variety(v);
            for index in 0..2 {
                let scene = render_scene(&c, index);
                assert!(!scene.negatives.is_empty(), "{v:?} {index}");
                for (i, o) in scene.objects.iter().enumerate() {
                    assert!(!o.positives.is_empty(), "{v:?} image {index} object {i}");
                    for r in &o.positives {
                        let at = scene.object_at(r.x.round() as u32, r.y.round() as u32);
                        assert_eq!(at, Some(i), "{v:?}: {r:?} is off object {i}");
                        assert!(
                            !covers_another(&scene, r, i),
                            "{v:?}: {r:?} reaches another"
                        );
                        assert!((15.0..=30.0).contains(&r.height) && r.width > 4.0);
                    }
                }
            }
        }
    }
}

#[test]
fn depth_models_leave_their_marks() {
    let with = |m: DepthModel| SynthConfig {
        depth_models: vec![m],
        ..config(2, 8)
    };
    let holes = |m: DepthModel| {
        let s = render_scene(&with(m), 0);
        s.frame
            .depth
            .as_raw()
            .iter()
            .filter(|d| !d.is_finite())
            .count()
    };
    let kinect = holes(DepthModel::Kinect);
    // Gaussian noise makes no holes; stereo makes more than the Kinect, on blank table.
    assert!(holes(DepthModel::Gaussian) < kinect, "{kinect}");
    assert!(holes(DepthModel::Stereo) > kinect, "{kinect}");
    // Every model keeps depth near the truth where it has any.
    for m in DepthModel::ALL {
        let noisy = render_scene(&with(m), 0);
        let exact = render_scene(
            &SynthConfig {
                depth_noise: 0.0,
                depth_holes: false,
                ..with(m)
            },
            0,
        );
        let (mut n, mut far) = (0, 0);
        for (a, b) in noisy
            .frame
            .depth
            .as_raw()
            .iter()
            .zip(exact.frame.depth.as_raw())
        {
            if a.is_finite() && b.is_finite() {
                n += 1;
                far += usize::from((a - b).abs() > 0.05);
            }
        }
        assert!(
            n > 640 * 480 / 3 && far < n / 50,
            "{}: {far} of {n} off",
            m.name()
        );
    }
}

/// Every drawn image keeps its labels through the writer and the Cornell reader, new shape names
/// included, and wide files do not depend on the thread count.
#[test]
fn wide_sets_round_trip_and_do_not_depend_on_threads() {
    let c = SynthConfig {
        threads: 2,
        catalogue_size: Some(3),
        ..config(3, 13)
    }
    .with_variety(Variety::Wide);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let summary = generate(a.path(), &c, |_| {}).unwrap();
    generate(
        b.path(),
        &SynthConfig {
            threads: 1,
            ..c.clone()
        },
        |_| {},
    )
    .unwrap();
    let data = CornellDataset::open(a.path()).unwrap();
    assert_eq!(data.len(), 3);
    let positives: usize = (0..3).map(|i| data.load(i).unwrap().positives.len()).sum();
    assert_eq!(positives, summary.positives);
    for name in [
        "01/pcd0100r.png",
        "01/pcd0102d.tiff",
        "01/pcd0101cpos.txt",
        OBJECT_MAP,
    ] {
        let x = std::fs::read(a.path().join(name)).unwrap();
        assert_eq!(
            x,
            std::fs::read(b.path().join(name)).unwrap(),
            "{name} differs"
        );
    }
}
