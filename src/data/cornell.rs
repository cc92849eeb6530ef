//! The Cornell grasping data set, in its real layout: folders `01`..`10` holding `pcdXXXXr.png`
//! (colour), `pcdXXXXcpos.txt` / `pcdXXXXcneg.txt` (rectangles, four `x y` lines each, corner 1 -> 2
//! along the opening), `pcdXXXX.txt` (PCD ascii point cloud) and, where a user converted it,
//! `pcdXXXXd.tiff` (float32 depth). Any folder nesting is accepted; a flat folder works too.
//!
//! Cornell depth, both the converted TIFFs and the range computed from the clouds, is the distance
//! from the camera centre. Frames carry depth along the optical axis (as ROS depth images do), so
//! the reader converts with the Kinect intrinsics and the writer converts back.

use super::pcd::{read_pcd_range, write_pcd};
use super::{read_depth_tiff, read_rgb, write_depth_tiff, DataError, GraspDataset, Sample};
use crate::files::{save_png_atomic, write_atomic};
use crate::frame::{DepthImage, Intrinsics, RgbdFrame};
use crate::geometry::GraspRect;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// File names of the object maps looked for in a data set's root.
pub const OBJECT_MAP_NAMES: [&str; 2] = ["cgd_objects.txt", "z.txt"];

#[derive(Debug, Clone)]
struct Entry {
    number: u32,
    name: String,
    dir: PathBuf,
    object_id: Option<String>,
}

impl Entry {
    fn file(&self, suffix: &str) -> PathBuf {
        self.dir.join(format!("{}{suffix}", self.name))
    }
}

/// A Cornell data set found under a root folder.
#[derive(Debug, Clone)]
pub struct CornellDataset {
    root: PathBuf,
    entries: Vec<Entry>,
    object_map: Option<PathBuf>,
}

/// The image number of a Cornell colour file name (`pcd0100r.png` -> 100).
fn image_number(file_name: &str) -> Option<u32> {
    let digits = file_name.strip_prefix("pcd")?.strip_suffix("r.png")?;
    (digits.len() == 4 && digits.bytes().all(|b| b.is_ascii_digit()))
        .then(|| digits.parse().ok())
        .flatten()
}

impl CornellDataset {
    /// Finds every `pcdXXXXr.png` under `root` and the object map beside them, if any.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let mut entries = Vec::new();
        for item in walkdir::WalkDir::new(root).follow_links(true) {
            let item = item.map_err(|e| {
                let path = e.path().unwrap_or(root).to_path_buf();
                DataError::io(&path, e.into())
            })?;
            let Some(number) = item.file_name().to_str().and_then(image_number) else {
                continue;
            };
            entries.push(Entry {
                number,
                name: format!("pcd{number:04}"),
                dir: item.path().parent().unwrap_or(root).to_path_buf(),
                object_id: None,
            });
        }
        entries.sort_by_key(|e| e.number);
        let mut data = Self {
            root: root.to_path_buf(),
            entries,
            object_map: None,
        };
        if let Some(map) = OBJECT_MAP_NAMES
            .iter()
            .map(|n| root.join(n))
            .find(|p| p.is_file())
        {
            data = data.with_object_map(&map)?;
        }
        Ok(data)
    }

    /// Uses `path` (`<image> <object id> ...` per line) for object ids.
    pub fn with_object_map(mut self, path: &Path) -> Result<Self, DataError> {
        let map = read_object_map(path)?;
        for e in &mut self.entries {
            e.object_id = map.get(&e.number).cloned();
        }
        self.object_map = Some(path.to_path_buf());
        Ok(self)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn object_map(&self) -> Option<&Path> {
        self.object_map.as_deref()
    }

    /// Image number of entry `index` (`pcd0100` -> 100).
    pub fn number(&self, index: usize) -> u32 {
        self.entries[index].number
    }
}

impl GraspDataset for CornellDataset {
    fn len(&self) -> usize {
        self.entries.len()
    }

    fn name(&self, index: usize) -> &str {
        &self.entries[index].name
    }

    fn object_id(&self, index: usize) -> Option<&str> {
        self.entries[index].object_id.as_deref()
    }

