//! The Rust message structs mirror the `.msg` files field by field: names, order and types.
//! `msg/msg/*.msg` are parsed; the standard messages they use are written out below as ROS
//! defines them.

use grasp_detector::detector::Inputs;
use grasp_detector::ros::msgs::{CameraInfo, GraspDetections, Image, PoseStamped};
use serde_reflection::{ContainerFormat, Format, Registry, Samples, Tracer, TracerConfig};
use std::collections::BTreeMap;

/// Standard messages (fields as in their ROS 2 `.msg` definitions, comments and constants
/// dropped).
const STANDARD: &[(&str, &str)] = &[
    ("Time", "int32 sec\nuint32 nanosec"),
    ("Header", "builtin_interfaces/Time stamp\nstring frame_id"),
    (
        "RegionOfInterest",
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify",
    ),
    ("Point", "float64 x\nfloat64 y\nfloat64 z"),
    (
        "Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    ),
    ("Pose", "Point position\nQuaternion orientation"),
    ("PoseStamped", "std_msgs/Header header\nPose pose"),
    (
        "Image",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
         uint8 is_bigendian\nuint32 step\nuint8[] data",
    ),
    (
        "CameraInfo",
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n\
         float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n\
         uint32 binning_y\nRegionOfInterest roi",
    ),
];

/// (field name, format) of a `.msg` text, in order.
fn parse_msg(text: &str) -> Vec<(String, Format)> {
    text.lines()
        .map(|l| l.split('#').next().unwrap().trim())
        .filter(|l| !l.is_empty() && !l.contains('='))
        .map(|l| {
            let mut parts = l.split_whitespace();
            let ty = parts.next().unwrap();
            let name = parts.next().expect("a field name").to_string();
            (name, format_of(ty))
        })
        .collect()
}

fn scalar(ty: &str) -> Format {
    match ty {
        "bool" => Format::Bool,
        "int8" => Format::I8,
        "uint8" | "byte" | "char" => Format::U8,
        "int16" => Format::I16,
        "uint16" => Format::U16,
        "int32" => Format::I32,
        "uint32" => Format::U32,
        "int64" => Format::I64,
        "uint64" => Format::U64,
        "float32" => Format::F32,
        "float64" => Format::F64,
        "string" => Format::Str,
        other => Format::TypeName(other.rsplit('/').next().unwrap().to_string()),
    }
}

fn format_of(ty: &str) -> Format {
    if ty == "uint8[]" {
        return Format::Bytes;
    }
    if let Some(inner) = ty.strip_suffix("[]") {
        return Format::Seq(Box::new(scalar(inner)));
    }
    if let Some((inner, n)) = ty.strip_suffix(']').and_then(|t| t.split_once('[')) {
        return Format::TupleArray {
            content: Box::new(scalar(inner)),
            size: n.parse().unwrap(),
        };
    }
    scalar(ty)
}

fn traced() -> Registry {
    let mut tracer = Tracer::new(TracerConfig::default());
    let samples = Samples::new();
    tracer.trace_type::<GraspDetections>(&samples).unwrap();
    tracer.trace_type::<Image>(&samples).unwrap();
    tracer.trace_type::<CameraInfo>(&samples).unwrap();
    tracer.trace_type::<PoseStamped>(&samples).unwrap();
    tracer.registry().unwrap()
}

fn fields(registry: &Registry, name: &str) -> Vec<(String, Format)> {
    match registry.get(name) {
        Some(ContainerFormat::Struct(fields)) => fields
            .iter()
            .map(|f| (f.name.clone(), f.value.clone()))
            .collect(),
        other => panic!("{name}: no Rust struct ({other:?})"),
    }
}

#[test]
fn grasp_msgs_structs_mirror_the_msg_files() {
    let registry = traced();
    let dir = grasp_detector::files::in_repository("msg/msg");
    let mut seen = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("msg") {
            continue;
        }
        let name = path.file_stem().unwrap().to_str().unwrap().to_string();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(fields(&registry, &name), parse_msg(&text), "{name}.msg");
        seen.insert(name, ());
    }
    assert!(seen.contains_key("GraspRectangle") && seen.contains_key("GraspDetections"));
    // The CMake package lists exactly these files.
    let cmake = std::fs::read_to_string(dir.parent().unwrap().join("CMakeLists.txt")).unwrap();
    for name in seen.keys() {
        assert!(
            cmake.contains(&format!("\"msg/{name}.msg\"")),
            "{name} not in CMakeLists.txt"
        );
    }
}

#[test]
fn inputs_field_documents_every_value_the_node_fills_in() {
    let path = grasp_detector::files::in_repository("msg/msg/GraspDetections.msg");
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let at = lines
        .iter()
        .position(|l| l.trim() == "string inputs")
        .expect("GraspDetections has `string inputs`");
    // The comment block right above the field.
    let comment: String = lines[..at]
        .iter()
        .rev()
        .take_while(|l| l.starts_with('#'))
        .map(|l| format!("{l}\n"))
        .collect();
    for inputs in [Inputs::Rgbd, Inputs::Rgb] {
        assert!(
            comment.contains(&format!("\"{}\"", inputs.name())),
            "`{}` not in the comment of `inputs`:\n{comment}",
            inputs.name()
        );
        // The detector's own serialised name is the one on the wire.
        assert_eq!(serde_json::to_value(inputs).unwrap(), inputs.name());
    }
}

#[test]
fn standard_structs_mirror_ros_definitions() {
    let registry = traced();
    for (name, text) in STANDARD {
        assert_eq!(fields(&registry, name), parse_msg(text), "{name}");
    }
}

#[test]
fn the_parser_sees_mismatches() {
    // A field out of order, or of another type, must not compare equal.
    let a = parse_msg("float64 x\nfloat32 y");
    assert_ne!(a, parse_msg("float32 y\nfloat64 x"));
    assert_ne!(a, parse_msg("float64 x\nfloat64 y"));
    assert_eq!(
        format_of("float64[9]"),
        Format::TupleArray {
            content: Box::new(Format::F64),
            size: 9
        }
    );
}
