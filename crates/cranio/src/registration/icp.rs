//! Similarity ICP (§3): alternate bidirectional closest-point correspondences and a weighted
//! similarity fit, every residual measured in the template frame.
//!
//! Each iteration maps the scan into the template frame by the inverse of the current
//! `target_from_template = S`, finds pairs `(x_i, y_i)` (template point, mapped scan point), and
//! fits the similarity `Γ` minimising `Σ w_i (Γ y_i − x_i)ᵀ Q_i (Γ y_i − x_i)` (scan → template, so
//! the energy is in template millimetres whatever the scan's units); then `S ← S ∘ Γ⁻¹`.
//!
//! `Q_i = n_i n_iᵀ + μ (I − n_i n_iᵀ)` with `n_i` the template normal at `x_i` and `μ` =
//! [`IcpOptions::tangential_weight`]. With `μ = 1` this is the point-to-point fit of the paper,
//! solved exactly (weighted Umeyama). Below 1 (mostly point-to-plane; a deviation from the paper)
//! it is solved by one Gauss–Newton step per iteration in the rotation vector, translation and
//! log-scale about the pairs' centroid, halved until the energy of the iteration's pairs does not
//! rise. Closest-point pairs have no tangential offset, so point-to-point ICP slides along a smooth
//! surface only as fast as the pairs re-form; the point-to-plane step reaches the minimum of the
//! energy at once.
//!
//! That minimum is not the subject's true pose when the subject differs from the template, and
//! the slow point-to-point ICP stays near where it starts. So [`super::register`] uses
//! point-to-point after a landmark or given start (which it trusts) and point-to-plane (`μ` =
//! [`AUTOMATIC_TANGENTIAL_WEIGHT`]) after the automatic alignment, whose start is only one of 24
//! orientation hypotheses (docs/decisions.md D10). `μ` = 0.01: the tangential term resists
//! sliding in every linearised step, so a larger `μ` leaves a posed copy of a bumpy sphere off
//! its pose after 40 iterations; with 0.01 it is exact (test
//! `point_to_plane_icp_reaches_the_pose_of_a_posed_copy`).

use super::correspondence::{
    find_correspondences_near, point_to_plane, target_samples, CorrespondenceHints,
    CorrespondenceOptions,
};
use super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::{FitState, RegistrationError, Stage};
use crate::fit::CancelFlag;
use crate::procrustes::{self, ProcrustesOptions, Similarity, TransformKind};
use glam::{DMat3, DVec3};

/// `μ` of the similarity ICP when none is set (module docs).
pub const AUTOMATIC_TANGENTIAL_WEIGHT: f64 = 0.01;

/// Options of [`similarity_icp`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpOptions {
    pub iterations: usize,
    /// Stop when the RMS changes by less than this fraction between iterations.
    pub relative_tolerance: f64,
    /// Similarity (default) or rigid.
    pub kind: TransformKind,
    /// `μ` of the metric (see the module docs): 1 point-to-point (Umeyama), below 1 mostly
    /// point-to-plane. `None`: [`AUTOMATIC_TANGENTIAL_WEIGHT`], except that [`super::register`]
    /// keeps point-to-point after landmarks or a given pose (see the module docs).
    pub tangential_weight: Option<f64>,
    pub correspondences: CorrespondenceOptions,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            iterations: 40,
            relative_tolerance: 1e-4,
            kind: TransformKind::Similarity,
            tangential_weight: None,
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
    similarity_icp_cancellable(template, target, initial, options, None, on_state)
}