    fn kind(&self) -> &'static str {
        "cornell"
    }

    fn load(&self, index: usize) -> Result<Sample, DataError> {
        let e = &self.entries[index];
        let rgb_path = e.file("r.png");
        let rgb = read_rgb(&rgb_path)?;
        let (w, h) = rgb.dimensions();
        let tiff = e.file("d.tiff");
        let cloud = e.file(".txt");
        let intrinsics = Intrinsics::KINECT;
        let range = if tiff.is_file() {
            Some((read_depth_tiff(&tiff)?, tiff))
        } else if cloud.is_file() {
            Some((read_pcd_range(&cloud, w, h)?, cloud))
        } else {
            None
        };
        // A frame without a depth file is read as colour only.
        let frame = match range {
            Some((range, depth_path)) => {
                let depth = range_to_z(&range, &intrinsics);
                RgbdFrame::new(rgb, depth, Some(intrinsics)).map_err(|source| DataError::Frame {
                    path: depth_path,
                    source,
                })?
            }
            None => {
                RgbdFrame::rgb_only(rgb, Some(intrinsics)).map_err(|source| DataError::Frame {
                    path: rgb_path.clone(),
                    source,
                })?
            }
        };
        let (positives, skipped_pos) = read_rectangles(&e.file("cpos.txt"))?;
        let cneg = e.file("cneg.txt");
        let (negatives, skipped_neg) = if cneg.is_file() {
            read_rectangles(&cneg)?
        } else {
            (Vec::new(), 0)
        };
        Ok(Sample {
            name: e.name.clone(),
            frame,
            positives,
            negatives,
            skipped_rects: skipped_pos + skipped_neg,
        })
    }
}

/// Reads a Cornell rectangle file. Returns the rectangles and how many were skipped for NaN corners.
pub fn read_rectangles(path: &Path) -> Result<(Vec<GraspRect>, usize), DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_rectangles(&text, path)
}

/// [`read_rectangles`] of a file's text (`path` names it in errors).
pub fn parse_rectangles(text: &str, path: &Path) -> Result<(Vec<GraspRect>, usize), DataError> {
    let mut corners: Vec<[f64; 2]> = Vec::with_capacity(4);
    let mut first_line = 0;
    let mut rects = Vec::new();
    let mut skipped = 0;
    for (n, line) in text.lines().enumerate() {
        let line_no = n + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let values: Vec<&str> = line.split_whitespace().collect();
        if values.len() != 2 {
            return Err(DataError::parse(
                path,
                line_no,
                format!("expected `x y`, found {} values", values.len()),
            ));
        }
        let parse = |s: &str| {
            s.parse::<f64>()
                .map_err(|_| DataError::parse(path, line_no, format!("`{s}` is not a number")))
        };
        if corners.is_empty() {
            first_line = line_no;
        }
        corners.push([parse(values[0])?, parse(values[1])?]);
        if corners.len() == 4 {
            let c = [corners[0], corners[1], corners[2], corners[3]];
            corners.clear();
            let rect = GraspRect::from_corners(&c);
            if c.iter().flatten().all(|v| v.is_finite()) && rect.is_valid() {
                rects.push(rect);
            } else {
                skipped += 1;
            }
        }
    }
    if !corners.is_empty() {
        return Err(DataError::parse(
            path,
            first_line,
            format!(
                "rectangle starting here has {} corners, not 4",
                corners.len()
            ),
        ));
    }
    Ok((rects, skipped))
}

/// Writes rectangles in Cornell's format (two decimals, as the data set has them), atomically.
pub fn write_rectangles(path: &Path, rects: &[GraspRect]) -> Result<(), DataError> {
    write_atomic(path, |w| {
        for r in rects {
            for [x, y] in r.corners() {
                writeln!(w, "{x:.2} {y:.2}")?;
            }
        }
        Ok(())
    })
    .map_err(|e| DataError::io(path, e))
}

/// Reads `<image number> <object id> ...` lines; one line per rectangle, so images repeat.
pub fn read_object_map(path: &Path) -> Result<HashMap<u32, String>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_object_map(&text, path)
}

/// [`read_object_map`] of a file's text.
pub fn parse_object_map(text: &str, path: &Path) -> Result<HashMap<u32, String>, DataError> {
    let mut map = HashMap::new();
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        let Some(image) = words.next() else { continue };
        let number: u32 = image.trim_start_matches("pcd").parse().map_err(|_| {
            DataError::parse(path, n + 1, format!("`{image}` is not an image number"))
        })?;
        let object = words
            .next()
            .ok_or_else(|| DataError::parse(path, n + 1, "missing object id"))?;
        map.insert(number, object.to_owned());
    }
    Ok(map)
}

/// One frame to write in Cornell's layout.
pub struct CornellRecord<'a> {
    pub number: u32,
    pub frame: &'a RgbdFrame,
    pub positives: &'a [GraspRect],
    pub negatives: &'a [GraspRect],
    pub write_point_cloud: bool,
}

/// The folder Cornell keeps image `number` in (`pcd0100` -> `01`).
pub fn folder_of(number: u32) -> String {
    format!("{:02}", number / 100)
}

