//! Entry points of the fuzz targets (`fuzz/fuzz_targets/`) and of the corpus replay test
//! (`tests/fuzz_corpora.rs`): one function per target, taking any bytes and running on them the
//! code the product runs on a file, a command line or a DDS sample. None may panic, hang or
//! allocate without bound, whatever the bytes; the checks inside are invariants of what the
//! readers accept. Not an API: hidden from the docs and free to change with the targets.

use crate::data::{cornell, cornell_crops, decode_depth_tiff, decode_rgb, jacquard, pcd};
use crate::detector::Detector;
use crate::frame::{is_valid_depth, DepthImage, RgbdFrame};
use crate::geometry::GraspRect;
use crate::models::ModelBundle;
use crate::ros::convert::DepthMessage;
use crate::ros::inference::{frame_from_messages, IncomingFrame};
use crate::ros::msgs::{CameraInfo, CompressedImage, DetectGraspsRequest, Header, Image};
use crate::ros::node::{params_from, resolve_topic, topic_name, DEFAULT_NODE_NAME};
use crate::ros::params::parse_params_yaml;
use crate::ros::{compressed, convert, logging, service, split_ros_args, NodeParams};
use ros2_client::dds::rustdds::no_key::DeserializerAdapter;
use ros2_client::dds::rustdds::serialization::{
    to_writer_with_rep_id, CDRDeserializerAdapter, RepresentationIdentifier,
};
use ros2_client::parameters::Parameter;
use ros2_client::{rcl_interfaces, NodeName};
use serde::de::DeserializeOwned;
use serde_bytes::ByteBuf;
use std::io::Cursor;
use std::path::Path;

/// A target's function.
pub type Target = fn(&[u8]);

/// Every target: its name (the folder of its corpus under `fuzz/corpus/`) and its function.
pub const TARGETS: &[(&str, Target)] = &[
    ("cornell_cpos", cornell_cpos),
    ("cornell_pcd", cornell_pcd),
    ("jacquard", jacquard),
    ("cornell_crops", cornell_crops),
    ("bundle", bundle),
    ("params_yaml", params_yaml),
    ("ros_args", ros_args),
    ("image_to_frame", image_to_frame),
    ("compressed_to_frame", compressed_to_frame),
    ("cdr_messages", cdr_messages),
];

fn check_rects(rects: &[GraspRect]) {
    for r in rects {
        assert!(r.is_valid(), "a reader returned an invalid rectangle {r:?}");
    }
}

fn check_depth(depth: &DepthImage) {
    for &d in depth.as_raw() {
        assert!(
            d.is_nan() || is_valid_depth(d),
            "depth {d} is neither a hole nor valid"
        );
    }
}

fn check_frame(frame: &RgbdFrame) {
    assert_eq!(frame.rgb.dimensions(), frame.depth.dimensions());
    assert!(frame.rgb.width() > 0 && frame.rgb.height() > 0);
    check_depth(&frame.depth);
    if let Some(k) = &frame.intrinsics {
        assert!(k.validate().is_ok(), "a frame kept bad intrinsics {k:?}");
    }
}

/// Cornell's `pcdXXXXcpos.txt` / `cneg.txt` rectangles and its object map (`cgd_objects.txt`).
pub fn cornell_cpos(data: &[u8]) {
    // The readers take files as UTF-8 text; other bytes fail before parsing.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok((rects, _skipped)) = cornell::parse_rectangles(text, Path::new("pcd0100cpos.txt")) {
        check_rects(&rects);
    }
    let _ = cornell::parse_object_map(text, Path::new("cgd_objects.txt"));
}

