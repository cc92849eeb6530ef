//! `grasp_node`'s start and DDS side: the context, names and QoS, the subscriptions (raw or
//! compressed), the readers that pair RGB with depth by stamp, `/diagnostics` once a second,
//! the `~/detect` service and the signals. The newest pair goes to the inference thread
//! (`inference`), which publishes grasps, the mask, the pose, markers and the overlay; what the
//! tasks share is in `state`. Without depth (no depth topic, depth stopped, or a depth image of
//! holes only) frames are served colour only, with no 3D grasp.

use super::compressed;
use super::convert::DepthMessage;
use super::diagnostics::{self, Window};
use super::gaps::{Gap, SequenceGaps};
use super::inference::{inference_loop, Outputs};
use super::msgs::{
    type_names, CameraInfo, CompressedImage, DetectGraspsRequest, DetectGraspsResponse,
    DiagnosticArray, Image, Time,
};
use super::params::{read_params_file, yaml_to_value, ImageTransport, NodeParams, Reliability};
use super::security::{self, Enclave, Security, SecurityError};
use super::state::{load_detector, lock, log_stats, CameraStream, Counters, Shared, WarnLimiter};
use super::sync::{LatestSlot, StampPairer};
use super::{RosArgs, RosError};
use futures::StreamExt;
use ros2_client::dds::rustdds::policy::ResourceLimits;
use ros2_client::dds::rustdds::{
    DomainParticipantBuilder, DomainParticipantSecurityConfigFiles, QosPolicies, QosPolicyBuilder,
    Topic, TopicKind,
};
use ros2_client::qos::{History, Reliability as QosReliability, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, NodeName, NodeOptions, ParameterValue, Publisher, QosProfile,
    Server, ServiceMapping, ServiceTypeName, Subscription,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// The node's name when `__node` does not rename it.
pub const DEFAULT_NODE_NAME: &str = "grasp_detector";
/// Kernel receive buffer asked for: a 640x480 RGB frame is 0.9 MB in ~15 fragments.
const SOCKET_RECEIVE_BUFFER: usize = 8 * 1024 * 1024;
/// Seconds between two `/diagnostics` reports.
const DIAGNOSTICS_INTERVAL: Duration = Duration::from_secs(1);
/// How often RGB images waiting for depth are checked against `depth_timeout`.
const EXPIRE_INTERVAL: Duration = Duration::from_millis(5);
/// How often the allocator's free memory goes back to the system: the binaries keep it
/// otherwise (`grasp_kernels::retain_freed_memory`), and a burst of frames after a stall
/// would hold the node at that size for good.
const RELEASE_INTERVAL: Duration = Duration::from_secs(10);

/// The camera's two image subscriptions, raw or compressed.
enum CameraSubscriptions {
    Raw(Subscription<Image>, Subscription<DepthMessage>),
    Compressed(Subscription<CompressedImage>, Subscription<CompressedImage>),
}

/// The ROS domain from `ROS_DOMAIN_ID` (ros2-client's `Context::new()` ignores it).
pub fn domain_id_from_env() -> Result<u16, RosError> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => match s.trim().parse::<u16>() {
            Ok(d) if d <= 232 => Ok(d),
            _ => Err(RosError::DomainId(s)),
        },
    }
}

/// A DDS context in `ROS_DOMAIN_ID`, on the given interfaces only (`None`: all of them).
/// User traffic is received by unicast only: with a multicast locator advertised, Fast DDS
/// writers also send every sample to the group out of each of their interfaces, and on a host
/// with several interfaces the copies of 640x480 images overran the receive socket and the
/// link (see README, "Network interfaces").
pub fn dds_context(interfaces: Option<&[std::net::IpAddr]>) -> Result<Context, RosError> {
    dds_context_in(interfaces, None)
}