/// Writes one frame as Cornell does: `NN/pcdXXXXr.png`, `d.tiff` (range, metres), `cpos.txt`,
/// `cneg.txt` and optionally the `.txt` point cloud. Every file is written atomically.
pub fn write_record(root: &Path, record: &CornellRecord) -> Result<(), DataError> {
    let dir = root.join(folder_of(record.number));
    std::fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
    let base = dir.join(format!("pcd{:04}", record.number));
    let with = |suffix: &str| PathBuf::from(format!("{}{suffix}", base.display()));
    let frame = record.frame;
    let intrinsics = frame.intrinsics.unwrap_or(Intrinsics::KINECT);
    let png = with("r.png");
    save_png_atomic(&frame.rgb, &png).map_err(|e| DataError::io(&png, e))?;
    write_depth_tiff(&with("d.tiff"), &z_to_range(&frame.depth, &intrinsics))?;
    write_rectangles(&with("cpos.txt"), record.positives)?;
    write_rectangles(&with("cneg.txt"), record.negatives)?;
    if record.write_point_cloud {
        let (w, h) = frame.depth.dimensions();
        let points: Vec<Option<[f32; 3]>> = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| {
                let z = frame.depth.get_pixel(u, v).0[0];
                z.is_finite().then(|| {
                    intrinsics
                        .deproject(u as f64, v as f64, z as f64 * 1000.0)
                        .map(|c| c as f32)
                })
            })
            .collect();
        write_pcd(&with(".txt"), &points, &frame.rgb)?;
    }
    Ok(())
}

/// Appends `<image> <object id> <name> <background>` lines (one per positive rectangle, as Cornell's
/// own map has them) to a writer.
pub fn write_object_map_lines(
    w: &mut impl Write,
    number: u32,
    object_id: u32,
    object_name: &str,
    rect_count: usize,
) -> std::io::Result<()> {
    for _ in 0..rect_count.max(1) {
        writeln!(w, "{number:04} {object_id} {object_name} synthetic")?;
    }
    Ok(())
}

/// Factor from depth along the optical axis to distance from the camera centre at pixel (u, v).
fn ray_length(k: &Intrinsics, u: u32, v: u32) -> f32 {
    let a = (u as f64 - k.cx) / k.fx;
    let b = (v as f64 - k.cy) / k.fy;
    (1.0 + a * a + b * b).sqrt() as f32
}

fn range_to_z(range: &DepthImage, k: &Intrinsics) -> DepthImage {
    DepthImage::from_fn(range.width(), range.height(), |u, v| {
        image::Luma([range.get_pixel(u, v).0[0] / ray_length(k, u, v)])
    })
}

fn z_to_range(depth: &DepthImage, k: &Intrinsics) -> DepthImage {
    DepthImage::from_fn(depth.width(), depth.height(), |u, v| {
        image::Luma([depth.get_pixel(u, v).0[0] * ray_length(k, u, v)])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_rectangles_are_skipped_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pcd0100cpos.txt");
        std::fs::write(
            &path,
            "1 1\n11 1\n11 5\n1 5\nNaN NaN\n3 3\n4 4\n5 5\n\n2 2\n12 2\n12 6\n2 6\n",
        )
        .unwrap();
        let (rects, skipped) = read_rectangles(&path).unwrap();
        assert_eq!(rects.len(), 2);
        assert_eq!(skipped, 1);
    }

    #[test]
    fn malformed_rectangles_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pcd0100cpos.txt");
        std::fs::write(&path, "1 1\n11 1\n11 five\n1 5\n").unwrap();
        let err = read_rectangles(&path).unwrap_err().to_string();
        assert!(err.contains("pcd0100cpos.txt:3"), "{err}");
        std::fs::write(&path, "1 1\n11 1\n11 5\n1 5\n2 2\n3 3\n").unwrap();
        let err = read_rectangles(&path).unwrap_err().to_string();
        assert!(err.contains(":5") && err.contains("2 corners"), "{err}");
        std::fs::write(&path, "1 1 1\n").unwrap();
        assert!(read_rectangles(&path).is_err());
    }

    #[test]
    fn image_numbers_from_file_names() {
        assert_eq!(image_number("pcd0100r.png"), Some(100));
        assert_eq!(image_number("pcd1034r.png"), Some(1034));
        assert_eq!(image_number("pcd100r.png"), None);
        assert_eq!(image_number("pcd0100d.tiff"), None);
        assert_eq!(folder_of(1034), "10");
    }

    #[test]
    fn range_and_z_convert_both_ways() {
        let k = Intrinsics::KINECT;
        let z = DepthImage::from_pixel(640, 480, image::Luma([0.7]));
        let back = range_to_z(&z_to_range(&z, &k), &k);
        assert!((back.get_pixel(0, 0).0[0] - 0.7).abs() < 1e-6);
        assert!(z_to_range(&z, &k).get_pixel(0, 0).0[0] > 0.8);
    }
}
