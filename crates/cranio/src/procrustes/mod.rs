//! Weighted rigid and similarity alignment of corresponding points (Umeyama 1991, weighted):
//! the transform that best maps `source[i]` onto `target[i]`.
//!
//! Entry points: [`fit_similarity`], [`fit_rigid`], and [`fit`] with [`ProcrustesOptions`];
//! [`Similarity`] (apply, inverse, compose, JSON as in DESIGN.md); [`rms_residual`].
//!
//! Method, with weights `w_i ≥ 0` and `W = Σ w_i`: means `μx = Σ w_i x_i / W`, `μy` likewise;
//! cross-covariance `Σxy = Σ w_i (y_i − μy)(x_i − μx)ᵀ / W` (3×3) and source variance
//! `σx² = Σ w_i ‖x_i − μx‖² / W`; SVD `Σxy = U D Vᵀ`; `S = diag(1, 1, sign det(U Vᵀ))` (or `I` when
//! reflections are allowed); then `R = U S Vᵀ`, `s = tr(D S) / σx²` (1 for a rigid fit) and
//! `t = μy − s R μx` minimise `Σ w_i ‖s R x_i + t − y_i‖²`.
//!
//! Sums run over fixed-size chunks in parallel and are added in chunk order: the result is
//! bit-identical for any thread count. The 3×3 SVD is faer's.

mod similarity;
#[cfg(test)]
pub(crate) mod tests;

pub use similarity::Similarity;

use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// Which transform family [`fit`] searches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TransformKind {
    /// Rotation, translation and uniform scale.
    #[default]
    Similarity,
    /// Rotation and translation (scale fixed to 1).
    Rigid,
}

/// Options of [`fit`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProcrustesOptions {
    pub kind: TransformKind,
    /// Allow `det R = −1` (a mirror) when it fits better. Default: proper rotations only.
    pub allow_reflection: bool,
}

/// Why no transform could be fitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ProcrustesError {
    #[error("{0} point(s) with positive weight; at least 3 are needed")]
    TooFewPoints(usize),
    #[error("weight {index} is {value}; weights must be finite and non-negative")]
    InvalidWeight { index: usize, value: f64 },
    #[error("point {index} is not finite")]
    NonFinitePoint { index: usize },
    #[error("the weighted points are collinear or coincident: the rotation is undetermined")]
    Degenerate,
    #[error("the 3×3 SVD did not converge")]
    Svd,
}

/// The similarity `x ↦ s R x + t` minimising `Σ w_i ‖s R x_i + t − y_i‖²` (proper rotation).
///
/// `source`, `target`: `#N` corresponding points; `weights`: `#N` non-negative weights (all 1 if
/// `None`; zero weights drop points).
///
/// # Errors
/// Fewer than 3 points of positive weight, invalid weights, non-finite points, or (nearly)
/// collinear weighted points ([`ProcrustesError`]). Never NaN.
///
/// # Panics
/// If the slices differ in length.
#[track_caller]
pub fn fit_similarity(
    source: &[DVec3],
    target: &[DVec3],
    weights: Option<&[f64]>,
) -> Result<Similarity, ProcrustesError> {
    fit(source, target, weights, &ProcrustesOptions::default())
}

/// The rigid transform (scale 1) minimising `Σ w_i ‖R x_i + t − y_i‖²`; as [`fit_similarity`].
///
/// # Errors
/// As [`fit_similarity`].
///
/// # Panics
/// If the slices differ in length.
#[track_caller]
pub fn fit_rigid(
    source: &[DVec3],
    target: &[DVec3],
    weights: Option<&[f64]>,
) -> Result<Similarity, ProcrustesError> {
    let options = ProcrustesOptions {
        kind: TransformKind::Rigid,
        ..Default::default()
    };
    fit(source, target, weights, &options)
}

/// Points per chunk of the fixed-order parallel sums.
const CHUNK: usize = 4096;
/// `Σxy`'s second singular value below this fraction of the first means a rank ≤ 1 problem.
const RANK_TOLERANCE: f64 = 1e-10;

