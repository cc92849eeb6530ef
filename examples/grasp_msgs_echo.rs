//! Echoes `grasp_msgs/GraspDetections` from `/grasp_echo/in` to `/grasp_echo/out` through the
//! node's own message structs, so the rclpy tests can check every field both ways on the wire.
//! Runs until SIGINT; loopback-only DDS in `ROS_DOMAIN_ID`, as the node by default.

use futures::StreamExt;
use grasp_detector::ros::msgs::{type_names, GraspDetections};
use grasp_detector::ros::node::dds_context;
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, QosProfile};

fn main() -> anyhow::Result<()> {
    let loopback = [std::net::IpAddr::from(std::net::Ipv4Addr::LOCALHOST)];
    let context = dds_context(Some(&loopback))?;
    let mut node = context
        .new_node(
            NodeName::new("/", "grasp_msgs_echo")?,
            NodeOptions::new().enable_rosout(false),
        )
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let qos = QosProfile::publisher_default();
    let ty = || {
        MessageTypeName::new(
            type_names::GRASP_DETECTIONS.0,
            type_names::GRASP_DETECTIONS.1,
        )
    };
    let input = node.create_topic(&Name::parse("/grasp_echo/in")?, ty(), &qos)?;
    let output = node.create_topic(&Name::parse("/grasp_echo/out")?, ty(), &qos)?;
    let sub = node.create_subscription::<GraspDetections>(&input, Some(qos.clone()))?;
    let publisher = node.create_publisher::<GraspDetections>(&output, Some(qos.clone()))?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let spinner = node.spinner()?;
    runtime.spawn(spinner.spin());
    runtime.block_on(async {
        let mut stream = std::pin::pin!(sub.async_stream());
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => break,
                next = stream.next() => match next {
                    Some(Ok((msg, _))) => {
                        if let Err(e) = publisher.publish(msg) {
                            eprintln!("echo: {e:?}");
                        }
                    }
                    Some(Err(e)) => eprintln!("echo: {e:?}"),
                    None => break,
                },
            }
        }
    });
    drop(node);
    Ok(())
}
