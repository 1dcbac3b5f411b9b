//! PCA-model fit (§4.3 "optimizing parameters of the head-PCA"; the same alternation as the model
//! fitting of §5.3, Eq. 6–8): block-coordinate descent on similarity and model weights.
//!
//! Model: `X(w) = X̄ + Σ_k w_k B_k` (`#V×3` mean `X̄`, `k` modes `B_k`, each `#V×3`), prior
//! standard deviations `σ_k`. With correspondences `(x_i(w), y_i)` (a template vertex or a
//! barycentric surface point, and a scan point mapped into the template frame) and pair weights
//! `ω_i`, each iteration minimises
//!
//! `E(w, Γ) = Σ ω_i ‖x_i(w) − Γ y_i‖² / Σ ω_i + λ · (1/k) Σ_k (w_k / σ_k)²`
//!
//! first over the similarity `Γ` (weighted Umeyama, scan → template), then over `w` (a dense
//! `k×k` linear system), so `E` never increases for fixed pairs; then `S ← S ∘ Γ⁻¹` and the
//! pairs are recomputed on `X(w)`.

use super::correspondence::{
    find_correspondences_near, target_samples, CorrespondenceHints, CorrespondenceOptions,
};
use super::icp::weighted_mean_squared;
use super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::{FitState, RegistrationError, Stage};
use crate::procrustes::{self, Similarity};
use faer::linalg::solvers::Solve;
use faer::Mat;
use glam::DVec3;

/// A linear (PCA) shape model in template topology and the template frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearShapeModel {
    /// `#V` mean positions `X̄`.
    pub mean: Vec<DVec3>,
    /// `k` modes, each `#V` displacement vectors `B_k`.
    pub modes: Vec<Vec<DVec3>>,
    /// `k` prior standard deviations `σ_k > 0`.
    pub standard_deviations: Vec<f64>,
}

impl LinearShapeModel {
    /// The model of a vertex PCA (`d = 3·#V`, coordinates interleaved): `B_k = √λ_k u_k`, so
    /// the weights are in standard deviations and every prior σ is 1.
    pub fn from_pca(pca: &crate::pca::Pca) -> Self {
        let to_points = |x: &[f64]| -> Vec<DVec3> {
            x.chunks_exact(3)
                .map(|c| DVec3::new(c[0], c[1], c[2]))
                .collect()
        };
        Self {
            mean: to_points(&pca.mean),
            modes: (0..pca.modes())
                .map(|k| {
                    let sd = pca.variances[k].sqrt();
                    let mode: Vec<f64> = pca.basis.col(k).iter().map(|b| b * sd).collect();
                    to_points(&mode)
                })
                .collect(),
            standard_deviations: vec![1.0; pca.modes()],
        }
    }

    /// `X(w) = X̄ + Σ w_k B_k`.
    ///
    /// # Panics
    /// If `weights` is not `k` long.
    #[track_caller]
    pub fn instance(&self, weights: &[f64]) -> Vec<DVec3> {
        assert_eq!(weights.len(), self.modes.len(), "one weight per mode");
        let mut x = self.mean.clone();
        for (mode, &w) in self.modes.iter().zip(weights) {
            if w != 0.0 {
                x.iter_mut().zip(mode).for_each(|(p, b)| *p += w * *b);
            }
        }
        x
    }
}

/// Options of [`fit_linear_model`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelFitOptions {
    pub iterations: usize,
    /// Regularisation weight `λ` of the Tikhonov prior.
    pub regularization: f64,
    pub correspondences: CorrespondenceOptions,
}

impl Default for ModelFitOptions {
    fn default() -> Self {
        Self {
            iterations: 10,
            regularization: 1.0,
            correspondences: CorrespondenceOptions {
                max_samples: 20_000,
                ..Default::default()
            },
        }
    }
}

/// The outcome of [`fit_linear_model`].
#[derive(Clone, Debug)]
pub struct ModelFit {
    pub weights: Vec<f64>,
    pub target_from_template: Similarity,
    /// `#V` positions `X(w)` (template frame).
    pub positions: Vec<DVec3>,
    pub rms: f64,
}

/// The point `x_i(w)` of one pair as `(corner vertices, barycentrics)`.
fn pair_points(
    surface: &TemplateSurface,
    pairs: &super::correspondence::Correspondences,
) -> Vec<([u32; 3], [f64; 3])> {
    let forward = pairs
        .forward
        .iter()
        .map(|p| ([p.vertex; 3], [1.0, 0.0, 0.0]));
    let backward = pairs
        .backward
        .iter()
        .map(|p| (surface.mesh.faces[p.triangle as usize], p.barycentric));
    forward.chain(backward).collect()
}

