//! Colour images of the data sets (Cornell, Cornell crops, Jacquard): any format `image` reads,
//! told by the file's extension, as rgb8.

use super::DataError;
use image::{ImageFormat, ImageReader, RgbImage};
use std::io::Cursor;
use std::path::Path;

/// Reads a colour image file as rgb8.
pub fn read_rgb(path: &Path) -> Result<RgbImage, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    decode_rgb(&bytes, path)
}

/// [`read_rgb`] of a file's bytes; `path` gives the format (its extension) and names it in errors.
/// `image`'s default limits hold: a header claiming more than 512 MiB of pixels is refused before
/// anything is allocated.
pub fn decode_rgb(bytes: &[u8], path: &Path) -> Result<RgbImage, DataError> {
    let format = ImageFormat::from_path(path).map_err(|e| DataError::format(path, e))?;
    let image = ImageReader::with_format(Cursor::new(bytes), format)
        .decode()
        .map_err(|e| DataError::format(path, e))?;
    Ok(image.into_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A PNG signature and IHDR chunk for a `w` x `h` rgb8 image, then an empty IDAT and IEND.
    fn png_header(w: u32, h: u32) -> Vec<u8> {
        fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
            out.extend((data.len() as u32).to_be_bytes());
            let start = out.len();
            out.extend(kind);
            out.extend(data);
            let crc = crc32(&out[start..]);
            out.extend(crc.to_be_bytes());
        }
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = w.to_be_bytes().to_vec();
        ihdr.extend(h.to_be_bytes());
        ihdr.extend([8, 2, 0, 0, 0]);
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(
            &mut out,
            b"IDAT",
            &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
        );
        chunk(&mut out, b"IEND", &[]);
        out
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = 0xffff_ffffu32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ 0xedb8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }

    #[test]
    fn a_header_claiming_a_huge_image_is_refused_not_allocated() {
        let path = Path::new("pcd0100r.png");
        // 60000 x 60000 rgb8 is 10.8 GB: refused by the limits, quickly.
        let err = decode_rgb(&png_header(60_000, 60_000), path).unwrap_err();
        assert!(err.to_string().contains("pcd0100r.png"), "{err}");
        // The same header of a small image gets as far as its (empty) pixel data.
        assert!(decode_rgb(&png_header(4, 4), path).is_err());
        let mut ok = Vec::new();
        RgbImage::from_pixel(3, 2, image::Rgb([1, 2, 3]))
            .write_to(&mut Cursor::new(&mut ok), ImageFormat::Png)
            .unwrap();
        assert_eq!(decode_rgb(&ok, path).unwrap().dimensions(), (3, 2));
    }
}
