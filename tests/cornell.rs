//! The Cornell reader on the real frames, the writer/reader round trip, and malformed files.

mod common;

use common::{grasp_bin, real_cornell_dir};
use grasp_detector::data::cornell::{write_record, CornellDataset, CornellRecord};
use grasp_detector::data::{open_dataset, GraspDataset};
use grasp_detector::frame::{DepthImage, Intrinsics, RgbdFrame};
use grasp_detector::geometry::GraspRect;
use image::{Luma, Rgb, RgbImage};

#[test]
fn real_frames_load_with_their_labels() {
    let data = CornellDataset::open(&real_cornell_dir()).expect("open ../shared/data/cornell");
    assert_eq!(data.len(), 2);
    assert_eq!((data.name(0), data.name(1)), ("pcd0100", "pcd0101"));
    // Both frames show object 26 (the remote controller) in cgd_objects.txt.
    assert_eq!(data.object_id(0), Some("26"));
    let expected_rects = [4, 5];
    for (i, &n) in expected_rects.iter().enumerate() {
        let s = data.load(i).unwrap();
        assert_eq!((s.frame.width(), s.frame.height()), (640, 480));
        assert_eq!(s.positives.len(), n, "{}", s.name);
        assert_eq!(s.skipped_rects, 0);
        assert_eq!(s.frame.intrinsics, Some(Intrinsics::KINECT));
        // Labels sit on the object near the image centre, and depth there is a plausible table.
        for r in &s.positives {
            assert!(
                (200.0..340.0).contains(&r.x) && (240.0..360.0).contains(&r.y),
                "{r:?}"
            );
            assert!((40.0..70.0).contains(&r.width) && (20.0..30.0).contains(&r.height));
            let z = s.frame.depth.get_pixel(r.x as u32, r.y as u32).0[0];
            assert!((0.6..1.5).contains(&z), "depth {z} at {r:?}");
        }
    }
    // pcd0100: the remote stands upright, so its grasps open horizontally; pcd0101: the case lies
    // sideways, so they open vertically.
    assert!(data.load(0).unwrap().positives[0].angle.abs() < 1e-9);
    assert!(
        (data.load(1).unwrap().positives[0].angle.abs() - std::f64::consts::FRAC_PI_2).abs() < 1e-9
    );
}

fn test_frame() -> RgbdFrame {
    let rgb = RgbImage::from_fn(640, 480, |x, y| Rgb([(x % 256) as u8, (y % 256) as u8, 7]));
    let mut depth = DepthImage::from_fn(640, 480, |x, y| Luma([0.6 + (x + y) as f32 * 1e-4]));
    depth.put_pixel(10, 10, Luma([f32::NAN]));
    RgbdFrame::new(rgb, depth, Some(Intrinsics::KINECT)).unwrap()
}

#[test]
fn written_sets_read_back_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame();
    let pos = vec![
        GraspRect::new(320.25, 240.5, 60.0, 20.0, 0.3),
        GraspRect::new(100.0, 400.0, 35.5, 18.0, -1.2),
    ];
    let neg = vec![GraspRect::new(300.0, 200.0, 50.0, 20.0, 1.5)];
    for (number, cloud) in [(100, false), (101, true)] {
        write_record(
            dir.path(),
            &CornellRecord {
                number,
                frame: &frame,
                positives: &pos,
                negatives: &neg,
                write_point_cloud: cloud,
            },
        )
        .unwrap();
    }
    // Image 101 keeps only its point cloud: depth must come from the cloud.
    std::fs::remove_file(dir.path().join("01/pcd0101d.tiff")).unwrap();
    assert!(dir.path().join("01/pcd0101.txt").is_file());
    let data = open_dataset(dir.path()).unwrap();
    assert_eq!(data.len(), 2);
    for i in 0..2 {
        let s = data.load(i).unwrap();
        assert_eq!(s.frame.rgb, frame.rgb);
        assert_eq!((s.positives.len(), s.negatives.len()), (2, 1));
        for (a, b) in s.positives.iter().zip(&pos) {
            // Corners are written with two decimals.
            assert!(
                (a.x - b.x).abs() < 0.01 && (a.y - b.y).abs() < 0.01,
                "{a:?} {b:?}"
            );
            assert!((a.width - b.width).abs() < 0.02 && (a.angle - b.angle).abs() < 1e-3);
        }
        for (x, y) in [(0, 0), (320, 240), (639, 479), (200, 50)] {
            let (got, want) = (
                s.frame.depth.get_pixel(x, y).0[0],
                frame.depth.get_pixel(x, y).0[0],
            );
            assert!(
                (got - want).abs() < 2e-5,
                "{} at ({x}, {y}): {got} vs {want}",
                s.name
            );
        }
        assert!(s.frame.depth.get_pixel(10, 10).0[0].is_nan());
    }
}