/// `dds_context`, secured by an SROS2 enclave when one is given.
pub fn dds_context_in(
    interfaces: Option<&[std::net::IpAddr]>,
    enclave: Option<&Enclave>,
) -> Result<Context, RosError> {
    let domain = domain_id_from_env()?;
    let mut builder = DomainParticipantBuilder::new(domain)
        .socket_receive_buffer_size(SOCKET_RECEIVE_BUFFER)
        .user_traffic_multicast(false);
    if let Some(addrs) = interfaces {
        builder = builder.with_only_networks(addrs.to_vec());
    }
    if let Some(e) = enclave {
        // SROS2's keys are not password-protected.
        builder = builder.builtin_security(
            DomainParticipantSecurityConfigFiles::with_ros_default_names(&e.dir, String::new()),
        );
    }
    // Security checks the enclave's identity and permissions as the participant is built.
    let participant = builder.build().map_err(|err| match enclave {
        Some(e) => RosError::Security(SecurityError::Refused {
            enclave: e.name.clone(),
            dir: e.dir.clone(),
            reason: err.to_string(),
        }),
        None => RosError::Dds(err.to_string()),
    })?;
    info!(
        "DDS domain {domain}, interfaces {}",
        interfaces.map_or("all".to_string(), |a| format!("{a:?}"))
    );
    Context::from_domain_participant(participant).map_err(|e| RosError::Dds(e.to_string()))
}

/// Parameters from defaults, then the files, then `-p` overrides.
pub fn resolve_params(args: &RosArgs, fully_qualified: &str) -> Result<NodeParams, RosError> {
    let files = args
        .params_files
        .iter()
        .map(|file| {
            let values = read_params_file(file, fully_qualified)?;
            Ok((file.display().to_string(), values))
        })
        .collect::<Result<Vec<_>, RosError>>()?;
    params_from(files, &args.params)
}

/// Parameters from defaults, then each file's values (with its name), then `-p` overrides
/// (`name`, YAML text).
pub(crate) fn params_from(
    files: Vec<(String, Vec<(String, ParameterValue)>)>,
    overrides: &[(String, String)],
) -> Result<NodeParams, RosError> {
    let mut params = NodeParams::default();
    let bad = |name: &str, reason: String| RosError::Param {
        name: name.into(),
        reason,
    };
    for (file, values) in files {
        for (name, value) in values {
            if name == "use_sim_time" {
                continue;
            }
            params
                .set(&name, &value)
                .map_err(|e| RosError::ParamsFile {
                    path: file.clone(),
                    reason: e.to_string(),
                })?;
        }
    }
    for (name, text) in overrides {
        let yaml: serde_yaml::Value =
            serde_yaml::from_str(text).map_err(|e| bad(name, e.to_string()))?;
        let value = yaml_to_value(&yaml).map_err(|e| bad(name, e.to_string()))?;
        params
            .set(name, &value)
            .map_err(|e| bad(name, e.to_string()))?;
    }
    Ok(params)
}

/// The fully qualified name of topic `name` after remapping. Names are resolved here because
/// ros2-client joins a relative name to the root namespace as `//name`.
pub(crate) fn resolve_topic(args: &RosArgs, namespace: &str, node: &str, name: &str) -> String {
    let ns = namespace.trim_end_matches('/');
    let absolute = |n: &str| match n {
        n if n.starts_with('/') => n.to_string(),
        n if n.starts_with("~/") => format!("{ns}/{node}/{}", &n[2..]),
        n => format!("{ns}/{n}"),
    };
    let own = absolute(name);
    let target = args
        .remaps
        .iter()
        .rev()
        .find(|(from, _)| from == name || absolute(from) == own)
        .map_or(name, |(_, to)| to.as_str());
    absolute(target)
}

pub(crate) fn topic_name(to: &str) -> Result<Name, RosError> {
    Name::parse(to).map_err(|e| RosError::Name(format!("`{to}`: {e:?}")))
}

fn camera_qos(params: &NodeParams) -> QosProfile {
    let base = QosProfile::subscription_default().history(History::KeepLast {
        depth: params.qos_depth,
    });
    match params.qos_reliability {
        Reliability::BestEffort => base,
        Reliability::Reliable => base.reliability(QosReliability::Reliable {
            when_full: WhenFull::DEFAULT,
        }),
    }
}