/// Cornell's PCD point cloud: four bytes give the colour image's size, the rest is the file. Sizes
/// go up to 64x48, not Cornell's 640x480: the reader's bounds checks are the same at any size, and
/// a 640x480 image allocated and checked per input held the target at 500 runs a second.
pub fn cornell_pcd(data: &[u8]) {
    let [w0, w1, h0, h1, file @ ..] = data else {
        return;
    };
    let w = u32::from(u16::from_le_bytes([*w0, *w1]) % 65);
    let h = u32::from(u16::from_le_bytes([*h0, *h1]) % 49);
    if let Ok(range) = pcd::parse_pcd_range(file, Path::new("pcd0100.txt"), w, h) {
        assert_eq!(range.dimensions(), (w, h));
        for &r in range.as_raw() {
            assert!(r.is_nan() || (r.is_finite() && r > 0.0), "range {r}");
        }
    }
}

/// A Jacquard folder's files: the first byte picks `grasps.txt`, the depth TIFF or the RGB PNG.
pub fn jacquard(data: &[u8]) {
    let [pick, file @ ..] = data else {
        return;
    };
    match pick % 3 {
        0 => {
            let Ok(text) = std::str::from_utf8(file) else {
                return;
            };
            if let Ok((rects, _)) = jacquard::parse_grasps(text, Path::new("0_a_grasps.txt")) {
                check_rects(&rects);
            }
        }
        1 => {
            let path = Path::new("0_a_perfect_depth.tiff");
            if let Ok(depth) = decode_depth_tiff(Cursor::new(file), path) {
                check_depth(&depth);
            }
        }
        _ => {
            let _ = decode_rgb(file, Path::new("0_a_RGB.png"));
        }
    }
}

/// The Cornell crops' files: the first byte picks a label file, a file name or the crop's PNG.
pub fn cornell_crops(data: &[u8]) {
    let [pick, file @ ..] = data else {
        return;
    };
    match pick % 3 {
        0 => {
            let Ok(text) = std::str::from_utf8(file) else {
                return;
            };
            let path = Path::new("pcd0100r_preprocessed_1.txt");
            if let Ok(rects) = cornell_crops::parse_crop_labels(text, path) {
                check_rects(&rects);
            }
        }
        1 => {
            if let Ok(name) = std::str::from_utf8(file) {
                let _ = cornell_crops::crop_name(name);
            }
        }
        _ => {
            let _ = decode_rgb(file, Path::new("pcd0100r_preprocessed_1.png"));
        }
    }
}

/// A model bundle loaded as the node loads one: read, batch norms folded, compiled for the
/// default backend.
pub fn bundle(data: &[u8]) {
    let params = NodeParams::default();
    let device = params.backend.device();
    let Ok(bundle) = ModelBundle::from_bytes(data, "fuzz.bpk", None, &device) else {
        return;
    };
    let _ = Detector::with_backend(
        bundle.for_inference(),
        params.backend,
        params.detector_config(),
    );
}

/// What every accepted set of parameters must allow: the node's derived settings, and setting any
/// parameter again to the value it has (as a parameter service client may).
fn check_params(p: &NodeParams) {
    p.validate().expect("accepted parameters validate");
    p.detector_config()
        .validate()
        .expect("accepted parameters give a valid detector config");
    let _ = (p.depth_timeout(), p.sync_slop(), p.bundle_path());
    assert!(p.dds_network().is_ok());
    for (name, value) in p.values() {
        let again = p.changed(name, &value);
        assert_eq!(
            again.as_ref(),
            Ok(p),
            "setting `{name}` to its own value {value:?}"
        );
    }
}

/// A `--params-file` YAML file, for the default node name.
pub fn params_yaml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(values) = parse_params_yaml(text, "fuzz.yaml", "/grasp_detector") else {
        return;
    };
    if let Ok(p) = params_from(vec![("fuzz.yaml".into(), values)], &[]) {
        check_params(&p);
    }
}

/// The node's topic names before remapping, raw and compressed.
const TOPICS: &[&str] = &[
    "rgb/image",
    "depth/image",
    "rgb/camera_info",
    "grasps",
    "affordance",
    "grasp_pose",
    "overlay",
    "grasp_markers",
    "/diagnostics",
    "~/detect",
];

