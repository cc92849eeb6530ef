//! `grasp_node`: the ROS 2 grasp detection node. Configured the way rclcpp nodes are:
//! `grasp_node --ros-args --params-file FILE -p name:=value -r from:=to -r __ns:=/ns`.

use clap::Parser;
use grasp_detector::ros::{self, split_ros_args};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::EnvFilter;

/// ROS 2 grasp detection node: RGB-D frames in, oriented grasp rectangles out.
///
/// Subscribes to `rgb/image`, `depth/image` and `rgb/camera_info`; publishes `grasps`
/// (grasp_msgs/GraspDetections), `affordance` (mono8), `grasp_pose` (PoseStamped) and, with
/// `publish_overlay`, `overlay` (rgb8). ROS arguments follow `--ros-args`:
///
///   --params-file FILE   a ROS 2 parameter file (see params/)
///
///   -p NAME:=VALUE       set one parameter (model, weights, proposal_mode, top_k, ...)
///
///   -r FROM:=TO          remap a topic; `__ns:=/ns` and `__node:=name` set namespace and name
///
///   --log-level LEVEL    debug, info, warn or error
///
///   --enclave NAME       the SROS2 enclave (with ROS_SECURITY_ENABLE=true)
///
/// ROS_DOMAIN_ID selects the DDS domain; ROS_SECURITY_ENABLE, ROS_SECURITY_STRATEGY,
/// ROS_SECURITY_KEYSTORE and ROS_SECURITY_ENCLAVE_OVERRIDE set SROS2 security as for any ROS 2
/// node. RUST_LOG overrides the log filter.
/// glibc malloc arenas: 2 kept the node's memory 14 MiB under the default's at 30 Hz with the
/// same latency (`grasp_kernels::limit_arenas`).
const NODE_MALLOC_ARENAS: usize = 2;

#[derive(Parser)]
#[command(name = "grasp_node", version, verbatim_doc_comment)]
struct Cli {
    /// List the parameters with their defaults and exit.
    #[arg(long)]
    list_params: bool,
}

fn main() -> std::process::ExitCode {
    grasp_kernels::retain_freed_memory();
    // Before any thread starts: the arenas' high-water marks add up in a long-running node.
    grasp_kernels::limit_arenas(NODE_MALLOC_ARENAS);
    let (own, ros_args) = match split_ros_args(std::env::args()) {
        Ok(split) => split,
        Err(e) => {
            eprintln!("grasp_node: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let cli = Cli::parse_from(own);
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| ros::logging::default_filter(ros_args.log_level.as_deref()));
    tracing_subscriber::registry()
        .with(filter)
        .with(tracing_subscriber::fmt::layer())
        .with(ros::logging::RosoutLayer)
        .init();
    if cli.list_params {
        for (name, value) in ros::NodeParams::default().values() {
            println!("{name}: {value:?}");
        }
        return std::process::ExitCode::SUCCESS;
    }
    match ros::run(ros_args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            std::process::ExitCode::FAILURE
        }
    }
}
