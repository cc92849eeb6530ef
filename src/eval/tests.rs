use super::*;
use crate::data::{Sample, SplitKind};
use crate::frame::DepthImage;
use image::{Luma, Rgb, RgbImage};
use std::path::Path;

/// An in-memory data set: image `i` carries `i` in its first red pixel, so a fake predictor can
/// tell frames apart without seeing labels.
struct Fake {
    truths: Vec<Vec<GraspRect>>,
    objects: Option<Vec<String>>,
    broken: Option<usize>,
    names: Vec<String>,
}

impl Fake {
    fn new(truths: Vec<Vec<GraspRect>>) -> Self {
        let names = (0..truths.len())
            .map(|i| format!("pcd{:04}", 100 + i))
            .collect();
        Self {
            truths,
            objects: None,
            broken: None,
            names,
        }
    }
}

impl GraspDataset for Fake {
    fn len(&self) -> usize {
        self.truths.len()
    }
    fn name(&self, index: usize) -> &str {
        &self.names[index]
    }
    fn object_id(&self, index: usize) -> Option<&str> {
        self.objects.as_ref().map(|o| o[index].as_str())
    }
    fn load(&self, index: usize) -> Result<Sample, DataError> {
        if self.broken == Some(index) {
            let path = Path::new("/data/01").join(format!("{}r.png", self.names[index]));
            return Err(DataError::io(
                &path,
                std::io::Error::new(std::io::ErrorKind::InvalidData, "truncated PNG"),
            ));
        }
        let mut rgb = RgbImage::new(16, 16);
        rgb.put_pixel(0, 0, Rgb([index as u8, 0, 0]));
        let frame = RgbdFrame::new(rgb, DepthImage::from_pixel(16, 16, Luma([1.0])), None).unwrap();
        Ok(Sample {
            name: self.names[index].clone(),
            frame,
            positives: self.truths[index].clone(),
            negatives: Vec::new(),
            skipped_rects: 0,
        })
    }
    fn kind(&self) -> &'static str {
        "fake"
    }
}

fn truth() -> GraspRect {
    GraspRect::new(100.0, 100.0, 60.0, 20.0, 0.0)
}

/// Predictions of known quality against [`truth`]: a 60 px wide plate shifted by `dx` along its
/// opening has IoU (60 - dx) / (60 + dx).
fn predictions() -> Vec<Option<GraspRect>> {
    let t = truth();
    vec![
        Some(t),                       // IoU 1: succeeds everywhere
        Some(t.translated(24.5, 0.0)), // IoU 0.420: up to 0.40
        Some(t.translated(31.0, 0.0)), // IoU 0.319: up to 0.30
        Some(GraspRect::new(100.0, 100.0, 60.0, 20.0, 40f64.to_radians())), // turned: fails
    ]
}

fn counts(r: &MetricReport) -> Vec<usize> {
    r.thresholds.iter().map(|t| t.successes).collect()
}

#[test]
fn a_run_scores_what_the_predictor_saw_and_times_it() {
    let data = Fake::new(vec![vec![truth()]; 4]);
    let preds = predictions();
    let mut calls = 0;
    let mut seen = Vec::new();
    let report = evaluate_frames(
        &data,
        &[0, 1, 2, 3],
        &EvalOptions::default(),
        |frame| {
            calls += 1;
            let i = frame.rgb.get_pixel(0, 0).0[0] as usize;
            (preds[i].map(|r| (r, 0.5)), StageTimes::default())
        },
        |done| seen.push(done),
    )
    .unwrap();
    assert_eq!(calls, 5, "one untimed warm-up run, then one per image");
    assert_eq!(seen, vec![1, 2, 3, 4]);
    assert_eq!(report.metric.frames, 4);
    assert_eq!(counts(&report.metric), vec![3, 3, 2, 2, 1]);
    assert_eq!(report.metric.thresholds[0].accuracy, 0.75);
    let success: Vec<bool> = report.images.iter().map(|r| r.success).collect();
    assert_eq!(success, vec![true, true, true, false]);
    assert!((report.images[1].best_iou - 35.5 / 84.5).abs() < 1e-9);
    assert_eq!(report.images[3].best_iou, 0.0, "turned 40 degrees");
    assert_eq!(report.images[2].name, "pcd0102");
    assert!(report.frames_per_second > 0.0 && report.mean_ms.total >= report.mean_ms.load);
    // The same numbers as the pure scoring.
    let truths = vec![vec![truth()]; 4];
    let pure = score_predictions(&preds, &truths, 30f64.to_radians(), &DEFAULT_IOU_THRESHOLDS);
    assert_eq!(pure, report.metric);
}

