//! sensor_msgs <-> our frames and detections. Every check a camera driver (or a bad publisher)
//! can fail is made here, before any pixel is read, so that no input can panic the node.

use super::msgs::{CameraInfo, Header, Image};
use crate::frame::{is_valid_depth, DepthImage, FrameError, Intrinsics};
use image::RgbImage;
use multiversion::multiversion;
use serde::de::{self, DeserializeSeed, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Largest frame accepted, in pixels (a 4K frame is 8.3 M).
pub const MAX_PIXELS: u64 = 16 * 1024 * 1024;

/// Why an incoming image cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InputError {
    #[error("{topic}: unsupported encoding `{encoding}` (expected {expected})")]
    Encoding {
        topic: &'static str,
        encoding: String,
        expected: &'static str,
    },
    #[error("{topic}: empty image ({width}x{height})")]
    Empty {
        topic: &'static str,
        width: u32,
        height: u32,
    },
    #[error("{topic}: {width}x{height} is larger than the {limit}-pixel limit")]
    TooLarge {
        topic: &'static str,
        width: u32,
        height: u32,
        limit: u64,
    },
    #[error("{topic}: step {step} is shorter than a row ({row} bytes for width {width})")]
    Step {
        topic: &'static str,
        step: u32,
        row: u64,
        width: u32,
    },
    #[error("{topic}: data holds {len} bytes, step x height is {expected}")]
    DataLength {
        topic: &'static str,
        len: usize,
        expected: u64,
    },
    #[error("{topic}: cannot decode the compressed image (format `{format}`): {reason}")]
    Compressed {
        topic: &'static str,
        format: String,
        reason: String,
    },
}

/// Why a CameraInfo gives no intrinsics for an image.
#[derive(Debug, Error)]
pub enum CameraInfoError {
    #[error("camera_info is for {info_width}x{info_height}, the image is {width}x{height}")]
    Size {
        info_width: u32,
        info_height: u32,
        width: u32,
        height: u32,
    },
    #[error("camera_info: {0}")]
    Intrinsics(FrameError),
}

impl InputError {
    /// A short key for counting and rate-limiting warnings of one kind.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Encoding { .. } => "encoding",
            Self::Empty { .. } => "empty",
            Self::TooLarge { .. } => "too_large",
            Self::Step { .. } => "step",
            Self::DataLength { .. } => "data_length",
            Self::Compressed { .. } => "compressed",
        }
    }
}

/// What the checks and conversions read of a sensor_msgs/Image: all but the header, with the
/// pixels borrowed (from a message, or straight from a DDS sample being deserialised).
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub width: u32,
    pub height: u32,
    pub encoding: &'a str,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: &'a [u8],
}

impl Image {
    pub fn view(&self) -> ImageView<'_> {
        ImageView {
            width: self.width,
            height: self.height,
            encoding: &self.encoding,
            is_bigendian: self.is_bigendian,
            step: self.step,
            data: &self.data,
        }
    }
}

/// Checks size, step and data length; returns the row stride in bytes.
fn check_layout(
    topic: &'static str,
    msg: &ImageView<'_>,
    bytes_per_pixel: u64,
) -> Result<usize, InputError> {
    let (width, height) = (msg.width, msg.height);
    if width == 0 || height == 0 {
        return Err(InputError::Empty {
            topic,
            width,
            height,
        });
    }
    if u64::from(width) * u64::from(height) > MAX_PIXELS {
        return Err(InputError::TooLarge {
            topic,
            width,
            height,
            limit: MAX_PIXELS,
        });
    }
    let row = u64::from(width) * bytes_per_pixel;
    if u64::from(msg.step) < row {
        return Err(InputError::Step {
            topic,
            step: msg.step,
            row,
            width,
        });
    }
    let expected = u64::from(msg.step) * u64::from(height);
    if msg.data.len() as u64 != expected {
        return Err(InputError::DataLength {
            topic,
            len: msg.data.len(),
            expected,
        });
    }
    Ok(msg.step as usize)
}

const RGB_ENCODINGS: &str = "rgb8, bgr8, rgba8, bgra8 or mono8";