/// Weighted Umeyama fit with options (see the module docs for the method).
///
/// # Errors
/// As [`fit_similarity`].
///
/// # Panics
/// If the slices differ in length.
#[track_caller]
pub fn fit(
    source: &[DVec3],
    target: &[DVec3],
    weights: Option<&[f64]>,
    options: &ProcrustesOptions,
) -> Result<Similarity, ProcrustesError> {
    assert_eq!(
        source.len(),
        target.len(),
        "source and target lengths differ"
    );
    if let Some(w) = weights {
        assert_eq!(w.len(), source.len(), "weights and points lengths differ");
    }
    let weight = |i: usize| weights.map_or(1.0, |w| w[i]);
    let mut positive = 0usize;
    for i in 0..source.len() {
        let w = weight(i);
        if !(w.is_finite() && w >= 0.0) {
            return Err(ProcrustesError::InvalidWeight { index: i, value: w });
        }
        if w > 0.0 {
            if !(source[i].is_finite() && target[i].is_finite()) {
                return Err(ProcrustesError::NonFinitePoint { index: i });
            }
            positive += 1;
        }
    }
    if positive < 3 {
        return Err(ProcrustesError::TooFewPoints(positive));
    }

    // Zero-weight points are skipped, not multiplied by 0 (they may hold NaN).
    let (total, sum_x, sum_y) = chunked_sum(source.len(), |i| match weight(i) {
        0.0 => Summable::zero(),
        w => (w, w * source[i], w * target[i]),
    });
    let (mean_x, mean_y) = (sum_x / total, sum_y / total);
    let (covariance, variance_x) = chunked_sum(source.len(), |i| match weight(i) {
        0.0 => Summable::zero(),
        w => {
            let (x, y) = (source[i] - mean_x, target[i] - mean_y);
            (outer(w * y, x), w * x.length_squared())
        }
    });
    let (covariance, variance_x) = (covariance * (1.0 / total), variance_x / total);

    let (u, d, v) = svd3(&covariance)?;
    let is_rank_two = d[0] > 0.0 && d[1] > RANK_TOLERANCE * d[0];
    if !is_rank_two {
        return Err(ProcrustesError::Degenerate);
    }
    let mut sign = 1.0;
    if !options.allow_reflection && u.determinant() * v.determinant() < 0.0 {
        sign = -1.0;
    }
    let s_diag = DMat3::from_diagonal(DVec3::new(1.0, 1.0, sign));
    let rotation = u * s_diag * v.transpose();
    let scale = match options.kind {
        TransformKind::Rigid => 1.0,
        TransformKind::Similarity => (d[0] + d[1] + sign * d[2]) / variance_x,
    };
    Ok(Similarity {
        scale,
        rotation,
        translation: mean_y - scale * (rotation * mean_x),
    })
}

/// Weighted root-mean-square residual `sqrt(Σ w_i ‖T x_i − y_i‖² / Σ w_i)` over the points of
/// non-zero weight (0 if there are none).
///
/// # Panics
/// If the slices differ in length.
#[track_caller]
pub fn rms_residual(
    transform: &Similarity,
    source: &[DVec3],
    target: &[DVec3],
    weights: Option<&[f64]>,
) -> f64 {
    assert_eq!(
        source.len(),
        target.len(),
        "source and target lengths differ"
    );
    if let Some(w) = weights {
        assert_eq!(w.len(), source.len(), "weights and points lengths differ");
    }
    let (total, squared) = chunked_sum(source.len(), |i| {
        let w = weights.map_or(1.0, |w| w[i]);
        (
            w,
            w * transform.apply(source[i]).distance_squared(target[i]),
        )
    });
    if total > 0.0 {
        (squared / total).sqrt()
    } else {
        0.0
    }
}

/// `a bᵀ` (3×3).
#[inline]
fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// Sums `term(i)` over `0..n` in chunks of [`CHUNK`], in parallel, adding the chunk sums in order.
fn chunked_sum<T, F>(n: usize, term: F) -> T
where
    T: Summable,
    F: Fn(usize) -> T + Sync,
{
    let partials: Vec<T> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| (c * CHUNK..((c + 1) * CHUNK).min(n)).fold(T::zero(), |acc, i| acc.add(term(i))))
        .collect();
    partials.into_iter().fold(T::zero(), T::add)
}

/// Values [`chunked_sum`] can add.
trait Summable: Send + Sized {
    fn zero() -> Self;
    fn add(self, other: Self) -> Self;
}

impl Summable for f64 {
    fn zero() -> Self {
        0.0
    }
    fn add(self, other: Self) -> Self {
        self + other
    }
}

impl Summable for DVec3 {
    fn zero() -> Self {
        DVec3::ZERO
    }
    fn add(self, other: Self) -> Self {
        self + other
    }
}

impl Summable for DMat3 {
    fn zero() -> Self {
        DMat3::ZERO
    }
    fn add(self, other: Self) -> Self {
        self + other
    }
}

impl<A: Summable, B: Summable> Summable for (A, B) {
    fn zero() -> Self {
        (A::zero(), B::zero())
    }
    fn add(self, other: Self) -> Self {
        (self.0.add(other.0), self.1.add(other.1))
    }
}

impl<A: Summable, B: Summable, C: Summable> Summable for (A, B, C) {
    fn zero() -> Self {
        (A::zero(), B::zero(), C::zero())
    }
    fn add(self, other: Self) -> Self {
        (
            self.0.add(other.0),
            self.1.add(other.1),
            self.2.add(other.2),
        )
    }
}

/// SVD `m = U diag(d) Vᵀ` of a 3×3 matrix (faer), singular values non-increasing.
fn svd3(m: &DMat3) -> Result<(DMat3, [f64; 3], DMat3), ProcrustesError> {
    if !m.is_finite() {
        return Err(ProcrustesError::Degenerate);
    }
    let a = faer::Mat::<f64>::from_fn(3, 3, |i, j| m.col(j)[i]);
    let svd = a.svd().map_err(|_| ProcrustesError::Svd)?;
    let to_glam = |f: faer::MatRef<'_, f64>| {
        DMat3::from_cols_array_2d(&[0, 1, 2].map(|j| [0, 1, 2].map(|i| f[(i, j)])))
    };
    let d = svd.S().column_vector();
    Ok((to_glam(svd.U()), [d[0], d[1], d[2]], to_glam(svd.V())))
}