#[test]
fn malformed_files_give_errors_that_name_them() {
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame();
    let pos = [GraspRect::new(320.0, 240.0, 60.0, 20.0, 0.3)];
    write_record(
        dir.path(),
        &CornellRecord {
            number: 100,
            frame: &frame,
            positives: &pos,
            negatives: &[],
            write_point_cloud: false,
        },
    )
    .unwrap();
    let folder = dir.path().join("01");
    let load_err = || {
        open_dataset(dir.path())
            .unwrap()
            .load(0)
            .unwrap_err()
            .to_string()
    };
    let truncate = |name: &str| {
        let p = folder.join(name);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        bytes
    };
    let png = truncate("pcd0100r.png");
    assert!(load_err().contains("pcd0100r.png"), "{}", load_err());
    std::fs::write(folder.join("pcd0100r.png"), png).unwrap();
    let tiff = truncate("pcd0100d.tiff");
    assert!(load_err().contains("pcd0100d.tiff"), "{}", load_err());
    std::fs::write(folder.join("pcd0100d.tiff"), tiff).unwrap();
    let cpos = std::fs::read(folder.join("pcd0100cpos.txt")).unwrap();
    std::fs::write(folder.join("pcd0100cpos.txt"), "1 2\n3 x\n").unwrap();
    assert!(load_err().contains("pcd0100cpos.txt:2"), "{}", load_err());
    std::fs::remove_file(folder.join("pcd0100cpos.txt")).unwrap();
    assert!(load_err().contains("pcd0100cpos.txt"), "{}", load_err());

    // The command-line tool reports the same error and exits non-zero, without a panic.
    let out = grasp_bin()
        .args(["show", dir.path().to_str().unwrap(), "--out"])
        .arg(dir.path().join("x.png"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("pcd0100cpos.txt") && !stderr.contains("panicked"),
        "{stderr}"
    );

    // Without a depth file the frame is read as colour only, labels and all.
    std::fs::write(folder.join("pcd0100cpos.txt"), cpos).unwrap();
    std::fs::remove_file(folder.join("pcd0100d.tiff")).unwrap();
    let sample = open_dataset(dir.path()).unwrap().load(0).unwrap();
    assert!(!sample.frame.has_depth() && !sample.positives.is_empty());
}

#[test]
fn show_and_stats_run_on_the_real_frames() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("show.png");
    let out = grasp_bin()
        .arg("show")
        .arg(real_cornell_dir())
        .args(["--index", "1", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let drawn = image::open(&png).unwrap().to_rgb8();
    // The first label's opening edge (corner 1 -> 2, x = 247) is drawn in the opening colour.
    assert_eq!(*drawn.get_pixel(247, 290), Rgb([230, 30, 30]));
    let out = grasp_bin()
        .args(["dataset", "stats", "--json"])
        .arg(real_cornell_dir())
        .output()
        .unwrap();
    assert!(out.status.success());
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(stats["images"], 2);
    assert_eq!(stats["positives"], 9);
    assert_eq!(stats["objects"], 1);
}
