//! Real Cornell frames as 224x224 colour crops with their positive rectangles (no depth): files
//! `pcdXXXXr_preprocessed_K.png` with `pcdXXXXr_preprocessed_K.txt` beside them, or in sibling
//! folders `Images/` and `Annotations/`. Each crop is Cornell's 320x320 centre window of frame
//! XXXX, turned and shifted: the whole crop is the network's view (proposal mode `full`).
//!
//! A label line is `cls xmin ymin xmax ymax` in crop pixels: the box is the rectangle before its
//! turn (width along the opening, height the plate), and `cls = round((theta + 90) / 10) + 1` with
//! theta the opening's angle counter-clockwise on screen; this project's angle turns clockwise, so
//! it is `90 - (cls - 1) * 10` degrees.
//!
//! A frame's object is its id in Cornell's `cgd_objects.txt`: one found in the root (or its
//! parent) is used, else the map built in here, which holds all of Cornell's 1,035 images.

use super::{read_rgb, DataError, GraspDataset, Sample};
use crate::frame::RgbdFrame;
use crate::geometry::GraspRect;
use crate::proposals::ProposalMode;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Cornell's image -> object map (`image_number object_id` lines).
const BUILT_IN_OBJECTS: &str = include_str!("cornell_objects.txt");

#[derive(Debug, Clone)]
struct Crop {
    name: String,
    image: PathBuf,
    labels: PathBuf,
    frame_number: u32,
    object_id: Option<String>,
}

/// A folder of Cornell crops.
#[derive(Debug, Clone)]
pub struct CornellCropsDataset {
    crops: Vec<Crop>,
}

/// Frame number and crop index of a crop's file name (`pcd0100r_preprocessed_3.png` -> (100, 3)).
pub fn crop_name(file_name: &str) -> Option<(u32, u32)> {
    let rest = file_name.strip_prefix("pcd")?.strip_suffix(".png")?;
    let (digits, k) = rest.split_once("r_preprocessed_")?;
    let ok = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    (digits.len() == 4 && ok(digits) && ok(k))
        .then(|| Some((digits.parse().ok()?, k.parse().ok()?)))?
}

/// The built-in map of Cornell image numbers to object ids.
pub fn built_in_object_map() -> HashMap<u32, String> {
    BUILT_IN_OBJECTS
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            Some((w.next()?.parse().ok()?, w.next()?.to_owned()))
        })
        .collect()
}

impl CornellCropsDataset {
    /// Finds every crop under `root` (one level of `Images/` + `Annotations/` or flat).
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let images = if root.join("Images").is_dir() {
            root.join("Images")
        } else {
            root.to_path_buf()
        };
        let labels_dir = if root.join("Annotations").is_dir() {
            root.join("Annotations")
        } else {
            images.clone()
        };
        let objects = match [
            root.join("cgd_objects.txt"),
            root.join("../cgd_objects.txt"),
        ]
        .into_iter()
        .find(|p| p.is_file())
        {
            Some(p) => super::cornell::read_object_map(&p)?,
            None => built_in_object_map(),
        };
        let listing = std::fs::read_dir(&images).map_err(|e| DataError::io(&images, e))?;
        let mut crops = Vec::new();
        for item in listing {
            let item = item.map_err(|e| DataError::io(&images, e))?;
            let file = item.file_name();
            let Some(file) = file.to_str() else { continue };
            let Some((frame_number, _)) = crop_name(file) else {
                continue;
            };
            let stem = file.trim_end_matches(".png");
            crops.push(Crop {
                name: stem.to_owned(),
                image: item.path(),
                labels: labels_dir.join(format!("{stem}.txt")),
                frame_number,
                object_id: objects.get(&frame_number).cloned(),
            });
        }
        crops.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(Self { crops })
    }

    /// The Cornell frame a crop was cut from.
    pub fn frame_number(&self, index: usize) -> u32 {
        self.crops[index].frame_number
    }
}

/// Reads a crop's label file; an empty file is a crop without positives.
pub fn read_crop_labels(path: &Path) -> Result<Vec<GraspRect>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_crop_labels(&text, path)
}

