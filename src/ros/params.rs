//! The node's ROS parameters: one typed struct with defaults, filled from parameter files
//! (`grasp_detector: ros__parameters: ...`), then `-p name:=value`, then set at run time.

use super::RosError;
use crate::detector::{frame_crop_depth, frame_proposals, DetectorConfig, DetectorError};
use crate::models::{shipped_bundle_path, BackendKind, ModelKind, DEFAULT_MODEL};
use crate::names::UnknownName;
use crate::proposals::{ProposalConfig, ProposalMode, SegmentConfig};
use crate::refine::RefineConfig;
use crate::tta::TtaConfig;
use ros2_client::ParameterValue;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How DDS reliability is asked of the camera topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    /// The ROS sensor-data profile: best effort, newest first.
    BestEffort,
    Reliable,
}

/// How the camera images arrive, as image_transport names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageTransport {
    /// sensor_msgs/Image on `rgb/image` and `depth/image`.
    Raw,
    /// sensor_msgs/CompressedImage on `rgb/image/compressed` (jpeg, png) and
    /// `depth/image/compressedDepth` (png).
    Compressed,
}

impl ImageTransport {
    pub fn name(self) -> &'static str {
        match self {
            Self::Raw => "raw",
            Self::Compressed => "compressed",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct NodeParams {
    pub model: ModelKind,
    /// Bundle path; empty for the shipped bundle of `model`.
    pub weights: String,
    pub backend: BackendKind,
    /// `None` (`auto`): the model's own, [`frame_proposals`].
    pub proposal_mode: Option<ProposalMode>,
    pub crop_size: f64,
    /// `None` (`-1`, `auto`): the model's own, [`frame_crop_depth`]; see
    /// [`ProposalConfig::crop_depth`].
    pub crop_depth: Option<f64>,
    pub max_proposals: usize,
    pub segment_min_height: f64,
    pub segment_noise_factor: f64,
    pub segment_margin: f64,
    pub score_threshold: f64,
    pub top_k: usize,
    pub nms_iou: f64,
    pub max_per_proposal: usize,
    pub sync_slop_ms: f64,
    /// Seconds an RGB image waits for a depth partner before it is processed alone, colour
    /// only; <= 0: RGB always waits for depth. See [`NodeParams::depth_timeout`].
    pub depth_timeout: f64,
    pub qos_reliability: Reliability,
    pub qos_depth: usize,
    pub image_transport: ImageTransport,
    pub threads: usize,
    pub publish_overlay: bool,
    /// Publish `grasp_markers` (RViz grippers of the grasps with a 3D pose).
    pub publish_markers: bool,
    /// Test-time augmentation (mirrored, turned and rescaled views of each crop).
    pub tta: bool,
    /// Openings fitted to the object under them (in depth, or in colour on frames without it);
    /// with depth, grasps off the object demoted.
    pub refine_openings: bool,
    /// Addresses of the interfaces DDS may use; `auto` for the one discovery is routed out of,
    /// `loopback` for this host only, `all` for every one.
    pub dds_interfaces: Vec<String>,
}

impl Default for NodeParams {
    fn default() -> Self {
        let d = DetectorConfig::default();
        let s = SegmentConfig::default();
        Self {
            model: DEFAULT_MODEL,
            weights: String::new(),
            backend: BackendKind::Fused,
            proposal_mode: None,
            crop_size: d.proposals.crop_size,
            crop_depth: None,
            max_proposals: s.max_objects,
            segment_min_height: s.min_height,
            segment_noise_factor: s.noise_factor,
            segment_margin: s.margin,
            score_threshold: 0.0,
            top_k: d.top_k,
            nms_iou: d.nms_iou,
            max_per_proposal: d.max_per_proposal,
            sync_slop_ms: 30.0,
            depth_timeout: 0.5,
            qos_reliability: Reliability::BestEffort,
            qos_depth: 5,
            image_transport: ImageTransport::Raw,
            threads: 0,
            publish_overlay: false,
            publish_markers: true,
            tta: d.tta.enabled,
            refine_openings: d.refine.enabled,
            dds_interfaces: vec!["auto".into()],
        }
    }
}

/// Parameters read once at start-up (they shape DDS entities or thread pools).
pub const STARTUP_ONLY: &[&str] = &[
    "qos_reliability",
    "qos_depth",
    "image_transport",
    "threads",
    "dds_interfaces",
];

/// Why a parameter (or a parameter file's value) is refused.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// A value of the wrong type, out of range, or not one of the choices.
    #[error("{message}")]
    Value { name: String, message: String },
    #[error("unknown parameter `{0}`")]
    Unknown(String),
    #[error(transparent)]
    Detector(#[from] DetectorError),
    /// A YAML value that no ROS parameter type holds.
    #[error("unsupported {0}")]
    Yaml(String),
}

impl ParamError {
    /// The parameter refused, where one is named.
    pub fn name(&self) -> Option<&str> {
        match self {
            Self::Value { name, .. } | Self::Unknown(name) => Some(name),
            _ => None,
        }
    }
}

fn bad(name: &str, message: String) -> ParamError {
    ParamError::Value {
        name: name.into(),
        message,
    }
}

fn as_f64(name: &str, v: &ParameterValue) -> Result<f64, ParamError> {
    match v {
        ParameterValue::Double(x) => Ok(*x),
        ParameterValue::Integer(i) => Ok(*i as f64),
        other => Err(bad(
            name,
            format!("`{name}` must be a number, not {other:?}"),
        )),
    }
}

fn as_count(name: &str, v: &ParameterValue) -> Result<usize, ParamError> {
    match v {
        ParameterValue::Integer(i) if *i >= 0 => Ok(*i as usize),
        other => Err(bad(
            name,
            format!("`{name}` must be a non-negative integer, not {other:?}"),
        )),
    }
}

fn as_str<'a>(name: &str, v: &'a ParameterValue) -> Result<&'a str, ParamError> {
    match v {
        ParameterValue::String(s) => Ok(s),
        other => Err(bad(
            name,
            format!("`{name}` must be a string, not {other:?}"),
        )),
    }
}

