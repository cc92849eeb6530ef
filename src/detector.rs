//! The one contract the command-line tool and the node share: a frame in, ranked grasps out.
//!
//! proposals -> crop and resize (preprocess) -> standardise (depth channels blanked for a frame
//! without depth) -> model (one batch for every view of every proposal, `tta`) -> decode -> map
//! back to frame pixels -> re-score across views -> check openings in depth (`refine`) -> NMS ->
//! top-k, plus the affordance mask
//! (the network's own where it has one, else painted from the kept rectangles) and the 3D grasp
//! where the frame has intrinsics.

use crate::decode::{decode, Candidate};
use crate::frame::{GraspPose, RgbdFrame};
use crate::geometry::{non_maximum_suppression, rank_key, GraspRect};
use crate::models::fused::FusedModel;
use crate::models::{BackendKind, ModelBundle, ModelKind, ModelOutput};
use crate::preprocess::{CropWarp, PreparedFrame};
use crate::proposals::{propose, Proposal, ProposalConfig, ProposalError, ProposalMode};
use crate::refine::{refine_grasp, refine_grasp_by_colour, RefineConfig, RefineError};
use crate::tta::{self, TtaConfig, TtaError, View};
use burn::prelude::Device;
use image::GrayImage;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    pub proposals: ProposalConfig,
    /// Grasps scoring below this are dropped.
    pub score_threshold: f32,
    /// Most grasps returned.
    pub top_k: usize,
    /// NMS drops a grasp overlapping a better one by more than this IoU.
    pub nms_iou: f64,
    /// Most grasps kept from one proposal (0: no limit); 1 gives one grasp per object.
    pub max_per_proposal: usize,
    /// Openings checked against the object in depth (frames with depth only).
    pub refine: RefineConfig,
    /// Test-time augmentation (on by default).
    pub tta: TtaConfig,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            proposals: ProposalConfig::default(),
            score_threshold: f32::NEG_INFINITY,
            top_k: 5,
            nms_iou: 0.3,
            max_per_proposal: 0,
            refine: RefineConfig::default(),
            tta: TtaConfig::default(),
        }
    }
}

/// How `kind` looks at whole camera frames when no proposal mode is asked for. The regressors
/// place one rectangle per crop, so they see each object segmented from the depth (the centre
/// crop on frames without depth or where nothing stands out of it); the grid and GraspNet score
/// their best on the centre crop.
/// Chosen on the validation sets (docs/training.md).
pub fn frame_proposals(kind: ModelKind) -> ProposalMode {
    match kind {
        ModelKind::ResnetUnimodal | ModelKind::ResnetMultimodal => ProposalMode::DepthSegment,
        ModelKind::ResnetGrid | ModelKind::Graspnet => ProposalMode::Center,
    }
}

/// The depth beyond which `kind`'s `depth_segment` crops shrink on camera frames when none is
/// asked for ([`ProposalConfig::crop_depth`]): 1.2 m, the far end of most training views, for
/// the regressors; never for the grid and GraspNet, which lost with it.
/// Chosen on the validation sets (docs/training.md).
pub fn frame_crop_depth(kind: ModelKind) -> f64 {
    match kind {
        ModelKind::ResnetUnimodal | ModelKind::ResnetMultimodal => 1.2,
        ModelKind::ResnetGrid | ModelKind::Graspnet => 0.0,
    }
}

