//! Image rows split into their even pixels, then their odd ones: a stride-2 layer's taps then
//! read consecutive floats of one half instead of every other float (training's im2col and max
//! pooling).

use std::cell::RefCell;

thread_local! {
    static PHASES: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Calls `run` with `image` (rows of `width` pixels) split row by row, in a per-thread buffer.
pub(crate) fn with_split_rows<R>(image: &[f32], width: usize, run: impl FnOnce(&[f32]) -> R) -> R {
    PHASES.with(|cell| {
        let mut phases = cell.borrow_mut();
        phases.resize(image.len(), 0.0);
        split_rows(image, width, &mut phases);
        run(&phases)
    })
}

fn split_rows(image: &[f32], width: usize, phases: &mut [f32]) {
    if width == 0 {
        return;
    }
    let evens = width.div_ceil(2);
    for (src, dst) in image
        .chunks_exact(width)
        .zip(phases.chunks_exact_mut(width))
    {
        let (even, odd) = dst.split_at_mut(evens);
        let pairs = src.chunks_exact(2);
        if let Some(&last) = pairs.remainder().first() {
            even[evens - 1] = last;
        }
        for ((pair, e), o) in pairs.zip(even.iter_mut()).zip(odd.iter_mut()) {
            *e = pair[0];
            *o = pair[1];
        }
    }
}

/// Where pixel `at` (an offset into the image) lies in the split rows: pixels `ix, ix + 2, ...`
/// of a row are consecutive in the half of `ix`'s parity.
pub(crate) fn split_offset(at: usize, width: usize) -> usize {
    let ix = at % width;
    at - ix
        + if ix.is_multiple_of(2) {
            ix / 2
        } else {
            width.div_ceil(2) + ix / 2
        }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_pixel_is_found_where_its_row_was_split() {
        for width in [1, 2, 5, 8] {
            let image: Vec<f32> = (0..3 * width).map(|i| i as f32).collect();
            with_split_rows(&image, width, |phases| {
                for (at, v) in image.iter().enumerate() {
                    assert_eq!(phases[split_offset(at, width)], *v, "width {width} at {at}");
                }
                // Steps of two pixels are steps of one float.
                if width >= 4 {
                    assert_eq!(
                        phases[split_offset(2, width)],
                        phases[split_offset(0, width)] + 2.0
                    );
                    assert_eq!(split_offset(2, width), split_offset(0, width) + 1);
                }
            });
        }
    }
}