/// A colour image from rgb8, bgr8, rgba8, bgra8 or mono8. Takes the message: a packed rgb8
/// frame (the common case, already our layout) keeps its buffer, uncopied.
pub fn rgb_from_msg(msg: Image) -> Result<RgbImage, InputError> {
    const TOPIC: &str = "rgb/image";
    // (bytes per pixel, index of R, G, B)
    let (bpp, order): (u64, [usize; 3]) = match msg.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        other => {
            return Err(InputError::Encoding {
                topic: TOPIC,
                encoding: other.into(),
                expected: RGB_ENCODINGS,
            })
        }
    };
    let step = check_layout(TOPIC, &msg.view(), bpp)?;
    let (w, h) = (msg.width as usize, msg.height as usize);
    let bpp = bpp as usize;
    if msg.encoding == "rgb8" && step == w * 3 {
        return Ok(
            RgbImage::from_raw(msg.width, msg.height, msg.data.into_vec())
                .expect("length checked against step x height"),
        );
    }
    let mut out = Vec::with_capacity(w * h * 3);
    for row in msg.data.chunks_exact(step).take(h) {
        for px in row[..w * bpp].chunks_exact(bpp) {
            out.extend_from_slice(&[px[order[0]], px[order[1]], px[order[2]]]);
        }
    }
    Ok(RgbImage::from_raw(msg.width, msg.height, out).expect("buffer sized from width x height"))
}

/// Depth in metres (NaN holes) from 16UC1 millimetres (0 = no reading) or 32FC1 metres.
pub fn depth_from_msg(msg: &Image) -> Result<DepthImage, InputError> {
    depth_from_view(&msg.view())
}

/// Whether a depth encoding holds millimetres (16UC1, mono16) rather than metres (32FC1).
pub(crate) fn depth_in_millimetres(
    topic: &'static str,
    encoding: &str,
) -> Result<bool, InputError> {
    match encoding {
        "16UC1" | "mono16" => Ok(true),
        "32FC1" => Ok(false),
        other => Err(InputError::Encoding {
            topic,
            encoding: other.into(),
            expected: "16UC1 (millimetres) or 32FC1 (metres)",
        }),
    }
}

/// [`depth_from_msg`] of borrowed pixels.
pub fn depth_from_view(msg: &ImageView<'_>) -> Result<DepthImage, InputError> {
    const TOPIC: &str = "depth/image";
    let millimetres = depth_in_millimetres(TOPIC, msg.encoding)?;
    let bpp = if millimetres { 2 } else { 4 };
    let step = check_layout(TOPIC, msg, bpp)?;
    let (w, h) = (msg.width as usize, msg.height as usize);
    let mut out = Vec::with_capacity(w * h);
    let rows = msg.data.chunks_exact(step).take(h);
    match (millimetres, msg.is_bigendian != 0) {
        (true, false) => depth_rows(rows, w, &mut out, |b: [u8; 2]| {
            millimetres_to_metres(u16::from_le_bytes(b))
        }),
        (true, true) => depth_rows(rows, w, &mut out, |b: [u8; 2]| {
            millimetres_to_metres(u16::from_be_bytes(b))
        }),
        (false, false) => depth_rows(rows, w, &mut out, |b: [u8; 4]| {
            valid_or_nan(f32::from_le_bytes(b))
        }),
        (false, true) => depth_rows(rows, w, &mut out, |b: [u8; 4]| {
            valid_or_nan(f32::from_be_bytes(b))
        }),
    }
    // An all-NaN depth is a hole everywhere: the node serves such a frame as colour only.
    Ok(DepthImage::from_raw(msg.width, msg.height, out).expect("buffer sized from width x height"))
}

/// A sensor_msgs/Image of the depth topic, converted to metres as it is deserialised: the pixels
/// are read once, from the DDS sample straight into the frame's depth, with no byte buffer
/// copied out first (the reader thread's copy of the bytes is the conversion).
#[derive(Debug)]
pub struct DepthMessage {
    pub header: Header,
    pub depth: Result<DepthImage, InputError>,
    /// Time the conversion took (on the DDS reader's thread).
    pub converted_in: Duration,
}

const IMAGE_FIELDS: &[&str] = &[
    "header",
    "height",
    "width",
    "encoding",
    "is_bigendian",
    "step",
    "data",
];

impl<'de> Deserialize<'de> for DepthMessage {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_struct("Image", IMAGE_FIELDS, DepthMessageVisitor)
    }
}

struct DepthMessageVisitor;

