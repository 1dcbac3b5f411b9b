//! The linear model of Eq. 9 (the paper's LM baseline, §6): PCA of all combined skin/skull training
//! samples, centred on their mean, `X(w) = X̄ + U w`, with the PCA eigenvalues as prior variances.
//!
//! Entry points: [`LinearModel`] ([`LinearModel::from_data`], [`LinearModel::evaluate`]).
//!
//! Construction (§6 "Generating and Fitting a Linear Model"): the `n = d_skull·d_fstt + 1`
//! samples of a [`DataTensor`] (all training samples plus the mean/mean sample `X̄_data`) are
//! centred on their mean `X̄`; with `Xc` (`d_vert × n`) the centred samples, the `n × n` Gram
//! matrix `G = Xcᵀ Xc = V diag(μ) Vᵀ` is accumulated over chunks of coordinates (f32 → f64 per
//! chunk, faer matmul), and the modes are `u_k = Xc v_k / √μ_k` with variances `μ_k / (n − 1)`.
//! The paper keeps `d = d_skull + d_fstt` modes; the number kept is capped by the rank.

use crate::multilinear::{DataTensor, ModelError};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par, Side};

/// Coordinates per chunk of the Gram accumulation (a chunk is `CHUNK_COORDS × n` f64).
const CHUNK_COORDS: usize = 2048;

