//! Replays every file of `fuzz/corpus/<target>/` through its target's function
//! (`grasp_detector::fuzzing`), so that an input that ever crashed a target (each finding is kept
//! there) fails `cargo test`. The fuzzing itself is not part of the suite (`fuzz/README.md`).
//! `cargo test --test fuzz_corpora -- --ignored write_seeds` writes the generated seed inputs.

use grasp_detector::data::write_depth_tiff;
use grasp_detector::frame::DepthImage;
use grasp_detector::fuzzing::TARGETS;
use grasp_detector::models::{
    BackendKind, ModelBundle, ModelConfig, ModelKind, Preset, INPUT_CHANNELS,
};
use grasp_detector::preprocess::ChannelStats;
use grasp_detector::ros::compressed;
use grasp_detector::ros::msgs::{
    CameraInfo, CompressedImage, DetectGraspsRequest, Header, Image, RegionOfInterest, Time,
};
use image::{ImageBuffer, ImageFormat, Luma, RgbImage};
use ros2_client::dds::rustdds::serialization::{to_writer_with_rep_id, RepresentationIdentifier};
use ros2_client::parameters::{raw, Parameter, ParameterValue};
use ros2_client::rcl_interfaces::{GetParametersRequest, SetParametersRequest};
use serde::Serialize;
use serde_bytes::ByteBuf;
use std::collections::BTreeSet;
use std::io::Cursor;
use std::path::{Path, PathBuf};

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

fn corpus_files(target: &str) -> Vec<PathBuf> {
    let dir = fuzz_dir().join("corpus").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

fn replay(target: &str) {
    let (_, run) = TARGETS
        .iter()
        .find(|(name, _)| *name == target)
        .unwrap_or_else(|| panic!("no target {target}"));
    let files = corpus_files(target);
    assert!(!files.is_empty(), "fuzz/corpus/{target} is empty");
    let failed: Vec<String> = files
        .iter()
        .filter(|path| {
            let bytes = std::fs::read(path).unwrap();
            std::panic::catch_unwind(|| run(&bytes)).is_err()
        })
        .map(|p| p.display().to_string())
        .collect();
    assert!(
        failed.is_empty(),
        "{target}: {} of {} corpus inputs panic: {failed:?}",
        failed.len(),
        files.len()
    );
}

macro_rules! replays {
    ($($target:ident),* $(,)?) => {
        $(
            #[test]
            fn $target() {
                replay(stringify!($target));
            }
        )*

        #[test]
        fn every_target_has_a_corpus_a_fuzz_target_and_a_replay() {
            let replayed: BTreeSet<&str> = [$(stringify!($target)),*].into_iter().collect();
            let targets: BTreeSet<&str> = TARGETS.iter().map(|(n, _)| *n).collect();
            assert_eq!(replayed, targets, "replays! and fuzzing::TARGETS disagree");
            let names = |dir: &str, ext: Option<&str>| -> BTreeSet<String> {
                std::fs::read_dir(fuzz_dir().join(dir))
                    .unwrap()
                    .map(|e| e.unwrap().path())
                    .filter(|p| ext.is_none_or(|x| p.extension().is_some_and(|e| e == x)))
                    .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
                    .collect()
            };
            let targets: BTreeSet<String> = targets.iter().map(|t| t.to_string()).collect();
            assert_eq!(names("fuzz_targets", Some("rs")), targets);
            assert_eq!(names("corpus", None), targets);
        }
    };
}

replays!(
    cornell_cpos,
    cornell_pcd,
    jacquard,
    cornell_crops,
    bundle,
    params_yaml,
    ros_args,
    image_to_frame,
    compressed_to_frame,
    cdr_messages,
);

// ---- Seeds: small, valid inputs of each target, for the fuzzer to start from. ----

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

fn small_rgb() -> RgbImage {
    RgbImage::from_fn(12, 9, |x, y| image::Rgb([x as u8 * 20, y as u8 * 25, 90]))
}

fn jpeg(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), ImageFormat::Jpeg)
        .unwrap();
    out
}

