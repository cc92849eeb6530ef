//! NCHW batch normalisation of training: the batch statistics, the normalised output and the
//! gradients, each one pass per channel.
//!
//! Why not burn's: its default `batch_norm_train` and its backward are a dozen tensor operations
//! (swapped dimensions made contiguous, means, broadcasts), each a pass over the activation and
//! an allocation; they were about a sixth of a small network's training step (bench/RESULTS.md).

use rayon::prelude::*;

/// An activation's sizes: `[batch, channels, plane]`, a plane being a channel's pixels of one
/// image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NormShape {
    pub batch: usize,
    pub channels: usize,
    pub plane: usize,
}

impl NormShape {
    pub fn len(&self) -> usize {
        self.batch * self.channels * self.plane
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sums `f(x, y)` over channel `c`'s values of `x` and `y`: in 16 f32 lanes within a plane
    /// (so that the loop vectorises), the lanes and planes in f64.
    fn channel_sum(&self, c: usize, x: &[f32], y: &[f32], f: impl Fn(f32, f32) -> f32) -> f64 {
        const LANES: usize = 16;
        (0..self.batch)
            .map(|b| {
                let at = (b * self.channels + c) * self.plane;
                let (x, y) = (&x[at..at + self.plane], &y[at..at + self.plane]);
                let mut lanes = [0.0f32; LANES];
                let (xs, ys) = (x.chunks_exact(LANES), y.chunks_exact(LANES));
                let tail: f64 = xs
                    .remainder()
                    .iter()
                    .zip(ys.remainder())
                    .map(|(&a, &b)| f(a, b) as f64)
                    .sum();
                for (xc, yc) in xs.zip(ys) {
                    for ((lane, &a), &b) in lanes.iter_mut().zip(xc).zip(yc) {
                        *lane += f(a, b);
                    }
                }
                tail + lanes.iter().map(|&v| v as f64).sum::<f64>()
            })
            .sum()
    }

    /// Calls `f(channel, plane_in, plane_out)` on every plane, in parallel.
    fn per_plane(
        &self,
        x: &[f32],
        y: &[f32],
        out: &mut [f32],
        f: impl Fn(usize, &[f32], &[f32], &mut [f32]) + Sync,
    ) {
        out.par_chunks_mut(self.plane.max(1))
            .enumerate()
            .for_each(|(i, dst)| {
                let at = i * self.plane;
                let c = i % self.channels;
                f(c, &x[at..at + self.plane], &y[at..at + self.plane], dst)
            });
    }
}

/// `output = (x - mean) / sqrt(var + epsilon) * gamma + beta` with the batch's per-channel mean
/// and (biased) variance, which are returned.
pub fn forward(
    s: &NormShape,
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    epsilon: f64,
    output: &mut [f32],
) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(x.len(), s.len(), "input length");
    assert_eq!(output.len(), s.len(), "output length");
    assert_eq!(gamma.len(), s.channels, "gamma length");
    assert_eq!(beta.len(), s.channels, "beta length");
    let n = (s.batch * s.plane).max(1) as f64;
    let (mean, var): (Vec<f32>, Vec<f32>) = (0..s.channels)
        .into_par_iter()
        .map(|c| {
            let mean = s.channel_sum(c, x, x, |a, _| a) / n;
            let m = mean as f32;
            let var = s.channel_sum(c, x, x, |a, _| (a - m) * (a - m)) / n;
            (mean as f32, var as f32)
        })
        .unzip();
    let (scale, shift): (Vec<f32>, Vec<f32>) = (0..s.channels)
        .map(|c| {
            let scale = gamma[c] as f64 / (var[c] as f64 + epsilon).sqrt();
            (
                scale as f32,
                (beta[c] as f64 - mean[c] as f64 * scale) as f32,
            )
        })
        .unzip();
    s.per_plane(x, x, output, |c, src, _, dst| {
        let (a, b) = (scale[c], shift[c]);
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = v * a + b;
        }
    });
    (mean, var)
}

/// The gradients of [`forward`] (input, gamma, beta) from the output's, given the statistics it
/// returned.
pub struct NormGrads {
    pub input: Vec<f32>,
    pub gamma: Vec<f32>,
    pub beta: Vec<f32>,
}