#[test]
fn a_subset_is_scored_in_its_order_and_empty_predictions_fail() {
    let data = Fake::new(vec![vec![truth()]; 4]);
    let options = EvalOptions {
        warmup: false,
        ..EvalOptions::default()
    };
    let report = evaluate_frames(
        &data,
        &[3, 0],
        &options,
        |frame| {
            let i = frame.rgb.get_pixel(0, 0).0[0];
            let top = (i == 0).then_some((truth(), 1.0));
            (top, StageTimes::default())
        },
        |_| {},
    )
    .unwrap();
    let names: Vec<&str> = report.images.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, vec!["pcd0103", "pcd0100"]);
    assert_eq!(counts(&report.metric), vec![1; 5]);
    assert_eq!(report.images[0].prediction, None);
    assert!(!report.images[0].success);

    // An image whose labels were all unreadable stays in the denominator, counted.
    let data = Fake::new(vec![vec![], vec![truth()]]);
    let report = evaluate_frames(
        &data,
        &[0, 1],
        &options,
        |_| (Some((truth(), 1.0)), StageTimes::default()),
        |_| {},
    )
    .unwrap();
    assert_eq!(report.without_positives, 1);
    assert_eq!(report.metric.thresholds[0].accuracy, 0.5);
}

#[test]
fn unreadable_images_stop_the_run_naming_the_file() {
    let mut data = Fake::new(vec![vec![truth()]; 3]);
    data.broken = Some(1);
    let err = evaluate_frames(
        &data,
        &[0, 1, 2],
        &EvalOptions::default(),
        |_| (None, StageTimes::default()),
        |_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("pcd0101r.png"), "{err}");

    let run = |indices: &[usize]| {
        evaluate_frames(
            &data,
            indices,
            &EvalOptions::default(),
            |_| (None, StageTimes::default()),
            |_| {},
        )
    };
    assert!(matches!(run(&[]), Err(EvalError::NoImages)));
    assert!(matches!(
        run(&[0, 7]),
        Err(EvalError::Index { index: 7, len: 3 })
    ));
}

#[test]
fn folds_select_test_images_and_refuse_what_cannot_be() {
    let mut data = Fake::new(vec![vec![truth()]; 10]);
    assert_eq!(
        test_indices(&data, None).unwrap(),
        (0..10).collect::<Vec<_>>()
    );
    let image = FoldChoice {
        kind: SplitKind::Image,
        fold: 1,
        folds: 5,
        seed: 3,
    };
    assert_eq!(
        test_indices(&data, Some(&image)).unwrap(),
        crate::data::Folds::image_wise(10, 5, 3).unwrap().test(1)
    );
    let err = test_indices(&data, Some(&FoldChoice { fold: 5, ..image })).unwrap_err();
    assert!(err.to_string().contains("fold 5 does not exist"), "{err}");

    let object = FoldChoice {
        kind: SplitKind::Object,
        ..image
    };
    let err = test_indices(&data, Some(&object)).unwrap_err();
    assert!(err.to_string().contains("object map"), "{err}");
    let ids: Vec<String> = (0..10).map(|i| format!("obj{}", i / 2)).collect();
    data.objects = Some(ids.clone());
    let test = test_indices(&data, Some(&object)).unwrap();
    assert_eq!(test.len(), 2);
    assert_eq!(ids[test[0]], ids[test[1]], "one object, both of its images");
}