/// Eigenvalues at most this fraction of the largest count as zero (rank cut-off).
const RANK_TOLERANCE: f64 = 1e-10;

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
    /// Eq. 9 model of all samples of `data` and its mean sample (see the module doc), keeping
    /// `modes` modes (at most the rank of the centred samples). Each mode's sign is fixed so that
    /// its entry of largest magnitude is positive. Deterministic for a given thread count.
    ///
    /// # Errors
    /// [`ModelError::InvalidOption`] for `modes == 0`, [`ModelError::Empty`] for no vertices or
    /// samples, [`ModelError::ShapeMismatch`] if `mean`/`samples` do not match the shape fields,
    /// [`ModelError::NonFinite`], [`ModelError::Decomposition`].
    pub fn from_data(data: &DataTensor, modes: usize) -> Result<LinearModel, ModelError> {
        if modes == 0 {
            return Err(ModelError::InvalidOption(
                "the linear model needs at least one mode".into(),
            ));
        }
        let d_vert = data.d_vert();
        let samples = data.d_skull * data.d_fstt;
        if d_vert == 0 || samples == 0 {
            return Err(ModelError::Empty(format!(
                "data tensor {d_vert} × {} × {}",
                data.d_skull, data.d_fstt
            )));
        }
        for (what, expected, found) in [
            ("mean", d_vert, data.mean.len()),
            ("samples", d_vert * samples, data.samples.len()),
        ] {
            if expected != found {
                return Err(ModelError::ShapeMismatch {
                    what: what.into(),
                    expected,
                    found,
                });
            }
        }
        for (what, values) in [("mean", &data.mean), ("samples", &data.samples)] {
            if let Some(index) = values.iter().position(|x| !x.is_finite()) {
                return Err(ModelError::NonFinite {
                    what: what.into(),
                    index,
                });
            }
        }
        let n = samples + 1;
        let column = |j: usize| -> &[f32] {
            if j == 0 {
                &data.mean
            } else {
                &data.samples[(j - 1) * d_vert..j * d_vert]
            }
        };
        let mut mean = vec![0.0f64; d_vert];
        for j in 0..n {
            mean.iter_mut()
                .zip(column(j))
                .for_each(|(m, &x)| *m += x as f64);
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let centred_chunk = |v0: usize, len: usize| {
            Mat::from_fn(len, n, |i, j| column(j)[v0 + i] as f64 - mean[v0 + i])
        };

        let mut gram = Mat::<f64>::zeros(n, n);
        for v0 in (0..d_vert).step_by(CHUNK_COORDS) {
            let chunk = centred_chunk(v0, CHUNK_COORDS.min(d_vert - v0));
            matmul(
                gram.as_mut(),
                Accum::Add,
                chunk.transpose(),
                chunk.as_ref(),
                1.0,
                Par::rayon(0),
            );
        }
        let eigen = gram
            .self_adjoint_eigen(Side::Lower)
            .map_err(|_| ModelError::Decomposition("linear model Gram matrix"))?;
        let (values, vectors) = (eigen.S().column_vector(), eigen.U());
        let largest = (0..n).map(|k| values[k]).fold(0.0f64, f64::max);
        // faer sorts ascending: walk from the top.
        let kept: Vec<usize> = (0..n)
            .rev()
            .filter(|&k| values[k] > RANK_TOLERANCE * largest && values[k] > 0.0)
            .take(modes)
            .collect();
        let d = kept.len();
        if d == 0 {
            return Err(ModelError::Empty("the samples do not vary (rank 0)".into()));
        }
        // V_k diag(1/√μ_k): n × d.
        let projection = Mat::from_fn(n, d, |i, k| vectors[(i, kept[k])] / values[kept[k]].sqrt());
        let mut basis = vec![0.0f32; d_vert * d];
        let mut block = Mat::<f64>::zeros(CHUNK_COORDS, d);
        for v0 in (0..d_vert).step_by(CHUNK_COORDS) {
            let len = CHUNK_COORDS.min(d_vert - v0);
            let chunk = centred_chunk(v0, len);
            matmul(
                block.as_mut().subrows_mut(0, len),
                Accum::Replace,
                chunk.as_ref(),
                projection.as_ref(),
                1.0,
                Par::rayon(0),
            );
            for k in 0..d {
                basis[k * d_vert + v0..k * d_vert + v0 + len]
                    .iter_mut()
                    .zip(block.col(k).iter())
                    .for_each(|(b, &u)| *b = u as f32);
            }
        }
        for column in basis.chunks_exact_mut(d_vert) {
            let peak = column
                .iter()
                .copied()
                .fold(0.0f32, |a, v| if v.abs() > a.abs() { v } else { a });
            if peak < 0.0 {
                column.iter_mut().for_each(|v| *v = -*v);
            }
        }
        let denominator = (n - 1) as f64;
        Ok(LinearModel {
            n_skin: data.n_skin,
            n_skull: data.n_skull,
            mean: mean.iter().map(|&m| m as f32).collect(),
            basis,
            variances: kept.iter().map(|&k| values[k] / denominator).collect(),
        })
    }

    /// The weights of `x` (`d_vert` values): `w = Uᵀ (x − X̄)`, the least-squares inverse of
    /// [`Self::evaluate`] (the basis is orthonormal).
    ///
    /// # Panics
    /// If `x` is not `d_vert` long.
    #[track_caller]
    pub fn project(&self, x: &[f32]) -> Vec<f64> {
        let d = self.d_vert();
        assert_eq!(x.len(), d, "one value per coordinate");
        self.basis
            .chunks_exact(d)
            .map(|column| {
                column
                    .iter()
                    .zip(x.iter().zip(&self.mean))
                    .map(|(&u, (&xi, &m))| u as f64 * (xi as f64 - m as f64))
                    .sum()
            })
            .collect()
    }

    /// The model restricted to `vertices` (indices into skin-then-skull, any order), as a
    /// skin-only model of `vertices.len()` vertices with the same modes and variances.
    ///
    /// # Panics
    /// If a vertex is out of range.
    #[track_caller]
    pub fn select_vertices(&self, vertices: &[usize]) -> LinearModel {
        let (d, k) = (self.d_vert(), self.modes());
        assert!(vertices.iter().all(|&v| 3 * v < d), "vertex out of range");
        let rows = || vertices.iter().flat_map(|&v| 3 * v..3 * v + 3);
        let mean = rows().map(|r| self.mean[r]).collect();
        let basis = (0..k)
            .flat_map(|c| rows().map(move |r| c * d + r))
            .map(|i| self.basis[i])
            .collect();
        LinearModel {
            n_skin: vertices.len(),
            n_skull: 0,
            mean,
            basis,
            variances: self.variances.clone(),
        }
    }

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::multilinear::tests::bilinear_data;

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn a_vertex_selection_evaluates_as_the_model_at_those_vertices() {
        let data = bilinear_data(5, 7, 2, 2, 0.05, 12);
        let model = LinearModel::from_data(&data, 6).unwrap();
        let w: Vec<f64> = (0..model.modes()).map(|k| 0.3 * k as f64 - 0.5).collect();
        let full = model.evaluate(&w);
        let vertices = [11usize, 0, 6, 3];
        let selected = model.select_vertices(&vertices);
        assert_eq!((selected.n_skin, selected.n_skull), (4, 0));
        let part = selected.evaluate(&w);
        for (i, &v) in vertices.iter().enumerate() {
            assert!(max_abs_diff(&part[3 * i..3 * i + 3], &full[3 * v..3 * v + 3]) < 1e-6);
        }
    }

    #[test]
    fn full_rank_model_reproduces_every_sample_and_the_mean_sample() {
        // 4 × 4 samples + the mean sample: n = 17, rank ≤ 16 (noise makes it full).
        let data = bilinear_data(5, 7, 2, 2, 0.05, 11);
        let model = LinearModel::from_data(&data, 100).unwrap();
        assert_eq!(model.modes(), 16, "capped by the rank n − 1");
        let d = data.d_vert();
        let mut all: Vec<&[f32]> = vec![&data.mean];
        for a in 0..data.d_skull {
            for b in 0..data.d_fstt {
                all.push(data.sample(a, b));
            }
        }
        // Mean of all samples.
        for v in (0..d).step_by(7) {
            let m: f64 = all.iter().map(|x| x[v] as f64).sum::<f64>() / all.len() as f64;
            assert!((model.mean[v] as f64 - m).abs() < 1e-4);
        }
        for x in all {
            let back = model.evaluate(&model.project(x));
            assert!(max_abs_diff(&back, x) < 2e-3, "{}", max_abs_diff(&back, x));
        }
        assert!(model.variances.windows(2).all(|w| w[0] >= w[1]));
    }

    #[test]
    fn basis_is_orthonormal_and_variances_are_those_of_the_projections() {
        let data = bilinear_data(4, 6, 3, 2, 0.01, 3);
        let model = LinearModel::from_data(&data, 5).unwrap();
        assert_eq!(model.modes(), 5);
        let d = model.d_vert();
        for i in 0..5 {
            for j in 0..5 {
                let dot: f64 = model.basis[i * d..(i + 1) * d]
                    .iter()
                    .zip(&model.basis[j * d..(j + 1) * d])
                    .map(|(&a, &b)| a as f64 * b as f64)
                    .sum();
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((dot - expected).abs() < 1e-5, "({i},{j}): {dot}");
            }
        }
        // λ_k = Σ_samples (u_kᵀ(x − X̄))² / (n − 1).
        let n = data.d_skull * data.d_fstt + 1;
        let mut sum = [0.0f64; 5];
        let mut add = |x: &[f32]| {
            for (s, w) in sum.iter_mut().zip(model.project(x)) {
                *s += w * w;
            }
        };
        add(&data.mean);
        for a in 0..data.d_skull {
            for b in 0..data.d_fstt {
                add(data.sample(a, b));
            }
        }
        for (s, &lambda) in sum.iter().zip(&model.variances) {
            assert!(
                (s / (n - 1) as f64 - lambda).abs() < 1e-4 * lambda,
                "{s} {lambda}"
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let data = bilinear_data(2, 3, 1, 1, 0.0, 5);
        assert!(matches!(
            LinearModel::from_data(&data, 0),
            Err(ModelError::InvalidOption(_))
        ));
        let mut short = data.clone();
        short.samples.pop();
        assert!(matches!(
            LinearModel::from_data(&short, 2),
            Err(ModelError::ShapeMismatch { .. })
        ));
        let mut nan = data.clone();
        nan.samples[4] = f32::NAN;
        assert!(matches!(
            LinearModel::from_data(&nan, 2),
            Err(ModelError::NonFinite { index: 4, .. })
        ));
        let mut constant = data.clone();
        constant.samples = constant.mean.repeat(constant.d_skull * constant.d_fstt);
        assert!(matches!(
            LinearModel::from_data(&constant, 2),
            Err(ModelError::Empty(_))
        ));
        let mut empty = data;
        empty.d_skull = 0;
        empty.samples.clear();
        assert!(matches!(
            LinearModel::from_data(&empty, 2),
            Err(ModelError::Empty(_))
        ));
    }
}
