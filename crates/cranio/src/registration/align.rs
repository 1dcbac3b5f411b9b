//! Initial alignment of the template to a scan (§5.3 "coarse initial alignment"): from named
//! landmarks ([`landmark_alignment`]) or automatically ([`automatic_alignment`]).
//!
//! Automatic method: area-weighted centroids, principal axes and RMS radii of template and scan;
//! hypotheses `x ↦ s·E_S·Q·E_Tᵀ·(x − c_T) + c_S` for the 24 proper axis permutations/sign flips
//! `Q` (the 4 PCA sign choices × the 6 axis orders, so close eigenvalues cannot mislead it), with
//! `s = r_S / r_T` (a scan in metres or in arbitrary units gets the right scale). An open scan
//! (a face that covers only the front of the head) gets the same single scale: its ICP pairs
//! template → scan drop hits on the scan's boundary, so the uncovered part of the template does
//! not pull, while the pairs in both directions keep the scale from collapsing. Every hypothesis is refined by a coarse
//! similarity ICP on a few thousand points; the best few (lowest trimmed residual) are refined by
//! the full ICP, and the lowest trimmed residual wins.
//!
//! Part hypotheses cover a scan whose extent differs from the template's: a bust (head and
//! shoulders) whose centroid and radius are the chest's, or a face that is part of the
//! template's head. For each of the 24 rotations and each `(f, t)` of [`PART_HYPOTHESES`], the
//! template at `1/f` of the radius ratio is placed at the scan's centroid shifted by ±`t`
//! standard deviations along each scan axis (the template is a part of the scan), and at `f`
//! times the ratio with the template's centroid shifted likewise along the template's axes (the
//! scan is a part of the template). These 576 are screened by their score on a quarter of the
//! coarse samples, without ICP; the best `part_hypotheses` join the coarse ICP. They are tried
//! only when no axis hypothesis scored below `parts_above` (4 %) of the template's RMS radius
//! after its coarse ICP: a scan that already lies on the template needs no part hypothesis, and
//! screening them is most of the alignment's time. With the
//! point-to-plane similarity ICP ([`super::icp`]) the synthetic front-only scans of the alignment
//! bench align without them as well (20/20 either way; 15/20 with them and 0/20 without when the
//! ICP was point-to-point); they remain for busts (the Lee Perry-Smith test).
//!
//! The score is the RMS of the closest 85 % of the scan → template distances (template frame),
//! plus template → scan (hits on the scan's boundary dropped, so the part of the template an open
//! scan does not cover cannot bias the choice; scan → template alone would favour a shrunken scan
//! fitted into a patch of the template).

use super::correspondence::{
    find_correspondences, target_samples, CorrespondenceOptions, Directions,
};
use super::icp::{similarity_icp, similarity_icp_cancellable, IcpOptions};
use super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::{FitState, RegistrationError, Stage};
use crate::fit::CancelFlag;
use crate::procrustes::{self, Similarity};
use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// Options of [`automatic_alignment`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutoAlignOptions {
    /// Points per direction in the coarse ICP of each hypothesis.
    pub coarse_samples: usize,
    pub coarse_iterations: usize,
    /// How many of the best coarse hypotheses get the full ICP.
    pub refined_hypotheses: usize,
    /// The full ICP of the refined hypotheses.
    pub icp: IcpOptions,
    /// Fraction of the closest pairs scored.
    pub score_fraction: f64,
    /// How many part hypotheses (see the module docs) get the coarse ICP after screening.
    pub part_hypotheses: usize,
    /// The part hypotheses are screened only when the best axis hypothesis' coarse score exceeds
    /// this fraction of the template's RMS radius: below it the scan already lies on the
    /// template and the full ICP only refines (a face scan); above it the scan may hold more or
    /// less than the template (a bust).
    pub parts_above: f64,
}

impl Default for AutoAlignOptions {
    fn default() -> Self {
        Self {
            coarse_samples: 1000,
            coarse_iterations: 8,
            refined_hypotheses: 2,
            icp: IcpOptions::default(),
            score_fraction: 0.85,
            part_hypotheses: 4,
            parts_above: 0.04,
        }
    }
}

/// The outcome of [`automatic_alignment`].
#[derive(Clone, Debug)]
pub struct AlignmentResult {
    pub target_from_template: Similarity,
    /// Trimmed RMS residual of the chosen hypothesis (mm, template frame).
    pub score: f64,
    /// Coarse scores of all hypotheses, in the order tried.
    pub hypothesis_scores: Vec<f64>,
}

