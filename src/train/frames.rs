//! The labelled frames a run trains and validates on, prepared once, and how the network sees
//! them unaugmented: the centre proposal of each frame's view and the input statistics.

use crate::data::{DataError, GraspDataset};
use crate::frame::RgbdFrame;
use crate::geometry::GraspRect;
use crate::preprocess::{
    channel, AugmentConfig, ChannelStats, FilledDepth, PlanarImage, PreparedFrame, StatsAccumulator,
};
use crate::proposals::{propose, Proposal, ProposalConfig, ProposalMode};

/// Labelled frames held in memory for training or validation, each prepared once (depth holes
/// filled) so that epochs only warp them; a frame is held once, beside its filled depth.
#[derive(Default)]
pub struct Frames {
    pub(super) names: Vec<String>,
    pub(super) frames: Vec<RgbdFrame>,
    filled: Vec<FilledDepth>,
    pub(super) positives: Vec<Vec<GraspRect>>,
    /// How each frame is viewed (its data set's [`GraspDataset::view`]).
    pub(super) views: Vec<ProposalMode>,
    /// The object a camera frame is seen through instead, once [`Frames::look_at_objects`]
    /// found it in the depth (segmenting is too slow to redo every step).
    objects: Vec<Option<Proposal>>,
    /// How camera frames are seen: `Center`, or `DepthSegment` after `look_at_objects`.
    pub(super) camera_view: ProposalMode,
}

impl Frames {
    /// No frames yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one labelled camera frame (seen through its centre crop), preparing it.
    pub fn push(&mut self, name: String, frame: RgbdFrame, positives: Vec<GraspRect>) {
        self.push_viewed(name, frame, positives, ProposalMode::Center);
    }

    /// Adds one labelled frame seen through `view`, preparing it.
    pub fn push_viewed(
        &mut self,
        name: String,
        frame: RgbdFrame,
        positives: Vec<GraspRect>,
        view: ProposalMode,
    ) {
        let filled = FilledDepth::of(&frame);
        self.push_filled(name, frame, filled, positives, view);
    }

    fn push_filled(
        &mut self,
        name: String,
        frame: RgbdFrame,
        filled: FilledDepth,
        positives: Vec<GraspRect>,
        view: ProposalMode,
    ) {
        self.filled.push(filled);
        self.names.push(name);
        self.frames.push(frame);
        self.positives.push(positives);
        self.views.push(view);
        self.objects.push(None);
    }

    /// Loads images `indices` of a data set; images without a positive rectangle are left out.
    pub fn load(data: &dyn GraspDataset, indices: &[usize]) -> Result<Self, DataError> {
        Self::load_filled(data, indices, false)
    }

    /// [`Frames::load`] for learning from: each frame's depth holes filled in the frame itself,
    /// so it is held once. Augmentation only reads filled depth; the holes as they came matter
    /// only to a detector scoring the frame (validation).
    pub fn load_for_training(
        data: &dyn GraspDataset,
        indices: &[usize],
    ) -> Result<Self, DataError> {
        Self::load_filled(data, indices, true)
    }

    fn load_filled(
        data: &dyn GraspDataset,
        indices: &[usize],
        fill_in_place: bool,
    ) -> Result<Self, DataError> {
        let mut out = Self::new();
        for &i in indices {
            let mut s = data.load(i)?;
            if s.positives.is_empty() {
                tracing::warn!("{}: no positive rectangle, left out", s.name);
                continue;
            }
            let mut filled = FilledDepth::of(&s.frame);
            if fill_in_place {
                filled.move_into(&mut s.frame);
            }
            out.push_filled(s.name, s.frame, filled, s.positives, data.view());
        }
        Ok(out)
    }

    /// Moves every frame of `other` to the end of these.
    pub fn append(&mut self, mut other: Frames) {
        self.names.append(&mut other.names);
        self.frames.append(&mut other.frames);
        self.filled.append(&mut other.filled);
        self.positives.append(&mut other.positives);
        self.views.append(&mut other.views);
        self.objects.append(&mut other.objects);
    }

    /// How many frames have depth.
    pub fn with_depth(&self) -> usize {
        self.frames.iter().filter(|f| f.has_depth()).count()
    }

    /// Frame `i` as the warps read it.
    pub(super) fn prepared(&self, i: usize) -> PreparedFrame<'_> {
        PreparedFrame::with_filled(&self.frames[i], &self.filled[i])
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn frames(&self) -> &[RgbdFrame] {
        &self.frames
    }

