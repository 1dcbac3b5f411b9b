//! The Laplace (Gauss–Newton) posterior of the fitted weights at the optimum, and the per-vertex
//! standard deviation it gives along the estimate's normals (issue #32).
//!
//! At the end of a fit the pairs `(x_i, y_i)` with weights `ω_i` (`W = Σ ω_i`) are those of the
//! last, point-to-point iteration, and the energy minimised is Eq. 8 in the fit's coordinates,
//!
//! `E(w, Γ) = Σ ω_i ‖x_i(w) − Γ y_i‖² / W + Σ_b (λ / r_b) Σ_k ((w_k − w̄_k) / σ_k)²`.
//!
//! Read as a negative log posterior with the pairs' residuals independent Gaussian of variance
//! `σ²` per coordinate, `E` is `−log p` times the temperature `2σ² / W`, so
//!
//! `Σ = (σ² / W) · S⁻¹`, `S = Σ ω̃_i [P_i D_i]ᵀ [P_i D_i] + diag(λ / (r_b σ_k²), 0)`
//!
//! where `S` is half the Gauss–Newton Hessian of `E` in the free weight columns and the seven
//! similarity parameters of the joint step (`joint.rs`, `quadratic.rs`: `P_i` the exact Jacobian
//! of `x_i` — for the MLM the core contracted with the other block's fitted weights — and `D_i`
//! the pose columns). The pose is marginalised by taking the weights' block of `S⁻¹` (the
//! inverse of the Schur complement). `S⁻¹` is the pseudo-inverse over its non-null eigenvalues:
//! without a prior the bilinear model has exact null directions, which carry no information.
//!
//! `σ` is estimated robustly from the residual distances `d_i = ‖y_i − x_i‖` at the optimum:
//! at a converged closest-point state the residuals lie along the normals, `d_i = |N(0, σ²)|`,
//! and `σ = 1.4826 · median d_i` (the MAD of a zero-median signed residual), so the tails of
//! surface noise (hair, holes, stray points that survived pruning) do not inflate it.
//!
//! A skull says nothing about the soft tissue (the fit holds the MLM's `w_fstt` at its mean):
//! its posterior is the FSTT prior of the model, the FSTT-PCA coordinates `c_fstt ~ N(0, I)`
//! mapped to weights by the design map `w_fstt(c)` (DESIGN.md "Model parameters"),
//! independent of the skull block. Using `w_sd_fstt` instead would double it: the training
//! design sits at ±2 σ.
//!
//! Per vertex `v` of the estimate, with unit normal `n_v` and the rows `J_v` (`3 × r`) of the
//! Jacobian of `X` at the fitted weights, `σ_v² = n_vᵀ J_v Σ_w J_vᵀ n_v` (model frame, mm);
//! the variance the model cannot express (`residual_v`, `cranio build --calibrate`) is added by
//! the caller.

use super::blocks::BlockModel;
use super::quadratic::{BlockColumns, VertexQuadratic};
use super::weights::{BlockPrior, Pairs};
use super::FitError;
use crate::mesh::TriMesh;
use crate::rng::Rng;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use glam::DVec3;
use rayon::prelude::*;

/// `Σ_w` (row-major) and its `(block, column)` entries.
pub(crate) type Covariance = (Vec<f64>, Vec<(usize, usize)>);

/// Eigenvalues of `S` at most this fraction of the largest are null directions.
const NULL_EIGENVALUE: f64 = 1e-12;
/// `σ / median |N(0, σ²)|`.
const MAD_SCALE: f64 = 1.482_602_218_505_602;
/// Vertices per chunk of the per-vertex variances (the Jacobian rows of one chunk in memory).
const VERTEX_CHUNK: usize = 2048;

/// The Laplace posterior of a fit's weights (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct Posterior {
    /// The weight entries `Σ_w` is over, as `(block, column)`: block 0 is `w_skull` (MLM) or
    /// `w` (LM), block 1 `w_fstt`. Other columns are fixed at their prior mean.
    pub columns: Vec<(usize, usize)>,
    /// `Σ_w` (`columns.len()²`, row-major), the pose marginalised.
    pub covariance: Vec<f64>,
    /// Robust residual scale `σ` (model frame, mm).
    pub noise_sigma_mm: f64,
    /// Pairs of the last iteration.
    pub pairs: usize,
    /// Whether the `w_fstt` entries are the FSTT prior (a skull fit, module docs).
    pub is_fstt_prior: bool,
    /// `sqrt(n_vᵀ J_v Σ_w J_vᵀ n_v)` per skin vertex and per skull vertex of the estimate (model
    /// frame, mm; without the calibrated residual variance).
    pub skin_sigma_mm: Vec<f64>,
    pub skull_sigma_mm: Vec<f64>,
    /// Time spent on the posterior (part of the fit's `seconds`).
    pub seconds: f64,
}