pub fn backward(
    s: &NormShape,
    x: &[f32],
    gamma: &[f32],
    mean: &[f32],
    var: &[f32],
    epsilon: f64,
    output_grad: &[f32],
) -> NormGrads {
    assert_eq!(x.len(), s.len(), "input length");
    assert_eq!(output_grad.len(), s.len(), "output gradient length");
    assert!(gamma.len() == s.channels && mean.len() == s.channels && var.len() == s.channels);
    let n = (s.batch * s.plane).max(1) as f64;
    let inv_std: Vec<f64> = var
        .iter()
        .map(|&v| 1.0 / (v as f64 + epsilon).sqrt())
        .collect();
    // Per channel: sum(dy) and sum(dy * x_hat).
    let (beta_grad, gamma_grad): (Vec<f64>, Vec<f64>) = (0..s.channels)
        .into_par_iter()
        .map(|c| {
            let m = mean[c];
            let dy = s.channel_sum(c, output_grad, x, |g, _| g);
            let dy_xhat = s.channel_sum(c, output_grad, x, |g, v| g * (v - m)) * inv_std[c];
            (dy, dy_xhat)
        })
        .unzip();
    // dx = gamma / std * (dy - mean(dy) - x_hat * mean(dy * x_hat))
    let mut input = vec![0.0f32; s.len()];
    s.per_plane(output_grad, x, &mut input, |c, dy, xs, dst| {
        let (m, k) = (mean[c], inv_std[c] as f32);
        let scale = gamma[c] * k;
        let mean_dy = (beta_grad[c] / n) as f32;
        let mean_dy_xhat = (gamma_grad[c] / n) as f32;
        for ((d, &g), &v) in dst.iter_mut().zip(dy).zip(xs) {
            *d = scale * (g - mean_dy - (v - m) * k * mean_dy_xhat);
        }
    });
    NormGrads {
        input,
        gamma: gamma_grad.iter().map(|&v| v as f32).collect(),
        beta: beta_grad.iter().map(|&v| v as f32).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_values::values;

    const S: NormShape = NormShape {
        batch: 3,
        channels: 4,
        plane: 10,
    };

    /// The loss `sum(r * forward(x))` for a fixed `r`.
    fn loss(x: &[f32], gamma: &[f32], beta: &[f32], r: &[f32]) -> f64 {
        let mut y = vec![0.0; S.len()];
        forward(&S, x, gamma, beta, 1e-5, &mut y);
        y.iter().zip(r).map(|(&a, &b)| a as f64 * b as f64).sum()
    }

    /// Statistics summed in f32 lanes stay f64-exact to 1e-5 relative on large planes far from
    /// zero (where a plain f32 sum of squares would cancel).
    #[test]
    fn lane_sums_keep_the_statistics_of_large_offset_planes() {
        let s = NormShape {
            batch: 3,
            channels: 2,
            plane: 3137,
        };
        let x: Vec<f32> = values(s.len(), 5).iter().map(|v| v * 0.5 + 100.0).collect();
        let mut y = vec![0.0; s.len()];
        let (mean, var) = forward(&s, &x, &[1.0; 2], &[0.0; 2], 1e-5, &mut y);
        for c in 0..s.channels {
            let xs: Vec<f64> = (0..s.batch)
                .flat_map(|b| x[(b * s.channels + c) * s.plane..][..s.plane].to_vec())
                .map(|v| v as f64)
                .collect();
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            let v = xs.iter().map(|a| (a - m).powi(2)).sum::<f64>() / xs.len() as f64;
            assert!(
                (mean[c] as f64 - m).abs() < 1e-5 * m.abs(),
                "{} {m}",
                mean[c]
            );
            assert!((var[c] as f64 - v).abs() < 1e-4 * v, "{} {v}", var[c]);
        }
    }

    #[test]
    fn forward_normalises_each_channel() {
        let x: Vec<f32> = values(S.len(), 1).iter().map(|v| v * 3.0 + 2.0).collect();
        let (gamma, beta) = (vec![1.0; 4], vec![0.0; 4]);
        let mut y = vec![0.0; S.len()];
        let (mean, var) = forward(&S, &x, &gamma, &beta, 1e-5, &mut y);
        for c in 0..S.channels {
            let ys: Vec<f32> = (0..S.batch)
                .flat_map(|b| y[(b * S.channels + c) * S.plane..][..S.plane].to_vec())
                .collect();
            let xs: Vec<f32> = (0..S.batch)
                .flat_map(|b| x[(b * S.channels + c) * S.plane..][..S.plane].to_vec())
                .collect();
            let m = xs.iter().sum::<f32>() / xs.len() as f32;
            assert!((mean[c] - m).abs() < 1e-5);
            let v = xs.iter().map(|a| (a - m).powi(2)).sum::<f32>() / xs.len() as f32;
            assert!((var[c] - v).abs() < 1e-4);
            let ym = ys.iter().sum::<f32>() / ys.len() as f32;
            let yv = ys.iter().map(|a| (a - ym).powi(2)).sum::<f32>() / ys.len() as f32;
            assert!(ym.abs() < 1e-5 && (yv - 1.0).abs() < 1e-3, "{ym} {yv}");
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let x = values(S.len(), 2);
        let gamma = values(4, 3);
        let beta = values(4, 4);
        let r = values(S.len(), 5);
        let mut y = vec![0.0; S.len()];
        let (mean, var) = forward(&S, &x, &gamma, &beta, 1e-5, &mut y);
        let grads = backward(&S, &x, &gamma, &mean, &var, 1e-5, &r);
        let h = 1e-3;
        let numeric = |f: &dyn Fn(f32) -> f64| (f(h) - f(-h)) / (2.0 * h as f64);
        for i in [0, 7, 15, 44, 119] {
            let d = numeric(&|e| {
                let mut x = x.clone();
                x[i] += e;
                loss(&x, &gamma, &beta, &r)
            });
            assert!(
                (d - grads.input[i] as f64).abs() < 2e-3,
                "x[{i}]: {d} {}",
                grads.input[i]
            );
        }
        for c in 0..4 {
            let d = numeric(&|e| {
                let mut g = gamma.clone();
                g[c] += e;
                loss(&x, &g, &beta, &r)
            });
            assert!((d - grads.gamma[c] as f64).abs() < 2e-3, "gamma[{c}]");
            let d = numeric(&|e| {
                let mut b = beta.clone();
                b[c] += e;
                loss(&x, &gamma, &b, &r)
            });
            assert!((d - grads.beta[c] as f64).abs() < 2e-3, "beta[{c}]");
        }
    }
}