/// [`read_crop_labels`] of a file's text (`path` names it in errors).
pub fn parse_crop_labels(text: &str, path: &Path) -> Result<Vec<GraspRect>, DataError> {
    let mut rects = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| DataError::parse(path, n + 1, "expected `cls xmin ymin xmax ymax`"))?;
        let [cls, x0, y0, x1, y1] = v[..] else {
            return Err(DataError::parse(
                path,
                n + 1,
                format!(
                    "expected 5 numbers (cls xmin ymin xmax ymax), found {}",
                    v.len()
                ),
            ));
        };
        let bad = !v.iter().all(|x| x.is_finite())
            || cls.fract() != 0.0
            || !(1.0..=19.0).contains(&cls)
            || x1 <= x0
            || y1 <= y0;
        if bad {
            return Err(DataError::parse(
                path,
                n + 1,
                format!("not a rectangle: {line:?} (cls 1..19, xmax > xmin, ymax > ymin)"),
            ));
        }
        let degrees = 90.0 - (cls - 1.0) * 10.0;
        rects.push(GraspRect::new(
            (x0 + x1) / 2.0,
            (y0 + y1) / 2.0,
            x1 - x0,
            y1 - y0,
            degrees.to_radians(),
        ));
    }
    Ok(rects)
}

impl GraspDataset for CornellCropsDataset {
    fn len(&self) -> usize {
        self.crops.len()
    }

    fn name(&self, index: usize) -> &str {
        &self.crops[index].name
    }

    fn object_id(&self, index: usize) -> Option<&str> {
        self.crops[index].object_id.as_deref()
    }

    fn kind(&self) -> &'static str {
        "cornell_crops"
    }

    fn view(&self) -> ProposalMode {
        ProposalMode::Full
    }

    fn load(&self, index: usize) -> Result<Sample, DataError> {
        let c = &self.crops[index];
        let rgb = read_rgb(&c.image)?;
        let frame = RgbdFrame::rgb_only(rgb, None).map_err(|source| DataError::Frame {
            path: c.image.clone(),
            source,
        })?;
        let positives = if c.labels.is_file() {
            read_crop_labels(&c.labels)?
        } else {
            return Err(DataError::format(
                &c.image,
                format!("no label file {}", c.labels.display()),
            ));
        };
        Ok(Sample {
            name: c.name.clone(),
            frame,
            positives,
            negatives: Vec::new(),
            skipped_rects: 0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_names() {
        assert_eq!(crop_name("pcd0100r_preprocessed_3.png"), Some((100, 3)));
        assert_eq!(crop_name("pcd1034r_preprocessed_12.png"), Some((1034, 12)));
        assert_eq!(crop_name("pcd0100r.png"), None);
        assert_eq!(crop_name("pcd010r_preprocessed_3.png"), None);
        assert_eq!(crop_name("pcd0100r_preprocessed_.png"), None);
        assert_eq!(crop_name("pcd0100r_preprocessed_3.txt"), None);
    }

    #[test]
    fn the_built_in_map_holds_every_cornell_image() {
        let map = built_in_object_map();
        assert_eq!(map.len(), 1035);
        assert_eq!(map[&0].as_str(), "0");
        assert!(map.values().all(|id| id.parse::<u32>().is_ok()));
    }

    #[test]
    fn labels_become_rectangles_with_clockwise_angles() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        // cls 10: theta 0 (horizontal); cls 1: theta -90 (vertical); cls 13: theta 30 ccw.
        std::fs::write(&p, "10 10 20 50 30\n1 0 0 10 4\n13 100 100 140 110\n\n").unwrap();
        let r = read_crop_labels(&p).unwrap();
        assert_eq!(r.len(), 3);
        assert!((r[0].x - 30.0).abs() < 1e-9 && (r[0].y - 25.0).abs() < 1e-9);
        assert!((r[0].width - 40.0).abs() < 1e-9 && (r[0].height - 10.0).abs() < 1e-9);
        assert!(r[0].angle.abs() < 1e-9);
        assert!((r[1].angle.abs() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!((r[2].angle + 30f64.to_radians()).abs() < 1e-9);
        std::fs::write(&p, "10 10 20 5 30\n").unwrap();
        let e = read_crop_labels(&p).unwrap_err().to_string();
        assert!(
            e.contains("a.txt:1") && e.contains("not a rectangle"),
            "{e}"
        );
        std::fs::write(&p, "10 10 20\n").unwrap();
        assert!(read_crop_labels(&p)
            .unwrap_err()
            .to_string()
            .contains("5 numbers"));
        std::fs::write(&p, "").unwrap();
        assert!(read_crop_labels(&p).unwrap().is_empty());
    }
}