fn depth_tiff() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.tiff");
    let mut d = DepthImage::from_fn(8, 6, |x, y| Luma([0.5 + (x + y) as f32 * 0.01]));
    d.put_pixel(2, 3, Luma([f32::NAN]));
    write_depth_tiff(&path, &d).unwrap();
    std::fs::read(&path).unwrap()
}

/// A DDS sample's payload: the representation identifier, two option bytes, the CDR body.
fn cdr<T: Serialize>(value: &T, big_endian: bool) -> Vec<u8> {
    let rep = if big_endian {
        RepresentationIdentifier::CDR_BE
    } else {
        RepresentationIdentifier::CDR_LE
    };
    let mut out = rep.to_bytes().to_vec();
    out.extend([0, 0]);
    to_writer_with_rep_id(&mut out, value, rep).unwrap();
    out
}

fn image(encoding: &str, w: u32, h: u32, bpp: u32, fill: impl Fn(usize) -> u8) -> Image {
    Image {
        header: Header {
            stamp: Time {
                sec: 17,
                nanosec: 5,
            },
            frame_id: "camera_color_optical_frame".into(),
        },
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step: w * bpp,
        data: ByteBuf::from((0..(w * h * bpp) as usize).map(fill).collect::<Vec<u8>>()),
    }
}

fn camera_info(w: u32, h: u32) -> CameraInfo {
    CameraInfo {
        width: w,
        height: h,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [525.0, 0.0, 3.5, 0.0, 525.0, 2.5, 0.0, 0.0, 1.0],
        ..Default::default()
    }
}

/// The fields `fuzzing::image_to_frame` reads, for one image: encoding index, size (with its
/// shift byte), step padding, byte order, then the data.
fn image_fields(encoding: u8, size: Option<(u16, u16)>, bpp: usize, data: &[u8]) -> Vec<u8> {
    let mut out = vec![encoding];
    if let Some((w, h)) = size {
        out.push(0);
        out.extend(w.to_le_bytes());
        out.extend(h.to_le_bytes());
        assert_eq!(data.len(), w as usize * h as usize * bpp);
    }
    out.extend([0, 0]);
    out.extend(data);
    out
}