/// The DDS QoS of a camera topic and of its reader: `camera_qos` with resource limits of
/// `qos_depth` samples. RustDDS keeps a topic's received samples in its DDSCache, beside the
/// reader's history, up to `max_samples`: 64 when the QoS names no resource limits, whatever
/// the depth (measured: 140 MB of 640x480 RGB and depth at 30 Hz). ros2-client's `QosProfile`
/// cannot carry the limits, and RustDDS only ever raises a topic's limit, so the topic is made
/// with them and its reader takes the topic's QoS.
fn camera_dds_qos(params: &NodeParams) -> QosPolicies {
    let depth = i32::try_from(params.qos_depth).unwrap_or(i32::MAX);
    QosPolicies::from(&camera_qos(params)).modify_by(
        &QosPolicyBuilder::new()
            .resource_limits(ResourceLimits {
                max_samples: depth,
                // ROS topics are keyless: one instance.
                max_instances: 1,
                max_samples_per_instance: depth,
            })
            .build(),
    )
}

fn service_qos() -> QosProfile {
    // As rclcpp's services: reliable, volatile, the last 10.
    QosProfile::publisher_default()
        .reliability(QosReliability::Reliable {
            when_full: WhenFull::DEFAULT,
        })
        .history(History::KeepLast { depth: 10 })
}

fn output_qos() -> QosProfile {
    // Reliable writers match reliable and best-effort readers alike; keep-last never blocks.
    QosProfile::publisher_default().history(History::KeepLast { depth: 5 })
}