/// Detection settings that cannot be used; the message names the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DetectorError {
    #[error(transparent)]
    Proposals(#[from] ProposalError),
    #[error(transparent)]
    Refine(#[from] RefineError),
    #[error(transparent)]
    Tta(#[from] TtaError),
    #[error("top_k must be at least 1")]
    TopK,
    #[error("nms_iou must be in [0, 1], not {0}")]
    NmsIou(f64),
    #[error("score_threshold is NaN")]
    ScoreThresholdNan,
}

impl DetectorConfig {
    pub fn validate(&self) -> Result<(), DetectorError> {
        self.proposals.validate()?;
        self.refine.validate()?;
        self.tta.validate()?;
        if self.top_k == 0 {
            return Err(DetectorError::TopK);
        }
        if !(0.0..=1.0).contains(&self.nms_iou) {
            return Err(DetectorError::NmsIou(self.nms_iou));
        }
        if self.score_threshold.is_nan() {
            return Err(DetectorError::ScoreThresholdNan);
        }
        Ok(())
    }
}

/// One detected grasp, in the frame's pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    pub rect: GraspRect,
    pub score: f32,
    /// Index of the proposal it came from.
    pub proposal: usize,
    pub pose: Option<GraspPose>,
}

/// Time spent in each stage of one detection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTimes {
    pub proposals: Duration,
    pub preprocess: Duration,
    pub inference: Duration,
    pub decode: Duration,
}

/// What a detection found.
#[derive(Debug, Clone)]
pub struct Detections {
    /// Best first.
    pub grasps: Vec<Grasp>,
    pub proposals: Vec<Proposal>,
    /// Graspability 0..255, the frame's size.
    pub affordance: GrayImage,
    /// What the network was given.
    pub inputs: Inputs,
    pub times: StageTimes,
}

/// The inputs a detection used: colour and depth, or colour alone (a frame without depth).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Inputs {
    Rgbd,
    Rgb,
}

impl Inputs {
    pub fn name(self) -> &'static str {
        match self {
            Self::Rgbd => "rgbd",
            Self::Rgb => "rgb",
        }
    }
}

/// The highest-scored candidate; on a tie the earliest (the plain view comes first).
fn best_agreed(found: &[Candidate]) -> Option<Candidate> {
    found
        .iter()
        .copied()
        .rev()
        .max_by(|a, b| a.score.total_cmp(&b.score))
}

/// What runs the network.
enum Engine {
    Burn(Device),
    Fused(Box<FusedModel>),
}

/// A loaded network with its detection settings.
pub struct Detector {
    bundle: ModelBundle,
    engine: Engine,
    config: DetectorConfig,
}

impl Detector {
    /// A detector running the network with burn on `device`.
    pub fn new(
        bundle: ModelBundle,
        device: Device,
        config: DetectorConfig,
    ) -> Result<Self, DetectorError> {
        Self::with_engine(bundle, Engine::Burn(device), config)
    }

    /// A detector on `backend`: the fused kernels (compiled here from the bundle's network) or
    /// burn on the backend's device.
    pub fn with_backend(
        bundle: ModelBundle,
        backend: BackendKind,
        config: DetectorConfig,
    ) -> Result<Self, DetectorError> {
        let engine = match backend {
            BackendKind::Fused => {
                let model = FusedModel::compile(&bundle.model);
                // One frame of zeros packs every layer's weights for the micro-kernels now,
                // not during the first real frame.
                let side = bundle.header.config.input_size();
                model.forward(
                    &vec![0.0; crate::models::INPUT_CHANNELS * side * side],
                    1,
                    side,
                );
                Engine::Fused(Box::new(model))
            }
            other => Engine::Burn(other.device()),
        };
        Self::with_engine(bundle, engine, config)
    }

    fn with_engine(
        bundle: ModelBundle,
        engine: Engine,
        config: DetectorConfig,
    ) -> Result<Self, DetectorError> {
        config.validate()?;
        Ok(Self {
            bundle,
            engine,
            config,
        })
    }

    /// Whether the fused kernels run the network (else burn).
    pub fn is_fused(&self) -> bool {
        matches!(self.engine, Engine::Fused(_))
    }

    pub fn kind(&self) -> ModelKind {
        self.bundle.kind()
    }