fn seeds() -> Vec<(&'static str, &'static str, Vec<u8>)> {
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    let read = |p: &str| std::fs::read(shared.join(p)).unwrap();
    let mut s = vec![
        (
            "cornell_cpos",
            "pcd0100cpos",
            read("cornell/pcd0100cpos.txt"),
        ),
        (
            "cornell_cpos",
            "pcd0101cpos",
            read("cornell/pcd0101cpos.txt"),
        ),
        (
            "cornell_cpos",
            "object_map",
            String::from_utf8(read("cornell/cgd_objects.txt"))
                .unwrap()
                .lines()
                .step_by(97)
                .take(40)
                .map(|l| format!("{l}\n"))
                .collect::<String>()
                .into_bytes(),
        ),
        (
            "cornell_cpos",
            "nan_corner",
            b"1 2\n3 4\nNaN 5\n6 7\n".to_vec(),
        ),
    ];
    let pcd = "# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\n\
               SIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\nWIDTH 3\nHEIGHT 1\n\
               VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n\
               -12.5 -30.25 700.5 4.2108e-39 5\n300 0 400 4.2e-39 7\n1.5e2 2e1 9.1e2 0 639\n";
    for (name, (w, h)) in [("pcd_64x48", (64u16, 48u16)), ("pcd_4x2", (4, 2))] {
        let mut bytes = w.to_le_bytes().to_vec();
        bytes.extend(h.to_le_bytes());
        bytes.extend(pcd.as_bytes());
        s.push(("cornell_pcd", name, bytes));
    }
    let grasps = b"512.5;400.25;-42.0;60.0;20.0\n100;100;90;30;10\n1;2;nan;3;4\n".to_vec();
    s.push(("jacquard", "grasps", [vec![0], grasps].concat()));
    s.push(("jacquard", "depth_tiff", [vec![1], depth_tiff()].concat()));
    s.push(("jacquard", "rgb_png", [vec![2], png(&small_rgb())].concat()));
    for label in ["pcd0112r_preprocessed_1.txt", "pcd0147r_preprocessed_2.txt"] {
        let bytes = read(&format!("cornell-crops/{label}"));
        s.push(("cornell_crops", label, [vec![0], bytes].concat()));
    }
    let crop_name = b"pcd0112r_preprocessed_2.png".to_vec();
    s.push(("cornell_crops", "file_name", [vec![1], crop_name].concat()));
    let crop = image::open(shared.join("cornell-crops/pcd0126r_preprocessed_1.png"))
        .unwrap()
        .resize_exact(20, 20, image::imageops::FilterType::Triangle)
        .into_rgb8();
    s.push(("cornell_crops", "crop_png", [vec![2], png(&crop)].concat()));

    let device = BackendKind::Flex.device();
    // The tiny presets at their own input size and at the smallest one (32 px): loading a bundle
    // runs one frame through it, and the smaller frame makes each execution cheaper.
    for (kind, tiny, micro) in [
        (
            ModelKind::ResnetGrid,
            "tiny_resnet_grid",
            "micro_resnet_grid",
        ),
        (
            ModelKind::ResnetUnimodal,
            "tiny_resnet_unimodal",
            "micro_resnet_unimodal",
        ),
        (
            ModelKind::ResnetMultimodal,
            "tiny_resnet_multimodal",
            "micro_resnet_multimodal",
        ),
        (ModelKind::Graspnet, "tiny_graspnet", "micro_graspnet"),
    ] {
        for (name, side) in [(tiny, None), (micro, Some(32))] {
            let mut config = ModelConfig::preset(kind, Preset::Tiny);
            if let Some(side) = side {
                config.set_input_size(side);
            }
            let bundle =
                ModelBundle::new(config, ChannelStats::identity(INPUT_CHANNELS), &device).unwrap();
            s.push(("bundle", name, bundle.to_bytes().unwrap()));
        }
    }

    for model in ["resnet_grid", "graspnet"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("params/{model}.yaml"));
        s.push((
            "params_yaml",
            if model == "graspnet" {
                "graspnet"
            } else {
                "resnet_grid"
            },
            std::fs::read(path).unwrap(),
        ));
    }
    s.push((
        "params_yaml",
        "nested_and_lists",
        b"/**:\n  ros__parameters:\n    dds_interfaces: [loopback, 127.0.0.1]\n    top_k: 3\n\
          /grasp_detector:\n  ros__parameters:\n    use_sim_time: false\n    depth_timeout: -1.0\n\
          \x20   qos_reliability: reliable\n"
            .to_vec(),
    ));
    let args = [
        "--ros-args\0--params-file\0params/resnet_grid.yaml\0-p\0top_k:=3\0-r\0rgb/image:=/camera/color/image_raw\0-r\0__ns:=/robot\0-r\0__node:=grasps\0--log-level\0debug",
        "--list-params\0--ros-args\0-p\0image_transport:=compressed\0-p\0dds_interfaces:=[loopback, 10.0.0.2]\0--\0--help",
        "--ros-args\0-r\0grasp_detector:depth/image:=~/depth\0-p\0sync_slop_ms:=12.5\0--log-level\0grasp_detector=trace,rustdds[span{x=1}]=warn",
    ];
    for (i, a) in args.iter().enumerate() {
        s.push((
            "ros_args",
            ["rcl_style", "sections", "filters"][i],
            a.as_bytes().to_vec(),
        ));
    }

    // image_to_frame: flags (bits 0-1 depth: none, same size, own size; 2 camera info; 3 big
    // endian), then the fields of each image, then the camera info.
    let rgb = small_rgb();
    let mm: Vec<u8> = (0..12 * 9)
        .flat_map(|i: u16| (600 + i * 7).to_le_bytes())
        .collect();
    let metres: Vec<u8> = (0..12 * 9)
        .flat_map(|i| [0.6 + i as f32 * 0.01, f32::NAN][i % 5 / 4].to_le_bytes())
        .collect();
    let mut info = Vec::new();
    for v in [525.0f64, 525.0, 5.5, 4.0] {
        info.extend(v.to_le_bytes());
    }
    info.push(0);
    let frame = |flags: u8, enc: u8, depth: Vec<u8>, extra: &[u8]| {
        [
            vec![flags],
            image_fields(enc, Some((12, 9)), 3, rgb.as_raw()),
            depth,
            extra.to_vec(),
        ]
        .concat()
    };
    s.push(("image_to_frame", "rgb8_only", frame(0, 0, vec![], &[])));
    s.push((
        "image_to_frame",
        "rgb8_16uc1_info",
        frame(1 | 4, 0, image_fields(0, None, 2, &mm), &info),
    ));
    s.push((
        "image_to_frame",
        "bgr8_32fc1",
        frame(2, 1, image_fields(2, Some((12, 9)), 4, &metres), &[]),
    ));

    // compressed_to_frame: formats byte, colour payload length, the payloads.
    let depth_png = png(&ImageBuffer::<Luma<u16>, _>::from_fn(12, 9, |x, y| {
        Luma([if x == 3 { 0 } else { 700 + (x * y) as u16 }])
    }));
    for (name, pick, colour, depth) in [
        (
            "png_16uc1",
            1 | 0x20,
            png(&rgb),
            compressed::depth_data(0.0, 0.0, &depth_png),
        ),
        (
            "jpeg_32fc1",
            0x04 | 0x20,
            jpeg(&rgb),
            compressed::depth_data(10100.0, -1009.0, &depth_png),
        ),
    ] {
        let mut bytes = vec![pick];
        bytes.extend((colour.len() as u16).to_le_bytes());
        bytes.extend(colour);
        bytes.extend(depth);
        s.push(("compressed_to_frame", name, bytes));
    }

    // cdr_messages: the type's index, then the sample.
    let rgb_msg = image("rgb8", 4, 3, 3, |i| i as u8);
    let depth_msg = image("16UC1", 4, 3, 2, |i| (i * 37) as u8);
    let compressed = CompressedImage {
        header: rgb_msg.header.clone(),
        format: "png".into(),
        data: ByteBuf::from(png(&small_rgb())),
    };
    let compressed_depth_msg = CompressedImage {
        header: rgb_msg.header.clone(),
        format: "16UC1; compressedDepth png".into(),
        data: ByteBuf::from(compressed::depth_data(0.0, 0.0, &depth_png)),
    };
    let request = DetectGraspsRequest {
        rgb: rgb_msg.clone(),
        depth: depth_msg.clone(),
        camera_info: camera_info(4, 3),
        roi: RegionOfInterest {
            x_offset: 1,
            y_offset: 0,
            height: 2,
            width: 3,
            do_rectify: false,
        },
    };
    let set = SetParametersRequest {
        parameter: [
            ("top_k", ParameterValue::Integer(3)),
            ("nms_iou", ParameterValue::Double(0.25)),
            ("model", ParameterValue::String("graspnet".into())),
            (
                "dds_interfaces",
                ParameterValue::StringArray(vec!["loopback".into()]),
            ),
            ("tta", ParameterValue::Boolean(false)),
        ]
        .into_iter()
        .map(|(name, value)| {
            raw::Parameter::from(Parameter {
                name: name.into(),
                value,
            })
        })
        .collect(),
    };
    let get = GetParametersRequest {
        names: vec!["top_k".into(), "model".into()],
    };
    let mut cdr_seeds = vec![
        ("image", 0u8, cdr(&rgb_msg, false)),
        ("image_be", 0, cdr(&rgb_msg, true)),
        ("depth", 1, cdr(&depth_msg, false)),
        ("camera_info", 2, cdr(&camera_info(4, 3), false)),
        ("compressed", 3, cdr(&compressed, false)),
        ("compressed_depth", 4, cdr(&compressed_depth_msg, false)),
        ("detect_request", 5, cdr(&request, false)),
        ("set_parameters", 6, cdr(&set, false)),
        ("get_parameters", 7, cdr(&get, false)),
        ("time", 12, cdr(&Time { sec: 5, nanosec: 7 }, false)),
    ];
    for (name, pick, payload) in cdr_seeds.drain(..) {
        s.push(("cdr_messages", name, [vec![pick], payload].concat()));
    }
    s
}

