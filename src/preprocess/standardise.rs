use super::PlanarImage;
use multiversion::multiversion;
use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Channel statistics whose shapes or values cannot standardise an input.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum StatsError {
    #[error("channel statistics disagree on the channel count: mean {mean}, std {std}, eigenvalues {eigenvalues}")]
    ChannelCounts {
        mean: usize,
        std: usize,
        eigenvalues: usize,
    },
    #[error("PCA eigenvectors must be {channels}x{channels}")]
    Eigenvectors { channels: usize },
    #[error("channel statistics hold a non-finite mean or a non-positive std")]
    Values,
}

/// Per-channel mean and standard deviation of a training set, and the principal components of its
/// standardised channels (for Fancy-PCA lighting). Kept with a model so inference standardises
/// exactly as training did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelStats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    /// Eigenvalues of the standardised channels' covariance, largest first.
    pub pca_eigenvalues: Vec<f32>,
    /// The matching eigenvectors, one per row.
    pub pca_eigenvectors: Vec<Vec<f32>>,
}

/// Running sums for [`ChannelStats`], fed one image at a time.
#[derive(Debug, Clone)]
pub struct StatsAccumulator {
    channels: usize,
    count: f64,
    sum: Vec<f64>,
    cross: DMatrix<f64>,
}

impl StatsAccumulator {
    pub fn new(channels: usize) -> Self {
        Self {
            channels,
            count: 0.0,
            sum: vec![0.0; channels],
            cross: DMatrix::zeros(channels, channels),
        }
    }

    /// Adds every pixel of `image` (which must have this accumulator's channel count).
    pub fn add(&mut self, image: &PlanarImage) {
        assert_eq!(image.channels, self.channels, "channel count");
        let n = image.width * image.height;
        let mut px = vec![0.0f64; self.channels];
        for i in 0..n {
            for (c, v) in px.iter_mut().enumerate() {
                *v = f64::from(image.data[c * n + i]);
            }
            if px.iter().any(|v| !v.is_finite()) {
                continue;
            }
            self.count += 1.0;
            for a in 0..self.channels {
                self.sum[a] += px[a];
                for b in a..self.channels {
                    self.cross[(a, b)] += px[a] * px[b];
                }
            }
        }
    }

    /// The statistics; a channel that never varies gets standard deviation 1 so it passes unscaled.
    pub fn finish(&self) -> ChannelStats {
        let k = self.channels;
        let n = self.count.max(1.0);
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let mut cov = DMatrix::zeros(k, k);
        for a in 0..k {
            for b in a..k {
                let v = self.cross[(a, b)] / n - mean[a] * mean[b];
                cov[(a, b)] = v;
                cov[(b, a)] = v;
            }
        }
        let std: Vec<f64> = (0..k)
            .map(|c| {
                let s = cov[(c, c)].max(0.0).sqrt();
                if s > 1e-8 {
                    s
                } else {
                    1.0
                }
            })
            .collect();
        let corr = DMatrix::from_fn(k, k, |a, b| cov[(a, b)] / (std[a] * std[b]));
        let eig = SymmetricEigen::new(corr);
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        ChannelStats {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: std.iter().map(|&s| s as f32).collect(),
            pca_eigenvalues: order
                .iter()
                .map(|&i| eig.eigenvalues[i].max(0.0) as f32)
                .collect(),
            pca_eigenvectors: order
                .iter()
                .map(|&i| {
                    eig.eigenvectors
                        .column(i)
                        .iter()
                        .map(|&v| v as f32)
                        .collect()
                })
                .collect(),
        }
    }
}