    pub fn bundle(&self) -> &ModelBundle {
        &self.bundle
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// New detection settings for the same network; refused (and nothing changed) if invalid.
    pub fn set_config(&mut self, config: DetectorConfig) -> Result<(), DetectorError> {
        config.validate()?;
        self.config = config;
        Ok(())
    }

    /// Detects grasps in `frame`, inside `crop` when given, else in the configured proposals.
    pub fn detect(&self, frame: &RgbdFrame, crop: Option<Proposal>) -> Detections {
        let t = Instant::now();
        let prepared = PreparedFrame::new(frame);
        let preparing = t.elapsed();
        let mut d = self.detect_prepared(frame, &prepared, crop);
        d.times.preprocess += preparing;
        d
    }

    /// [`Detector::detect`] on a frame already prepared (depth holes filled) by
    /// [`PreparedFrame::new`] from `frame`: training scores the same frames every epoch.
    pub fn detect_prepared(
        &self,
        frame: &RgbdFrame,
        prepared: &PreparedFrame<'_>,
        crop: Option<Proposal>,
    ) -> Detections {
        let mut times = StageTimes::default();
        let t = Instant::now();
        let proposals = match crop {
            Some(c) => vec![c],
            None => propose(frame, &self.config.proposals),
        };
        times.proposals = t.elapsed();

        let t = Instant::now();
        let side = self.bundle.header.config.input_size();
        let warps: Vec<CropWarp> = proposals.iter().map(|p| p.warp(side as u32)).collect();
        // The batch holds every proposal's first (plain) view, then each further view of every
        // proposal: item b is view b / P of proposal b % P.
        let views: Vec<Vec<View>> = warps
            .iter()
            .map(|w| tta::views(w, &self.config.tta))
            .collect();
        let view_count = views.first().map_or(0, Vec::len);
        let items = warps.len() * view_count;
        let mut batch = Vec::with_capacity(items * crate::models::INPUT_CHANNELS * side * side);
        for v in 0..view_count {
            for proposal_views in &views {
                let view = &proposal_views[v];
                let mut input = prepared.standardised_input(&view.warp, &self.bundle.header.stats);
                if view.flip {
                    tta::flip_planes(&mut input);
                }
                batch.extend_from_slice(&input.data);
            }
        }
        times.preprocess = t.elapsed();

        let t = Instant::now();
        let output = if items == 0 {
            None
        } else {
            Some(match &self.engine {
                Engine::Burn(device) => self.bundle.model.forward(&batch, items, side, device),
                Engine::Fused(model) => model.forward(&batch, items, side),
            })
        };
        times.inference = t.elapsed();

        let t = Instant::now();
        let mut candidates: Vec<(Candidate, usize)> = Vec::new();
        // A crop at the frame's edge reaches past it (padding): a grasp centred there is on
        // nothing the camera saw.
        let (w, h) = (f64::from(frame.width()), f64::from(frame.height()));
        let on_frame = |r: &GraspRect| (0.0..w).contains(&r.x) && (0.0..h).contains(&r.y);
        if let Some(out) = &output {
            let p = warps.len();
            for (i, proposal_views) in views.iter().enumerate() {
                let mut found: Vec<Candidate> = Vec::new();
                let mut view_of = Vec::new();
                for (v, view) in proposal_views.iter().enumerate() {
                    for c in decode(out, v * p + i, &self.bundle.header.config) {
                        let in_view = if view.flip {
                            tta::unflip(&c.rect, side)
                        } else {
                            c.rect
                        };
                        let rect = view.warp.rect_to_source(&in_view);
                        if on_frame(&rect) {
                            found.push(Candidate { rect, ..c });
                            view_of.push(v);
                        }
                    }
                }
                tta::pool(&mut found, &view_of, proposal_views.len());
                // A regressor gives one grasp a crop: with several views, the best agreed one.
                if matches!(out, ModelOutput::Regression { .. }) && proposal_views.len() > 1 {
                    if let Some(best) = best_agreed(&found) {
                        found = vec![best];
                    }
                }
                candidates.extend(found.into_iter().map(|c| (c, i)));
            }
        }
        // With a per-proposal limit, grasps past top_k may be needed to fill it.
        let nms_limit = match self.config.max_per_proposal {
            0 => self.config.top_k,
            _ => usize::MAX,
        };
        if self.config.refine.enabled && prepared.has_depth() {
            refine_best_first(frame, &mut candidates, &self.config, nms_limit);
        }
        let kept = kept_by_nms(&candidates, &self.config, nms_limit);
        // Colour only, the openings of the grasps kept are fitted to the object in colour (scores
        // stay, so the ranking does too); not GraspNet's, whose opening is its mask's extent.
        let by_colour = self.config.refine.enabled
            && self.config.refine.colour.enabled
            && !prepared.has_depth()
            && !matches!(output, Some(ModelOutput::Affordance { .. }));
        let mut per_proposal = vec![0usize; proposals.len()];
        let grasps: Vec<Grasp> = kept
            .into_iter()
            .filter(|&i| {
                let n = &mut per_proposal[candidates[i].1];
                *n += 1;
                self.config.max_per_proposal == 0 || *n <= self.config.max_per_proposal
            })
            .take(self.config.top_k)
            .map(|i| {
                let (c, proposal) = candidates[i];
                let rect = if by_colour {
                    refine_grasp_by_colour(&frame.rgb, &c.rect, &self.config.refine)
                } else {
                    c.rect
                };
                Grasp {
                    rect,
                    score: c.score,
                    proposal,
                    pose: frame.grasp_pose(&rect),
                }
            })
            .collect();
        let affordance = match &output {
            Some(ModelOutput::Affordance {
                side, probability, ..
            }) => affordance_from_maps(frame, &warps, probability, *side),
            _ => affordance_from_grasps(frame, &grasps),
        };
        times.decode = t.elapsed();
        Detections {
            grasps,
            proposals,
            affordance,
            inputs: if prepared.has_depth() {
                Inputs::Rgbd
            } else {
                Inputs::Rgb
            },
            times,
        }
    }
}

/// Checks candidates against depth (`refine`), best raw score first and only as far as one could
/// still be kept: refining never raises a score, so once NMS keeps `nms_limit` refined grasps
/// that all score above the best unrefined one, the rest cannot change the result and are
/// dropped (checking every candidate of a 49-cell grid seen in five views cost 7 ms a frame).
fn refine_best_first(
    frame: &RgbdFrame,
    candidates: &mut Vec<(Candidate, usize)>,
    config: &DetectorConfig,
    nms_limit: usize,
) {
    candidates.sort_by(|a, b| rank_key(b.0.score).total_cmp(&rank_key(a.0.score)));
    let (mut refined, mut batch) = (0, 16);
    while refined < candidates.len() {
        let end = (refined + batch).min(candidates.len());
        for (c, _) in &mut candidates[refined..end] {
            let (rect, factor) = refine_grasp(frame, &c.rect, &config.refine);
            c.rect = rect;
            c.score = demote(c.score, factor);
        }
        (refined, batch) = (end, batch * 2);
        let Some((next, _)) = candidates.get(refined) else {
            break;
        };
        let kept = kept_by_nms(&candidates[..refined], config, nms_limit);
        let settled = kept.len() >= nms_limit
            && kept
                .last()
                .is_some_and(|&k| rank_key(candidates[k].0.score) > rank_key(next.score));
        if settled {
            candidates.truncate(refined);
        }
    }
}

/// What NMS keeps of `candidates` that pass the score threshold: their indices, best first.
fn kept_by_nms(
    candidates: &[(Candidate, usize)],
    config: &DetectorConfig,
    limit: usize,
) -> Vec<usize> {
    let passing: Vec<usize> = (0..candidates.len())
        .filter(|&i| candidates[i].0.score >= config.score_threshold)
        .collect();
    let rects: Vec<GraspRect> = passing.iter().map(|&i| candidates[i].0.rect).collect();
    let scores: Vec<f32> = passing.iter().map(|&i| candidates[i].0.score).collect();
    non_maximum_suppression(&rects, &scores, config.nms_iou, limit)
        .into_iter()
        .map(|k| passing[k])
        .collect()
}

/// A score lowered by `factor` (in (0, 1]) whatever its sign, so the order among demoted grasps
/// stays and each falls below where it was.
fn demote(score: f32, factor: f32) -> f32 {
    if factor >= 1.0 {
        score
    } else if score >= 0.0 {
        score * factor
    } else {
        score / factor.max(1e-3)
    }
}

/// The network's probability maps pulled back into the frame (the highest where crops overlap).
fn affordance_from_maps(
    frame: &RgbdFrame,
    warps: &[CropWarp],
    prob: &[f32],
    side: usize,
) -> GrayImage {
    let (fw, fh) = (frame.width(), frame.height());
    let mut mask = GrayImage::new(fw, fh);
    for (i, w) in warps.iter().enumerate() {
        let m = w.source_to_output();
        let map = &prob[i * side * side..(i + 1) * side * side];
        // Only the frame pixels under the crop can land in the map.
        let [x0, y0, x1, y1] = w.source_bounds(2.0, fw, fh);
        for y in y0..y1 {
            let fy = f64::from(y);
            for x in x0..x1 {
                let fx = f64::from(x);
                let u = (m[0][0] * fx + m[0][1] * fy + m[0][2]).round();
                let v = (m[1][0] * fx + m[1][1] * fy + m[1][2]).round();
                if (0.0..side as f64).contains(&u) && (0.0..side as f64).contains(&v) {
                    let p = map[v as usize * side + u as usize];
                    let px = mask.get_pixel_mut(x, y);
                    px.0[0] = px.0[0].max((p.clamp(0.0, 1.0) * 255.0).round() as u8);
                }
            }
        }
    }
    mask
}

/// A mask painted from the kept rectangles, each filled with its score (clamped to 0..1).
fn affordance_from_grasps(frame: &RgbdFrame, grasps: &[Grasp]) -> GrayImage {
    let mut mask = GrayImage::new(frame.width(), frame.height());
    for g in grasps.iter().rev() {
        let value = (g.score.clamp(0.0, 1.0) * 255.0).round().max(1.0) as u8;
        crate::overlay::fill_rect(&mut mask, &g.rect, value);
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::DepthImage;
    use image::RgbImage;

    #[test]
    fn a_grasp_far_outside_the_frame_paints_the_mask_in_bounded_time() {
        // An untrained network answered such a rectangle: drawn as it is, its corners saturate
        // `i32` and the polygon's edges take hours.
        let frame = RgbdFrame::rgb_only(RgbImage::new(64, 48), None).unwrap();
        let huge = Grasp {
            rect: GraspRect::new(32.0, 24.0, 1e12, 1e12, 0.3),
            score: 0.5,
            pose: None,
            proposal: 0,
        };
        let mask = affordance_from_grasps(&frame, &[huge]);
        assert!(
            mask.pixels().all(|p| p.0[0] == 128),
            "the frame lies inside it"
        );
    }

    #[test]
    fn a_tie_between_views_goes_to_the_plain_view() {
        let at = |x: f64, score: f32| Candidate {
            rect: GraspRect::new(x, 0.0, 10.0, 5.0, 0.0),
            score,
        };
        let tie = [at(1.0, 0.2), at(2.0, 0.2), at(3.0, 0.2)];
        assert_eq!(best_agreed(&tie).unwrap().rect.x, 1.0);
        let clear = [at(1.0, 0.2), at(2.0, 0.6), at(3.0, 0.2)];
        assert_eq!(best_agreed(&clear).unwrap().rect.x, 2.0);
        assert!(best_agreed(&[]).is_none());
    }

    #[test]
    fn refining_best_first_keeps_what_refining_every_candidate_would() {
        // A table at 0.8 m with three boxes 4 cm high.
        let boxes = [(40..100, 30..50), (120..150, 60..130), (170..230, 150..170)];
        let depth = DepthImage::from_fn(260, 200, |x, y| {
            let on = boxes
                .iter()
                .any(|(bx, by)| bx.contains(&x) && by.contains(&y));
            image::Luma([if on { 0.76 } else { 0.8 }])
        });
        let frame = RgbdFrame::new(RgbImage::new(260, 200), depth, None).unwrap();
        let mut h = 0x2545_f491_4f6c_dd1du64;
        let mut unit = move || {
            h ^= h << 13;
            h ^= h >> 7;
            h ^= h << 17;
            (h >> 11) as f64 / (1u64 << 53) as f64
        };
        let candidates: Vec<(Candidate, usize)> = (0..300)
            .map(|i| {
                let rect = GraspRect::new(
                    unit() * 260.0,
                    unit() * 200.0,
                    10.0 + unit() * 40.0,
                    8.0,
                    unit() * std::f64::consts::PI,
                );
                let score = (unit() as f32) - 0.2;
                (Candidate { rect, score }, i % 3)
            })
            .collect();
        for (top_k, threshold) in [
            (1, f32::NEG_INFINITY),
            (5, f32::NEG_INFINITY),
            (5, 0.1),
            (40, 0.0),
        ] {
            let config = DetectorConfig {
                top_k,
                score_threshold: threshold,
                ..DetectorConfig::default()
            };
            let mut every = candidates.clone();
            for (c, _) in &mut every {
                let (rect, factor) = refine_grasp(&frame, &c.rect, &config.refine);
                c.rect = rect;
                c.score = demote(c.score, factor);
            }
            let mut best_first = candidates.clone();
            refine_best_first(&frame, &mut best_first, &config, top_k);
            assert!(
                top_k > 5 || best_first.len() < candidates.len(),
                "{top_k}: nothing skipped"
            );
            let kept = |c: &[(Candidate, usize)]| -> Vec<(GraspRect, f32)> {
                kept_by_nms(c, &config, top_k)
                    .into_iter()
                    .map(|i| (c[i].0.rect, c[i].0.score))
                    .collect()
            };
            assert_eq!(kept(&best_first), kept(&every), "{top_k} {threshold}");
        }
    }

    /// Every frame pixel looked up in the map, as the bounding box must reproduce.
    fn brute_force(frame: &RgbdFrame, warps: &[CropWarp], prob: &[f32], side: usize) -> GrayImage {
        let mut mask = GrayImage::new(frame.width(), frame.height());
        for (i, w) in warps.iter().enumerate() {
            let m = w.source_to_output();
            for (x, y, px) in mask.enumerate_pixels_mut() {
                let (fx, fy) = (f64::from(x), f64::from(y));
                let u = (m[0][0] * fx + m[0][1] * fy + m[0][2]).round();
                let v = (m[1][0] * fx + m[1][1] * fy + m[1][2]).round();
                if (0.0..side as f64).contains(&u) && (0.0..side as f64).contains(&v) {
                    let p = prob[i * side * side + v as usize * side + u as usize];
                    px.0[0] = px.0[0].max((p.clamp(0.0, 1.0) * 255.0).round() as u8);
                }
            }
        }
        mask
    }

    #[test]
    fn affordance_from_maps_covers_exactly_the_crops() {
        let frame = RgbdFrame::new(
            RgbImage::new(160, 120),
            DepthImage::from_pixel(160, 120, image::Luma([0.7])),
            None,
        )
        .unwrap();
        let side = 24;
        let warps = [
            CropWarp::crop([80.0, 60.0], 70.0, side as u32),
            CropWarp {
                center: [10.0, 100.0],
                size: 50.0,
                angle: 0.6,
                output: side as u32,
            },
        ];
        let prob: Vec<f32> = (0..2 * side * side)
            .map(|i| ((i * 37) % 101) as f32 / 100.0)
            .collect();
        let fast = affordance_from_maps(&frame, &warps, &prob, side);
        assert_eq!(fast, brute_force(&frame, &warps, &prob, side));
        assert!(fast.pixels().any(|p| p.0[0] > 0));
    }
}
