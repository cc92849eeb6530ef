//! How a layer's work is spread over threads: the sizes below which it runs on one, the loops
//! over work units (on the pass's [team](crate::with_team) or else rayon's pool), and the
//! pointer wrappers through which units share inputs and write disjoint parts of an output.

use crate::team;
use rayon::prelude::*;

/// Below this many multiply-accumulates a layer runs on one thread: waking workers costs more.
pub(crate) const PARALLEL_MACS: usize = 200_000;
/// Below this many values a pass that only moves or scales them (the input's interleave, an
/// affine) runs on one thread. Lower than for layers: a serial pass leaves the other threads
/// idle long enough to sleep, and the next layer then starts alone (the small grid network's
/// 56 x 56 x 24 pre-activation affines in parallel: 3.68-4.00 -> 3.47-3.85 ms over five
/// interleaved rounds at two threads; the others level).
pub(crate) const PARALLEL_VALUES: usize = 32 * 1024;

pub(crate) struct SyncPtr(pub(crate) *const f32);
// The pointers are only read, and the buffers they point into outlive the parallel loop.
unsafe impl Sync for SyncPtr {}
unsafe impl Send for SyncPtr {}

impl SyncPtr {
    // A method, so that closures capture the wrapper and not the bare pointer.
    pub(crate) fn get(&self) -> *const f32 {
        self.0
    }
}

/// The output of a convolution whose parallel units write disjoint parts of it.
pub(crate) struct SyncMut(pub(crate) *mut f32);
// Every unit writes only its own rows and columns, and the buffer outlives the loop.
unsafe impl Sync for SyncMut {}
unsafe impl Send for SyncMut {}

impl SyncMut {
    pub(crate) fn get(&self) -> *mut f32 {
        self.0
    }
}

/// Runs `unit` on `0..units`, spread over the pass's team ([`with_team`](crate::with_team)) or
/// else rayon's threads when `parallel` and there are several (with one, a loop handed to the
/// pool from outside it would wait for its worker to wake, about a layer's worth of time here).
pub(crate) fn for_each_unit(units: usize, parallel: bool, unit: impl Fn(usize) + Sync + Send) {
    if !parallel || rayon::current_num_threads() < 2 {
        (0..units).for_each(unit);
    } else if !team::run_units(units, &unit) {
        (0..units).into_par_iter().for_each(unit);
    }
}

/// Runs `run` on each `chunk`-float piece of `data` (the last may be shorter) with its index,
/// as [`for_each_unit`] does.
pub(crate) fn for_each_chunk_mut(
    data: &mut [f32],
    chunk: usize,
    parallel: bool,
    run: impl Fn(usize, &mut [f32]) + Sync + Send,
) {
    let (len, base) = (data.len(), SyncMut(data.as_mut_ptr()));
    for_each_unit(len.div_ceil(chunk.max(1)), parallel, |i| {
        let start = i * chunk;
        // SAFETY: the pieces `start..start + chunk` of distinct units are disjoint and inside
        // `data`, which the caller lends for the whole loop.
        let piece = unsafe {
            std::slice::from_raw_parts_mut(base.get().add(start), chunk.min(len - start))
        };
        run(i, piece);
    });
}