/// `target_from_template` from ≥ 3 corresponding landmarks (`template[i]` ↔ `target[i]`).
///
/// # Errors
/// [`RegistrationError::Landmarks`] with fewer than 3 pairs or collinear landmarks.
pub fn landmark_alignment(
    template: &[DVec3],
    target: &[DVec3],
) -> Result<Similarity, RegistrationError> {
    if template.len() != target.len() || template.len() < 3 {
        return Err(RegistrationError::Landmarks(format!(
            "{} landmark pair(s) match by name; at least 3 are needed",
            template.len().min(target.len())
        )));
    }
    procrustes::fit_similarity(template, target, None)
        .map_err(|e| RegistrationError::Landmarks(e.to_string()))
}

/// Area-weighted centroid, principal axes (columns, descending variance, proper rotation) and
/// RMS radius of a surface's vertices.
pub(super) fn moments(points: &[DVec3], weights: &[f64]) -> (DVec3, DMat3, f64) {
    let total: f64 = weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let centroid = points
        .iter()
        .zip(weights)
        .fold(DVec3::ZERO, |acc, (p, w)| acc + *p * *w)
        / total;
    let mut covariance = [[0.0f64; 3]; 3];
    for (p, w) in points.iter().zip(weights) {
        let d = (*p - centroid).to_array();
        for (i, row) in covariance.iter_mut().enumerate() {
            for (j, c) in row.iter_mut().enumerate() {
                *c += w * d[i] * d[j];
            }
        }
    }
    for row in &mut covariance {
        for c in row {
            *c /= total;
        }
    }
    let trace = covariance[0][0] + covariance[1][1] + covariance[2][2];
    let (_, mut axes) = symmetric_eigen(covariance);
    if axes.determinant() < 0.0 {
        axes.z_axis = -axes.z_axis;
    }
    (centroid, axes, trace.max(0.0).sqrt())
}

/// Area-weighted standard deviations of `points` about `centroid` along the columns of `axes`.
fn axis_deviations(points: &[DVec3], weights: &[f64], centroid: DVec3, axes: &DMat3) -> DVec3 {
    let total: f64 = weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let mut variance = DVec3::ZERO;
    for (p, w) in points.iter().zip(weights) {
        let d = axes.transpose() * (*p - centroid);
        variance += *w * d * d;
    }
    (variance / total).max(DVec3::ZERO).map(f64::sqrt)
}

/// A score for ranking: `∞` when it could not be computed (NaN, no pairs).
fn finite_or_infinity(score: f64) -> f64 {
    if score.is_finite() {
        score
    } else {
        f64::INFINITY
    }
}

/// The part hypotheses are screened on `coarse_samples / PART_SCREENING_DIVISOR` points per
/// direction (a rough score suffices to pick the few that get the coarse ICP).
pub const PART_SCREENING_DIVISOR: usize = 4;

/// `(scale factor, centroid shift in standard deviations along an axis)` of the part
/// hypotheses (see the module docs): (1.15, 0.87) is a hemisphere of a sphere, (1.6, 0.6) a head
/// on a bust.
pub const PART_HYPOTHESES: [(f64, f64); 2] = [(1.15, 0.87), (1.6, 0.6)];

/// A refined alignment's scale stays within this factor (both ways) of the moments' radius ratio
/// `r_scan / r_template`: beyond it the ICP has shrunk the scan into a patch of the template (or
/// the template into one of the scan), where closest-point residuals vanish without a fit.
pub const MAX_SCALE_FACTOR: f64 = 2.5;

