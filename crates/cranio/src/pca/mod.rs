//! PCA shape models of registered meshes and FSTT radii (§3 of the paper): skull vertices, head
//! vertices, FSTT radii. Few samples of high dimension, so the eigen-decomposition is of the
//! `n × n` Gram matrix of the centred samples, not of the `d × d` covariance.
//!
//! Entry points: [`Pca`] (`fit`, `instance`, `coordinates`).

use faer::Mat;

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