impl ChannelStats {
    /// Statistics of a set of images.
    pub fn from_images<'a>(
        images: impl IntoIterator<Item = &'a PlanarImage>,
        channels: usize,
    ) -> Self {
        let mut acc = StatsAccumulator::new(channels);
        images.into_iter().for_each(|i| acc.add(i));
        acc.finish()
    }

    /// No-op statistics (mean 0, std 1, no principal components worth a shift).
    pub fn identity(channels: usize) -> Self {
        Self {
            mean: vec![0.0; channels],
            std: vec![1.0; channels],
            pca_eigenvalues: vec![0.0; channels],
            pca_eigenvectors: (0..channels)
                .map(|i| (0..channels).map(|j| f32::from(u8::from(i == j))).collect())
                .collect(),
        }
    }

    pub fn channels(&self) -> usize {
        self.mean.len()
    }

    /// Checks the shapes and values, as read from a file.
    pub fn validate(&self) -> Result<(), StatsError> {
        let k = self.mean.len();
        if k == 0 || self.std.len() != k || self.pca_eigenvalues.len() != k {
            return Err(StatsError::ChannelCounts {
                mean: k,
                std: self.std.len(),
                eigenvalues: self.pca_eigenvalues.len(),
            });
        }
        if self.pca_eigenvectors.len() != k || self.pca_eigenvectors.iter().any(|v| v.len() != k) {
            return Err(StatsError::Eigenvectors { channels: k });
        }
        if self.std.iter().any(|s| !(s.is_finite() && *s > 0.0))
            || self.mean.iter().any(|m| !m.is_finite())
        {
            return Err(StatsError::Values);
        }
        Ok(())
    }

    /// Standardises `image` in place: `(x - mean) / std` per channel.
    pub fn standardise(&self, image: &mut PlanarImage) {
        for c in 0..image.channels.min(self.channels()) {
            standardise_plane(image.plane_mut(c), self.mean[c], self.std[c]);
        }
    }

    /// Fancy-PCA lighting (Krizhevsky et al.): adds `sum_i alpha_i * lambda_i * p_i` to every pixel
    /// of standardised `image`, one `alpha` per principal component.
    pub fn add_pca_lighting(&self, image: &mut PlanarImage, alphas: &[f32]) {
        let k = self.channels().min(image.channels);
        let mut shift = vec![0.0f32; k];
        for (i, &a) in alphas.iter().enumerate().take(self.pca_eigenvalues.len()) {
            for (c, s) in shift.iter_mut().enumerate() {
                *s += a * self.pca_eigenvalues[i] * self.pca_eigenvectors[i][c];
            }
        }
        for (c, s) in shift.iter().enumerate() {
            image.plane_mut(c).iter_mut().for_each(|v| *v += s);
        }
    }
}

/// `(x - mean) / std` over one plane, as a multiply by `1 / std` (within an ulp of dividing,
/// several times faster), compiled also for AVX2 and AVX-512 (picked at run time).
#[multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn standardise_plane(plane: &mut [f32], mean: f32, std: f32) {
    let inv = 1.0 / std;
    plane.iter_mut().for_each(|v| *v = (*v - mean) * inv);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardised_training_set_has_zero_mean_unit_std() {
        let mut img = PlanarImage::zeros(2, 10, 10);
        for i in 0..100 {
            img.data[i] = i as f32;
            img.data[100 + i] = 5.0 - 2.0 * i as f32;
        }
        let stats = ChannelStats::from_images([&img], 2);
        stats.validate().unwrap();
        let mut s = img.clone();
        stats.standardise(&mut s);
        for c in 0..2 {
            let p = s.plane(c);
            let mean: f32 = p.iter().sum::<f32>() / 100.0;
            let var: f32 = p.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 100.0;
            assert!(mean.abs() < 1e-4 && (var - 1.0).abs() < 1e-3);
        }
        // Perfectly anti-correlated channels: one component carries everything.
        assert!((stats.pca_eigenvalues[0] - 2.0).abs() < 1e-4);
        assert!(stats.pca_eigenvalues[1].abs() < 1e-4);
    }

    #[test]
    fn validation_rejects_bad_shapes() {
        let mut s = ChannelStats::identity(7);
        assert!(s.validate().is_ok());
        s.std[3] = 0.0;
        assert!(s.validate().is_err());
        let mut s = ChannelStats::identity(7);
        s.mean.pop();
        assert!(s.validate().is_err());
    }
}