/// [`similarity_icp`] that stops with [`RegistrationError::Cancelled`] after the iteration in
/// which `cancel` is set.
///
/// # Errors
/// Those of [`similarity_icp`], and [`RegistrationError::Cancelled`].
pub fn similarity_icp_cancellable(
    template: &TemplateSurface,
    target: &TargetSurface,
    initial: Similarity,
    options: &IcpOptions,
    cancel: Option<&CancelFlag>,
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
    let mut hints = CorrespondenceHints::default();
    for iteration in 0..options.iterations {
        let pairs = find_correspondences_near(
            template,
            target,
            &similarity,
            &template_samples,
            &scan_samples,
            &options.correspondences,
            &mut hints,
        );
        if pairs.len() < 3 {
            return Err(RegistrationError::NoCorrespondences {
                stage: Stage::Similarity,
                count: pairs.len(),
            });
        }
        let (x, y, w) = pairs.point_pairs(template);
        let mu = options
            .tangential_weight
            .unwrap_or(AUTOMATIC_TANGENTIAL_WEIGHT);
        let (gamma, energy_start, energy) = if mu < 1.0 {
            let normals = pair_normals(&pairs, template);
            let metric = Metric {
                x: &x,
                y: &y,
                w: &w,
                normals: &normals,
                mu,
            };
            metric.step(options.kind)
        } else {
            let gamma = procrustes::fit(&y, &x, Some(&w), &procrustes_options)
                .map_err(RegistrationError::Procrustes)?;
            let energy_start = weighted_mean_squared(&y, &x, &w, &Similarity::identity());
            (
                gamma,
                energy_start,
                weighted_mean_squared(&y, &x, &w, &gamma),
            )
        };
        let rms_after = weighted_mean_squared(&y, &x, &w, &gamma).sqrt();
        similarity = similarity.compose(&gamma.inverse());
        rms = rms_after;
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
        super::check_cancel(cancel)?;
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

/// The template normal of each pair of [`super::correspondence::Correspondences::point_pairs`]
/// (in its order): the vertex normal of a template → scan pair, the face normal of a scan →
/// template pair.
fn pair_normals(
    pairs: &super::correspondence::Correspondences,
    template: &TemplateSurface,
) -> Vec<DVec3> {
    pairs
        .forward
        .iter()
        .map(|p| template.vertex_normals[p.vertex as usize])
        .chain(
            pairs
                .backward
                .iter()
                .map(|p| template.face_normals[p.triangle as usize]),
        )
        .collect()
}

/// The energy `Σ w (Γ y − x)ᵀ Q (Γ y − x) / Σ w` of one iteration's pairs (module docs).
struct Metric<'a> {
    x: &'a [DVec3],
    y: &'a [DVec3],
    w: &'a [f64],
    normals: &'a [DVec3],
    mu: f64,
}

impl Metric<'_> {
    fn squared(&self, n: DVec3, r: DVec3) -> f64 {
        let along = r.dot(n);
        self.mu * r.length_squared() + (1.0 - self.mu) * along * along
    }

    fn energy(&self, gamma: &Similarity) -> f64 {
        let mut sum = 0.0;
        let mut total = 0.0;
        for i in 0..self.x.len() {
            sum += self.w[i] * self.squared(self.normals[i], gamma.apply(self.y[i]) - self.x[i]);
            total += self.w[i];
        }
        sum / total.max(f64::MIN_POSITIVE)
    }

    /// One damped Gauss–Newton step from the identity: `(Γ, energy before, energy after)`, with
    /// `Γ` the identity when no step lowers the energy.
    fn step(&self, kind: TransformKind) -> (Similarity, f64, f64) {
        use faer::linalg::solvers::Solve;
        let start = self.energy(&Similarity::identity());
        let total: f64 = self.w.iter().sum();
        let centre = self
            .y
            .iter()
            .zip(self.w)
            .map(|(y, w)| *w * *y)
            .sum::<DVec3>()
            / total.max(f64::MIN_POSITIVE);
        // Unknowns: rotation vector ω (3), translation t (3), log-scale σ (1, similarity only);
        // Γ y ≈ y + ω × d + t + σ d with d = y − centre.
        let unknowns = if kind == TransformKind::Similarity {
            7
        } else {
            6
        };
        let mut normal = faer::Mat::<f64>::zeros(unknowns, unknowns);
        let mut rhs = faer::Mat::<f64>::zeros(unknowns, 1);
        for i in 0..self.x.len() {
            let d = self.y[i] - centre;
            let n = self.normals[i];
            let r = self.y[i] - self.x[i];
            // Columns of the 3 × unknowns Jacobian.
            let mut columns = [DVec3::ZERO; 7];
            for (k, axis) in DVec3::AXES.iter().enumerate() {
                columns[k] = axis.cross(d);
                columns[3 + k] = *axis;
            }
            columns[6] = d;
            let q = |v: DVec3| point_to_plane(v, n, self.mu);
            let qr = q(r);
            for a in 0..unknowns {
                let qa = q(columns[a]);
                rhs[(a, 0)] -= self.w[i] * columns[a].dot(qr);
                for b in 0..=a {
                    normal[(a, b)] += self.w[i] * qa.dot(columns[b]);
                }
            }
        }
        for a in 0..unknowns {
            for b in 0..a {
                normal[(b, a)] = normal[(a, b)];
            }
        }
        let Ok(llt) = normal.llt(faer::Side::Lower) else {
            return (Similarity::identity(), start, start);
        };
        let delta = llt.solve(&rhs);
        let mut fraction = 1.0;
        for _ in 0..8 {
            let at = |k: usize| fraction * delta[(k, 0)];
            let omega = DVec3::new(at(0), at(1), at(2));
            let t = DVec3::new(at(3), at(4), at(5));
            let scale = if unknowns == 7 { at(6).exp() } else { 1.0 };
            let rotation = if omega.length() > 0.0 {
                DMat3::from_axis_angle(omega.normalize(), omega.length())
            } else {
                DMat3::IDENTITY
            };
            // Γ y = centre + scale R (y − centre) + t.
            let gamma = Similarity {
                scale,
                rotation,
                translation: centre + t - scale * (rotation * centre),
            };
            let energy = self.energy(&gamma);
            if energy <= start {
                return (gamma, start, energy);
            }
            fraction *= 0.5;
        }
        (Similarity::identity(), start, start)
    }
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