impl Posterior {
    /// `L` with `L Lᵀ = Σ_w` (`n × n`; the eigenvectors scaled by the square roots of the
    /// non-negative eigenvalues).
    fn factor(&self) -> Mat<f64> {
        let n = self.columns.len();
        let sigma = Mat::<f64>::from_fn(n, n, |i, j| self.covariance[i * n + j]);
        symmetric_square_root(&sigma)
    }

    /// `count` draws `w = ŵ + L z`, `z ~ N(0, I)`, of the weight blocks `weights` (the fitted
    /// `[w_skull, w_fstt]` or `[w]`).
    ///
    /// # Panics
    /// If `weights` does not have the blocks and columns of [`Posterior::columns`].
    #[track_caller]
    pub fn sample_weights(
        &self,
        weights: &[Vec<f64>],
        count: usize,
        rng: &mut Rng,
    ) -> Vec<Vec<Vec<f64>>> {
        assert!(
            self.columns
                .iter()
                .all(|&(b, k)| b < weights.len() && k < weights[b].len()),
            "the posterior's columns within the weights"
        );
        let n = self.columns.len();
        let factor = self.factor();
        (0..count)
            .map(|_| {
                let z: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
                let mut w = weights.to_vec();
                for (i, &(b, k)) in self.columns.iter().enumerate() {
                    w[b][k] += (0..n).map(|j| factor[(i, j)] * z[j]).sum::<f64>();
                }
                w
            })
            .collect()
    }
}

/// The one-line warning every output of the posterior σ carries (decisions D21): it is the
/// fit's posterior alone, not calibrated against held-out errors.
pub const UNCALIBRATED_WARNING: &str = "sigma_mm is the fit's posterior alone, not yet \
    calibrated against held-out errors (docs/decisions.md D21): it is far narrower than the \
    error; do not read it as a confidence band";

impl super::Fit {
    /// `count` draws of the estimate from the fit's posterior, seeded by `seed`: for each, the
    /// `#V_skin + #V_skull` positions (skin first) of Eq. 5 (Eq. 9 for a linear fit) at weights
    /// drawn by [`Posterior::sample_weights`], mapped into the scan's frame by
    /// `scan_from_model`.
    ///
    /// # Errors
    /// [`FitError::NoPosterior`] when the fit ran without [`super::FitOptions::posterior`],
    /// [`FitError::NoLinearModel`] for a linear fit of a model without its linear part.
    pub fn posterior_draws(
        &self,
        model: &crate::model::CranioModel,
        count: usize,
        seed: u64,
    ) -> Result<Vec<Vec<DVec3>>, FitError> {
        let posterior = self.posterior.as_ref().ok_or(FitError::NoPosterior)?;
        let blocks = match &self.weights {
            super::FitWeights::Multilinear { skull, fstt } => vec![skull.clone(), fstt.clone()],
            super::FitWeights::Linear(w) => vec![w.clone()],
        };
        let linear = match &self.weights {
            super::FitWeights::Linear(_) => {
                Some(model.linear.as_ref().ok_or(FitError::NoLinearModel)?)
            }
            super::FitWeights::Multilinear { .. } => None,
        };
        let draws = posterior.sample_weights(&blocks, count, &mut Rng::new(seed));
        Ok(draws
            .iter()
            .map(|w| {
                let x = match linear {
                    Some(lm) => lm.evaluate(&w[0]),
                    None => model.multilinear.evaluate(&w[0], &w[1]),
                };
                x.chunks_exact(3)
                    .map(|p| {
                        let p = DVec3::new(p[0].into(), p[1].into(), p[2].into());
                        self.scan_from_model.apply(p)
                    })
                    .collect()
            })
            .collect())
    }
}

/// `L = U diag(√max(s, 0))` for the symmetric `a = U diag(s) Uᵀ`.
fn symmetric_square_root(a: &Mat<f64>) -> Mat<f64> {
    let n = a.nrows();
    let Ok(eigen) = a.self_adjoint_eigen(faer::Side::Lower) else {
        return Mat::zeros(n, n);
    };
    let (values, vectors) = (eigen.S().column_vector(), eigen.U());
    Mat::from_fn(n, n, |i, j| vectors[(i, j)] * values[j].max(0.0).sqrt())
}

