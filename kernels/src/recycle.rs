//! Layer outputs reuse the buffers of earlier layers (of this frame or the last) instead of new
//! zeroed ones: every layer writes all of its output, so zeroing it first is wasted work (the
//! `memset` was 4-5 % of a small network's time).

use std::cell::RefCell;

/// Most buffers one thread keeps: enough for one of every map size a network's frame asks for,
/// so that each finds its own size again the next frame.
const KEPT: usize = 48;

thread_local! {
    static FREE: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// A buffer of `len` floats holding whatever an earlier user left (zeros if new).
pub(crate) fn take(len: usize) -> Vec<f32> {
    let kept = FREE
        .try_with(|free| {
            let mut free = free.try_borrow_mut().ok()?;
            // A kept buffer of exactly `len` (a network asks for the same sizes every frame),
            // else the shortest one at most twice as long, cut to `len`. Never one that would
            // have to grow: a cut buffer does not know its old length, so growing it means
            // zero-filling, and a reused wrong size pushes the right one out of its place.
            // Of those, the one given back last (the list is in the order they came back):
            // it is the likeliest still in cache.
            let exact = || free.iter().rposition(|b| b.len() == len);
            let longer = || {
                let longer = free
                    .iter()
                    .enumerate()
                    .rev()
                    .filter(|(_, b)| b.len() > len && b.len() <= 2 * len);
                longer.min_by_key(|(_, b)| b.len()).map(|(i, _)| i)
            };
            let i = exact().or_else(longer)?;
            Some(free.remove(i))
        })
        .ok()
        .flatten();
    let mut buffer = kept.unwrap_or_default();
    if buffer.len() >= len {
        buffer.truncate(len);
    } else {
        buffer.resize(len, 0.0);
    }
    buffer
}

/// Keeps `buffer` for a later [`take`] on this thread (or frees it when enough are kept).
pub(crate) fn give(buffer: Vec<f32>) {
    if buffer.capacity() == 0 {
        return;
    }
    // At thread exit the list may be gone already: then the buffer is simply freed.
    let _ = FREE.try_with(|free| {
        if let Ok(mut free) = free.try_borrow_mut() {
            if free.len() < KEPT {
                free.push(buffer);
            } else if let Some(smallest) = free.iter_mut().min_by_key(|b| b.capacity()) {
                if smallest.capacity() < buffer.capacity() {
                    *smallest = buffer;
                }
            }
        }
    });
}

/// Makes glibc's allocator keep freed memory for reuse instead of returning it to the system:
/// buffers of every size come and go each frame, and with the default thresholds most
/// of them come back as fresh pages whose faults cost as much as the small layers themselves.
/// Process-wide, so the binaries call it once at start; elsewhere it does nothing.
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; both values are within glibc's limits
    // (32 MB is the largest mmap threshold on 64-bit systems).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// Gives the allocator's free memory back to the system now (glibc's `malloc_trim`), which
/// `retain_freed_memory` otherwise keeps for good, so that a burst leaves no lasting
/// high-water mark (measured in the node's soak: after the host stalled 10 s, 265 MiB resident
/// of which 66 MB in use, for the rest of the run). Returns whether memory was released;
/// elsewhere it does nothing.
pub fn release_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free pages to the system; 0 keeps no extra padding.
    unsafe {
        libc::malloc_trim(0) == 1
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    false
}

/// Caps glibc's malloc arenas at `arenas` (at least 1). glibc opens up to 8 per core for
/// threads that contend; with `retain_freed_memory` none is ever trimmed, so each keeps its own
/// high-water mark. A node whose DDS threads receive images that other threads free holds many
/// (measured, the node at 30 Hz on 2 cores: 151 MiB resident with glibc's default, 137 with 2,
/// 132 with 1, the same latency). Process-wide; call it before the threads start.
pub fn limit_arenas(arenas: usize) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes an allocator limit; any positive count is valid.
    unsafe {
        libc::mallopt(
            libc::M_ARENA_MAX,
            libc::c_int::try_from(arenas.max(1)).unwrap_or(libc::c_int::MAX),
        );
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = arenas;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn freed_memory_goes_back_when_released() {
        retain_freed_memory();
        // Small blocks stay in the heap (a large one would be mapped on its own): 64 MB of
        // them, freed, are kept by the allocator until released.
        let blocks: Vec<Vec<u8>> = (0..16 * 1024).map(|_| vec![1u8; 4096]).collect();
        drop(blocks);
        assert!(release_freed_memory(), "malloc_trim released nothing");
    }
    use crate::{max_pool, Affine, Conv, Deconv, Maps};

    /// Fills this thread's list with NaN buffers of `len` floats (the size of the maps the
    /// layer under test makes).
    fn poison(len: usize) {
        poison_sizes(&[len]);
    }

    /// Fills this thread's list with NaN buffers of each of `lens` floats, as many of each.
    fn poison_sizes(lens: &[usize]) {
        FREE.with_borrow_mut(|free| {
            free.clear();
            for &len in lens {
                free.extend((0..KEPT / lens.len()).map(|_| vec![f32::NAN; len]));
            }
        });
    }

    /// `run` makes the same maps, bit for bit, when every buffer it is given holds NaN: one of
    /// its output's size and of each of `scratch` (the sizes of its own buffers).
    fn writes_all_it_reads(what: &str, scratch: &[usize], run: impl Fn() -> Maps) {
        let clean = run().data.clone();
        poison_sizes(&[&[clean.len()][..], scratch].concat());
        let reused = run();
        assert!(
            reused
                .data
                .iter()
                .zip(&clean)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{what}"
        );
    }

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| {
                ((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) as f32 / 16777216.0
                    - 0.5
            })
            .collect()
    }

    fn maps(b: usize, h: usize, w: usize, c: usize) -> Maps {
        Maps {
            batch: b,
            height: h,
            width: w,
            channels: c,
            data: values(b * h * w * c, 3),
        }
    }

    #[test]
    fn every_layer_writes_all_of_a_recycled_output() {
        poison(64);
        let unwritten = Maps::to_overwrite(1, 4, 4, 4);
        assert!(
            unwritten.data.iter().all(|v| v.is_nan()),
            "the poison reaches new maps"
        );
        drop(unwritten);
        // Border segments, a padded narrow map, strides, 1x1 rows, a dilated layer, over 24 and
        // under 24 output pixels.
        let convs = [
            (20, 5, 16, 3, 1, 1, 1),
            (9, 8, 40, 3, 2, 1, 1),
            (12, 6, 70, 1, 1, 0, 1),
            (14, 4, 17, 3, 1, 2, 2),
            (4, 3, 20, 3, 1, 1, 1),
            (30, 3, 24, 7, 2, 3, 1),
        ];
        for (side, cin, cout, k, s, p, d) in convs {
            let x = maps(1, side, side, cin);
            let conv = Conv::from_oihw(
                &values(cout * cin * k * k, 1),
                values(cout, 2),
                [cout, cin, k],
                s,
                p,
                d,
            );
            let what = format!("conv {side} {cin}->{cout} {k}x{k}/{s}");
            writes_all_it_reads(&what, &[], || conv.forward(&[x.view()], true));
        }
        // Winograd layers (where the micro-kernels run): their transformed inputs and products
        // are recycled too, of the sizes they take (whole-map steps: 16 points x 49 blocks x
        // 128 channels, plus a line; chunks of 49 blocks x 64 channels, cut by thread count).
        let chunks = [49, 25, 17, 13, 12, 10].map(|blocks| 16 * blocks * 64 + 16);
        for (cin, scratch) in [(128, &[16 * 49 * 128 + 16][..]), (64, &chunks[..])] {
            let x = maps(1, 14, 14, cin);
            let conv = Conv::from_oihw(
                &values(cin * cin * 9, 1),
                values(cin, 2),
                [cin, cin, 3],
                1,
                1,
                1,
            );
            assert_eq!(
                conv.runs_as_winograd(&[x.view()]),
                crate::packed::available()
            );
            let what = format!("Winograd 14 x 14 x {cin}");
            writes_all_it_reads(&what, scratch, || conv.forward(&[x.view()], true));
        }
        let x = maps(2, 9, 7, 5);
        let checks: [(&str, &dyn Fn() -> Maps); 3] = [
            ("max pool", &|| max_pool(&x, 3, 2, 1)),
            ("affine", &|| {
                Affine {
                    scale: values(5, 4),
                    shift: values(5, 5),
                }
                .apply(&x, true)
            }),
            ("transposed conv", &|| {
                Deconv::from_iokk(&values(5 * 3 * 16, 6), values(3, 7), [5, 3, 4], 2, 1).forward(&x)
            }),
        ];
        for (name, run) in checks {
            writes_all_it_reads(name, &[], run);
        }
        let planar = values(2 * 7 * 6 * 6, 8);
        writes_all_it_reads("planar interleave", &[], || {
            Maps::from_planar(&planar, 2, 6, &[0, 3, 4])
        });
    }

    #[test]
    fn a_given_buffer_comes_back_without_a_new_allocation() {
        FREE.with_borrow_mut(Vec::clear);
        let mut b = take(1000);
        assert_eq!(b.len(), 1000);
        b.iter_mut().for_each(|v| *v = 7.0);
        let at = b.as_ptr();
        give(b);
        let again = take(1000);
        assert_eq!(again.as_ptr(), at, "the kept buffer is reused");
        // Not zeroed: the earlier values are still there.
        assert!(again.iter().all(|&v| v == 7.0));
        give(again);
        // A somewhat smaller map takes it, cut; a much smaller one or a larger one gets a new
        // zeroed buffer and leaves it for its own size.
        let cut = take(600);
        assert_eq!((cut.len(), cut.as_ptr()), (600, at));
        give(cut);
        let small = take(100);
        assert_ne!(small.as_ptr(), at);
        let large = take(601);
        assert_ne!(large.as_ptr(), at);
        assert!(small.iter().chain(&large).all(|&v| v == 0.0));
        let again = take(600);
        assert_eq!(again.as_ptr(), at);
    }
}