    pub fn positives(&self) -> &[Vec<GraspRect>] {
        &self.positives
    }

    /// The frames at `indices`, sharing nothing with `self` (copies).
    pub fn subset(&self, indices: &[usize]) -> Self {
        let mut out = Self::new();
        for &i in indices {
            out.names.push(self.names[i].clone());
            out.frames.push(self.frames[i].clone());
            out.filled.push(self.filled[i].clone());
            out.positives.push(self.positives[i].clone());
            out.views.push(self.views[i]);
            out.objects.push(self.objects[i]);
        }
        out.camera_view = self.camera_view;
        out
    }

    /// Sees each camera frame with depth through the object `depth_segment` finds there (of
    /// several, the one holding the most positive centres), as the detector runs a model whose
    /// [`crate::detector::frame_proposals`] is `depth_segment`; frames where nothing stands out
    /// keep their centre crop, as the detector falls back to it. Crops of objects farther than
    /// `crop_depth` shrink as the detector's do ([`ProposalConfig::crop_depth`]).
    pub fn look_at_objects(&mut self, augment: &AugmentConfig, crop_depth: f64) {
        use rayon::prelude::*;
        let config = ProposalConfig {
            mode: ProposalMode::DepthSegment,
            crop_depth,
            ..centre_proposals(augment)
        };
        let found: Vec<Option<Proposal>> = (0..self.len())
            .into_par_iter()
            .map(|i| {
                let frame = &self.frames[i];
                if self.views[i] != ProposalMode::Center || !frame.has_depth() {
                    return None;
                }
                let holds = |p: &Proposal| {
                    self.positives[i]
                        .iter()
                        .filter(|r| p.contains(r.x, r.y))
                        .count()
                };
                let proposals = propose(frame, &config);
                // The first of the most: proposals come largest object first.
                let most = proposals.iter().map(holds).max()?;
                proposals.into_iter().find(|p| holds(p) == most)
            })
            .collect();
        self.objects = found;
        self.camera_view = ProposalMode::DepthSegment;
    }