/// `σ = 1.4826 · median ‖y_i − x_i‖` over the pairs at part coordinates `x` (module docs).
pub(crate) fn robust_noise_sigma(pairs: &Pairs, x: &[f64]) -> f64 {
    let points = pairs.model_points(x);
    let mut distances: Vec<f64> = points
        .iter()
        .zip(&pairs.targets)
        .map(|(p, y)| p.distance(*y))
        .collect();
    if distances.is_empty() {
        return 0.0;
    }
    let middle = distances.len() / 2;
    let (_, median, _) = distances.select_nth_unstable_by(middle, f64::total_cmp);
    MAD_SCALE * *median
}

/// What [`weight_covariance`] reads, all at the fitted parameters.
pub(crate) struct AtOptimum<'a> {
    pub pairs: &'a Pairs,
    pub quadratic: &'a VertexQuadratic,
    /// Part coordinates (`3 n_part`).
    pub x: &'a [f64],
    /// `J_b` on the part rows for every block.
    pub jacobians: &'a [Vec<f64>],
    pub priors: &'a [BlockPrior],
    /// Whether the similarity is a parameter of the fit (else the pose is known).
    pub has_pose: bool,
}

/// The free columns `(block, column)` of `priors`, in system order.
fn free_columns(priors: &[BlockPrior]) -> Vec<(usize, usize)> {
    priors
        .iter()
        .enumerate()
        .flat_map(|(b, p)| {
            (0..p.mean.len())
                .filter(|&k| p.is_free[k])
                .map(move |k| (b, k))
        })
        .collect()
}

/// `S` of the module docs: the free weight columns, then the seven pose parameters (when
/// `has_pose`), and those columns.
pub(crate) fn half_hessian(input: &AtOptimum<'_>) -> (Mat<f64>, Vec<(usize, usize)>) {
    let columns = free_columns(input.priors);
    let free: Vec<Vec<usize>> = input
        .priors
        .iter()
        .enumerate()
        .map(|(b, _)| {
            columns
                .iter()
                .filter(|(block, _)| *block == b)
                .map(|&(_, k)| k)
                .collect()
        })
        .collect();
    let blocks: Vec<BlockColumns<'_>> = input
        .jacobians
        .iter()
        .zip(input.priors)
        .zip(&free)
        .map(|((jacobian, prior), columns)| BlockColumns {
            jacobian,
            rank: prior.mean.len(),
            columns,
        })
        .collect();
    let pairs = input.pairs;
    let center = pairs.target_centroid();
    let (mut system, _) =
        input
            .quadratic
            .normal_equations(pairs, input.x, &blocks, input.has_pose.then_some(center));
    for (i, &(b, k)) in columns.iter().enumerate() {
        let prior = &input.priors[b];
        system[(i, i)] += prior.weight / (prior.spread[k] * prior.spread[k]);
    }
    (system, columns)
}

/// `Σ_w = (σ² / W)` times the weights' block of the pseudo-inverse of `S` (module docs), over
/// the returned columns.
///
/// # Errors
/// [`FitError::Singular`] when the eigen-decomposition of `S` fails or `S` is zero.
pub(crate) fn weight_covariance(
    input: &AtOptimum<'_>,
    noise_sigma: f64,
) -> Result<Covariance, FitError> {
    let (system, columns) = half_hessian(input);
    let n_w = columns.len();
    let total: f64 = input
        .pairs
        .weights
        .iter()
        .sum::<f64>()
        .max(f64::MIN_POSITIVE);
    let inverse = pseudo_inverse(&system)?;
    let scale = noise_sigma * noise_sigma / total;
    let mut covariance = vec![0.0; n_w * n_w];
    for i in 0..n_w {
        for j in 0..n_w {
            covariance[i * n_w + j] = scale * 0.5 * (inverse[(i, j)] + inverse[(j, i)]);
        }
    }
    Ok((covariance, columns))
}

/// The pseudo-inverse of the symmetric positive semi-definite `a` (eigenvalues at most
/// `NULL_EIGENVALUE` · the largest count as zero).
fn pseudo_inverse(a: &Mat<f64>) -> Result<Mat<f64>, FitError> {
    let n = a.nrows();
    let eigen = a
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| FitError::Singular)?;
    let (values, vectors) = (eigen.S().column_vector(), eigen.U());
    let largest = (0..n).map(|j| values[j]).fold(0.0f64, f64::max);
    if !(largest > 0.0 && largest.is_finite()) {
        return Err(FitError::Singular);
    }
    let scaled = Mat::<f64>::from_fn(n, n, |i, j| {
        if values[j] > NULL_EIGENVALUE * largest {
            vectors[(i, j)] / values[j]
        } else {
            0.0
        }
    });
    let mut out = Mat::<f64>::zeros(n, n);
    matmul(
        out.as_mut(),
        Accum::Replace,
        scaled.as_ref(),
        vectors.transpose(),
        1.0,
        Par::Seq,
    );
    Ok(out)
}