/// Eigenvalues (descending) and unit eigenvectors (columns) of a symmetric 3×3 matrix (Jacobi).
pub(crate) fn symmetric_eigen(mut a: [[f64; 3]; 3]) -> ([f64; 3], DMat3) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        let scale = a[0][0].abs() + a[1][1].abs() + a[2][2].abs();
        if off <= 1e-15 * scale.max(f64::MIN_POSITIVE) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < f64::MIN_POSITIVE {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for row in a.iter_mut() {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            let (row_p, row_q) = (a[p], a[q]);
            for k in 0..3 {
                a[p][k] = c * row_p[k] - s * row_q[k];
                a[q][k] = s * row_p[k] + c * row_q[k];
            }
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let values = order.map(|i| a[i][i]);
    let column = |i: usize| DVec3::new(v[0][i], v[1][i], v[2][i]);
    let axes = DMat3::from_cols(column(order[0]), column(order[1]), column(order[2]));
    (values, axes)
}

/// The 24 proper rotations that permute and flip the coordinate axes.
fn axis_rotations() -> Vec<DMat3> {
    let permutations = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let mut result = Vec::with_capacity(24);
    for perm in permutations {
        for signs in 0..8u32 {
            let mut cols = [DVec3::ZERO; 3];
            for (c, &axis) in perm.iter().enumerate() {
                let sign = if signs & (1 << c) != 0 { -1.0 } else { 1.0 };
                cols[c][axis] = sign;
            }
            let q = DMat3::from_cols(cols[0], cols[1], cols[2]);
            if q.determinant() > 0.0 {
                result.push(q);
            }
        }
    }
    result
}

/// Trimmed RMS residual of an alignment (see the module docs).
pub fn alignment_score(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    samples: usize,
    fraction: f64,
) -> f64 {
    let options = CorrespondenceOptions {
        directions: Directions::Both,
        median_factor: f64::INFINITY,
        keep_fraction: fraction,
        max_normal_angle_degrees: 180.0,
        max_samples: samples,
        ..Default::default()
    };
    let pairs = find_correspondences(
        template,
        target,
        target_from_template,
        &strided_indices(template.mesh.vertex_count(), samples),
        &target_samples(target, samples),
        &options,
    );
    pairs.rms()
}

/// The part hypotheses of the module docs: per axis rotation, the template as a part of the
/// scan (smaller, at a shifted scan centroid) and the scan as a part of the template (larger,
/// about a shifted template centroid), along each principal axis in both directions; the
/// weighted points and `moments` of template and scan.
fn part_hypotheses(
    template: (&[DVec3], &[f64]),
    scan: (&[DVec3], &[f64]),
    (c_t, e_t, r_t): (DVec3, DMat3, f64),
    (c_s, e_s, r_s): (DVec3, DMat3, f64),
) -> Vec<Similarity> {
    let sd_t = axis_deviations(template.0, template.1, c_t, &e_t);
    let sd_s = axis_deviations(scan.0, scan.1, c_s, &e_s);
    let mut parts: Vec<Similarity> = Vec::new();
    for q in axis_rotations() {
        let rotation = e_s * q * e_t.transpose();
        for ((factor, shift), k) in PART_HYPOTHESES
            .into_iter()
            .flat_map(|p| (0..3).map(move |k| (p, k)))
        {
            for sign in [-1.0, 1.0] {
                // The template is a part of the scan: smaller, at a shifted scan centroid.
                let scale = r_s / r_t / factor;
                let centre = c_s + sign * shift * sd_s[k] * e_s.col(k);
                parts.push(Similarity {
                    scale,
                    rotation,
                    translation: centre - scale * (rotation * c_t),
                });
                // The scan is a part of the template: larger, about a shifted template
                // centroid.
                let scale = r_s / r_t * factor;
                let centre = c_t + sign * shift * sd_t[k] * e_t.col(k);
                parts.push(Similarity {
                    scale,
                    rotation,
                    translation: c_s - scale * (rotation * centre),
                });
            }
        }
    }
    parts
}

/// Automatic `target_from_template` for a scan in any pose and scale (see the module docs).
/// States of the refined hypotheses are reported with stage [`Stage::Alignment`].
///
/// # Errors
/// [`RegistrationError::AlignmentFailed`] when no hypothesis could be refined.
pub fn automatic_alignment(
    template: &TemplateSurface,
    target: &TargetSurface,
    options: &AutoAlignOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<AlignmentResult, RegistrationError> {
    automatic_alignment_cancellable(template, target, options, None, on_state)
}

/// [`automatic_alignment`] that stops with [`RegistrationError::Cancelled`] at the next
/// hypothesis or refining ICP iteration once `cancel` is set.
///
/// # Errors
/// Those of [`automatic_alignment`], and [`RegistrationError::Cancelled`].
pub fn automatic_alignment_cancellable(
    template: &TemplateSurface,
    target: &TargetSurface,
    options: &AutoAlignOptions,
    cancel: Option<&CancelFlag>,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<AlignmentResult, RegistrationError> {
    let template_weights = TargetSurface::new(template.mesh.clone()).vertex_areas;
    let (c_t, e_t, r_t) = moments(&template.mesh.positions, &template_weights);
    let (c_s, e_s, r_s) = moments(&target.mesh.positions, &target.vertex_areas);
    if !(r_t > 0.0 && r_s > 0.0) {
        return Err(RegistrationError::AlignmentFailed(
            "the template or the scan has no extent".into(),
        ));
    }
    // One scale hypothesis: more (e.g. larger ones for a face scan) let a shrunken scan win
    // by fitting into a patch of the template; the bidirectional ICP adjusts the scale.
    let scales: &[f64] = &[1.0];
    let coarse = IcpOptions {
        iterations: options.coarse_iterations,
        correspondences: CorrespondenceOptions {
            max_samples: options.coarse_samples,
            keep_fraction: 0.9,
            ..options.icp.correspondences
        },
        ..options.icp
    };
    // A hypothesis after the coarse ICP, with its score (∞ when it cannot be scored).
    let radius_ratio = r_s / r_t;
    let is_plausible = |s: &Similarity| {
        s.scale.is_finite()
            && s.scale >= radius_ratio / MAX_SCALE_FACTOR
            && s.scale <= radius_ratio * MAX_SCALE_FACTOR
    };
    let coarse_refined = |initial: Similarity| -> (f64, Similarity) {
        let refined = similarity_icp(template, target, initial, &coarse, &mut |_| {})
            .map(|r| r.target_from_template)
            .unwrap_or(initial);
        if !is_plausible(&refined) {
            return (f64::INFINITY, refined);
        }
        let score = alignment_score(
            template,
            target,
            &refined,
            options.coarse_samples,
            options.score_fraction,
        );
        (finite_or_infinity(score), refined)
    };
    let mut candidates: Vec<(f64, Similarity)> = Vec::new();
    for &scale_factor in scales {
        for q in axis_rotations() {
            let rotation = e_s * q * e_t.transpose();
            let scale = scale_factor * r_s / r_t;
            let initial = Similarity {
                scale,
                rotation,
                translation: c_s - scale * (rotation * c_t),
            };
            super::check_cancel(cancel)?;
            candidates.push(coarse_refined(initial));
        }
    }
    let best_axis = candidates.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
    if options.part_hypotheses > 0 && best_axis > options.parts_above * r_t {
        let parts = part_hypotheses(
            (&template.mesh.positions, &template_weights),
            (&target.mesh.positions, &target.vertex_areas),
            (c_t, e_t, r_t),
            (c_s, e_s, r_s),
        );
        let mut screened: Vec<(f64, Similarity)> = parts
            .into_par_iter()
            .map(|s| {
                let score = alignment_score(
                    template,
                    target,
                    &s,
                    (options.coarse_samples / PART_SCREENING_DIVISOR).max(100),
                    options.score_fraction,
                );
                (finite_or_infinity(score), s)
            })
            .collect();
        screened.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (_, initial) in screened.into_iter().take(options.part_hypotheses) {
            super::check_cancel(cancel)?;
            candidates.push(coarse_refined(initial));
        }
    }
    let hypothesis_scores: Vec<f64> = candidates.iter().map(|c| c.0).collect();
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&a, &b| candidates[a].0.total_cmp(&candidates[b].0).then(a.cmp(&b)));
    let mut best: Option<(f64, Similarity)> = None;
    for &k in order.iter().take(options.refined_hypotheses.max(1)) {
        let forward = &mut |state: &FitState| {
            on_state(&FitState {
                stage: Stage::Alignment,
                ..*state
            })
        };
        let start = candidates[k].1;
        let result = match similarity_icp_cancellable(
            template,
            target,
            start,
            &options.icp,
            cancel,
            forward,
        ) {
            Ok(result) => result,
            Err(RegistrationError::Cancelled) => return Err(RegistrationError::Cancelled),
            Err(_) => continue,
        };
        if !is_plausible(&result.target_from_template) {
            continue;
        }
        let score = alignment_score(
            template,
            target,
            &result.target_from_template,
            options.icp.correspondences.max_samples,
            options.score_fraction,
        );
        if best.as_ref().is_none_or(|b| score < b.0) {
            best = Some((score, result.target_from_template));
        }
    }
    let (score, target_from_template) = best.ok_or_else(|| {
        RegistrationError::AlignmentFailed(format!(
            "no orientation hypothesis could be refined to a scale within {MAX_SCALE_FACTOR}× of \
             the size ratio {radius_ratio:.3e}"
        ))
    })?;
    Ok(AlignmentResult {
        target_from_template,
        score,
        hypothesis_scores,
    })
}
