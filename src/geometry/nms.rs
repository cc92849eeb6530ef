use super::{iou, GraspRect};

/// The score a rectangle is ranked by: non-finite ones rank last.
pub fn rank_key(score: f32) -> f32 {
    if score.is_finite() {
        score
    } else {
        f32::NEG_INFINITY
    }
}

/// Greedy non-maximum suppression: indices of the kept rectangles, best score first. A rectangle is
/// dropped when it overlaps a kept one by more than `iou_threshold`. Non-finite scores rank last.
pub fn non_maximum_suppression(
    rects: &[GraspRect],
    scores: &[f32],
    iou_threshold: f64,
    max_kept: usize,
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..rects.len().min(scores.len())).collect();
    order.sort_by(|&a, &b| rank_key(scores[b]).total_cmp(&rank_key(scores[a])));
    let mut kept: Vec<usize> = Vec::new();
    for i in order {
        if kept.len() >= max_kept {
            break;
        }
        if kept
            .iter()
            .all(|&k| iou(&rects[k], &rects[i]) <= iou_threshold)
        {
            kept.push(i);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_best_of_overlapping_rectangles() {
        let a = GraspRect::new(50.0, 50.0, 40.0, 20.0, 0.0);
        let b = a.translated(2.0, 0.0);
        let c = a.translated(200.0, 0.0);
        let kept = non_maximum_suppression(&[a, b, c], &[0.5, 0.9, f32::NAN], 0.3, 10);
        assert_eq!(kept, vec![1, 2]);
        assert_eq!(
            non_maximum_suppression(&[a, b, c], &[0.5, 0.9, 0.1], 0.3, 1),
            vec![1]
        );
    }
}