/// `Σ_w` extended by the FSTT prior for a skull fit (module docs): the FSTT columns with a
/// positive design spread get `Cov = B Bᵀ`, `B` the columns of the design map `w_fstt(c)`,
/// independent of the skull columns.
pub(crate) fn with_fstt_prior(
    mlm: &crate::multilinear::MultilinearModel,
    covariance: Vec<f64>,
    columns: Vec<(usize, usize)>,
    fixed_spread: f64,
) -> Covariance {
    let prior = BlockPrior::new(
        mlm.w_mean_fstt.clone(),
        mlm.w_sd_fstt.clone(),
        1.0,
        fixed_spread,
    );
    let fstt: Vec<usize> = (0..mlm.r_fstt).filter(|&k| prior.is_free[k]).collect();
    let Ok(mean) = mlm.weights_fstt(&[]) else {
        return (covariance, columns);
    };
    // The design map's columns, one per FSTT coordinate it accepts.
    let mut design: Vec<Vec<f64>> = Vec::new();
    for j in 0..mlm.r_fstt {
        let mut c = vec![0.0; j + 1];
        c[j] = 1.0;
        let Ok(w) = mlm.weights_fstt(&c) else {
            break;
        };
        design.push(w.iter().zip(&mean).map(|(w, m)| w - m).collect());
    }
    let n_old = columns.len();
    let n = n_old + fstt.len();
    let mut out = vec![0.0; n * n];
    for i in 0..n_old {
        out[i * n..i * n + n_old].copy_from_slice(&covariance[i * n_old..(i + 1) * n_old]);
    }
    for (a, &ka) in fstt.iter().enumerate() {
        for (b, &kb) in fstt.iter().enumerate() {
            out[(n_old + a) * n + n_old + b] = design.iter().map(|d| d[ka] * d[kb]).sum();
        }
    }
    let mut columns = columns;
    columns.extend(fstt.iter().map(|&k| (1, k)));
    (out, columns)
}

/// `sqrt(n_vᵀ J_v Σ_w J_vᵀ n_v)` for every vertex of `X` (skin then skull, `normals` one per
/// vertex, model frame) at `weights`, the Jacobian rows read chunk by chunk (one pass over the
/// model).
pub(crate) fn vertex_sigmas(
    model: &dyn BlockModel,
    weights: &[Vec<f64>],
    normals: &[DVec3],
    covariance: &[f64],
    columns: &[(usize, usize)],
) -> Vec<f64> {
    let n = columns.len();
    if n == 0 {
        return vec![0.0; normals.len()];
    }
    let sigma = Mat::<f64>::from_fn(n, n, |i, j| covariance[i * n + j]);
    let factor = symmetric_square_root(&sigma);
    let ranks: Vec<usize> = weights.iter().map(Vec::len).collect();
    let chunks: Vec<Vec<f64>> = (0..normals.len())
        .step_by(VERTEX_CHUNK)
        .map(|first| {
            let last = (first + VERTEX_CHUNK).min(normals.len());
            let jacobians = model.jacobians(weights, 3 * first..3 * last);
            // G (vertices × n): nᵀ J_v over the covariance's columns.
            let g = Mat::<f64>::from_fn(last - first, n, |v, i| {
                let (b, k) = columns[i];
                let r = ranks[b];
                let normal = normals[first + v];
                (0..3)
                    .map(|c| normal[c] * jacobians[b][(3 * v + c) * r + k])
                    .sum()
            });
            let mut projected = Mat::<f64>::zeros(last - first, n);
            matmul(
                projected.as_mut(),
                Accum::Replace,
                g.as_ref(),
                factor.as_ref(),
                1.0,
                Par::rayon(0),
            );
            (0..last - first)
                .into_par_iter()
                .map(|v| {
                    (0..n)
                        .map(|i| projected[(v, i)].powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .collect()
        })
        .collect();
    chunks.concat()
}

/// Unit vertex normals of the skin and the skull of `X` (model frame `positions`, skin first).
pub(crate) fn model_normals(
    positions: &[DVec3],
    n_skin: usize,
    skin_faces: &[[u32; 3]],
    skull_faces: &[[u32; 3]],
) -> Vec<DVec3> {
    let skin = TriMesh::new(positions[..n_skin].to_vec(), skin_faces.to_vec());
    let skull = TriMesh::new(positions[n_skin..].to_vec(), skull_faces.to_vec());
    let mut normals = skin.vertex_normals();
    normals.extend(skull.vertex_normals());
    normals
}

#[cfg(test)]
#[path = "tests_posterior.rs"]
mod tests;
