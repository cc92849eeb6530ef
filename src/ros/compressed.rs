//! image_transport's compressed payloads decoded into the images the node pairs: `compressed`
//! colour (jpeg or png) and `compressedDepth` (a 12-byte header, then a 16-bit png holding
//! millimetres for 16UC1 or quantised inverse depth for 32FC1).

use super::convert::{depth_in_millimetres, millimetres_to_metres, DepthMessage, InputError};
use super::msgs::{CompressedImage, Image};
use crate::frame::DepthImage;
use image::{DynamicImage, ImageReader, Limits};
use serde_bytes::ByteBuf;
use std::io::Cursor;
use std::time::Instant;

/// The colour topic's suffix under the raw topic, as image_transport names it.
pub const RGB_SUFFIX: &str = "compressed";
/// The depth topic's suffix.
pub const DEPTH_SUFFIX: &str = "compressedDepth";
/// compressedDepth's header: the format (an enum as int32) and two float quantisation
/// parameters.
const DEPTH_HEADER: usize = 12;

/// The largest image decoded, pixels. Fuzzing builds decode at most 256x256: the limits are
/// checked the same way, and images of up to 16 M pixels held that target at 300 runs a second.
#[cfg(not(fuzzing))]
const DECODE_MAX_PIXELS: u64 = super::convert::MAX_PIXELS;
#[cfg(fuzzing)]
const DECODE_MAX_PIXELS: u64 = 256 * 256;

fn decode(topic: &'static str, format: &str, data: &[u8]) -> Result<DynamicImage, InputError> {
    let fail = |reason: String| InputError::Compressed {
        topic,
        format: format.into(),
        reason,
    };
    if data.is_empty() {
        return Err(fail("no data".into()));
    }
    let mut reader = ImageReader::new(Cursor::new(data))
        .with_guessed_format()
        .map_err(|e| fail(e.to_string()))?;
    let side = (DECODE_MAX_PIXELS as f64).sqrt() as u32 * 4;
    let mut limits = Limits::default();
    limits.max_image_width = Some(side);
    limits.max_image_height = Some(side);
    // Room for the largest accepted image at 16 bits per channel, 4 channels.
    limits.max_alloc = Some(DECODE_MAX_PIXELS * 8);
    reader.limits(limits);
    let img = guarded(|| reader.decode()).map_err(fail)?;
    if u64::from(img.width()) * u64::from(img.height()) > DECODE_MAX_PIXELS {
        return Err(InputError::TooLarge {
            topic,
            width: img.width(),
            height: img.height(),
            limit: DECODE_MAX_PIXELS,
        });
    }
    Ok(img)
}

/// Runs a third-party decoder: one that panics on malformed data (zune-jpeg 0.5.15 did, found
/// by fuzzing) costs this one frame, not the topic's reader task.
fn guarded(
    decode: impl FnOnce() -> image::ImageResult<DynamicImage>,
) -> Result<DynamicImage, String> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(decode)) {
        Ok(decoded) => decoded.map_err(|e| e.to_string()),
        Err(_) => Err("the decoder failed on malformed data".into()),
    }
}

/// A `compressed` colour image (jpeg or png, any channel layout) as an rgb8 Image with its
/// header.
pub fn rgb_image(msg: &CompressedImage) -> Result<Image, InputError> {
    const TOPIC: &str = "rgb/image/compressed";
    let rgb = decode(TOPIC, &msg.format, &msg.data)?.into_rgb8();
    Ok(Image {
        header: msg.header.clone(),
        height: rgb.height(),
        width: rgb.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: rgb.width() * 3,
        data: ByteBuf::from(rgb.into_raw()),
    })
}

/// A `compressedDepth` image as the depth the pairer takes (a bad one carries its error, as a
/// bad raw depth image does).
pub fn depth_message(msg: &CompressedImage) -> DepthMessage {
    let start = Instant::now();
    let depth = depth_image(msg);
    DepthMessage {
        header: msg.header.clone(),
        depth,
        converted_in: start.elapsed(),
    }
}

/// The `data` of a compressedDepth message as compressed_depth_image_transport writes it: the
/// 12-byte header (format word, then the two quantisation floats `depth_image` reads) and the
/// png. The inverse of what the node reads, for the tests and the fuzz seeds.
pub fn depth_data(quant_a: f32, quant_b: f32, png: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(DEPTH_HEADER + png.len());
    out.extend(0i32.to_le_bytes());
    out.extend(quant_a.to_le_bytes());
    out.extend(quant_b.to_le_bytes());
    out.extend_from_slice(png);
    out
}