#[test]
fn seeds_run_through_their_targets() {
    for (target, name, bytes) in seeds() {
        let (_, run) = TARGETS.iter().find(|(t, _)| *t == target).unwrap();
        assert!(
            std::panic::catch_unwind(|| run(&bytes)).is_ok(),
            "seed {target}/{name} panics"
        );
    }
}

#[test]
#[ignore = "writes the seeds into fuzz/corpus; run by hand"]
fn write_seeds() {
    for (target, name, bytes) in seeds() {
        let dir = fuzz_dir().join("corpus").join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(format!("seed_{name}")), bytes).unwrap();
    }
}

/// The seeds are good inputs: each gets past the parsing into the code behind it, so the fuzzer
/// starts deep (a seed refused at its first byte would teach it nothing).
#[test]
fn seeds_are_accepted_inputs() {
    use grasp_detector::data::{cornell, cornell_crops};
    use ros2_client::dds::rustdds::serialization::deserialize_from_cdr_with_rep_id;
    let device = BackendKind::Flex.device();
    let body = |b: &[u8]| -> (RepresentationIdentifier, Vec<u8>) {
        (
            RepresentationIdentifier::from_bytes(&b[1..3]).unwrap(),
            b[5..].to_vec(),
        )
    };
    for (target, name, bytes) in seeds() {
        let text = || std::str::from_utf8(&bytes[1..]).unwrap();
        match (target, bytes[0]) {
            ("bundle", _) => {
                ModelBundle::from_bytes(&bytes, name, None, &device).unwrap();
            }
            ("cornell_cpos", _) if name.ends_with("cpos") => {
                let text = std::str::from_utf8(&bytes).unwrap();
                let (rects, _) = cornell::parse_rectangles(text, Path::new(name)).unwrap();
                assert!(!rects.is_empty());
            }
            ("cornell_crops", 0) => {
                assert!(!cornell_crops::parse_crop_labels(text(), Path::new(name))
                    .unwrap()
                    .is_empty());
            }
            ("cdr_messages", pick) => {
                let (rep, b) = body(&bytes);
                let ok = match pick {
                    0 | 1 => deserialize_from_cdr_with_rep_id::<Image>(&b, rep).is_ok(),
                    2 => deserialize_from_cdr_with_rep_id::<CameraInfo>(&b, rep).is_ok(),
                    3 | 4 => deserialize_from_cdr_with_rep_id::<CompressedImage>(&b, rep).is_ok(),
                    5 => deserialize_from_cdr_with_rep_id::<DetectGraspsRequest>(&b, rep).is_ok(),
                    6 => deserialize_from_cdr_with_rep_id::<SetParametersRequest>(&b, rep).is_ok(),
                    7 => deserialize_from_cdr_with_rep_id::<GetParametersRequest>(&b, rep).is_ok(),
                    _ => deserialize_from_cdr_with_rep_id::<Time>(&b, rep).is_ok(),
                };
                assert!(ok, "cdr seed {name}");
            }
            _ => {}
        }
    }
}