/// A command line, arguments separated by NUL bytes, as `grasp_node` reads it: ROS arguments, the
/// log filter, the node's name, `-p` parameters (YAML values) and every topic remapped.
pub fn ros_args(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let argv = std::iter::once("grasp_node".to_string()).chain(text.split('\0').map(String::from));
    let Ok((_own, args)) = split_ros_args(argv) else {
        return;
    };
    let _filter = logging::default_filter(args.log_level.as_deref());
    let base = args.node_name.clone().unwrap_or(DEFAULT_NODE_NAME.into());
    let namespace = args.namespace.clone().unwrap_or("/".into());
    let Ok(node_name) = NodeName::new(&namespace, &base) else {
        return;
    };
    if let Ok(p) = params_from(Vec::new(), &args.params) {
        check_params(&p);
    }
    for topic in TOPICS {
        let resolved = resolve_topic(&args, node_name.namespace(), &base, topic);
        let _ = topic_name(&resolved);
        let _ = topic_name(&format!("{resolved}/{}", compressed::RGB_SUFFIX));
    }
}

/// Reads fields off the fuzzer's bytes; past the end every read is zero.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> &'a [u8] {
        let (head, tail) = self.0.split_at(n.min(self.0.len()));
        self.0 = tail;
        head
    }

    fn u8(&mut self) -> u8 {
        self.take(1).first().copied().unwrap_or(0)
    }

    fn u16(&mut self) -> u16 {
        u16::from(self.u8()) | (u16::from(self.u8()) << 8)
    }

    fn f64(&mut self) -> f64 {
        let mut b = [0u8; 8];
        b.iter_mut().for_each(|v| *v = self.u8());
        f64::from_le_bytes(b)
    }

    /// One of `names` (bytes per pixel with it), or a made-up name past their end.
    fn encoding(&mut self, names: &[(&str, u32)]) -> (String, u32) {
        let i = usize::from(self.u8()) % (names.len() + 1);
        match names.get(i) {
            Some(&(name, bpp)) => (name.into(), bpp),
            None => {
                let n = usize::from(self.u8() % 8);
                (String::from_utf8_lossy(self.take(n)).into_owned(), 1)
            }
        }
    }

    /// A sensor_msgs/Image: encoding, size (with a shift byte reaching sizes that overflow
    /// 32 bits), a step within a byte of the row, byte order, and as much of its data as the
    /// bytes hold.
    fn image(&mut self, names: &[(&str, u32)], size: Option<(u32, u32)>) -> Image {
        let (encoding, bpp) = self.encoding(names);
        let (width, height) = match size {
            Some(s) => s,
            None => {
                let shift = self.u8();
                let w = u32::from(self.u16()).checked_shl(u32::from(shift & 15));
                let h = u32::from(self.u16()).checked_shl(u32::from(shift >> 4));
                (w.unwrap_or(u32::MAX), h.unwrap_or(u32::MAX))
            }
        };
        let pad = i64::from(self.u8() as i8);
        let step = (i64::from(width) * i64::from(bpp) + pad).clamp(0, i64::from(u32::MAX)) as u32;
        let is_bigendian = self.u8() & 1;
        let len = u64::from(step) * u64::from(height);
        let data = self
            .take(usize::try_from(len).unwrap_or(usize::MAX))
            .to_vec();
        Image {
            header: Header::default(),
            height,
            width,
            encoding,
            is_bigendian,
            step,
            data: ByteBuf::from(data),
        }
    }

    fn camera_info(&mut self, width: u32, height: u32) -> CameraInfo {
        let (fx, fy, cx, cy) = (self.f64(), self.f64(), self.f64(), self.f64());
        let resized = self.u8() & 1 != 0;
        CameraInfo {
            width: if resized { width / 2 } else { width },
            height,
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            ..Default::default()
        }
    }
}

const RGB_ENCODINGS: &[(&str, u32)] = &[
    ("rgb8", 3),
    ("bgr8", 3),
    ("rgba8", 4),
    ("bgra8", 4),
    ("mono8", 1),
    ("16UC1", 2),
];
const DEPTH_ENCODINGS: &[(&str, u32)] = &[("16UC1", 2), ("mono16", 2), ("32FC1", 4), ("rgb8", 3)];

