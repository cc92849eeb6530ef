//! The ROS 2 side: the `grasp_node` over ros2-client (pure Rust DDS), its command line and
//! parameters, messages mirroring `msg/`, image conversion and RGB/depth pairing.

pub mod args;
pub mod compressed;
pub mod convert;
pub mod diagnostics;
pub mod gaps;
pub(crate) mod inference;
pub mod logging;
pub mod markers;
pub mod msgs;
pub mod network;
pub mod node;
pub mod outgoing;
pub mod params;
pub mod security;
pub mod service;
mod state;
pub mod sync;

pub use args::{split_ros_args, RosArgs};
pub use node::run;
pub use params::NodeParams;

use thiserror::Error;

/// Why the node cannot start (it exits non-zero with this message).
#[derive(Debug, Error)]
pub enum RosError {
    #[error("bad ROS arguments: {0}")]
    Args(String),
    #[error("parameter file {path}: {reason}")]
    ParamsFile { path: String, reason: String },
    #[error("parameter `{name}`: {reason}")]
    Param { name: String, reason: String },
    #[error("ROS_DOMAIN_ID `{0}` is not a domain id (0 to 232)")]
    DomainId(String),
    #[error("cannot load the model: {0}")]
    Model(String),
    #[error("DDS: {0}")]
    Dds(String),
    #[error("bad name: {0}")]
    Name(String),
    #[error("SROS2 security: {0}")]
    Security(#[from] security::SecurityError),
}
