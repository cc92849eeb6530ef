use crate::args::DetectorArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use grasp_detector::data::read_depth_tiff;
use grasp_detector::detector::{Detections, Detector};
use grasp_detector::files::save_png_atomic;
use grasp_detector::frame::{DepthImage, Intrinsics, RgbdFrame};
use grasp_detector::overlay::{draw_rect, RectStyle};
use image::Luma;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct DetectArgs {
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// Colour image (PNG or JPEG).
    #[arg(long)]
    pub rgb: PathBuf,
    /// Depth image: float TIFF in metres, or 16-bit PNG/TIFF in millimetres. Without it (or with
    /// every pixel a hole) the network sees colour only and no grasp gets a 3D pose.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Camera intrinsics `fx,fy,cx,cy` for 3D grasps; `kinect` for Cornell's camera.
    #[arg(long)]
    pub intrinsics: Option<String>,
    /// Most grasps reported.
    #[arg(long, default_value_t = 5)]
    pub top_k: usize,
    /// Write the picture of the grasps here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

fn parse_intrinsics(s: &str) -> Result<Intrinsics> {
    if s == "kinect" {
        return Ok(Intrinsics::KINECT);
    }
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--intrinsics `{s}`: expected fx,fy,cx,cy"))?;
    let [fx, fy, cx, cy] = v[..] else {
        bail!("--intrinsics `{s}`: expected four numbers fx,fy,cx,cy");
    };
    let k = Intrinsics { fx, fy, cx, cy };
    k.validate()?;
    Ok(k)
}

/// Reads depth in metres: float TIFF, or 16-bit millimetres (PNG or TIFF).
pub fn read_depth(path: &Path) -> Result<DepthImage> {
    let is_tiff = matches!(
        path.extension().and_then(|e| e.to_str()),
        Some("tif" | "tiff" | "TIF" | "TIFF")
    );
    if is_tiff {
        return Ok(read_depth_tiff(path)?);
    }
    let img = image::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mm = img.to_luma16();
    Ok(DepthImage::from_fn(mm.width(), mm.height(), |x, y| {
        let v = mm.get_pixel(x, y).0[0];
        Luma([if v == 0 {
            f32::NAN
        } else {
            f32::from(v) / 1000.0
        }])
    }))
}

pub fn run(args: DetectArgs) -> Result<()> {
    let detector = args.detector.detector(args.top_k)?;
    let rgb = image::open(&args.rgb)
        .with_context(|| format!("reading {}", args.rgb.display()))?
        .to_rgb8();
    let intrinsics = args
        .intrinsics
        .as_deref()
        .map(parse_intrinsics)
        .transpose()?;
    let frame = match &args.depth {
        Some(path) => RgbdFrame::new_or_rgb_only(rgb, Some(read_depth(path)?), intrinsics)
            .with_context(|| format!("{} + {}", args.rgb.display(), path.display()))?,
        None => {
            RgbdFrame::rgb_only(rgb, intrinsics).with_context(|| args.rgb.display().to_string())?
        }
    };
    if args.depth.is_some() && !frame.has_depth() {
        tracing::warn!("the depth image has no valid pixel: detecting on colour only");
    }
    let detections = detector.detect(&frame, None);
    if let Some(out) = &args.out {
        save_png_atomic(&overlay(&frame, &detections), out)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    print(&detector, &detections, args.json)
}

/// The frame with its grasps: the best one bold, the others thin.
pub fn overlay(frame: &RgbdFrame, d: &Detections) -> image::RgbImage {
    let mut img = frame.rgb.clone();
    for g in d.grasps.iter().skip(1).rev() {
        draw_rect(&mut img, &g.rect, RectStyle::NEGATIVE);
    }
    if let Some(best) = d.grasps.first() {
        draw_rect(&mut img, &best.rect, RectStyle::POSITIVE);
    }
    img
}

fn print(detector: &Detector, d: &Detections, json: bool) -> Result<()> {
    if json {
        let value = serde_json::json!({
            "model": detector.kind().name(),
            "inputs": d.inputs,
            "grasps": d.grasps,
            "proposals": d.proposals,
            "times_ms": {
                "proposals": d.times.proposals.as_secs_f64() * 1e3,
                "preprocess": d.times.preprocess.as_secs_f64() * 1e3,
                "inference": d.times.inference.as_secs_f64() * 1e3,
                "decode": d.times.decode.as_secs_f64() * 1e3,
            },
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    println!(
        "model {} on {} ({} grasps)",
        detector.kind(),
        d.inputs.name(),
        d.grasps.len()
    );
    println!("rank      x       y   width  height   angle  score  position (m)");
    for (i, g) in d.grasps.iter().enumerate() {
        let pos = g.pose.map_or("-".to_string(), |p| {
            format!(
                "{:.3} {:.3} {:.3}",
                p.position[0], p.position[1], p.position[2]
            )
        });
        println!(
            "{:>4} {:>6.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>6.3}  {pos}",
            i + 1,
            g.rect.x,
            g.rect.y,
            g.rect.width,
            g.rect.height,
            g.rect.angle.to_degrees(),
            g.score
        );
    }
    let t = d.times;
    println!(
        "time: proposals {:.1} ms, preprocess {:.1} ms, inference {:.1} ms, decode {:.1} ms",
        t.proposals.as_secs_f64() * 1e3,
        t.preprocess.as_secs_f64() * 1e3,
        t.inference.as_secs_f64() * 1e3,
        t.decode.as_secs_f64() * 1e3
    );
    Ok(())
}