/// The depth image as the node receives it: CDR on the wire, converted while deserialised.
fn received_depth(depth: &Image, big_endian: bool) -> Option<DepthMessage> {
    let rep = if big_endian {
        RepresentationIdentifier::CDR_BE
    } else {
        RepresentationIdentifier::CDR_LE
    };
    let mut bytes = Vec::new();
    to_writer_with_rep_id(&mut bytes, depth, rep).ok()?;
    let depth = CDRDeserializerAdapter::<DepthMessage>::from_bytes(&bytes, rep)
        .expect("a serialised Image deserialises as a depth message");
    Some(depth)
}

fn check_incoming(incoming: &IncomingFrame, rgb_size: (u32, u32)) {
    check_frame(&incoming.frame);
    assert_eq!(incoming.frame.rgb.dimensions(), rgb_size);
}

/// An RGB image, maybe a depth image (of the same size or its own), maybe a camera info, to the
/// frame the detector takes, through the node's conversions.
pub fn image_to_frame(data: &[u8]) {
    let mut f = Fields(data);
    let flags = f.u8();
    let rgb = f.image(RGB_ENCODINGS, None);
    let rgb_size = (rgb.width, rgb.height);
    let depth = match flags & 3 {
        0 => None,
        1 => Some(f.image(DEPTH_ENCODINGS, Some(rgb_size))),
        _ => Some(f.image(DEPTH_ENCODINGS, None)),
    };
    let info = (flags & 4 != 0).then(|| f.camera_info(rgb.width, rgb.height));
    let depth = depth.and_then(|d| received_depth(&d, flags & 8 != 0));
    if let Ok(incoming) = frame_from_messages(rgb, depth, info.as_ref()) {
        check_incoming(&incoming, rgb_size);
    }
}

const RGB_FORMATS: &[&str] = &[
    "jpeg",
    "png",
    "rgb8; jpeg compressed bgr8",
    "bgr8; png compressed bgr8",
];
const DEPTH_FORMATS: &[&str] = &[
    "16UC1; compressedDepth png",
    "32FC1; compressedDepth png",
    "16UC1; compressedDepth",
    "32FC1; compressedDepth rvl",
    "mono16; compressedDepth png",
    "8UC1; compressedDepth png",
    "32FC1",
    "16UC1; compressed png",
];

/// A `compressed` colour image and a `compressedDepth` one to the frame: one byte picks the
/// formats, two give the colour payload's length, the rest is the payloads.
pub fn compressed_to_frame(data: &[u8]) {
    let mut f = Fields(data);
    let pick = f.u8();
    let rgb_len = usize::from(f.u16());
    let rgb = CompressedImage {
        format: RGB_FORMATS[usize::from(pick & 3)].into(),
        data: ByteBuf::from(f.take(rgb_len).to_vec()),
        ..Default::default()
    };
    let depth = CompressedImage {
        format: DEPTH_FORMATS[usize::from((pick >> 2) & 7)].into(),
        data: ByteBuf::from(f.take(usize::MAX).to_vec()),
        ..Default::default()
    };
    let depth = compressed::depth_message(&depth);
    if let Ok(depth) = &depth.depth {
        check_depth(depth);
    }
    let Ok(rgb) = compressed::rgb_image(&rgb) else {
        return;
    };
    let rgb_size = (rgb.width, rgb.height);
    let depth = (pick & 0x20 != 0).then_some(depth);
    if let Ok(incoming) = frame_from_messages(rgb, depth, None) {
        check_incoming(&incoming, rgb_size);
    }
}

/// A DDS sample's payload as a reader of `T` takes it: a representation identifier (two bytes,
/// two of options), then the CDR body; `None` where the reader refuses it.
fn receive<T: DeserializeOwned>(
    payload: &[u8],
    accepted: &[RepresentationIdentifier],
) -> Option<T> {
    let [a, b, _, _, body @ ..] = payload else {
        return None;
    };
    let rep = RepresentationIdentifier::from_bytes(&[*a, *b]).ok()?;
    if !accepted.contains(&rep) {
        return None;
    }
    CDRDeserializerAdapter::<T>::from_bytes(body, rep).ok()
}

