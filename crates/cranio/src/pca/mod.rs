//! PCA shape models of registered meshes and FSTT radii (§3 of the paper): skull vertices, head
//! vertices, FSTT radii. Few samples of high dimension, so the eigen-decomposition is of the
//! `n × n` Gram matrix of the centred samples, not of the `d × d` covariance.
//!
//! Entry points: [`Pca`] (`fit`, `instance`, `coordinates`), [`PcaOptions`], [`PcaError`].

use faer::Mat;
use rayon::prelude::*;

#[cfg(test)]
mod tests;

/// A PCA model: `x(c) = mean + Σ_k c_k √λ_k u_k` with `c` in σ units.
#[derive(Clone, Debug, PartialEq)]
pub struct Pca {
    /// `d` values.
    pub mean: Vec<f64>,
    /// `d × k`, orthonormal columns `u_k`.
    pub basis: Mat<f64>,
    /// `k` eigenvalues `λ_k` (variances), descending.
    pub variances: Vec<f64>,
}

impl Pca {
    /// Number of modes `k`.
    pub fn modes(&self) -> usize {
        self.variances.len()
    }

    /// `mean + Σ_k c_k √λ_k u_k`; `c` may be shorter than `k` (missing coordinates are 0).
    ///
    /// # Panics
    /// If `c` is longer than `k`.
    #[track_caller]
    pub fn instance(&self, c: &[f64]) -> Vec<f64> {
        assert!(c.len() <= self.modes(), "at most one coordinate per mode");
        let mut x = self.mean.clone();
        for (k, &ck) in c.iter().enumerate() {
            let scale = ck * self.variances[k].sqrt();
            if scale != 0.0 {
                x.iter_mut()
                    .enumerate()
                    .for_each(|(i, xi)| *xi += scale * self.basis[(i, k)]);
            }
        }
        x
    }
}

/// Why a PCA model could not be fitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PcaError {
    #[error("no samples")]
    NoSamples,
    #[error("sample {sample} has {len} values, sample 0 has {expected}")]
    LengthMismatch {
        sample: usize,
        len: usize,
        expected: usize,
    },
    #[error("sample {sample} has a non-finite value")]
    NonFinite { sample: usize },
    #[error("the eigen-decomposition of the Gram matrix did not converge")]
    Eigen,
}

/// Options of [`Pca::fit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PcaOptions {
    /// Keep at most this many modes (`usize::MAX`: all).
    pub max_modes: usize,
    /// Modes whose eigenvalue is at most this fraction of the largest are dropped (near-zero
    /// variance: the rank of `n` centred samples is at most `n − 1`).
    pub relative_tolerance: f64,
}

impl Default for PcaOptions {
    fn default() -> Self {
        Self {
            max_modes: usize::MAX,
            relative_tolerance: 1e-10,
        }
    }
}

impl Pca {
    /// PCA of `n` samples of `d` values each, through the `n × n` Gram matrix of the centred
    /// samples: with `Xc` (`d × n`) the centred samples, `G = Xcᵀ Xc = V diag(μ) Vᵀ`, the modes are
    /// `u_k = Xc v_k / √μ_k` (orthonormal) with variances `λ_k = μ_k / (n − 1)` (sample covariance),
    /// sorted descending; modes with `μ_k ≤ tol · μ_max` are dropped. Each mode's sign is fixed so
    /// that its entry of largest magnitude is positive. Deterministic (fixed-order sums).
    ///
    /// # Errors
    /// [`PcaError`] for no samples, unequal lengths, non-finite values, or a failed eigen-solve.
    pub fn fit(samples: &[Vec<f64>], options: &PcaOptions) -> Result<Pca, PcaError> {
        let n = samples.len();
        let Some(first) = samples.first() else {
            return Err(PcaError::NoSamples);
        };
        let d = first.len();
        for (sample, x) in samples.iter().enumerate() {
            if x.len() != d {
                return Err(PcaError::LengthMismatch {
                    sample,
                    len: x.len(),
                    expected: d,
                });
            }
            if x.iter().any(|v| !v.is_finite()) {
                return Err(PcaError::NonFinite { sample });
            }
        }
        let mean: Vec<f64> = (0..d)
            .into_par_iter()
            .map(|i| samples.iter().map(|x| x[i]).sum::<f64>() / n as f64)
            .collect();
        let centred: Vec<Vec<f64>> = samples
            .par_iter()
            .map(|x| x.iter().zip(&mean).map(|(v, m)| v - m).collect())
            .collect();
        let pairs: Vec<(usize, usize)> =
            (0..n).flat_map(|i| (0..=i).map(move |j| (i, j))).collect();
        let dots: Vec<f64> = pairs
            .par_iter()
            .map(|&(i, j)| centred[i].iter().zip(&centred[j]).map(|(a, b)| a * b).sum())
            .collect();
        let mut gram = Mat::<f64>::zeros(n, n);
        for (&(i, j), &g) in pairs.iter().zip(&dots) {
            gram[(i, j)] = g;
            gram[(j, i)] = g;
        }
        let eigen = gram
            .self_adjoint_eigen(faer::Side::Lower)
            .map_err(|_| PcaError::Eigen)?;
        let (values, vectors) = (eigen.S(), eigen.U());
        let largest = (0..n).map(|k| values[k]).fold(0.0, f64::max);
        // faer sorts ascending: walk from the top.
        let kept: Vec<usize> = (0..n)
            .rev()
            .filter(|&k| values[k] > options.relative_tolerance * largest && values[k] > 0.0)
            .take(options.max_modes)
            .collect();
        let denominator = (n.max(2) - 1) as f64;
        let columns: Vec<Vec<f64>> = kept
            .par_iter()
            .map(|&k| {
                let scale = 1.0 / values[k].sqrt();
                let mut u: Vec<f64> = (0..d)
                    .map(|r| (0..n).map(|i| vectors[(i, k)] * centred[i][r]).sum::<f64>() * scale)
                    .collect();
                let peak = u
                    .iter()
                    .copied()
                    .fold(0.0f64, |a, v| if v.abs() > a.abs() { v } else { a });
                if peak < 0.0 {
                    u.iter_mut().for_each(|v| *v = -*v);
                }
                u
            })
            .collect();
        let basis = Mat::from_fn(d, kept.len(), |r, k| columns[k][r]);
        let variances = kept.iter().map(|&k| values[k] / denominator).collect();
        Ok(Pca {
            mean,
            basis,
            variances,
        })
    }

    /// Dimension `d` of a sample.
    pub fn dimension(&self) -> usize {
        self.mean.len()
    }

    /// PCA coordinates of `x` in σ units: `c_k = u_kᵀ (x − mean) / √λ_k` (`k` values); the
    /// inverse of [`Pca::instance`] on the model's span.
    ///
    /// # Panics
    /// If `x` is not `d` long.
    #[track_caller]
    pub fn coordinates(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.dimension(), "one value per model dimension");
        (0..self.modes())
            .map(|k| {
                let dot: f64 = x
                    .iter()
                    .zip(&self.mean)
                    .enumerate()
                    .map(|(i, (v, m))| (v - m) * self.basis[(i, k)])
                    .sum();
                dot / self.variances[k].sqrt()
            })
            .collect()
    }
}
