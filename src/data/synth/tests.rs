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
    let a = catalogue_object(5, 1);
    assert_eq!(a, catalogue_object(5, 1));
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
