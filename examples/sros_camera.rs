//! A camera and grasp listener over secured DDS, the Rust participant of the SROS2 test: joins
//! as `grasp_node` does (`ROS_SECURITY_*` and `--enclave NAME`, loopback, `ROS_DOMAIN_ID`),
//! publishes a synthetic RGB-D frame (`--size WxH`, 640x480) with camera_info (`--frame-id ID`) every half
//! second and prints `sent <stamp ns>` and `grasps <stamp ns> <rectangles> <inputs>` for every
//! answer it hears.
//! Exits 0 once `--answers N` of its own frames were answered, then after `--linger S`
//! seconds more of listening; exits 1 when `--timeout S` passes first.

use futures::StreamExt;
use grasp_detector::ros::msgs::{type_names, CameraInfo, GraspDetections, Header, Image, Time};
use grasp_detector::ros::node::dds_context_in;
use grasp_detector::ros::security::{self, Security};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, QosProfile};
use std::collections::HashSet;
use std::time::{Duration, Instant};

struct Options {
    enclave: Option<String>,
    frame_id: String,
    size: (u32, u32),
    answers: usize,
    timeout: Duration,
    linger: Duration,
}

fn options() -> anyhow::Result<Options> {
    let mut o = Options {
        enclave: None,
        frame_id: "camera_color_optical_frame".into(),
        size: (640, 480),
        answers: 1,
        timeout: Duration::from_secs(30),
        linger: Duration::ZERO,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || {
            args.next()
                .ok_or_else(|| anyhow::anyhow!("{a} needs a value"))
        };
        match a.as_str() {
            "--enclave" => o.enclave = Some(value()?),
            "--frame-id" => o.frame_id = value()?,
            "--size" => {
                let v = value()?;
                let (w, h) = v
                    .split_once('x')
                    .ok_or_else(|| anyhow::anyhow!("--size WxH, not {v}"))?;
                o.size = (w.parse()?, h.parse()?);
            }
            "--answers" => o.answers = value()?.parse()?,
            "--timeout" => o.timeout = Duration::from_secs_f64(value()?.parse()?),
            "--linger" => o.linger = Duration::from_secs_f64(value()?.parse()?),
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    Ok(o)
}

/// A grey table at 0.8 m with a darker box at 0.7 m in the middle.
fn frame(stamp: Time, frame_id: &str, (w, h): (u32, u32)) -> (Image, Image, CameraInfo) {
    let header = Header {
        stamp,
        frame_id: frame_id.into(),
    };
    let in_box =
        |x: u32, y: u32| (w * 2 / 5..w * 3 / 5).contains(&x) && (h * 2 / 5..h * 3 / 5).contains(&y);
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    let mut depth = Vec::with_capacity((w * h * 4) as usize);
    for y in 0..h {
        for x in 0..w {
            let (v, z) = if in_box(x, y) {
                (60u8, 0.7f32)
            } else {
                (170, 0.8)
            };
            rgb.extend_from_slice(&[v, v, v.saturating_add(10)]);
            depth.extend_from_slice(&z.to_le_bytes());
        }
    }
    let image = |encoding: &str, step: u32, data: Vec<u8>| Image {
        header: header.clone(),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data: data.into(),
    };
    let f = 525.0 * f64::from(w) / 640.0;
    let (fx, fy, cx, cy) = (f, f, (f64::from(w) - 1.0) / 2.0, (f64::from(h) - 1.0) / 2.0);
    let info = CameraInfo {
        header: header.clone(),
        height: h,
        width: w,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        ..Default::default()
    };
    (
        image("rgb8", w * 3, rgb),
        image("32FC1", w * 4, depth),
        info,
    )
}

fn main() -> anyhow::Result<std::process::ExitCode> {
    let o = options()?;
    let enclave = match security::from_env(o.enclave.as_deref())? {
        Security::Enclave(e) => Some(e),
        Security::Unsecured(why) => {
            eprintln!("sros_camera: unsecured: {why}");
            None
        }
        Security::Disabled => None,
    };
    eprintln!(
        "sros_camera: enclave {}",
        enclave.as_ref().map_or("(none)", |e| e.name.as_str())
    );
    let loopback = [std::net::IpAddr::from(std::net::Ipv4Addr::LOCALHOST)];
    let context = dds_context_in(Some(&loopback), enclave.as_ref())?;
    let mut node = context
        .new_node(
            NodeName::new("/", "sros_camera")?,
            NodeOptions::new().enable_rosout(false),
        )
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let qos = QosProfile::publisher_default();
    let topic = |name: &str, ty: (&str, &str)| {
        node.create_topic(&Name::parse(name)?, MessageTypeName::new(ty.0, ty.1), &qos)
            .map_err(|e| anyhow::anyhow!("{name}: {e}"))
    };
    let rgb_topic = topic("/rgb/image", type_names::IMAGE)?;
    let depth_topic = topic("/depth/image", type_names::IMAGE)?;
    let info_topic = topic("/rgb/camera_info", type_names::CAMERA_INFO)?;
    let grasps_topic = topic("/grasps", type_names::GRASP_DETECTIONS)?;
    let rgb_pub = node.create_publisher::<Image>(&rgb_topic, None)?;
    let depth_pub = node.create_publisher::<Image>(&depth_topic, None)?;
    let info_pub = node.create_publisher::<CameraInfo>(&info_topic, None)?;
    let grasps = node.create_subscription::<GraspDetections>(&grasps_topic, None)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.spawn(node.spinner()?.spin());

    let start = Instant::now();
    let answered = runtime.block_on(async {
        let mut stream = std::pin::pin!(grasps.async_stream());
        let mut tick = tokio::time::interval(Duration::from_millis(500));
        let mut sent = HashSet::new();
        let mut answered = HashSet::new();
        let mut done_at: Option<Instant> = None;
        loop {
            if let Some(t) = done_at {
                if t.elapsed() >= o.linger {
                    return true;
                }
            } else if start.elapsed() >= o.timeout {
                return false;
            }
            tokio::select! {
                _ = tick.tick(), if done_at.is_none() => {
                    let stamp = Time::now();
                    let (rgb, depth, info) = frame(stamp, &o.frame_id, o.size);
                    let sent_ok = info_pub.publish(info).is_ok()
                        && rgb_pub.publish(rgb).is_ok()
                        && depth_pub.publish(depth).is_ok();
                    if sent_ok {
                        sent.insert(stamp.to_nanos());
                        println!("sent {}", stamp.to_nanos());
                    }
                }
                _ = tokio::time::sleep(Duration::from_millis(100)) => {}
                next = stream.next() => match next {
                    Some(Ok((d, _))) => {
                        let ns = d.header.stamp.to_nanos();
                        println!("grasps {ns} {} {}", d.rectangles.len(), d.inputs);
                        if sent.contains(&ns) {
                            answered.insert(ns);
                            if answered.len() >= o.answers && done_at.is_none() {
                                done_at = Some(Instant::now());
                            }
                        }
                    }
                    Some(Err(e)) => eprintln!("sros_camera: {e:?}"),
                    None => return false,
                },
            }
        }
    });
    drop(node);
    Ok(if answered {
        std::process::ExitCode::SUCCESS
    } else {
        eprintln!("sros_camera: no answer within {:?}", o.timeout);
        std::process::ExitCode::FAILURE
    })
}