/// Runs the node until SIGINT or SIGTERM.
pub fn run(args: RosArgs) -> Result<(), RosError> {
    // Before the model loads: an enforced enclave that cannot be used stops the node at once.
    let security = security::from_env(args.enclave.as_deref())?;
    let enclave = match &security {
        Security::Disabled => None,
        Security::Unsecured(why) => {
            warn!("SROS2 security is enabled but {why}: ROS_SECURITY_STRATEGY is not Enforce, so the node runs unsecured");
            None
        }
        Security::Enclave(e) => {
            info!(
                "SROS2 enclave {} from {} ({:?})",
                e.name,
                e.dir.display(),
                e.strategy
            );
            Some(e)
        }
    };
    let base = args.node_name.clone().unwrap_or(DEFAULT_NODE_NAME.into());
    let namespace = args.namespace.clone().unwrap_or("/".into());
    let node_name =
        NodeName::new(&namespace, &base).map_err(|e| RosError::Name(format!("{e:?}")))?;
    let fully_qualified = node_name.fully_qualified_name();
    let params = resolve_params(&args, &fully_qualified)?;
    params.validate().map_err(|e| RosError::Param {
        name: "(all)".into(),
        reason: e.to_string(),
    })?;
    if params.threads > 0 {
        if let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(params.threads)
            .build_global()
        {
            warn!("threads = {}: {e}", params.threads);
        }
    }
    let detector = load_detector(&params).map_err(RosError::Model)?;
    info!(
        "{fully_qualified}: serving {} from {}",
        params.model.name(),
        params.bundle_path().display()
    );

    let auto = params.dds_auto_interface();
    let network = params
        .dds_network_with(auto.as_ref())
        .map_err(|e| RosError::Param {
            name: "dds_interfaces".into(),
            reason: e.to_string(),
        })?;
    if let Some(auto) = &auto {
        info!("dds_interfaces auto: {} ({})", auto.address, auto.reason);
    }
    let context = dds_context_in(network.as_deref(), enclave)?;

    let shared = Arc::new(Shared {
        pairer: Mutex::new(StampPairer::new(
            params.sync_slop(),
            8,
            params.depth_timeout(),
        )),
        params: Mutex::new(params.clone()),
        detector: Mutex::new(detector),
        camera_info: Mutex::new(None),
        frames: LatestSlot::default(),
        counters: Counters::default(),
        last_frame: Mutex::new(None),
        latencies: Mutex::new(Vec::new()),
        warnings: WarnLimiter::default(),
        shutdown: AtomicBool::new(false),
    });

    let mut options = NodeOptions::new().enable_rosout(true);
    for (name, value) in params.values() {
        options = options.declare_parameter(name, value);
    }
    let check = Arc::clone(&shared);
    let apply_to = Arc::clone(&shared);
    let options = options
        .parameter_validator(Box::new(move |name, value| {
            if name == "use_sim_time" {
                return Ok(());
            }
            check.changed_params(name, value).map(|_| ())
        }))
        .parameter_set_action(Box::new(move |name, value| {
            if name == "use_sim_time" {
                return Ok(());
            }
            apply_to.apply(name, value)
        }));
    let dds_node_name = node_name.clone();
    let mut node = context
        .new_node(node_name, options)
        .map_err(|e| RosError::Dds(format!("{e:?}")))?;
    super::logging::attach_rosout(node.logging_handle());

    let ns = node.namespace().to_string();
    let out_qos = output_qos();
    let make_topic = |resolved: String, ty: (&str, &str), qos: &QosProfile, role: &str| {
        let topic = node
            .create_topic(
                &topic_name(&resolved)?,
                MessageTypeName::new(ty.0, ty.1),
                qos,
            )
            .map_err(|e| RosError::Dds(e.to_string()))?;
        info!("{role} {resolved}");
        Ok::<_, RosError>(topic)
    };
    let resolve = |name: &str| resolve_topic(&args, &ns, &base, name);
    let camera_qos = camera_dds_qos(&params);
    let participant = context.domain_participant();
    // Made on the participant, not through the node, for their resource limits (see
    // `camera_dds_qos`); the readers are still the node's (`create_subscription`).
    let subscribe = |resolved: String, ty: (&str, &str)| {
        let topic = participant
            .create_topic(
                topic_name(&resolved)?.to_dds_name("rt", &dds_node_name, ""),
                MessageTypeName::new(ty.0, ty.1).dds_msg_type(),
                &camera_qos,
                TopicKind::NoKey,
            )
            .map_err(|e| RosError::Dds(e.to_string()))?;
        info!("subscribing to {resolved}");
        Ok::<Topic, RosError>(topic)
    };
    let publisher = |name: &str, ty| make_topic(resolve(name), ty, &out_qos, "publishing");
    let transport = params.image_transport;
    // image_transport's topics hang under the raw ones (after remapping).
    let (rgb_name, depth_name) = match transport {
        ImageTransport::Raw => (resolve("rgb/image"), resolve("depth/image")),
        ImageTransport::Compressed => (
            format!("{}/{}", resolve("rgb/image"), compressed::RGB_SUFFIX),
            format!("{}/{}", resolve("depth/image"), compressed::DEPTH_SUFFIX),
        ),
    };
    let image_type = match transport {
        ImageTransport::Raw => type_names::IMAGE,
        ImageTransport::Compressed => type_names::COMPRESSED_IMAGE,
    };
    let rgb_topic = subscribe(rgb_name, image_type)?;
    let depth_topic = subscribe(depth_name, image_type)?;
    let info_topic = subscribe(resolve("rgb/camera_info"), type_names::CAMERA_INFO)?;
    let grasps_topic = publisher("grasps", type_names::GRASP_DETECTIONS)?;
    let affordance_topic = publisher("affordance", type_names::IMAGE)?;
    let pose_topic = publisher("grasp_pose", type_names::POSE_STAMPED)?;
    let overlay_topic = publisher("overlay", type_names::IMAGE)?;
    let markers_topic = publisher("grasp_markers", type_names::MARKER_ARRAY)?;
    let diagnostics_topic = publisher("/diagnostics", type_names::DIAGNOSTIC_ARRAY)?;
    let dds = |e: ros2_client::CreateError| RosError::Dds(e.to_string());
    // `None`: each reader takes its topic's QoS, resource limits included.
    let info_sub = node
        .create_subscription::<CameraInfo>(&info_topic, None)
        .map_err(dds)?;
    let camera = match transport {
        ImageTransport::Raw => CameraSubscriptions::Raw(
            node.create_subscription::<Image>(&rgb_topic, None)
                .map_err(dds)?,
            node.create_subscription::<DepthMessage>(&depth_topic, None)
                .map_err(dds)?,
        ),
        ImageTransport::Compressed => CameraSubscriptions::Compressed(
            node.create_subscription::<CompressedImage>(&rgb_topic, None)
                .map_err(dds)?,
            node.create_subscription::<CompressedImage>(&depth_topic, None)
                .map_err(dds)?,
        ),
    };

    let outputs = Outputs {
        grasps: node
            .create_publisher(&grasps_topic, Some(out_qos.clone()))
            .map_err(dds)?,
        affordance: node
            .create_publisher(&affordance_topic, Some(out_qos.clone()))
            .map_err(dds)?,
        pose: node
            .create_publisher(&pose_topic, Some(out_qos.clone()))
            .map_err(dds)?,
        markers: node
            .create_publisher(&markers_topic, Some(out_qos.clone()))
            .map_err(dds)?,
        overlay: node
            .create_publisher(&overlay_topic, Some(out_qos.clone()))
            .map_err(dds)?,
    };
    let diagnostics_pub: Publisher<DiagnosticArray> = node
        .create_publisher(&diagnostics_topic, Some(out_qos.clone()))
        .map_err(dds)?;
    let detect_name = resolve("~/detect");
    let (srv_package, srv_type) = type_names::DETECT_GRASPS;
    let detect_server: Server<DetectGraspsRequest, DetectGraspsResponse> = node
        .create_server(
            ServiceMapping::Enhanced,
            &topic_name(&detect_name)?,
            &ServiceTypeName::new(srv_package, srv_type),
            service_qos(),
            service_qos(),
        )
        .map_err(dds)?;
    info!("serving {detect_name}");

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("grasp-dds")
        .enable_all()
        .build()
        .map_err(|e| RosError::Dds(e.to_string()))?;
    let spinner = node.spinner().map_err(dds)?;
    runtime.spawn(async move {
        if let Err(e) = spinner.spin().await {
            error!("ROS spinner stopped: {e:?}");
        }
    });

    match camera {
        CameraSubscriptions::Raw(rgb_sub, depth_sub) => {
            let rgb = ("rgb/image", Some(CameraStream::Rgb));
            spawn_reader(&runtime, rgb_sub, &shared, rgb, Shared::take_rgb);
            let depth = ("depth/image", Some(CameraStream::Depth));
            spawn_reader(&runtime, depth_sub, &shared, depth, Shared::take_depth);
        }
        CameraSubscriptions::Compressed(rgb_sub, depth_sub) => {
            // Decoded on the DDS runtime, as raw depth is converted there.
            spawn_reader(
                &runtime,
                rgb_sub,
                &shared,
                ("rgb/image/compressed", Some(CameraStream::Rgb)),
                |s, msg| match compressed::rgb_image(&msg) {
                    Ok(rgb) => s.take_rgb(rgb),
                    Err(e) => {
                        s.counters.rgb.fetch_add(1, Ordering::Relaxed);
                        s.counters.skipped.fetch_add(1, Ordering::Relaxed);
                        s.warnings.warn(e.kind(), &format!("frame skipped: {e}"));
                    }
                },
            );
            spawn_reader(
                &runtime,
                depth_sub,
                &shared,
                ("depth/image/compressedDepth", Some(CameraStream::Depth)),
                |s, msg| s.take_depth(compressed::depth_message(&msg)),
            );
        }
    }
    // RGB images that waited `depth_timeout` for depth go on alone (on the DDS runtime too:
    // it only moves a message into the slot, never waits on inference).
    let s = Arc::clone(&shared);
    runtime.spawn(async move {
        let mut tick = tokio::time::interval(EXPIRE_INTERVAL);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        while !s.shutdown.load(Ordering::Relaxed) {
            tick.tick().await;
            let alone = lock(&s.pairer).expire(Instant::now());
            if let Some(frame) = alone {
                s.offer(frame);
            }
        }
    });
    let s = Arc::clone(&shared);
    let node_fqn = fully_qualified.clone();
    runtime.spawn(async move {
        let mut tick = tokio::time::interval(DIAGNOSTICS_INTERVAL);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let (mut before, mut since) = (s.totals(), Instant::now());
        while !s.shutdown.load(Ordering::Relaxed) {
            tick.tick().await;
            let now = s.totals();
            let mut latencies = std::mem::take(&mut *lock(&s.latencies));
            let (model, backend) = {
                let p = lock(&s.params);
                (p.model.name(), p.backend.name())
            };
            let report = diagnostics::report(
                &node_fqn,
                Window {
                    now,
                    before,
                    seconds: since.elapsed().as_secs_f64(),
                    latencies_ms: &mut latencies,
                    since_last_frame: lock(&s.last_frame).map(|t| t.elapsed()),
                    model,
                    backend,
                },
                Time::now(),
            );
            if let Err(e) = diagnostics_pub.publish(report) {
                s.warnings
                    .warn("diagnostics", &format!("publishing /diagnostics: {e:?}"));
            }
            (before, since) = (now, Instant::now());
        }
    });
    let s = Arc::clone(&shared);
    runtime.spawn(async move {
        let mut tick = tokio::time::interval(RELEASE_INTERVAL);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        while !s.shutdown.load(Ordering::Relaxed) {
            tick.tick().await;
            // Off the DDS workers: trimming locks the allocator's arenas for a while.
            let _ = tokio::task::spawn_blocking(grasp_kernels::release_freed_memory).await;
        }
    });
    spawn_reader(
        &runtime,
        info_sub,
        &shared,
        ("rgb/camera_info", None),
        |s, msg| {
            *lock(&s.camera_info) = Some(msg);
        },
    );

    let s = Arc::clone(&shared);
    runtime.spawn(async move { serve_detect(s, detect_server).await });

    let s = Arc::clone(&shared);
    let worker = std::thread::Builder::new()
        .name("grasp-inference".into())
        .spawn(move || inference_loop(&s, &outputs))
        .map_err(|e| RosError::Dds(e.to_string()))?;

    info!("{fully_qualified} ready");
    runtime.block_on(wait_for_signal());
    info!("shutting down");
    shared.shutdown.store(true, Ordering::SeqCst);
    shared.frames.wake();
    if worker.join().is_err() {
        error!("the inference thread panicked");
    }
    drop(node);
    runtime.shutdown_timeout(Duration::from_secs(2));
    log_stats(&shared);
    Ok(())
}