fn as_bool(name: &str, v: &ParameterValue) -> Result<bool, ParamError> {
    match v {
        ParameterValue::Boolean(b) => Ok(*b),
        other => Err(bad(name, format!("`{name}` must be a bool, not {other:?}"))),
    }
}

impl NodeParams {
    /// Every parameter with its current value, as declared to ROS.
    pub fn values(&self) -> Vec<(&'static str, ParameterValue)> {
        use ParameterValue::*;
        vec![
            ("model", String(self.model.name().into())),
            ("weights", String(self.weights.clone())),
            ("backend", String(self.backend.name().into())),
            (
                "proposal_mode",
                String(self.proposal_mode.map_or("auto", |m| m.name()).into()),
            ),
            ("crop_size", Double(self.crop_size)),
            ("crop_depth", Double(self.crop_depth.unwrap_or(-1.0))),
            ("max_proposals", Integer(self.max_proposals as i64)),
            ("segment_min_height", Double(self.segment_min_height)),
            ("segment_noise_factor", Double(self.segment_noise_factor)),
            ("segment_margin", Double(self.segment_margin)),
            ("score_threshold", Double(self.score_threshold)),
            ("top_k", Integer(self.top_k as i64)),
            ("nms_iou", Double(self.nms_iou)),
            ("max_per_proposal", Integer(self.max_per_proposal as i64)),
            ("sync_slop_ms", Double(self.sync_slop_ms)),
            ("depth_timeout", Double(self.depth_timeout)),
            (
                "qos_reliability",
                String(
                    match self.qos_reliability {
                        Reliability::BestEffort => "best_effort",
                        Reliability::Reliable => "reliable",
                    }
                    .into(),
                ),
            ),
            ("qos_depth", Integer(self.qos_depth as i64)),
            (
                "image_transport",
                String(self.image_transport.name().into()),
            ),
            ("threads", Integer(self.threads as i64)),
            ("publish_overlay", Boolean(self.publish_overlay)),
            ("publish_markers", Boolean(self.publish_markers)),
            ("tta", Boolean(self.tta)),
            ("refine_openings", Boolean(self.refine_openings)),
            ("dds_interfaces", StringArray(self.dds_interfaces.clone())),
        ]
    }

