//! The training curves as a picture, like the first paper's Figure 4: loss on the left, accuracy on
//! the right, training and validation. Text needs a TrueType font; the system's DejaVu or Liberation
//! Sans is used, and without one no picture is drawn (the CSV has the same numbers).

use super::EpochRecord;
use crate::files::save_png_atomic;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;
use thiserror::Error;

/// Why the curves could not be drawn or written.
#[derive(Debug, Error)]
pub enum PlotError {
    /// plotters' drawing errors, as text (their type is generic over the backend).
    #[error("{0}")]
    Draw(String),
    #[error("plot buffer size")]
    Buffer,
    #[error(transparent)]
    Save(#[from] std::io::Error),
}

/// A plotters error as a [`PlotError::Draw`].
fn draw(e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw(e.to_string())
}

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers a system font with plotters once; false when none is found.
fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        for path in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

fn panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    title: &str,
    series: &[Series],
    epochs: f64,
    fixed_max: Option<f64>,
) -> Result<(), PlotError> {
    let ymax = fixed_max.unwrap_or_else(|| {
        series
            .iter()
            .flat_map(|(_, _, p)| p.iter().map(|(_, y)| *y))
            .filter(|y| y.is_finite())
            .fold(0.0f64, f64::max)
            .max(1e-6)
            * 1.05
    });
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..epochs.max(1.0), 0.0..ymax)
        .map_err(draw)?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .draw()
        .map_err(draw)?;
    for (name, colour, points) in series {
        if points.is_empty() {
            continue;
        }
        let c = *colour;
        chart
            .draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))
            .map_err(draw)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(draw)
}

/// Draws the curves into a PNG at `path` (atomically). `Ok(false)`: no font, nothing drawn.
pub fn plot_curves(history: &[EpochRecord], path: &Path) -> Result<bool, PlotError> {
    if !font_ready() {
        return Ok(false);
    }
    let (w, h) = (1200u32, 450u32);
    let mut buffer = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw)?;
        let (left, right) = root.split_horizontally(w / 2);
        let x = |r: &EpochRecord| (r.epoch + 1) as f64;
        let epochs = history.len() as f64;
        let pick = |f: fn(&EpochRecord) -> Option<f64>| -> Vec<(f64, f64)> {
            history
                .iter()
                .filter_map(|r| f(r).map(|v| (x(r), v)))
                .collect()
        };
        panel(
            &left,
            "loss",
            &[
                ("train", BLUE, pick(|r| Some(r.train_loss))),
                ("validation", RED, pick(|r| r.val_loss)),
            ],
            epochs,
            None,
        )?;
        panel(
            &right,
            "rectangle-metric accuracy",
            &[
                ("train", BLUE, pick(|r| Some(r.train_accuracy))),
                ("validation", RED, pick(|r| r.val_accuracy)),
            ],
            epochs,
            Some(1.0),
        )?;
        root.present().map_err(draw)?;
    }
    let img = image::RgbImage::from_raw(w, h, buffer).ok_or(PlotError::Buffer)?;
    save_png_atomic(&img, path)?;
    Ok(true)
}