fn evaluate(points: &[DVec3], corners: &([u32; 3], [f64; 3])) -> DVec3 {
    let (v, b) = corners;
    b[0] * points[v[0] as usize] + b[1] * points[v[1] as usize] + b[2] * points[v[2] as usize]
}

/// Fits `model` (with the template's faces and mask from `template`) to `target` from `initial`
/// (`target_from_template`); one [`FitState`] per iteration with stage [`Stage::Model`].
///
/// # Errors
/// [`RegistrationError::ModelMismatch`], [`RegistrationError::NoCorrespondences`], a degenerate
/// similarity fit, or [`RegistrationError::ModelNotPositiveDefinite`] (a non-positive σ).
pub fn fit_linear_model(
    model: &LinearShapeModel,
    template: &TemplateSurface,
    target: &TargetSurface,
    initial: Similarity,
    options: &ModelFitOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<ModelFit, RegistrationError> {
    let n = template.mesh.vertex_count();
    if model.mean.len() != n || model.modes.iter().any(|m| m.len() != n) {
        return Err(RegistrationError::ModelMismatch {
            model: model.mean.len(),
            template: n,
        });
    }
    let k = model.modes.len();
    let lambda = options.regularization / k.max(1) as f64;
    let prior: Vec<f64> = model
        .standard_deviations
        .iter()
        .map(|s| lambda / (s * s).max(f64::MIN_POSITIVE))
        .collect();
    let regularization = |w: &[f64]| -> f64 { w.iter().zip(&prior).map(|(w, p)| p * w * w).sum() };
    let mut surface = template.clone();
    let mut weights = vec![0.0; k];
    let mut similarity = initial;
    let template_samples = strided_indices(n, options.correspondences.max_samples);
    let scan_samples = target_samples(target, options.correspondences.max_samples);
    let mut rms = f64::NAN;
    let mut hints = CorrespondenceHints::default();
    for iteration in 0..options.iterations {
        surface.set_positions(model.instance(&weights));
        let pairs = find_correspondences_near(
            &surface,
            target,
            &similarity,
            &template_samples,
            &scan_samples,
            &options.correspondences,
            &mut hints,
        );
        if pairs.len() < 3 {
            return Err(RegistrationError::NoCorrespondences {
                stage: Stage::Model,
                count: pairs.len(),
            });
        }
        let (x, y, omega) = pairs.point_pairs(&surface);
        let energy_start = weighted_mean_squared(&y, &x, &omega, &Similarity::identity())
            + regularization(&weights);
        // Similarity step (scan → template).
        let gamma = procrustes::fit_similarity(&y, &x, Some(&omega))
            .map_err(RegistrationError::Procrustes)?;
        similarity = similarity.compose(&gamma.inverse());
        let y: Vec<DVec3> = y.iter().map(|&p| gamma.apply(p)).collect();
        // Weight step: (JᵀΩJ/Σω + diag(prior)) w = JᵀΩ(y − x̄)/Σω.
        let corners = pair_points(&surface, &pairs);
        let total: f64 = omega.iter().sum();
        let mut normal = Mat::<f64>::zeros(k, k);
        let mut rhs = Mat::<f64>::zeros(k, 1);
        let mut row = vec![DVec3::ZERO; k];
        for ((c, yi), wi) in corners.iter().zip(&y).zip(&omega) {
            for (r, mode) in row.iter_mut().zip(&model.modes) {
                *r = evaluate(mode, c);
            }
            let residual = *yi - evaluate(&model.mean, c);
            let w = wi / total;
            for a in 0..k {
                rhs[(a, 0)] += w * row[a].dot(residual);
                for b in 0..=a {
                    normal[(a, b)] += w * row[a].dot(row[b]);
                }
            }
        }
        for a in 0..k {
            normal[(a, a)] += prior[a];
            for b in 0..a {
                normal[(b, a)] = normal[(a, b)];
            }
        }
        if k > 0 {
            let solution = normal
                .llt(faer::Side::Lower)
                .map_err(|_| RegistrationError::ModelNotPositiveDefinite)?
                .solve(&rhs);
            weights = (0..k).map(|a| solution[(a, 0)]).collect();
        }
        let positions = model.instance(&weights);
        let x_new: Vec<DVec3> = corners.iter().map(|c| evaluate(&positions, c)).collect();
        let fit = weighted_mean_squared(&y, &x_new, &omega, &Similarity::identity());
        let energy = fit + regularization(&weights);
        rms = fit.sqrt();
        on_state(&FitState {
            stage: Stage::Model,
            iteration,
            energy_start,
            energy,
            rms,
            correspondences: pairs.len(),
            target_from_template: similarity,
        });
    }
    Ok(ModelFit {
        positions: model.instance(&weights),
        weights,
        target_from_template: similarity,
        rms,
    })
}
