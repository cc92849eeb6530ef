//! Test-time augmentation: each proposal is also seen mirrored, turned and rescaled, all views go
//! through the network in one batch, and every candidate is re-scored by the views that agree
//! with it (a rectangle of another view within the metric's angle and IoU), so that a grasp the
//! network finds from every side outranks one that a single view happened to score high.

use crate::decode::Candidate;
use crate::geometry::{angle_difference, iou, GraspRect};
use crate::preprocess::{CropWarp, PlanarImage};
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TtaConfig {
    /// Run the extra views (off: one view per proposal).
    pub enabled: bool,
    /// Turns of the view, degrees (each one view).
    pub rotations_deg: Vec<f64>,
    /// Rescaled views: the crop's side times each factor.
    pub scales: Vec<f64>,
    /// Also the mirrored view (and the mirrored view of each turn).
    pub flip: bool,
}

impl Default for TtaConfig {
    fn default() -> Self {
        Self {
            // On: it wins for every shipped model on the real validation objects (0.3 to 1.6
            // points at IoU 0.25; README, "The models").
            enabled: true,
            rotations_deg: vec![90.0],
            scales: vec![0.9],
            flip: true,
        }
    }
}

/// Test-time augmentation settings that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TtaError {
    #[error("tta: rotations must be finite and scales in (0.2, 5): {0:?}")]
    Views(Box<TtaConfig>),
}

impl TtaConfig {
    pub fn validate(&self) -> Result<(), TtaError> {
        if !self.rotations_deg.iter().all(|r| r.is_finite())
            || !self
                .scales
                .iter()
                .all(|s| s.is_finite() && *s > 0.2 && *s < 5.0)
        {
            return Err(TtaError::Views(Box::new(self.clone())));
        }
        Ok(())
    }
}

/// One way of looking at a proposal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub warp: CropWarp,
    /// The network input is mirrored left to right after the warp.
    pub flip: bool,
}

/// The views of a proposal seen through `base`: `base` itself first, then the others when TTA
/// is on.
pub fn views(base: &CropWarp, config: &TtaConfig) -> Vec<View> {
    let mut out = vec![View {
        warp: *base,
        flip: false,
    }];
    if !config.enabled {
        return out;
    }
    let turned = |deg: f64| CropWarp {
        angle: base.angle + deg.to_radians(),
        ..*base
    };
    if config.flip {
        out.push(View {
            warp: *base,
            flip: true,
        });
    }
    for &deg in &config.rotations_deg {
        out.push(View {
            warp: turned(deg),
            flip: false,
        });
        if config.flip {
            out.push(View {
                warp: turned(deg),
                flip: true,
            });
        }
    }
    for &s in &config.scales {
        out.push(View {
            warp: CropWarp {
                size: base.size * s,
                ..*base
            },
            flip: false,
        });
    }
    out
}

/// Mirrors every plane of `image` left to right.
pub fn flip_planes(image: &mut PlanarImage) {
    let w = image.width;
    for row in image.data.chunks_exact_mut(w) {
        row.reverse();
    }
}

/// A rectangle found in a mirrored input, in the unmirrored input's pixels.
pub fn unflip(rect: &GraspRect, side: usize) -> GraspRect {
    GraspRect::new(
        side as f64 - 1.0 - rect.x,
        rect.y,
        rect.width,
        rect.height,
        -rect.angle,
    )
}

/// Whether two rectangles agree as the rectangle metric would have them (angle within
/// `max_angle`, IoU above `min_iou`).
fn agree(a: &GraspRect, b: &GraspRect, max_angle: f64, min_iou: f64) -> bool {
    angle_difference(a.angle, b.angle) <= max_angle && iou(a, b) > min_iou
}

