//! Depth images as single-channel TIFF files, in metres.

use super::DataError;
use crate::files::write_atomic;
use crate::frame::{is_valid_depth, DepthImage};
use std::io::{BufReader, Read, Seek};
use std::path::Path;
use tiff::decoder::{Decoder, DecodingResult};
use tiff::encoder::{colortype::Gray32Float, TiffEncoder};

/// Reads a depth TIFF: 32/64-bit float in metres, or 16-bit unsigned in millimetres. Zero, negative
/// and non-finite values become NaN holes.
pub fn read_depth_tiff(path: &Path) -> Result<DepthImage, DataError> {
    let file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    decode_depth_tiff(BufReader::new(file), path)
}

/// [`read_depth_tiff`] of a reader (`path` names it in errors). The `tiff` crate's default limits
/// hold: a header claiming more than 256 MiB of pixels is refused before anything is allocated.
pub fn decode_depth_tiff<R: Read + Seek>(reader: R, path: &Path) -> Result<DepthImage, DataError> {
    let tiff_err = |e: tiff::TiffError| DataError::format(path, format!("bad TIFF: {e}"));
    let mut decoder = Decoder::new(reader).map_err(tiff_err)?;
    let (width, height) = decoder.dimensions().map_err(tiff_err)?;
    let values: Vec<f32> = match decoder.read_image().map_err(tiff_err)? {
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|d| d as f32).collect(),
        DecodingResult::U16(v) => v.into_iter().map(|mm| mm as f32 / 1000.0).collect(),
        _ => {
            return Err(DataError::format(
                path,
                "depth TIFF must be float32, float64 or uint16 (mm)",
            ))
        }
    };
    let expected = width as usize * height as usize;
    if values.len() != expected {
        return Err(DataError::format(
            path,
            format!(
                "depth TIFF has {} values, {width}x{height} needs {expected} (one channel only)",
                values.len()
            ),
        ));
    }
    let values = values
        .into_iter()
        .map(|d| if is_valid_depth(d) { d } else { f32::NAN })
        .collect();
    DepthImage::from_raw(width, height, values)
        .ok_or_else(|| DataError::format(path, "depth TIFF size mismatch"))
}

/// Writes a float32 depth TIFF in metres, atomically.
pub fn write_depth_tiff(path: &Path, depth: &DepthImage) -> Result<(), DataError> {
    write_atomic(path, |w| {
        let mut encoder = TiffEncoder::new(w).map_err(std::io::Error::other)?;
        encoder
            .write_image::<Gray32Float>(depth.width(), depth.height(), depth.as_raw())
            .map_err(std::io::Error::other)
    })
    .map_err(|e| DataError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    #[test]
    fn round_trip_keeps_values_and_holes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.tiff");
        let mut depth = DepthImage::from_pixel(5, 3, Luma([0.75]));
        depth.put_pixel(1, 2, Luma([f32::NAN]));
        write_depth_tiff(&path, &depth).unwrap();
        let back = read_depth_tiff(&path).unwrap();
        assert_eq!(back.dimensions(), (5, 3));
        assert_eq!(back.get_pixel(0, 0).0[0], 0.75);
        assert!(back.get_pixel(1, 2).0[0].is_nan());
    }

    #[test]
    fn truncated_file_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.tiff");
        write_depth_tiff(&path, &DepthImage::from_pixel(64, 64, Luma([1.0]))).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 3]).unwrap();
        let err = read_depth_tiff(&path).unwrap_err().to_string();
        assert!(err.contains("d.tiff"), "{err}");
    }
}
