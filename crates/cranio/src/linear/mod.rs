//! The linear model of Eq. 9 (the paper's LM baseline, §6): PCA of all combined skin/skull training
//! samples, centred on their mean, `X(w) = X̄ + U w`, with the PCA eigenvalues as prior variances.
//!
//! Entry points: [`LinearModel`] (`from_data`, `evaluate`).

/// The linear model `X(w) = X̄ + U w` (Eq. 9), same coordinate layout as the multilinear model.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearModel {
    pub n_skin: usize,
    pub n_skull: usize,
    /// `X̄`: mean of all training samples, `d_vert` values.
    pub mean: Vec<f32>,
    /// `d_vert × d` basis, column-major (column `k` contiguous), orthonormal columns.
    pub basis: Vec<f32>,
    /// `d` PCA eigenvalues (prior variances), descending.
    pub variances: Vec<f64>,
}

impl LinearModel {
    /// Number of modes `d`.
    pub fn modes(&self) -> usize {
        self.variances.len()
    }

    /// `d_vert = 3(N + M)`.
    pub fn d_vert(&self) -> usize {
        3 * (self.n_skin + self.n_skull)
    }

    /// Eq. 9.
    ///
    /// # Panics
    /// If `w` is not `d` long.
    #[track_caller]
    pub fn evaluate(&self, w: &[f64]) -> Vec<f32> {
        assert_eq!(w.len(), self.modes(), "one weight per mode");
        let d = self.d_vert();
        let mut x: Vec<f64> = self.mean.iter().map(|&m| m as f64).collect();
        for (k, &wk) in w.iter().enumerate() {
            if wk != 0.0 {
                let column = &self.basis[k * d..(k + 1) * d];
                x.iter_mut()
                    .zip(column)
                    .for_each(|(xi, &u)| *xi += wk * u as f64);
            }
        }
        x.into_iter().map(|v| v as f32).collect()
    }
}