/// Re-scores pooled candidates of `views` views: each candidate's new score is the mean over the
/// views of the best agreeing candidate's score in that view (its own score for its own view; a
/// view with no agreeing candidate adds nothing). `view_of[i]` is candidate i's view.
pub fn pool(candidates: &mut [Candidate], view_of: &[usize], views: usize) {
    if views <= 1 {
        return;
    }
    let max_angle = 30f64.to_radians();
    // Each view's candidates best first: the first one that agrees is that view's best, so the
    // rotated IoUs stop there (the same scores as trying every pair, in a fraction of the time).
    let mut by_view: Vec<Vec<usize>> = vec![Vec::new(); views];
    for (j, &v) in view_of.iter().enumerate() {
        by_view[v].push(j);
    }
    for list in &mut by_view {
        list.sort_by(|&a, &b| candidates[b].score.total_cmp(&candidates[a].score));
    }
    let scores: Vec<f32> = (0..candidates.len())
        .map(|i| {
            let own = view_of[i];
            let sum: f32 = (0..views)
                .filter_map(|v| {
                    if v == own {
                        return Some(candidates[i].score);
                    }
                    by_view[v]
                        .iter()
                        .find(|&&j| {
                            agree(&candidates[i].rect, &candidates[j].rect, max_angle, 0.25)
                        })
                        .map(|&j| candidates[j].score)
                })
                .sum();
            sum / views as f32
        })
        .collect();
    for (c, s) in candidates.iter_mut().zip(scores) {
        c.score = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_start_with_the_plain_one() {
        let base = CropWarp::crop([50.0, 40.0], 80.0, 32);
        let off = views(
            &base,
            &TtaConfig {
                enabled: false,
                ..TtaConfig::default()
            },
        );
        assert_eq!(
            off,
            vec![View {
                warp: base,
                flip: false
            }]
        );
        let on = views(&base, &TtaConfig::default());
        assert_eq!(
            on[0],
            View {
                warp: base,
                flip: false
            }
        );
        assert_eq!(on.len(), 5);
        assert!(on[1].flip && on[1].warp == base);
        assert!((on[2].warp.angle - 90f64.to_radians()).abs() < 1e-12);
        assert!((on[4].warp.size - 72.0).abs() < 1e-12);
    }

    #[test]
    fn a_mirrored_rectangle_comes_back() {
        let mut img = PlanarImage::zeros(2, 4, 3);
        img.data[1] = 5.0; // plane 0, row 0, x 1
        flip_planes(&mut img);
        assert_eq!(img.at(0, 2, 0), 5.0);
        let r = GraspRect::new(10.0, 7.0, 20.0, 6.0, 0.4);
        let back = unflip(&unflip(&r, 32), 32);
        assert!((back.x - r.x).abs() < 1e-12 && (back.angle - r.angle).abs() < 1e-12);
        assert!((unflip(&r, 32).x - 21.0).abs() < 1e-12);
    }

    #[test]
    fn agreement_across_views_outranks_one_high_score() {
        let a = GraspRect::new(50.0, 50.0, 40.0, 15.0, 0.0);
        let lone = GraspRect::new(120.0, 50.0, 40.0, 15.0, 1.2);
        let mut c = vec![
            Candidate {
                rect: lone,
                score: 0.9,
            },
            Candidate {
                rect: a,
                score: 0.6,
            },
            Candidate {
                rect: a.translated(2.0, 1.0),
                score: 0.5,
            },
            Candidate {
                rect: a.translated(-1.0, 0.0),
                score: 0.55,
            },
        ];
        pool(&mut c, &[0, 0, 1, 2], 3);
        assert!(c[1].score > c[0].score, "{c:?}");
        assert!((c[0].score - 0.3).abs() < 1e-6);
        assert!((c[1].score - 0.55).abs() < 1e-6);
    }

    /// Every pair tried: the definition `pool` must match.
    fn pool_every_pair(candidates: &[Candidate], view_of: &[usize], views: usize) -> Vec<f32> {
        (0..candidates.len())
            .map(|i| {
                let mut best = vec![None::<f32>; views];
                best[view_of[i]] = Some(candidates[i].score);
                for (j, c) in candidates.iter().enumerate() {
                    let v = view_of[j];
                    if v != view_of[i]
                        && agree(&candidates[i].rect, &c.rect, 30f64.to_radians(), 0.25)
                    {
                        best[v] = Some(best[v].map_or(c.score, |b| b.max(c.score)));
                    }
                }
                best.iter().flatten().sum::<f32>() / views as f32
            })
            .collect()
    }

    #[test]
    fn pooling_matches_trying_every_pair() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..50 {
            let views = rng.random_range(2..6);
            let n = rng.random_range(1..60);
            let c: Vec<Candidate> = (0..n)
                .map(|_| Candidate {
                    rect: GraspRect::new(
                        rng.random_range(40.0..70.0),
                        rng.random_range(40.0..70.0),
                        rng.random_range(10.0..40.0),
                        rng.random_range(5.0..20.0),
                        rng.random_range(-1.6..1.6),
                    ),
                    score: rng.random_range(0.0..1.0),
                })
                .collect();
            let view_of: Vec<usize> = (0..n).map(|_| rng.random_range(0..views)).collect();
            let want = pool_every_pair(&c, &view_of, views);
            let mut got = c.clone();
            pool(&mut got, &view_of, views);
            for (g, w) in got.iter().zip(&want) {
                assert!((g.score - w).abs() < 1e-6, "{} vs {w}", g.score);
            }
        }
    }
}