/// Answers `~/detect` requests one at a time, each on a blocking thread with the detector
/// serving then (a model swap replaces it whole under its lock: old or new, never neither).
async fn serve_detect(s: Arc<Shared>, server: Server<DetectGraspsRequest, DetectGraspsResponse>) {
    let mut requests = std::pin::pin!(server.receive_request_stream());
    while let Some(r) = requests.next().await {
        let (id, request) = match r {
            Ok(r) => r,
            Err(e) => {
                s.warnings.warn("detect", &format!("~/detect: {e:?}"));
                continue;
            }
        };
        let shared = Arc::clone(&s);
        let response = tokio::task::spawn_blocking(move || {
            let detector = lock(&shared.detector);
            super::service::answer(&detector, detector.kind().name(), &request)
        })
        .await
        .unwrap_or_else(|_| {
            s.counters.detect_failed.fetch_add(1, Ordering::Relaxed);
            DetectGraspsResponse {
                success: false,
                message: "detection failed inside the model".into(),
                ..Default::default()
            }
        });
        if !response.success {
            s.warnings
                .warn("detect", &format!("~/detect refused: {}", response.message));
        }
        if let Err(e) = server.async_send_response(id, response).await {
            s.warnings
                .warn("detect", &format!("~/detect: no response sent: {e:?}"));
        }
    }
}