impl<'de> Visitor<'de> for DepthMessageVisitor {
    type Value = DepthMessage;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a sensor_msgs/Image")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<DepthMessage, A::Error> {
        fn field<'de, T: Deserialize<'de>, A: SeqAccess<'de>>(
            seq: &mut A,
            i: usize,
        ) -> Result<T, A::Error> {
            seq.next_element()?
                .ok_or_else(|| de::Error::invalid_length(i, &"the 7 fields of sensor_msgs/Image"))
        }
        let header: Header = field(&mut seq, 0)?;
        let height: u32 = field(&mut seq, 1)?;
        let width: u32 = field(&mut seq, 2)?;
        let encoding: String = field(&mut seq, 3)?;
        let is_bigendian: u8 = field(&mut seq, 4)?;
        let step: u32 = field(&mut seq, 5)?;
        let pixels = DepthPixels(ImageView {
            width,
            height,
            encoding: &encoding,
            is_bigendian,
            step,
            data: &[],
        });
        let started = Instant::now();
        let depth = seq
            .next_element_seed(pixels)?
            .ok_or_else(|| de::Error::invalid_length(6, &"the 7 fields of sensor_msgs/Image"))?;
        Ok(DepthMessage {
            header,
            depth,
            converted_in: started.elapsed(),
        })
    }
}

/// The `data` field of a depth image, given the fields before it (the view's `data` is filled
/// in once read): converted where it is read.
struct DepthPixels<'a>(ImageView<'a>);

impl DepthPixels<'_> {
    fn convert(&self, data: &[u8]) -> Result<DepthImage, InputError> {
        depth_from_view(&ImageView { data, ..self.0 })
    }
}

impl<'de> DeserializeSeed<'de> for DepthPixels<'_> {
    type Value = Result<DepthImage, InputError>;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Self::Value, D::Error> {
        // CDR hands `bytes` over borrowed from the sample (`byte_buf` would copy them first).
        deserializer.deserialize_bytes(self)
    }
}

impl<'de> Visitor<'de> for DepthPixels<'_> {
    type Value = Result<DepthImage, InputError>;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("the bytes of a depth image")
    }

    fn visit_bytes<E: de::Error>(self, data: &[u8]) -> Result<Self::Value, E> {
        Ok(self.convert(data))
    }

    /// For formats that carry bytes as a sequence.
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
        let mut data = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(64 << 20));
        while let Some(b) = seq.next_element::<u8>()? {
            data.push(b);
        }
        Ok(self.convert(&data))
    }
}

/// Depth pixels of `N` bytes, `w` per row, appended to `out` as metres by `to_metres`: one loop
/// per encoding and byte order, with no branch inside, so each vectorises (compiled also for
/// AVX2 and AVX-512, picked at run time).
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn depth_rows<'a, const N: usize>(
    rows: impl Iterator<Item = &'a [u8]>,
    w: usize,
    out: &mut Vec<f32>,
    to_metres: impl Fn([u8; N]) -> f32,
) {
    for row in rows {
        out.extend(
            row[..w * N]
                .chunks_exact(N)
                .map(|b| to_metres(b.try_into().expect("chunks of N"))),
        );
    }
}

/// 16-bit millimetres in metres; 0 (no reading) is NaN.
#[inline(always)]
pub(crate) fn millimetres_to_metres(mm: u16) -> f32 {
    let m = f32::from(mm) / 1000.0;
    if mm == 0 {
        f32::NAN
    } else {
        m
    }
}

#[inline(always)]
fn valid_or_nan(m: f32) -> f32 {
    if is_valid_depth(m) {
        m
    } else {
        f32::NAN
    }
}

