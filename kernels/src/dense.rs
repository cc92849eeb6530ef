//! Fully connected layers, on the `gemm` crate in column blocks over the threads.

use crate::elementwise::positive;
use crate::im2col::gemm_rows;
use crate::parallel::{for_each_unit, SyncMut, SyncPtr, PARALLEL_MACS};
use gemm::Parallelism;

/// A fully connected layer, `y = x W + b` with `W` as `[inputs, outputs]` (burn's layout).
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub weights: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Dense {
    /// `[batch, outputs]` from `[batch, inputs]`.
    pub fn forward(&self, x: &[f32], batch: usize, relu: bool) -> Vec<f32> {
        assert_eq!(x.len(), batch * self.inputs, "dense layer input size");
        let n = self.outputs;
        let mut out: Vec<f32> = (0..batch).flat_map(|_| self.bias.iter().copied()).collect();
        let macs = batch * self.inputs * n;
        // Large layers in column blocks, one per unit of the pass's team or rayon's threads
        // (the gemm crate's own threads would be rayon's, woken from outside the team).
        let parallel = macs >= 4 * PARALLEL_MACS && rayon::current_num_threads() > 1;
        let columns = if parallel {
            n.div_ceil(4 * rayon::current_num_threads())
                .next_multiple_of(16)
        } else {
            n.max(1)
        };
        let (dst, x, w) = (
            SyncMut(out.as_mut_ptr()),
            SyncPtr(x.as_ptr()),
            SyncPtr(self.weights.as_ptr()),
        );
        let inputs = self.inputs;
        if batch > 0 {
            for_each_unit(n.div_ceil(columns), parallel, |u| {
                let (c0, width) = (u * columns, columns.min(n - u * columns));
                // SAFETY: x is `batch x inputs`, weights `inputs x outputs`, out `batch x
                // outputs`, all row-major and contiguous; this unit writes columns
                // `c0..c0 + width` of `out` alone.
                unsafe {
                    gemm_rows(
                        (batch, width, inputs),
                        (dst.get().add(c0), n),
                        true,
                        (x.get(), inputs),
                        (w.get().add(c0), n),
                        Parallelism::None,
                    )
                };
            });
        }
        if relu {
            out.iter_mut().for_each(|v| *v = positive(*v));
        }
        out
    }
}