/// Hands every sample of `sub` to `on_message` on the DDS runtime; read errors become warnings
/// under the topic's name, and gaps in a camera stream's sequence numbers count as lost images.
fn spawn_reader<M>(
    runtime: &tokio::runtime::Runtime,
    sub: Subscription<M>,
    shared: &Arc<Shared>,
    (name, stream): (&'static str, Option<CameraStream>),
    on_message: impl Fn(&Shared, M) + Send + 'static,
) where
    M: serde::de::DeserializeOwned + Send + Sync + 'static,
{
    let s = Arc::clone(shared);
    runtime.spawn(async move {
        let mut gaps = SequenceGaps::default();
        let mut stream_of_samples = std::pin::pin!(sub.async_stream());
        while let Some(r) = stream_of_samples.next().await {
            match r {
                Ok((msg, info)) => {
                    if let Some(camera) = stream {
                        let lost = s.counters.lost(camera);
                        match gaps.observe(info.publisher_gid(), info.sequence_number()) {
                            Gap::None => {}
                            Gap::Skipped(n) => {
                                lost.fetch_add(n, Ordering::Relaxed);
                            }
                            Gap::Late => {
                                let back = |n: u64| Some(n.saturating_sub(1));
                                let _ =
                                    lost.fetch_update(Ordering::Relaxed, Ordering::Relaxed, back);
                            }
                        }
                    }
                    on_message(&s, msg)
                }
                Err(e) => s.warnings.warn(name, &format!("{name}: {e:?}")),
            }
        }
    });
}

async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remapping_matches_relative_and_resolved_names() {
        let args = RosArgs {
            remaps: vec![
                ("rgb/image".into(), "/camera/color/image_raw".into()),
                ("/robot/depth/image".into(), "camera/depth".into()),
            ],
            ..Default::default()
        };
        let r = |ns, name| resolve_topic(&args, ns, "grasp_detector", name);
        assert_eq!(r("/robot", "rgb/image"), "/camera/color/image_raw");
        assert_eq!(r("/robot", "depth/image"), "/robot/camera/depth");
        assert_eq!(r("/", "depth/image"), "/depth/image");
        assert_eq!(r("/", "grasps"), "/grasps");
        assert_eq!(r("/robot", "~/status"), "/robot/grasp_detector/status");
    }

    #[test]
    fn camera_topics_bound_the_dds_cache_by_the_depth() {
        use ros2_client::dds::rustdds::policy::{History as DdsHistory, Reliability as DdsRel};
        let mut params = NodeParams {
            qos_depth: 3,
            ..Default::default()
        };
        let qos = camera_dds_qos(&params);
        assert_eq!(qos.history(), Some(DdsHistory::KeepLast { depth: 3 }));
        assert_eq!(
            qos.resource_limits(),
            Some(ResourceLimits {
                max_samples: 3,
                max_instances: 1,
                max_samples_per_instance: 3,
            })
        );
        assert_eq!(qos.reliability(), Some(DdsRel::BestEffort));
        params.qos_reliability = Reliability::Reliable;
        params.qos_depth = 10;
        let qos = camera_dds_qos(&params);
        assert!(matches!(qos.reliability(), Some(DdsRel::Reliable { .. })));
        assert_eq!(qos.resource_limits().map(|r| r.max_samples), Some(10));
    }

    #[test]
    fn overrides_beat_files() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("p.yaml");
        std::fs::write(
            &file,
            "grasp_detector:\n  ros__parameters:\n    top_k: 2\n    model: resnet_grid\n",
        )
        .unwrap();
        let args = RosArgs {
            params_files: vec![file],
            params: vec![
                ("top_k".into(), "4".into()),
                ("publish_overlay".into(), "true".into()),
            ],
            ..Default::default()
        };
        let p = resolve_params(&args, "/grasp_detector").unwrap();
        assert_eq!((p.top_k, p.publish_overlay), (4, true));
        assert_eq!(p.model, crate::models::ModelKind::ResnetGrid);
        let bad = RosArgs {
            params: vec![("top_k".into(), "many".into())],
            ..Default::default()
        };
        assert!(resolve_params(&bad, "/grasp_detector").is_err());
    }
}