    /// Sets one parameter, checking its type and range; the struct is unchanged on error.
    pub fn set(&mut self, name: &str, v: &ParameterValue) -> Result<(), ParamError> {
        let mut next = self.clone();
        match name {
            "model" => {
                next.model = as_str(name, v)?
                    .parse()
                    .map_err(|e: UnknownName| bad(name, e.to_string()))?
            }
            "weights" => next.weights = as_str(name, v)?.into(),
            "backend" => {
                next.backend = as_str(name, v)?
                    .parse()
                    .map_err(|e: UnknownName| bad(name, e.to_string()))?
            }
            "proposal_mode" => {
                next.proposal_mode = match as_str(name, v)? {
                    "auto" => None,
                    mode => Some(mode.parse().map_err(|e: UnknownName| {
                        bad(name, format!("{e} (or auto, the model's own)"))
                    })?),
                }
            }
            "crop_size" => next.crop_size = as_f64(name, v)?,
            "crop_depth" => {
                // Negative: the model's own, as `proposal_mode: auto`.
                let depth = as_f64(name, v)?;
                next.crop_depth = (depth >= 0.0 || depth.is_nan()).then_some(depth);
            }
            "max_proposals" => next.max_proposals = as_count(name, v)?,
            "segment_min_height" => next.segment_min_height = as_f64(name, v)?,
            "segment_noise_factor" => next.segment_noise_factor = as_f64(name, v)?,
            "segment_margin" => next.segment_margin = as_f64(name, v)?,
            "score_threshold" => next.score_threshold = as_f64(name, v)?,
            "top_k" => next.top_k = as_count(name, v)?,
            "nms_iou" => next.nms_iou = as_f64(name, v)?,
            "max_per_proposal" => next.max_per_proposal = as_count(name, v)?,
            "sync_slop_ms" => next.sync_slop_ms = as_f64(name, v)?,
            "depth_timeout" => next.depth_timeout = as_f64(name, v)?,
            "qos_reliability" => {
                next.qos_reliability = match as_str(name, v)? {
                    "best_effort" | "sensor_data" => Reliability::BestEffort,
                    "reliable" => Reliability::Reliable,
                    other => {
                        return Err(bad(
                            name,
                            format!("`qos_reliability` is best_effort or reliable, not `{other}`"),
                        ))
                    }
                }
            }
            "qos_depth" => next.qos_depth = as_count(name, v)?,
            "image_transport" => {
                next.image_transport = match as_str(name, v)? {
                    "raw" => ImageTransport::Raw,
                    "compressed" => ImageTransport::Compressed,
                    other => {
                        return Err(bad(
                            name,
                            format!("`image_transport` is raw or compressed, not `{other}`"),
                        ))
                    }
                }
            }
            "threads" => next.threads = as_count(name, v)?,
            "publish_overlay" => next.publish_overlay = as_bool(name, v)?,
            "publish_markers" => next.publish_markers = as_bool(name, v)?,
            "tta" => next.tta = as_bool(name, v)?,
            "refine_openings" => next.refine_openings = as_bool(name, v)?,
            "dds_interfaces" => match v {
                ParameterValue::StringArray(a) => next.dds_interfaces = a.clone(),
                ParameterValue::String(s) => next.dds_interfaces = vec![s.clone()],
                other => {
                    return Err(bad(
                        name,
                        format!("`dds_interfaces` must be a list of strings, not {other:?}"),
                    ))
                }
            },
            _ => return Err(ParamError::Unknown(name.into())),
        }
        next.validate()?;
        *self = next;
        Ok(())
    }