/// What topic readers accept (RustDDS's CDR adapter).
const TOPIC_ENCODINGS: &[RepresentationIdentifier] = &[
    RepresentationIdentifier::CDR_BE,
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::PL_CDR_LE,
];
/// What service servers accept (ros2-client's request adapter).
const SERVICE_ENCODINGS: &[RepresentationIdentifier] = &[
    RepresentationIdentifier::CDR_BE,
    RepresentationIdentifier::CDR_LE,
];

/// A parameter change as the node's parameter services apply it (`use_sim_time` is
/// ros2-client's own).
fn set_parameter(p: &NodeParams, raw: ros2_client::parameters::raw::Parameter) {
    let Parameter { name, value } = Parameter::from(raw);
    if name == "use_sim_time" {
        return;
    }
    if let Ok(next) = p.changed(&name, &value) {
        check_params(&next);
    }
}

/// A sample of every message type the node receives, deserialised as RustDDS does: the first
/// byte picks the type, the rest is the sample's payload. Each goes on where the node takes it
/// (images to frames, requests to the frame they ask about, parameter changes to the parameters).
pub fn cdr_messages(data: &[u8]) {
    let [pick, payload @ ..] = data else {
        return;
    };
    match pick % 13 {
        0 => {
            if let Some(rgb) = receive::<Image>(payload, TOPIC_ENCODINGS) {
                let _ = convert::rgb_from_msg(rgb);
            }
        }
        1 => {
            if let Some(depth) = receive::<DepthMessage>(payload, TOPIC_ENCODINGS) {
                if let Ok(d) = &depth.depth {
                    check_depth(d);
                }
            }
        }
        2 => {
            if let Some(info) = receive::<CameraInfo>(payload, TOPIC_ENCODINGS) {
                let _ = convert::intrinsics_from_camera_info(&info, info.width, info.height);
            }
        }
        3 => {
            if let Some(msg) = receive::<CompressedImage>(payload, TOPIC_ENCODINGS) {
                let _ = compressed::rgb_image(&msg);
            }
        }
        4 => {
            if let Some(msg) = receive::<CompressedImage>(payload, TOPIC_ENCODINGS) {
                let _ = compressed::depth_message(&msg);
            }
        }
        5 => {
            if let Some(req) = receive::<DetectGraspsRequest>(payload, SERVICE_ENCODINGS) {
                if let Ok((frame, crop)) = service::request_frame(&req) {
                    check_frame(&frame);
                    if let Some(c) = crop {
                        assert!(c.size > 0.0 && c.center.iter().all(|v| v.is_finite()));
                    }
                }
            }
        }
        6 => {
            let p = NodeParams::default();
            if let Some(req) =
                receive::<rcl_interfaces::SetParametersRequest>(payload, SERVICE_ENCODINGS)
            {
                // SetParameters and SetParametersAtomically take the same request.
                for raw in req.parameter {
                    set_parameter(&p, raw);
                }
            }
        }
        7 => {
            let _ = receive::<rcl_interfaces::GetParametersRequest>(payload, SERVICE_ENCODINGS);
        }
        8 => {
            let _ = receive::<rcl_interfaces::GetParameterTypesRequest>(payload, SERVICE_ENCODINGS);
        }
        9 => {
            let _ = receive::<rcl_interfaces::ListParametersRequest>(payload, SERVICE_ENCODINGS);
        }
        10 => {
            let _ =
                receive::<rcl_interfaces::DescribeParametersRequest>(payload, SERVICE_ENCODINGS);
        }
        11 => {
            // ros2-client's spinner reads the graph (`ros_discovery_info`) and `/clock`.
            let _ = receive::<ros2_client::entities_info::ParticipantEntitiesInfo>(
                payload,
                TOPIC_ENCODINGS,
            );
        }
        _ => {
            let _ = receive::<ros2_client::builtin_interfaces::Time>(payload, TOPIC_ENCODINGS);
        }
    }
}