/// Intrinsics from a CameraInfo of the image's size; `None` (with the reason) when unusable.
pub fn intrinsics_from_camera_info(
    info: &CameraInfo,
    width: u32,
    height: u32,
) -> Result<Intrinsics, CameraInfoError> {
    if (info.width, info.height) != (width, height) {
        return Err(CameraInfoError::Size {
            info_width: info.width,
            info_height: info.height,
            width,
            height,
        });
    }
    let k = Intrinsics {
        fx: info.k[0],
        fy: info.k[4],
        cx: info.k[2],
        cy: info.k[5],
    };
    k.validate().map_err(CameraInfoError::Intrinsics)?;
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_bytes::ByteBuf;

    fn image(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            encoding: encoding.into(),
            width: w,
            height: h,
            step,
            data: ByteBuf::from(data),
            ..Default::default()
        }
    }

    #[test]
    fn colour_orders_and_padding() {
        // 2x1 with two bytes of row padding.
        let rgb = rgb_from_msg(image("rgb8", 2, 1, 8, vec![1, 2, 3, 4, 5, 6, 0, 0])).unwrap();
        assert_eq!(rgb.as_raw(), &vec![1, 2, 3, 4, 5, 6]);
        let packed = rgb_from_msg(image("rgb8", 2, 1, 6, vec![1, 2, 3, 4, 5, 6])).unwrap();
        assert_eq!(packed, rgb);
        let bgr = rgb_from_msg(image("bgr8", 2, 1, 6, vec![1, 2, 3, 4, 5, 6])).unwrap();
        assert_eq!(bgr.as_raw(), &vec![3, 2, 1, 6, 5, 4]);
        let bgra = rgb_from_msg(image("bgra8", 1, 1, 4, vec![1, 2, 3, 9])).unwrap();
        assert_eq!(bgra.as_raw(), &vec![3, 2, 1]);
        let mono = rgb_from_msg(image("mono8", 1, 1, 1, vec![7])).unwrap();
        assert_eq!(mono.as_raw(), &vec![7, 7, 7]);
    }

    #[test]
    fn bad_images_are_refused_with_the_reason() {
        let e = rgb_from_msg(image("yuv422", 2, 2, 4, vec![0; 8])).unwrap_err();
        assert_eq!(e.kind(), "encoding");
        let e = rgb_from_msg(image("rgb8", 2, 2, 5, vec![0; 10])).unwrap_err();
        assert_eq!(e.kind(), "step");
        let e = rgb_from_msg(image("rgb8", 2, 2, 6, vec![0; 11])).unwrap_err();
        assert_eq!(e.kind(), "data_length");
        let e = rgb_from_msg(image("rgb8", 0, 2, 0, vec![])).unwrap_err();
        assert_eq!(e.kind(), "empty");
        let e = rgb_from_msg(image("rgb8", 100_000, 100_000, 300_000, vec![])).unwrap_err();
        assert_eq!(e.kind(), "too_large");
        assert!(
            e.to_string()
                .contains(&format!("the {MAX_PIXELS}-pixel limit")),
            "{e}"
        );
        // step x height overflowing u32 arithmetic must not wrap.
        let e = depth_from_msg(&image("32FC1", 70_000, 70_000, u32::MAX, vec![])).unwrap_err();
        assert_eq!(e.kind(), "too_large");
    }

    #[test]
    fn long_padded_depth_rows_match_pixel_by_pixel_in_every_encoding() {
        // Rows long enough for the vectorised loops and their tails, with padding between rows.
        let (w, h, pad) = (53usize, 3usize, 6usize);
        let metres: Vec<f32> = (0..w * h)
            .map(|i| match i % 7 {
                0 => f32::NAN,
                1 => f32::INFINITY,
                2 => -0.5,
                3 => 0.0,
                _ => 0.2 + i as f32 * 0.01,
            })
            .collect();
        let millimetres: Vec<u16> = (0..w * h).map(|i| (i as u16 * 37) % 3000).collect();
        for big in [false, true] {
            let layout = |bytes: &dyn Fn(usize) -> Vec<u8>, bpp: usize| -> Vec<u8> {
                let mut data = Vec::new();
                for y in 0..h {
                    (0..w).for_each(|x| data.extend(bytes(y * w + x)));
                    data.extend(vec![0xAB; pad]);
                }
                assert_eq!(data.len(), h * (w * bpp + pad));
                data
            };
            let f = |i: usize| {
                let v: f32 = metres[i];
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
                .to_vec()
            };
            let mm = |i: usize| {
                let v: u16 = millimetres[i];
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
                .to_vec()
            };
            let step = (w * 4 + pad) as u32;
            let mut msg = image("32FC1", w as u32, h as u32, step, layout(&f, 4));
            msg.is_bigendian = u8::from(big);
            let d = depth_from_msg(&msg).unwrap();
            for (i, &v) in metres.iter().enumerate() {
                let got = d.as_raw()[i];
                let want = if v > 0.0 && v.is_finite() {
                    v
                } else {
                    f32::NAN
                };
                assert!(
                    got == want || (got.is_nan() && want.is_nan()),
                    "32FC1 {big} {i}"
                );
            }
            let step = (w * 2 + pad) as u32;
            let mut msg = image("16UC1", w as u32, h as u32, step, layout(&mm, 2));
            msg.is_bigendian = u8::from(big);
            let d = depth_from_msg(&msg).unwrap();
            for (i, &v) in millimetres.iter().enumerate() {
                let got = d.as_raw()[i];
                let want = if v == 0 {
                    f32::NAN
                } else {
                    f32::from(v) / 1000.0
                };
                assert!(
                    got == want || (got.is_nan() && want.is_nan()),
                    "16UC1 {big} {i}"
                );
            }
        }
    }

    #[test]
    fn depth_messages_convert_while_deserialised_as_the_node_receives_them() {
        use byteorder::{BigEndian, LittleEndian};
        let stamped = |mut m: Image| {
            m.header.frame_id = "camera_depth_optical_frame".into();
            m.header.stamp.sec = 17;
            m
        };
        let metres: Vec<u8> = (0..40u32)
            .flat_map(|i| [0.5 + i as f32 * 0.01, f32::NAN][i as usize % 2].to_le_bytes())
            .chain([7; 8])
            .collect();
        let mut big_mm = image(
            "16UC1",
            5,
            4,
            10,
            (0..20u16).flat_map(|v| (v * 111).to_be_bytes()).collect(),
        );
        big_mm.is_bigendian = 1;
        let cases = [
            image("32FC1", 20, 2, 80 + 4, metres),
            big_mm,
            image("rgb8", 2, 2, 6, vec![0; 12]),
            image("32FC1", 2, 2, 8, vec![0; 12]),
        ]
        .map(stamped);
        let bits = |d: &DepthImage| d.as_raw().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let check = |msg: &Image, got: DepthMessage| {
            assert_eq!(got.header, msg.header);
            match (got.depth, depth_from_msg(msg)) {
                (Ok(a), Ok(b)) => {
                    assert_eq!(a.dimensions(), b.dimensions());
                    assert_eq!(bits(&a), bits(&b));
                }
                (Err(a), Err(b)) => assert_eq!(a, b),
                (a, b) => panic!("{a:?} vs {b:?}"),
            }
        };
        for msg in &cases {
            let le = cdr_encoding::to_vec::<Image, LittleEndian>(msg).unwrap();
            check(
                msg,
                cdr_encoding::from_bytes::<DepthMessage, LittleEndian>(&le)
                    .unwrap()
                    .0,
            );
            let be = cdr_encoding::to_vec::<Image, BigEndian>(msg).unwrap();
            check(
                msg,
                cdr_encoding::from_bytes::<DepthMessage, BigEndian>(&be)
                    .unwrap()
                    .0,
            );
            // A sample cut short fails to deserialise (the reader logs it), without a panic.
            let cut = &le[..le.len() - 5];
            assert!(cdr_encoding::from_bytes::<DepthMessage, LittleEndian>(cut).is_err());
            // Formats that carry the bytes as a sequence (JSON, fields in order) give the same.
            let serde_json::Value::Object(fields) = serde_json::to_value(msg).unwrap() else {
                panic!("an object")
            };
            let ordered: Vec<_> = IMAGE_FIELDS.iter().map(|f| fields[*f].clone()).collect();
            check(
                msg,
                serde_json::from_value(serde_json::Value::Array(ordered)).unwrap(),
            );
        }
    }

    #[test]
    fn depth_units_holes_and_endianness() {
        let mm = [1000u16, 0, 250];
        let data: Vec<u8> = mm.iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = depth_from_msg(&image("16UC1", 3, 1, 6, data)).unwrap();
        assert_eq!(d.get_pixel(0, 0).0[0], 1.0);
        assert!(d.get_pixel(1, 0).0[0].is_nan());
        assert_eq!(d.get_pixel(2, 0).0[0], 0.25);

        let m = [0.75f32, f32::INFINITY, -1.0];
        let mut msg = image(
            "32FC1",
            3,
            1,
            12,
            m.iter().flat_map(|v| v.to_be_bytes()).collect(),
        );
        msg.is_bigendian = 1;
        let d = depth_from_msg(&msg).unwrap();
        assert_eq!(d.get_pixel(0, 0).0[0], 0.75);
        assert!(d.get_pixel(1, 0).0[0].is_nan() && d.get_pixel(2, 0).0[0].is_nan());
    }

    #[test]
    fn camera_info_must_match_the_image() {
        let mut info = CameraInfo {
            width: 640,
            height: 480,
            ..Default::default()
        };
        info.k = [525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0];
        let k = intrinsics_from_camera_info(&info, 640, 480).unwrap();
        assert_eq!((k.fx, k.cy), (525.0, 239.5));
        assert!(intrinsics_from_camera_info(&info, 320, 240).is_err());
        info.k[0] = 0.0;
        assert!(intrinsics_from_camera_info(&info, 640, 480).is_err());
    }
}