    /// These parameters with `name` set to `value`, as a running node takes a change: refused
    /// when the value is bad, or when the parameter is read at start-up only and would change.
    pub fn changed(&self, name: &str, value: &ParameterValue) -> Result<Self, String> {
        let mut next = self.clone();
        next.set(name, value).map_err(|e| e.to_string())?;
        if next != *self && STARTUP_ONLY.contains(&name) {
            return Err(format!(
                "`{name}` is read at start-up only; restart the node"
            ));
        }
        Ok(next)
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        self.detector_config().validate()?;
        if !(self.sync_slop_ms.is_finite() && self.sync_slop_ms >= 0.0) {
            return Err(bad(
                "sync_slop_ms",
                format!("`sync_slop_ms` must be >= 0, not {}", self.sync_slop_ms),
            ));
        }
        if !self.depth_timeout.is_finite() {
            return Err(bad(
                "depth_timeout",
                format!(
                    "`depth_timeout` must be a number of seconds (<= 0: never without depth), not {}",
                    self.depth_timeout
                ),
            ));
        }
        if self.qos_depth == 0 {
            return Err(bad("qos_depth", "`qos_depth` must be at least 1".into()));
        }
        // The names and addresses only: what `auto` resolves to is looked up once, at start-up.
        self.dds_network_with(None)?;
        Ok(())
    }

    pub fn detector_config(&self) -> DetectorConfig {
        DetectorConfig {
            proposals: ProposalConfig {
                mode: self
                    .proposal_mode
                    .unwrap_or_else(|| frame_proposals(self.model)),
                crop_size: self.crop_size,
                crop_depth: self
                    .crop_depth
                    .unwrap_or_else(|| frame_crop_depth(self.model)),
                segment: SegmentConfig {
                    max_objects: self.max_proposals,
                    min_height: self.segment_min_height,
                    noise_factor: self.segment_noise_factor,
                    margin: self.segment_margin,
                    ..SegmentConfig::default()
                },
            },
            score_threshold: self.score_threshold as f32,
            top_k: self.top_k,
            nms_iou: self.nms_iou,
            max_per_proposal: self.max_per_proposal,
            refine: RefineConfig {
                enabled: self.refine_openings,
                ..RefineConfig::default()
            },
            tta: TtaConfig {
                enabled: self.tta,
                ..TtaConfig::default()
            },
        }
    }

    /// How long an RGB image waits for its depth before it is processed alone, colour only (no
    /// 3D grasp); while no depth has arrived for as long, each waits only
    /// [`super::sync::MISSING_GRACE`]. `None` (`depth_timeout` <= 0, or longer than a
    /// `Duration` holds): RGB images are never processed without depth.
    pub fn depth_timeout(&self) -> Option<Duration> {
        // Beyond what a Duration holds is as good as for ever.
        (self.depth_timeout > 0.0)
            .then(|| Duration::try_from_secs_f64(self.depth_timeout).ok())
            .flatten()
    }

    /// `sync_slop_ms` as a duration (saturating: a huge slop pairs anything).
    pub fn sync_slop(&self) -> Duration {
        Duration::try_from_secs_f64(self.sync_slop_ms / 1000.0).unwrap_or(Duration::MAX)
    }

    /// The bundle to load: `weights`, or the shipped one for `model`.
    pub fn bundle_path(&self) -> PathBuf {
        if self.weights.is_empty() {
            shipped_bundle_path(self.model)
        } else {
            PathBuf::from(&self.weights)
        }
    }

    /// The interface addresses for DDS: `None` for all of them. Each address is one more
    /// unicast locator, and a Fast DDS writer sends every sample to each of them.
    pub fn dds_network(&self) -> Result<Option<Vec<std::net::IpAddr>>, ParamError> {
        self.dds_network_with(self.dds_auto_interface().as_ref())
    }

    /// `auto`'s interface, looked up once, when `dds_interfaces` names it.
    pub fn dds_auto_interface(&self) -> Option<super::network::AutoInterface> {
        self.dds_interfaces
            .iter()
            .any(|s| s == "auto")
            .then(super::network::auto_interface)
    }