    /// The square frame `i` is seen through unaugmented, as the detector takes it at inference.
    pub(super) fn view(&self, i: usize, augment: &AugmentConfig) -> Proposal {
        self.objects[i].unwrap_or_else(|| view_proposal(&self.frames[i], self.views[i], augment))
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// The proposals training scores and standardises with: the centre crop the augmentation is built
/// around, taken exactly as the detector takes it at inference.
pub fn centre_proposals(augment: &AugmentConfig) -> ProposalConfig {
    ProposalConfig {
        mode: ProposalMode::Center,
        crop_size: augment.crop_size,
        ..ProposalConfig::default()
    }
}

/// The square a frame is seen through unaugmented, as the detector takes it at inference.
pub fn view_proposal(frame: &RgbdFrame, view: ProposalMode, augment: &AugmentConfig) -> Proposal {
    let config = ProposalConfig {
        mode: view,
        ..centre_proposals(augment)
    };
    propose(frame, &config)[0]
}

/// Per-channel statistics of the training frames as the network sees them (unaugmented views):
/// every channel over the frames with depth, colour over all of them; with no frame of depth,
/// the depth channels pass unscaled (they are blanked for colour-only frames anyway).
pub fn input_statistics(frames: &Frames, augment: &AugmentConfig) -> ChannelStats {
    let mut all = StatsAccumulator::new(channel::COUNT);
    let mut colour = StatsAccumulator::new(3);
    let mut seen_depth = false;
    for i in 0..frames.len() {
        let p = frames.prepared(i);
        let input = p.warp(&frames.view(i, augment).warp(augment.output_size));
        let n = input.width * input.height;
        colour.add(&PlanarImage {
            channels: 3,
            width: input.width,
            height: input.height,
            data: input.data[..3 * n].to_vec(),
        });
        if p.has_depth() {
            all.add(&input);
            seen_depth = true;
        }
    }
    let rgb = colour.finish();
    let mut stats = if seen_depth {
        all.finish()
    } else {
        ChannelStats::identity(channel::COUNT)
    };
    stats.mean[..3].copy_from_slice(&rgb.mean);
    stats.std[..3].copy_from_slice(&rgb.std);
    if !seen_depth {
        stats.pca_eigenvalues = rgb.pca_eigenvalues.clone();
        stats.pca_eigenvectors = rgb
            .pca_eigenvectors
            .iter()
            .map(|v| {
                let mut row = v.clone();
                row.resize(channel::COUNT, 0.0);
                row
            })
            .collect();
        stats.pca_eigenvalues.resize(channel::COUNT, 0.0);
        stats
            .pca_eigenvectors
            .resize(channel::COUNT, vec![0.0; channel::COUNT]);
    }
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::{render_scene, SynthConfig};
    use crate::data::Sample;
    use crate::preprocess::has_holes;

    /// Synthetic scenes (Kinect-like depth, with holes) read from memory.
    struct Scenes(SynthConfig);

    impl GraspDataset for Scenes {
        fn len(&self) -> usize {
            self.0.images
        }
        fn name(&self, _: usize) -> &str {
            "scene"
        }
        fn object_id(&self, _: usize) -> Option<&str> {
            None
        }
        fn load(&self, index: usize) -> Result<Sample, DataError> {
            let s = render_scene(&self.0, index);
            Ok(Sample {
                name: format!("scene{index}"),
                frame: s.frame,
                positives: s.positives,
                negatives: Vec::new(),
                skipped_rects: 0,
            })
        }
        fn kind(&self) -> &'static str {
            "memory"
        }
    }

    /// Off-centre objects among others: each frame is then seen through one object that holds
    /// positives, not the centre crop, and a frame without depth keeps its centre crop.
    #[test]
    fn looking_at_objects_centres_each_frame_on_a_labelled_object() {
        let data = Scenes(SynthConfig {
            images: 6,
            seed: 8,
            catalogue_size: Some(6),
            centre_offset_px: 120.0,
            distractors: [1, 2],
            ..SynthConfig::default()
        });
        let all: Vec<usize> = (0..6).collect();
        let mut frames = Frames::load_for_training(&data, &all).unwrap();
        let rgb = frames.frames[0].rgb.clone();
        frames.push(
            "colour only".into(),
            RgbdFrame::rgb_only(rgb, None).unwrap(),
            vec![],
        );
        let augment = AugmentConfig::default();
        let centre: Vec<Proposal> = (0..frames.len())
            .map(|i| frames.view(i, &augment))
            .collect();
        frames.look_at_objects(&augment, 0.0);
        assert_eq!(frames.camera_view, ProposalMode::DepthSegment);
        let mut moved = 0;
        for (i, before) in centre.iter().enumerate().take(6) {
            let v = frames.view(i, &augment);
            let held = frames.positives[i]
                .iter()
                .filter(|r| v.contains(r.x, r.y))
                .count();
            assert!(held > 0, "frame {i}: {v:?} holds no positive");
            assert!(v.size >= augment.crop_size);
            moved += usize::from(v.center != before.center);
        }
        assert!(moved >= 4, "only {moved} of 6 views left the centre");
        assert_eq!(frames.view(6, &augment), centre[6]);
        // With a crop depth nearer than every table, crops shrink as the detector's do, down to
        // what the object itself needs.
        let mut near = Frames::load_for_training(&data, &all).unwrap();
        near.look_at_objects(&augment, 0.3);
        let shrunk = (0..6)
            .filter(|&i| near.view(i, &augment).size < frames.view(i, &augment).size)
            .count();
        assert!(shrunk >= 4, "only {shrunk} of 6 views shrank");
    }

    #[test]
    fn training_frames_are_filled_in_place_and_warp_the_same() {
        let data = Scenes(SynthConfig {
            images: 3,
            seed: 5,
            catalogue_size: Some(3),
            ..SynthConfig::default()
        });
        let all = [0, 1, 2];
        let scored = Frames::load(&data, &all).unwrap();
        let training = Frames::load_for_training(&data, &all).unwrap();
        assert!(
            scored.frames.iter().any(|f| has_holes(f.depth.as_raw())),
            "the scenes should have depth holes for this test to mean anything"
        );
        let augment = AugmentConfig::default();
        for i in 0..all.len() {
            assert!(!has_holes(training.frames[i].depth.as_raw()));
            assert!(training.filled[i].is_empty(), "no second depth held");
            let view = scored.view(i, &augment).warp(augment.output_size);
            let bits = |p: PlanarImage| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(scored.prepared(i).warp(&view)),
                bits(training.prepared(i).warp(&view))
            );
        }
    }
}
