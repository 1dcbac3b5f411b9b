//! The fit's trust region and scale (a deviation from §5.3, `docs/decisions.md` D16): the bounds
//! that keep a fit from diverging ([`TrustRegion`]) and how the similarity's scale is found
//! ([`ScaleUpdate`]); the driver's checks of a loop's state and of its final residual.

use super::weights::Pairs;
use super::{FitError, FitOptions, ModelPart, PoseUpdate};
use crate::procrustes::{self, Similarity};
use glam::DVec3;

/// How the similarity's scale is found. §5.3 refines it with the pose ([`ScaleUpdate::Free`], the
/// default, bounded by the [`TrustRegion`]); a scan in known units can keep the scale of its unit
/// instead, leaving size to the model's modes (DESIGN.md: registered meshes are aligned rigidly
/// before PCA, so size is in the model).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ScaleUpdate {
    /// The scale of the unit (mm, cm, m, inch) within a factor 1.3 of the initial alignment's
    /// scale, fixed for the whole fit; the alignment's own scale (fixed) when it is near no unit
    /// (arbitrary units).
    Units,
    /// The initial alignment's scale, fixed.
    Initial,
    /// The default: refined with the pose every iteration (§5.3), within
    /// [`TrustRegion::max_scale_ratio`] of the initial alignment's.
    #[default]
    Free,
}

/// The trust region of a fit — a deviation from §5.3, whose fit has none: without it a scan whose
/// scan → model pairs dominate (holes, a small face) can shrink into a point of the model, an
/// energy that closest-point pairs keep lowering.
///
/// - The similarity's scale stays within `max_scale_ratio` (both ways) of the initial
///   alignment's: a joint step that would leave the range is solved again with the scale pinned
///   at the bound, and a point-to-point Umeyama step is refitted at the bound's scale.
/// - A joint step moves the weights by at most `max_step_sigma` prior standard deviations.
/// - A fit whose weights or pose become non-finite is [`FitError::Diverged`]; one whose final
///   residual (Eq. 6, model frame) exceeds `max_residual_mm` is [`FitError::Unexplained`] — the
///   scan is not something the model can explain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrustRegion {
    pub max_scale_ratio: f64,
    pub max_step_sigma: f64,
    pub max_residual_mm: f64,
}

impl Default for TrustRegion {
    fn default() -> Self {
        Self {
            max_scale_ratio: 1.25,
            max_step_sigma: 1.5,
            max_residual_mm: 6.0,
        }
    }
}

impl TrustRegion {
    /// No bounds (the fit of §5.3 as written).
    pub const UNBOUNDED: TrustRegion = TrustRegion {
        max_scale_ratio: f64::INFINITY,
        max_step_sigma: f64::INFINITY,
        max_residual_mm: f64::INFINITY,
    };
}

/// The similarity a loop starts from and the range its scale may take (`scan_from_model`):
/// `similarity` with its scale fixed as [`FitOptions::scale`] says (about `center`, model
/// frame), or the trust region's range about `reference` for [`ScaleUpdate::Free`].
pub(crate) fn scale_range(
    similarity: &Similarity,
    reference: f64,
    center: DVec3,
    options: &FitOptions,
) -> (Similarity, (f64, f64)) {
    let fixed = match options.scale {
        _ if options.pose == PoseUpdate::Fixed => Some(similarity.scale),
        ScaleUpdate::Free => None,
        ScaleUpdate::Initial => Some(reference),
        ScaleUpdate::Units => Some(unit_scale(reference).unwrap_or(reference)),
    };
    match fixed {
        Some(fixed) => (with_scale_about(similarity, fixed, center), (fixed, fixed)),
        None => {
            let ratio = options.trust.max_scale_ratio.max(1.0);
            (*similarity, (reference / ratio, reference * ratio))
        }
    }
}

/// The scale `s` of a point-to-point (Umeyama) target update `Γ` kept in `[lo, hi]`: refitted
/// as the rigid motion of the targets scaled by the violated bound.
pub(crate) fn bounded_similarity_step(
    pairs: &Pairs,
    model_points: &[DVec3],
    (lo, hi): (f64, f64),
) -> Result<Similarity, FitError> {
    let gamma = procrustes::fit_similarity(&pairs.targets, model_points, Some(&pairs.weights))
        .map_err(FitError::Procrustes)?;
    if gamma.scale >= lo && gamma.scale <= hi {
        return Ok(gamma);
    }
    let scale = gamma.scale.clamp(lo, hi);
    let scaled: Vec<DVec3> = pairs.targets.iter().map(|&y| scale * y).collect();
    let rigid = procrustes::fit_rigid(&scaled, model_points, Some(&pairs.weights))
        .map_err(FitError::Procrustes)?;
    Ok(Similarity {
        scale,
        rotation: rigid.rotation,
        translation: rigid.translation,
    })
}

/// The length units a scan may be in, as `scan_from_model` scales of the model's mm: mm, cm, m,
/// inches.
const UNIT_SCALES: [f64; 4] = [1.0, 0.1, 0.001, 1.0 / 25.4];

/// An alignment's scale within this factor of a unit of [`UNIT_SCALES`] is taken as that unit.
const UNIT_TOLERANCE: f64 = 1.3;

/// The unit of [`UNIT_SCALES`] within [`UNIT_TOLERANCE`] of `scale`, if any.
fn unit_scale(scale: f64) -> Option<f64> {
    UNIT_SCALES
        .into_iter()
        .find(|&unit| scale >= unit / UNIT_TOLERANCE && scale <= unit * UNIT_TOLERANCE)
}

/// The mean of the `3 n` coordinates `x` as a point.
pub(crate) fn centroid(x: &[f64]) -> DVec3 {
    let n = (x.len() / 3).max(1) as f64;
    super::driver::to_points(x).iter().sum::<DVec3>() / n
}

/// `s` with its scale replaced by `scale`, mapping `center` (model frame) where `s` did.
fn with_scale_about(s: &Similarity, scale: f64, center: DVec3) -> Similarity {
    let image = s.apply(center);
    Similarity {
        scale,
        rotation: s.rotation,
        translation: image - scale * (s.rotation * center),
    }
}

/// Whether the loop's state is finite (else the fit has diverged).
pub(crate) fn check_finite(
    iteration: usize,
    weights: &[Vec<f64>],
    similarity: &Similarity,
    energy: f64,
) -> Result<(), FitError> {
    let is_finite = weights.iter().flatten().all(|w| w.is_finite())
        && similarity.scale.is_finite()
        && similarity.scale > 0.0
        && similarity.translation.is_finite()
        && similarity.rotation.is_finite()
        && energy.is_finite();
    if is_finite {
        Ok(())
    } else {
        Err(FitError::Diverged {
            iteration,
            what: format!(
                "non-finite weights or pose (scale {:e}, energy {energy:e})",
                similarity.scale
            ),
        })
    }
}

/// [`FitError::Unexplained`] when the fit ends farther from the scan than the trust region's
/// `max_residual_mm`.
pub(crate) fn check_explained(rms: f64, options: &FitOptions) -> Result<(), FitError> {
    let limit = options.trust.max_residual_mm;
    if rms <= limit {
        return Ok(());
    }
    Err(FitError::Unexplained {
        rms_mm: rms,
        limit_mm: limit,
        part: match options.part {
            ModelPart::Skin => "face",
            ModelPart::Skull => "skull",
            ModelPart::Both => "skin and skull",
        },
    })
}