    /// [`Self::dds_network`] with `auto` already looked up (the node logs the same lookup); with
    /// `None`, `auto` stands for loopback (validation checks the names, not the routes).
    pub fn dds_network_with(
        &self,
        auto: Option<&super::network::AutoInterface>,
    ) -> Result<Option<Vec<std::net::IpAddr>>, ParamError> {
        let mut out = Vec::new();
        for s in &self.dds_interfaces {
            let ip = match s.as_str() {
                "all" => return Ok(None),
                "auto" => auto.map_or(std::net::Ipv4Addr::LOCALHOST.into(), |a| a.address),
                "loopback" | "localhost" => std::net::Ipv4Addr::LOCALHOST.into(),
                ip => ip.parse().map_err(|_| {
                    bad(
                        "dds_interfaces",
                        format!(
                            "`dds_interfaces`: `{ip}` is not an IP address, `auto`, `loopback` \
                             or `all`"
                        ),
                    )
                })?,
            };
            if !out.contains(&ip) {
                out.push(ip);
            }
        }
        if out.is_empty() {
            return Err(bad(
                "dds_interfaces",
                "`dds_interfaces` is empty (use `all` for every interface)".into(),
            ));
        }
        Ok(Some(out))
    }
}

/// A YAML scalar or list as a ROS parameter value.
pub fn yaml_to_value(v: &serde_yaml::Value) -> Result<ParameterValue, ParamError> {
    use serde_yaml::Value as Y;
    Ok(match v {
        Y::Bool(b) => ParameterValue::Boolean(*b),
        Y::Number(n) if n.is_i64() => ParameterValue::Integer(n.as_i64().unwrap_or_default()),
        Y::Number(n) => ParameterValue::Double(n.as_f64().unwrap_or(f64::NAN)),
        Y::String(s) => ParameterValue::String(s.clone()),
        Y::Sequence(items) => {
            let vals: Vec<ParameterValue> =
                items.iter().map(yaml_to_value).collect::<Result<_, _>>()?;
            if vals.iter().all(|v| matches!(v, ParameterValue::String(_))) {
                ParameterValue::StringArray(
                    vals.into_iter()
                        .filter_map(|v| match v {
                            ParameterValue::String(s) => Some(s),
                            _ => None,
                        })
                        .collect(),
                )
            } else if vals.iter().all(|v| matches!(v, ParameterValue::Integer(_))) {
                ParameterValue::IntegerArray(
                    vals.into_iter()
                        .filter_map(|v| match v {
                            ParameterValue::Integer(i) => Some(i),
                            _ => None,
                        })
                        .collect(),
                )
            } else {
                return Err(ParamError::Yaml(format!("list {v:?}")));
            }
        }
        Y::Null => ParameterValue::NotSet,
        other => return Err(ParamError::Yaml(format!("value {other:?}"))),
    })
}

