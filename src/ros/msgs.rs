//! Rust mirrors of the messages the node speaks, field by field and in `.msg` order, so that
//! serde's CDR encoding matches what rclpy and rclcpp put on the wire. `grasp_msgs` mirrors
//! `msg/msg/*.msg` (checked by `tests/ros_msgs.rs`); the rest are the standard ROS 2 messages.

use serde::{Deserialize, Serialize};
use serde_bytes::ByteBuf;

/// builtin_interfaces/Time
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_nanos(nanos: i64) -> Self {
        Self {
            sec: nanos.div_euclid(1_000_000_000) as i32,
            nanosec: nanos.rem_euclid(1_000_000_000) as u32,
        }
    }

    pub fn to_nanos(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }

    pub fn now() -> Self {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Self::from_nanos(d.as_nanos() as i64)
    }
}

/// std_msgs/Header
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// sensor_msgs/Image
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    /// `uint8[]`, serialised as one block rather than byte by byte.
    pub data: ByteBuf,
}

/// sensor_msgs/RegionOfInterest
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// sensor_msgs/CameraInfo
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

/// geometry_msgs/Point
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/Quaternion
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// The identity, as ROS's own default.
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// geometry_msgs/Pose
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// geometry_msgs/PoseStamped
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// grasp_msgs/GraspRectangle
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GraspRectangle {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
    pub angle: f64,
    pub score: f32,
    pub proposal_index: u32,
    pub has_pose: bool,
    pub pose: Pose,
    pub opening_m: f64,
    pub plate_m: f64,
}

/// grasp_msgs/GraspDetections
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GraspDetections {
    pub header: Header,
    pub model: String,
    /// `rgbd`, or `rgb` for a frame served colour only (then no rectangle has a pose).
    pub inputs: String,
    pub rectangles: Vec<GraspRectangle>,
    pub proposals: Vec<RegionOfInterest>,
}

/// builtin_interfaces/Duration
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

/// geometry_msgs/Vector3
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// std_msgs/ColorRGBA
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRGBA {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

/// sensor_msgs/CompressedImage
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: ByteBuf,
}

/// visualization_msgs/UVCoordinate
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UVCoordinate {
    pub u: f32,
    pub v: f32,
}

/// visualization_msgs/MeshFile
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    pub filename: String,
    pub data: ByteBuf,
}

/// visualization_msgs/Marker
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    pub r#type: i32,
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRGBA,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub points: Vec<Point>,
    pub colors: Vec<ColorRGBA>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UVCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    pub const CUBE: i32 = 1;
    pub const ADD: i32 = 0;
    pub const DELETEALL: i32 = 3;
}

/// visualization_msgs/MarkerArray
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

/// diagnostic_msgs/KeyValue
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// diagnostic_msgs/DiagnosticStatus
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    pub const OK: u8 = 0;
    pub const WARN: u8 = 1;
    pub const ERROR: u8 = 2;
}

/// diagnostic_msgs/DiagnosticArray
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

/// grasp_msgs/srv/DetectGrasps, request
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectGraspsRequest {
    pub rgb: Image,
    /// Empty (width 0) for colour only.
    pub depth: Image,
    /// Width 0 when unknown.
    pub camera_info: CameraInfo,
    /// Width 0 for the node's own proposals.
    pub roi: RegionOfInterest,
}

/// grasp_msgs/srv/DetectGrasps, response
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectGraspsResponse {
    pub success: bool,
    pub message: String,
    pub detections: GraspDetections,
}

impl ros2_client::Message for DetectGraspsRequest {}
impl ros2_client::Message for DetectGraspsResponse {}
impl ros2_client::Message for Image {}
impl ros2_client::Message for MarkerArray {}
impl ros2_client::Message for CompressedImage {}
impl ros2_client::Message for DiagnosticArray {}
impl ros2_client::Message for CameraInfo {}
impl ros2_client::Message for PoseStamped {}
impl ros2_client::Message for GraspDetections {}

/// ROS type names of the topics' messages.
pub mod type_names {
    pub const IMAGE: (&str, &str) = ("sensor_msgs", "Image");
    pub const CAMERA_INFO: (&str, &str) = ("sensor_msgs", "CameraInfo");
    pub const COMPRESSED_IMAGE: (&str, &str) = ("sensor_msgs", "CompressedImage");
    pub const POSE_STAMPED: (&str, &str) = ("geometry_msgs", "PoseStamped");
    pub const GRASP_DETECTIONS: (&str, &str) = ("grasp_msgs", "GraspDetections");
    pub const MARKER_ARRAY: (&str, &str) = ("visualization_msgs", "MarkerArray");
    pub const DIAGNOSTIC_ARRAY: (&str, &str) = ("diagnostic_msgs", "DiagnosticArray");
    pub const DETECT_GRASPS: (&str, &str) = ("grasp_msgs", "DetectGrasps");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_nanos_round_trip() {
        for n in [
            0i64,
            1,
            999_999_999,
            1_000_000_000,
            1_765_000_000_123_456_789,
        ] {
            assert_eq!(Time::from_nanos(n).to_nanos(), n);
        }
        assert_eq!(
            Time::from_nanos(1_500_000_000),
            Time {
                sec: 1,
                nanosec: 500_000_000
            }
        );
    }
}