fn depth_image(msg: &CompressedImage) -> Result<DepthImage, InputError> {
    const TOPIC: &str = "depth/image/compressedDepth";
    let fail = |reason: &str| InputError::Compressed {
        topic: TOPIC,
        format: msg.format.clone(),
        reason: reason.into(),
    };
    // "32FC1; compressedDepth png" (or "... rvl"); the original encoding comes first.
    let mut parts = msg.format.split(';').map(str::trim);
    let encoding = parts.next().unwrap_or_default();
    let codec = parts.next().unwrap_or("compressedDepth");
    if !codec.starts_with("compressedDepth") {
        return Err(fail("not a compressedDepth format"));
    }
    if codec.contains("rvl") {
        return Err(fail("the rvl codec is not supported; use png"));
    }
    let millimetres = depth_in_millimetres(TOPIC, encoding)?;
    if msg.data.len() <= DEPTH_HEADER {
        return Err(fail("shorter than the 12-byte compressedDepth header"));
    }
    let word = |i: usize| {
        <[u8; 4]>::try_from(&msg.data[i..i + 4]).expect("four bytes of the checked header")
    };
    let (quant_a, quant_b) = (f32::from_le_bytes(word(4)), f32::from_le_bytes(word(8)));
    let img = decode(TOPIC, &msg.format, &msg.data[DEPTH_HEADER..])?;
    let DynamicImage::ImageLuma16(raw) = img else {
        return Err(fail("the png is not 16-bit grey"));
    };
    let (w, h) = raw.dimensions();
    let metres: Vec<f32> = if millimetres {
        raw.into_raw()
            .into_iter()
            .map(millimetres_to_metres)
            .collect()
    } else {
        if !(quant_a.is_finite() && quant_b.is_finite()) {
            return Err(fail("quantisation parameters are not finite"));
        }
        // 0 is no reading; otherwise the stored value is quant_a / depth + quant_b.
        raw.into_raw()
            .into_iter()
            .map(|v| {
                let d = quant_a / (f32::from(v) - quant_b);
                if v == 0 || !(d.is_finite() && d > 0.0) {
                    f32::NAN
                } else {
                    d
                }
            })
            .collect()
    };
    Ok(DepthImage::from_raw(w, h, metres).expect("one value per pixel"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, ImageFormat, Luma, RgbImage};

    fn png<P>(img: &ImageBuffer<P, Vec<P::Subpixel>>) -> Vec<u8>
    where
        [P::Subpixel]: image::EncodableLayout,
        P: image::PixelWithColorType,
    {
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), ImageFormat::Png)
            .unwrap();
        out
    }

    fn compressed(format: &str, data: Vec<u8>) -> CompressedImage {
        CompressedImage {
            format: format.into(),
            data: ByteBuf::from(data),
            ..Default::default()
        }
    }

    #[test]
    fn a_panicking_decoder_is_an_error_not_a_panic() {
        let err = guarded(|| panic!("overflow in a decoder")).unwrap_err();
        assert!(err.contains("malformed"), "{err}");
        let fine = guarded(|| Ok(DynamicImage::new_rgb8(2, 1))).unwrap();
        assert_eq!((fine.width(), fine.height()), (2, 1));
    }

    #[test]
    fn colour_png_comes_back_as_rgb8() {
        let img = RgbImage::from_fn(5, 3, |x, y| image::Rgb([x as u8 * 40, y as u8 * 80, 7]));
        let msg = rgb_image(&compressed("rgb8; png compressed rgb8", png(&img))).unwrap();
        assert_eq!(
            (msg.width, msg.height, msg.encoding.as_str()),
            (5, 3, "rgb8")
        );
        assert_eq!(msg.data.as_slice(), img.as_raw().as_slice());
    }

    #[test]
    fn depth_in_millimetres_and_quantised_inverse_depth() {
        let mm = ImageBuffer::<Luma<u16>, _>::from_raw(3, 1, vec![0u16, 750, 1234]).unwrap();
        let d = depth_image(&compressed(
            "16UC1; compressedDepth png",
            depth_data(0.0, 0.0, &png(&mm)),
        ))
        .unwrap();
        assert!(d.as_raw()[0].is_nan());
        assert_eq!(&d.as_raw()[1..], &[0.75, 1.234]);

        // image_transport's defaults: depth_max 10 m, quantisation 100.
        let a = 100.0f32 * 101.0;
        let b = 1.0 - a / 10.0;
        let depths = [0.5f32, 0.8, 2.0];
        let stored: Vec<u16> = std::iter::once(0)
            .chain(depths.iter().map(|z| (a / z + b).round() as u16))
            .collect();
        let q = ImageBuffer::<Luma<u16>, _>::from_raw(4, 1, stored).unwrap();
        let d = depth_image(&compressed(
            "32FC1; compressedDepth png",
            depth_data(a, b, &png(&q)),
        ))
        .unwrap();
        assert!(d.as_raw()[0].is_nan());
        for (got, want) in d.as_raw()[1..].iter().zip(depths) {
            // Quantisation: under a millimetre at these depths.
            assert!((got - want).abs() < 1e-3, "{got} vs {want}");
        }
    }

    #[test]
    fn truncated_corrupt_or_foreign_payloads_are_refused() {
        let mm = ImageBuffer::<Luma<u16>, _>::from_raw(4, 4, vec![900u16; 16]).unwrap();
        let good = depth_data(0.0, 0.0, &png(&mm));
        let cut = good[..good.len() - 10].to_vec();
        for (format, data) in [
            ("16UC1; compressedDepth png", cut),
            ("16UC1; compressedDepth png", good[..8].to_vec()),
            ("16UC1; compressedDepth png", vec![0u8; 40]),
            ("16UC1; compressedDepth rvl", good.clone()),
            ("8UC3; compressedDepth png", good.clone()),
            ("png", good.clone()),
        ] {
            let e = depth_image(&compressed(format, data)).unwrap_err();
            assert!(
                matches!(
                    e,
                    InputError::Compressed { .. } | InputError::Encoding { .. }
                ),
                "{format}: {e}"
            );
        }
        // An 8-bit png where 16 bits of depth belong.
        let grey = ImageBuffer::<Luma<u8>, _>::from_raw(2, 2, vec![1u8; 4]).unwrap();
        let e = depth_image(&compressed(
            "16UC1; compressedDepth png",
            depth_data(0.0, 0.0, &png(&grey)),
        ))
        .unwrap_err();
        assert!(e.to_string().contains("16-bit"), "{e}");
        for data in [
            vec![],
            b"\x89PNG\r\n\x1a\n garbage".to_vec(),
            vec![0xff, 0xd8, 0xff],
        ] {
            assert!(rgb_image(&compressed("jpeg", data)).is_err());
        }
    }
}