/// The parameters a file gives this node: sections `/**`, `node`, `/node`, `/ns/node` and
/// `/**/node`, in that order, each under `ros__parameters`; nested maps join names with `.`.
pub fn read_params_file(
    path: &Path,
    fully_qualified_node: &str,
) -> Result<Vec<(String, ParameterValue)>, RosError> {
    let bad = |reason: String| RosError::ParamsFile {
        path: path.display().to_string(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    parse_params_yaml(&text, &path.display().to_string(), fully_qualified_node)
}

/// [`read_params_file`] of a file's text (`label` names it in errors).
pub fn parse_params_yaml(
    text: &str,
    label: &str,
    fully_qualified_node: &str,
) -> Result<Vec<(String, ParameterValue)>, RosError> {
    let bad = |reason: String| RosError::ParamsFile {
        path: label.to_string(),
        reason,
    };
    let doc: serde_yaml::Value = serde_yaml::from_str(text).map_err(|e| bad(e.to_string()))?;
    let map = doc
        .as_mapping()
        .ok_or_else(|| bad("expected a map of node names".into()))?;
    let base = fully_qualified_node.rsplit('/').next().unwrap_or_default();
    let wanted = [
        "/**".to_string(),
        base.to_string(),
        format!("/{base}"),
        fully_qualified_node.to_string(),
        format!("/**/{base}"),
    ];
    let mut out = Vec::new();
    let mut found = false;
    for key in &wanted {
        let Some(section) = map.get(serde_yaml::Value::String(key.clone())) else {
            continue;
        };
        found = true;
        let params = section
            .get("ros__parameters")
            .ok_or_else(|| bad(format!("section `{key}` has no `ros__parameters`")))?;
        flatten("", params, &mut out).map_err(bad)?;
    }
    if !found {
        return Err(bad(format!(
            "no section for node `{fully_qualified_node}` (expected `{base}:` or `/**:`)"
        )));
    }
    Ok(out)
}

fn flatten(
    prefix: &str,
    v: &serde_yaml::Value,
    out: &mut Vec<(String, ParameterValue)>,
) -> Result<(), String> {
    let map = v
        .as_mapping()
        .ok_or_else(|| format!("`{prefix}` should hold a map of parameters"))?;
    for (k, v) in map {
        let k = k
            .as_str()
            .ok_or_else(|| format!("bad parameter name {k:?}"))?;
        let name = if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        };
        if v.is_mapping() {
            flatten(&name, v, out)?;
        } else {
            out.push((
                name.clone(),
                yaml_to_value(v).map_err(|e| format!("`{name}`: {e}"))?,
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_value_reads_back() {
        let p = NodeParams::default();
        let mut q = NodeParams {
            top_k: 1,
            publish_overlay: true,
            ..Default::default()
        };
        for (name, v) in p.values() {
            q.set(name, &v).unwrap();
        }
        assert_eq!(p, q);
    }

    #[test]
    fn bad_values_leave_the_params_alone() {
        let mut p = NodeParams::default();
        let before = p.clone();
        assert!(p.set("top_k", &ParameterValue::Integer(0)).is_err());
        assert!(p.set("top_k", &ParameterValue::String("3".into())).is_err());
        assert!(p
            .set("model", &ParameterValue::String("alexnet".into()))
            .is_err());
        assert!(p.set("nms_iou", &ParameterValue::Double(1.5)).is_err());
        assert!(p
            .set("segment_noise_factor", &ParameterValue::Double(-1.0))
            .is_err());
        assert!(p
            .set(
                "dds_interfaces",
                &ParameterValue::StringArray(vec!["eth0".into()])
            )
            .is_err());
        assert!(p.set("no_such", &ParameterValue::Boolean(true)).is_err());
        assert!(p
            .set("depth_timeout", &ParameterValue::Double(f64::NAN))
            .is_err());
        assert!(p
            .set("depth_timeout", &ParameterValue::String("0.5".into()))
            .is_err());
        assert_eq!(p, before);
        p.set("crop_size", &ParameterValue::Integer(300)).unwrap();
        assert_eq!(p.crop_size, 300.0);
    }

    /// `auto` follows the model, through a model switch too; a mode set by name stays.
    #[test]
    fn proposal_mode_auto_is_the_models_own() {
        let mode = |p: &NodeParams| p.detector_config().proposals.mode;
        let text = |s: &str| ParameterValue::String(s.into());
        let mut p = NodeParams::default();
        assert_eq!(p.values()[3], ("proposal_mode", text("auto")));
        assert_eq!(mode(&p), ProposalMode::Center);
        p.set("model", &text("resnet_unimodal")).unwrap();
        assert_eq!(mode(&p), ProposalMode::DepthSegment);
        p.set("proposal_mode", &text("full")).unwrap();
        assert_eq!(mode(&p), ProposalMode::Full);
        p.set("model", &text("resnet_multimodal")).unwrap();
        assert_eq!(mode(&p), ProposalMode::Full);
        p.set("proposal_mode", &text("auto")).unwrap();
        assert_eq!(mode(&p), ProposalMode::DepthSegment);
        let err = p.set("proposal_mode", &text("everywhere")).unwrap_err();
        assert!(err.to_string().contains("auto"), "{err}");
    }

    /// `crop_depth` -1 follows the model as `auto` does; a depth set stays through a model switch.
    #[test]
    fn crop_depth_negative_is_the_models_own() {
        let depth = |p: &NodeParams| p.detector_config().proposals.crop_depth;
        let mut p = NodeParams::default();
        let listed = p.values().into_iter().find(|(n, _)| *n == "crop_depth");
        assert_eq!(listed, Some(("crop_depth", ParameterValue::Double(-1.0))));
        assert_eq!(depth(&p), frame_crop_depth(ModelKind::ResnetGrid));
        p.set("model", &ParameterValue::String("resnet_unimodal".into()))
            .unwrap();
        assert_eq!(depth(&p), 1.2);
        p.set("crop_depth", &ParameterValue::Double(0.8)).unwrap();
        p.set("model", &ParameterValue::String("graspnet".into()))
            .unwrap();
        assert_eq!(depth(&p), 0.8);
        p.set("crop_depth", &ParameterValue::Integer(-1)).unwrap();
        assert_eq!(depth(&p), 0.0);
        assert!(p
            .set("crop_depth", &ParameterValue::Double(f64::NAN))
            .is_err());
    }

    #[test]
    fn dds_interfaces_auto_and_duplicates() {
        let mut p = NodeParams::default();
        let auto = p.dds_network().unwrap().unwrap();
        assert_eq!(auto.len(), 1, "auto is one interface: {auto:?}");
        assert!(auto[0].is_ipv4());
        let list =
            |a: &[&str]| ParameterValue::StringArray(a.iter().map(|s| s.to_string()).collect());
        p.set(
            "dds_interfaces",
            &list(&["loopback", "127.0.0.1", "10.0.0.5"]),
        )
        .unwrap();
        let ips: Vec<String> = p
            .dds_network()
            .unwrap()
            .unwrap()
            .iter()
            .map(|i| i.to_string())
            .collect();
        assert_eq!(ips, ["127.0.0.1", "10.0.0.5"], "each address once");
        assert!(p.set("dds_interfaces", &list(&[])).is_err());
        assert!(p.set("dds_interfaces", &list(&["auto", "eth0"])).is_err());
    }

    #[test]
    fn depth_timeout_off_at_zero_or_below() {
        let mut p = NodeParams::default();
        assert_eq!(p.depth_timeout(), Some(Duration::from_millis(500)));
        p.set("depth_timeout", &ParameterValue::Integer(2)).unwrap();
        assert_eq!(p.depth_timeout(), Some(Duration::from_secs(2)));
        p.set("depth_timeout", &ParameterValue::Double(1e300))
            .unwrap();
        assert_eq!(p.depth_timeout(), None, "longer than a Duration: for ever");
        for off in [0.0, -1.0] {
            p.set("depth_timeout", &ParameterValue::Double(off))
                .unwrap();
            assert_eq!(p.depth_timeout(), None);
        }
        p.set("sync_slop_ms", &ParameterValue::Double(1e300))
            .unwrap();
        assert_eq!(p.sync_slop(), Duration::MAX);
    }

    #[test]
    fn reads_a_ros_parameter_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.yaml");
        std::fs::write(
            &path,
            "/**:\n  ros__parameters:\n    top_k: 2\ngrasp_detector:\n  ros__parameters:\n    \
             model: resnet_grid\n    top_k: 3\n    dds_interfaces: [all]\nother:\n  ros__parameters:\n    x: 1\n",
        )
        .unwrap();
        let values = read_params_file(&path, "/grasp_detector").unwrap();
        let mut p = NodeParams::default();
        for (n, v) in &values {
            p.set(n, v).unwrap();
        }
        assert_eq!(p.model, ModelKind::ResnetGrid);
        assert_eq!(p.top_k, 3, "the node's own section wins over /**");
        assert_eq!(p.dds_network().unwrap(), None);
        assert!(
            read_params_file(&path, "/elsewhere/nobody").is_ok(),
            "/** applies to all"
        );
        std::fs::write(&path, "other:\n  ros__parameters:\n    x: 1\n").unwrap();
        assert!(read_params_file(&path, "/grasp_detector").is_err());
        std::fs::write(&path, "grasp_detector: [").unwrap();
        assert!(read_params_file(&path, "/grasp_detector").is_err());
    }
}
