//! Similarity ICP (§3): alternate bidirectional closest-point correspondences and a weighted
//! Umeyama fit, every residual measured in the template frame.
//!
//! Each iteration maps the scan into the template frame by the inverse of the current
//! `target_from_template = S`, finds pairs `(x_i, y_i)` (template point, mapped scan point), and
//! fits the similarity `Γ` minimising `Σ w_i ‖Γ y_i − x_i‖²` (scan → template, so the energy is in
//! template millimetres whatever the scan's units); then `S ← S ∘ Γ⁻¹`.

use super::correspondence::{find_correspondences, target_samples, CorrespondenceOptions};
use super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::{FitState, RegistrationError, Stage};
use crate::procrustes::{self, ProcrustesOptions, Similarity, TransformKind};
use glam::DVec3;

/// Options of [`similarity_icp`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpOptions {
    pub iterations: usize,
    /// Stop when the RMS changes by less than this fraction between iterations.
    pub relative_tolerance: f64,
    /// Similarity (default) or rigid.
    pub kind: TransformKind,
    pub correspondences: CorrespondenceOptions,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            iterations: 40,
            relative_tolerance: 1e-4,
            kind: TransformKind::Similarity,
            correspondences: CorrespondenceOptions {
                max_samples: 20_000,
                ..Default::default()
            },
        }
    }
}

/// The outcome of [`similarity_icp`].
#[derive(Clone, Debug)]
pub struct IcpResult {
    pub target_from_template: Similarity,
    /// RMS of the last iteration's kept pairs after its fit (mm, template frame).
    pub rms: f64,
    pub iterations: usize,
}

/// Similarity ICP from `initial` (`target_from_template`). Calls `on_state` once per iteration
/// with stage [`Stage::Similarity`]; `energy_start` / `energy` are the mean squared residuals of
/// that iteration's (fixed) pairs before and after the fit.
///
/// # Errors
/// [`RegistrationError::NoCorrespondences`] when fewer than 3 pairs survive pruning, or a
/// degenerate Umeyama problem.
pub fn similarity_icp(
    template: &TemplateSurface,
    target: &TargetSurface,
    initial: Similarity,
    options: &IcpOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<IcpResult, RegistrationError> {
    let template_samples = strided_indices(
        template.mesh.vertex_count(),
        options.correspondences.max_samples,
    );
    let scan_samples = target_samples(target, options.correspondences.max_samples);
    let procrustes_options = ProcrustesOptions {
        kind: options.kind,
        allow_reflection: false,
    };
    let mut similarity = initial;
    let mut previous_rms = f64::INFINITY;
    let mut rms = f64::NAN;
    let mut iterations = 0;
    for iteration in 0..options.iterations {
        let pairs = find_correspondences(
            template,
            target,
            &similarity,
            &template_samples,
            &scan_samples,
            &options.correspondences,
        );
        if pairs.len() < 3 {
            return Err(RegistrationError::NoCorrespondences {
                stage: Stage::Similarity,
                count: pairs.len(),
            });
        }
        let (x, y, w) = pairs.point_pairs(template);
        let gamma = procrustes::fit(&y, &x, Some(&w), &procrustes_options)
            .map_err(RegistrationError::Procrustes)?;
        let energy_start = weighted_mean_squared(&y, &x, &w, &Similarity::identity());
        let energy = weighted_mean_squared(&y, &x, &w, &gamma);
        similarity = similarity.compose(&gamma.inverse());
        rms = energy.sqrt();
        iterations = iteration + 1;
        on_state(&FitState {
            stage: Stage::Similarity,
            iteration,
            energy_start,
            energy,
            rms,
            correspondences: pairs.len(),
            target_from_template: similarity,
        });
        if (previous_rms - rms).abs() <= options.relative_tolerance * rms.max(1e-12) {
            break;
        }
        previous_rms = rms;
    }
    Ok(IcpResult {
        target_from_template: similarity,
        rms,
        iterations,
    })
}

/// `Σ w_i ‖Γ y_i − x_i‖² / Σ w_i`.
pub(super) fn weighted_mean_squared(
    y: &[DVec3],
    x: &[DVec3],
    w: &[f64],
    gamma: &Similarity,
) -> f64 {
    let mut sum = 0.0;
    let mut total = 0.0;
    for ((yi, xi), wi) in y.iter().zip(x).zip(w) {
        sum += wi * gamma.apply(*yi).distance_squared(*xi);
        total += wi;
    }
    sum / total.max(f64::MIN_POSITIVE)
}
