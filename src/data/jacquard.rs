//! The Jacquard data set: one folder per object holding `<scene>_<object>_RGB.png`,
//! `<scene>_<object>_perfect_depth.tiff` (float32 metres) and `<scene>_<object>_grasps.txt` with
//! `x;y;theta_deg;opening;jaw_size` per line. Jacquard's angle is measured in image coordinates,
//! the same convention as [`GraspRect`].

use super::{read_depth_tiff, read_rgb, DataError, GraspDataset, Sample};
use crate::frame::RgbdFrame;
use crate::geometry::GraspRect;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
struct Entry {
    name: String,
    dir: PathBuf,
    object_id: String,
}

/// A Jacquard data set found under a root folder.
#[derive(Debug, Clone)]
pub struct JacquardDataset {
    entries: Vec<Entry>,
}

impl JacquardDataset {
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let mut entries = Vec::new();
        for item in walkdir::WalkDir::new(root).follow_links(true) {
            let item = item.map_err(|e| {
                let path = e.path().unwrap_or(root).to_path_buf();
                DataError::io(&path, e.into())
            })?;
            let Some(name) = item
                .file_name()
                .to_str()
                .and_then(|f| f.strip_suffix("_RGB.png"))
            else {
                continue;
            };
            let dir = item.path().parent().unwrap_or(root).to_path_buf();
            let object_id = dir
                .file_name()
                .and_then(|f| f.to_str())
                .unwrap_or(name)
                .to_owned();
            entries.push(Entry {
                name: name.to_owned(),
                dir,
                object_id,
            });
        }
        entries.sort_by(|a, b| (&a.object_id, &a.name).cmp(&(&b.object_id, &b.name)));
        Ok(Self { entries })
    }
}

impl GraspDataset for JacquardDataset {
    fn len(&self) -> usize {
        self.entries.len()
    }

    fn name(&self, index: usize) -> &str {
        &self.entries[index].name
    }

    fn object_id(&self, index: usize) -> Option<&str> {
        Some(&self.entries[index].object_id)
    }

    fn kind(&self) -> &'static str {
        "jacquard"
    }

    fn load(&self, index: usize) -> Result<Sample, DataError> {
        let e = &self.entries[index];
        let file = |suffix: &str| e.dir.join(format!("{}_{suffix}", e.name));
        let rgb_path = file("RGB.png");
        let rgb = read_rgb(&rgb_path)?;
        let depth_path = file("perfect_depth.tiff");
        let depth = read_depth_tiff(&depth_path)?;
        let frame = RgbdFrame::new(rgb, depth, None).map_err(|source| DataError::Frame {
            path: depth_path,
            source,
        })?;
        let (positives, skipped_rects) = read_grasps(&file("grasps.txt"))?;
        Ok(Sample {
            name: e.name.clone(),
            frame,
            positives,
            negatives: Vec::new(),
            skipped_rects,
        })
    }
}

/// Reads Jacquard's `x;y;theta_deg;opening;jaw_size` lines; non-finite ones are skipped and counted.
pub fn read_grasps(path: &Path) -> Result<(Vec<GraspRect>, usize), DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_grasps(&text, path)
}

/// [`read_grasps`] of a file's text (`path` names it in errors).
pub fn parse_grasps(text: &str, path: &Path) -> Result<(Vec<GraspRect>, usize), DataError> {
    let mut rects = Vec::new();
    let mut skipped = 0;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let values: Result<Vec<f64>, _> =
            line.split(';').map(|v| v.trim().parse::<f64>()).collect();
        let values = values
            .map_err(|_| DataError::parse(path, n + 1, format!("`{line}` is not numbers")))?;
        let [x, y, theta, opening, jaw] = values[..] else {
            return Err(DataError::parse(
                path,
                n + 1,
                format!("expected 5 values `x;y;theta;w;h`, found {}", values.len()),
            ));
        };
        let rect = GraspRect::new(x, y, opening, jaw, theta.to_radians());
        if rect.is_valid() {
            rects.push(rect);
        } else {
            skipped += 1;
        }
    }
    Ok((rects, skipped))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::write_depth_tiff;
    use crate::frame::DepthImage;

    #[test]
    fn reads_a_jacquard_folder() {
        let dir = tempfile::tempdir().unwrap();
        let obj = dir.path().join("1a2b3c");
        std::fs::create_dir(&obj).unwrap();
        image::RgbImage::new(8, 8)
            .save(obj.join("0_1a2b3c_RGB.png"))
            .unwrap();
        write_depth_tiff(
            &obj.join("0_1a2b3c_perfect_depth.tiff"),
            &DepthImage::from_pixel(8, 8, image::Luma([1.5])),
        )
        .unwrap();
        std::fs::write(obj.join("0_1a2b3c_grasps.txt"), "4;4;90;3;1\n4;4;nan;3;1\n").unwrap();
        let data = JacquardDataset::open(dir.path()).unwrap();
        assert_eq!(data.len(), 1);
        assert_eq!(data.object_id(0), Some("1a2b3c"));
        let s = data.load(0).unwrap();
        assert_eq!(s.positives.len(), 1);
        assert_eq!(s.skipped_rects, 1);
        assert!((s.positives[0].angle - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        std::fs::write(obj.join("0_1a2b3c_grasps.txt"), "4;4;90\n").unwrap();
        let err = data.load(0).unwrap_err().to_string();
        assert!(err.contains("grasps.txt:1"), "{err}");
    }
}
