//! Cornell's point clouds: PCD ascii (`FIELDS x y z rgb index`), one line per valid pixel, with
//! `index` -> row = index / width, column = index % width. Coordinates are millimetres.

use super::DataError;
use crate::files::write_atomic;
use crate::frame::DepthImage;
use image::{Luma, RgbImage};
use std::io::{BufRead, BufReader, Write};
use std::path::Path;

/// Reads a Cornell point cloud into a `width` x `height` image of ranges (distance from the camera
/// centre, metres), NaN where the cloud has no point. This is the common GG-CNN conversion, the one
/// the `pcdXXXXd.tiff` files in circulation were made with.
pub fn read_pcd_range(path: &Path, width: u32, height: u32) -> Result<DepthImage, DataError> {
    let file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    parse_pcd_range(BufReader::new(file), path, width, height)
}

/// [`read_pcd_range`] of a reader (`path` names it in errors).
pub fn parse_pcd_range(
    reader: impl BufRead,
    path: &Path,
    width: u32,
    height: u32,
) -> Result<DepthImage, DataError> {
    let mut range = DepthImage::from_pixel(width, height, Luma([f32::NAN]));
    let mut fields: Option<[usize; 4]> = None;
    let mut in_data = false;
    let pixels = width as usize * height as usize;
    for (n, line) in reader.lines().enumerate() {
        let line_no = n + 1;
        let line = line.map_err(|e| DataError::io(path, e))?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if !in_data {
            let mut words = line.split_whitespace();
            match words.next() {
                Some("FIELDS") => {
                    let names: Vec<&str> = words.collect();
                    let find = |name: &str| {
                        names.iter().position(|f| *f == name).ok_or_else(|| {
                            DataError::parse(path, line_no, format!("FIELDS lacks `{name}`"))
                        })
                    };
                    fields = Some([find("x")?, find("y")?, find("z")?, find("index")?]);
                }
                Some("DATA") => {
                    if words.next() != Some("ascii") {
                        return Err(DataError::parse(path, line_no, "only `DATA ascii` is read"));
                    }
                    if fields.is_none() {
                        return Err(DataError::parse(path, line_no, "DATA before FIELDS"));
                    }
                    in_data = true;
                }
                Some(_) => {} // VERSION, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS
                None => {}
            }
            continue;
        }
        let [fx, fy, fz, fi] = fields.expect("checked at DATA");
        let values: Vec<&str> = line.split_whitespace().collect();
        let get = |k: usize| -> Result<f64, DataError> {
            values
                .get(k)
                .ok_or_else(|| DataError::parse(path, line_no, "too few values"))?
                .parse::<f64>()
                .map_err(|e| DataError::parse(path, line_no, format!("not a number: {e}")))
        };
        let (x, y, z, index) = (get(fx)?, get(fy)?, get(fz)?, get(fi)?);
        if index < 0.0 || index.fract() != 0.0 || index as usize >= pixels {
            return Err(DataError::parse(
                path,
                line_no,
                format!("index {index} outside a {width}x{height} image"),
            ));
        }
        // In f32, as stored: a point too far for f32 would otherwise become an infinite range.
        let r = ((x * x + y * y + z * z).sqrt() / 1000.0) as f32;
        if r.is_finite() && r > 0.0 {
            let i = index as u32;
            range.put_pixel(i % width, i / width, Luma([r]));
        }
    }
    if !in_data {
        return Err(DataError::format(
            path,
            "no `DATA ascii` line: not a PCD file",
        ));
    }
    Ok(range)
}

/// Writes a Cornell-style PCD ascii cloud from points in millimetres (optical frame), one per valid
/// pixel, with colours packed the way PCL packs `rgb`.
pub fn write_pcd(
    path: &Path,
    points_mm: &[Option<[f32; 3]>],
    rgb: &RgbImage,
) -> Result<(), DataError> {
    let valid = points_mm.iter().filter(|p| p.is_some()).count();
    write_atomic(path, |w| {
        writeln!(w, "# .PCD v.7 - Point Cloud Data file format")?;
        writeln!(w, "FIELDS x y z rgb index")?;
        writeln!(w, "SIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1")?;
        writeln!(w, "WIDTH {valid}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0")?;
        writeln!(w, "POINTS {valid}\nDATA ascii")?;
        for (i, p) in points_mm.iter().enumerate() {
            if let Some([x, y, z]) = p {
                let px = rgb
                    .get_pixel(i as u32 % rgb.width(), i as u32 / rgb.width())
                    .0;
                let packed = f32::from_bits(
                    (u32::from(px[0]) << 16) | (u32::from(px[1]) << 8) | u32::from(px[2]),
                );
                writeln!(w, "{x:.4} {y:.4} {z:.4} {packed:e} {i}")?;
            }
        }
        Ok(())
    })
    .map_err(|e| DataError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_points_into_pixels() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pcd0100.txt");
        std::fs::write(
            &path,
            "# .PCD v.7\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n\
             WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n\
             0 0 700 4.2e-39 5\n300 0 400 4.2e-39 7\n",
        )
        .unwrap();
        let d = read_pcd_range(&path, 4, 2).unwrap();
        assert!((d.get_pixel(1, 1).0[0] - 0.7).abs() < 1e-6);
        assert!((d.get_pixel(3, 1).0[0] - 0.5).abs() < 1e-6);
        assert!(d.get_pixel(0, 0).0[0].is_nan());
    }

    #[test]
    fn a_point_too_far_for_f32_is_a_hole_not_an_infinite_range() {
        // Found by the `cornell_pcd` fuzz target: -5.6e147 mm is finite in f64, infinite in f32.
        let text = format!(
            "FIELDS x y z rgb index\nDATA ascii\n-12.5 -{}30.25 700.5 0 5\n0 0 700 0 6\n",
            "5".repeat(146)
        );
        let d = parse_pcd_range(text.as_bytes(), Path::new("pcd0100.txt"), 4, 2).unwrap();
        assert!(d.get_pixel(1, 1).0[0].is_nan());
        assert!((d.get_pixel(2, 1).0[0] - 0.7).abs() < 1e-6);
    }

    #[test]
    fn malformed_lines_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pcd0100.txt");
        std::fs::write(
            &path,
            "FIELDS x y z rgb index\nDATA ascii\n1 2 3 4 0\n1 2 oops 4 1\n",
        )
        .unwrap();
        let err = read_pcd_range(&path, 4, 2).unwrap_err().to_string();
        assert!(err.contains("pcd0100.txt:4"), "{err}");
        std::fs::write(&path, "FIELDS x y z rgb index\nDATA ascii\n1 2 3 4 99\n").unwrap();
        let err = read_pcd_range(&path, 4, 2).unwrap_err().to_string();
        assert!(err.contains(":3") && err.contains("outside"), "{err}");
        std::fs::write(&path, "FIELDS x y z rgb\nDATA ascii\n").unwrap();
        assert!(read_pcd_range(&path, 4, 2).is_err());
    }
}
