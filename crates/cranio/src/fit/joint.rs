//! The joint Gauss–Newton step that follows the block steps of an iteration (an accelerator of
//! the §5.3 block-coordinate descent, for the same fixed pairs and the same energy `E`).
//!
//! Block-coordinate descent on a bilinear model crawls when the blocks are correlated (skull
//! size vs. similarity scale, `w_skull` vs. `w_fstt`). The joint step linearises `E` in all
//! parameters at once — the free columns of every weight block and, unless the pose is fixed, the
//! similarity `Γ(y) = c + e^{δs} R(δω) (y − c) + δt` about the pairs' target centroid `c` — solves
//! the regularised linear least squares (minimum-norm: null directions such as `(α w_s, w_f / α)`
//! stay put), and backtracks `t ∈ {1, ½, …, 1/64}` on the exact energy: Eq. 5 along the step is
//! `X(w + tδ) = X + t Σ_b J_b δ_b + t² M ×_s δ_s ×_f δ_f` (exact, bilinear). The step is taken only
//! if it lowers `E`, so `E` still never increases.
//!
//! Trust region (a deviation: §5.3 has none; see `docs/decisions.md`): the step's log-scale
//! change is kept in the range [`JointTrust::log_scale_step`] (the solve is repeated with the
//! scale pinned at the violated bound, an active-set step), and the step is shortened so that
//! the weights move by at most [`JointTrust::max_step_sigma`] prior standard deviations
//! (Euclidean norm over the free columns, `σ` units).

use super::blocks::{affine_rows, BlockModel, StepTerms};
use super::quadratic::{BlockColumns, VertexQuadratic};
use super::weights::{minimum_norm_solve, BlockPrior, Pairs};
use super::FitError;
use crate::procrustes::Similarity;
use glam::{DMat3, DVec3};
use std::ops::Range;

/// Backtracking factors of the step.
const STEPS: [f64; 7] = [1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625];

/// An accepted joint step.
pub(crate) struct JointUpdate {
    pub weights: Vec<Vec<f64>>,
    /// Part coordinates at the new weights.
    pub x: Vec<f64>,
    /// The target update `Γ` (identity for a fixed pose).
    pub gamma: Similarity,
    pub energy: f64,
    /// The accepted step length and the terms along the step (`J_b` at the new weights is
    /// `J_b + t · terms.jacobian_changes[b]`); `None` for a linear model.
    pub t: f64,
    pub terms: Option<StepTerms>,
}

/// The inputs of [`joint_step`], all at the current parameters.
pub(crate) struct JointInput<'a> {
    pub model: &'a dyn BlockModel,
    pub rows: Range<usize>,
    pub pairs: &'a Pairs,
    /// `Q` of `pairs`.
    pub quadratic: &'a VertexQuadratic,
    /// Part coordinates `X` (`3 n_part`).
    pub x: &'a [f64],
    /// `J_b` on the part rows (row-major, `r_b` columns) for every block.
    pub jacobians: &'a [Vec<f64>],
    pub priors: &'a [BlockPrior],
    pub weights: &'a [Vec<f64>],
    pub has_pose: bool,
    /// `E` at the current parameters.
    pub energy: f64,
    pub trust: JointTrust,
}

/// The trust region of one joint step (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct JointTrust {
    /// Allowed range `[lo, hi]` (with `lo ≤ 0 ≤ hi`) of the target update's log-scale `δs`.
    pub log_scale_step: (f64, f64),
    /// Longest weight step, in prior `σ` (Euclidean norm over the free columns).
    pub max_step_sigma: f64,
}

/// `system δ = rhs` with `δ_k` pinned at `value` (row and column `k` replaced by the unit vector).
fn solve_pinned(
    system: &faer::Mat<f64>,
    rhs: &[f64],
    k: usize,
    value: f64,
) -> Result<Vec<f64>, FitError> {
    let mut pinned = system.clone();
    let mut b = rhs.to_vec();
    for (i, b_i) in b.iter_mut().enumerate() {
        *b_i -= system[(i, k)] * value;
        pinned[(i, k)] = 0.0;
        pinned[(k, i)] = 0.0;
    }
    pinned[(k, k)] = 1.0;
    b[k] = value;
    minimum_norm_solve(&pinned, &b)
}

/// `Γ_t` of the module docs.
pub(crate) fn similarity_step(center: DVec3, pose: &[f64], t: f64) -> Similarity {
    let omega = t * DVec3::new(pose[3], pose[4], pose[5]);
    let rotation = if omega.length() > 0.0 {
        DMat3::from_axis_angle(omega.normalize(), omega.length())
    } else {
        DMat3::IDENTITY
    };
    let scale = (t * pose[6]).exp();
    let translation =
        center + t * DVec3::new(pose[0], pose[1], pose[2]) - scale * (rotation * center);
    Similarity {
        scale,
        rotation,
        translation,
    }
}

/// The joint step (module docs); `None` when no backtracking factor lowers `E`.
///
/// # Errors
/// [`FitError::Singular`] when the joint system cannot be solved.
pub(crate) fn joint_step(input: &JointInput) -> Result<Option<JointUpdate>, FitError> {
    let pairs = input.pairs;
    let free: Vec<Vec<usize>> = input
        .priors
        .iter()
        .map(|p| (0..p.mean.len()).filter(|&k| p.is_free[k]).collect())
        .collect();
    let offsets: Vec<usize> = free
        .iter()
        .scan(0, |acc, f| {
            let start = *acc;
            *acc += f.len();
            Some(start)
        })
        .collect();
    let n_weights: usize = free.iter().map(Vec::len).sum();
    let n_pose = if input.has_pose { 7 } else { 0 };
    let n = n_weights + n_pose;
    if n == 0 {
        return Ok(None);
    }
    let center = pairs.target_centroid();
    let ranks: Vec<usize> = input.priors.iter().map(|p| p.mean.len()).collect();
    let blocks: Vec<BlockColumns<'_>> = input
        .jacobians
        .iter()
        .zip(&ranks)
        .zip(&free)
        .map(|((jacobian, &rank), columns)| BlockColumns {
            jacobian,
            rank,
            columns,
        })
        .collect();
    let (mut system, rhs) =
        input
            .quadratic
            .normal_equations(pairs, input.x, &blocks, input.has_pose.then_some(center));
    let mut b = rhs;
    for (block, prior) in input.priors.iter().enumerate() {
        for (a, &column) in free[block].iter().enumerate() {
            let d = prior.weight / (prior.spread[column] * prior.spread[column]);
            let i = offsets[block] + a;
            system[(i, i)] += d;
            b[i] -= d * (input.weights[block][column] - prior.mean[column]);
        }
    }
    let mut delta = minimum_norm_solve(&system, &b)?;
    if input.has_pose {
        let k = n_weights + 6;
        let (lo, hi) = input.trust.log_scale_step;
        let bounded = delta[k].clamp(lo, hi);
        if bounded != delta[k] {
            delta = solve_pinned(&system, &b, k, bounded)?;
        }
    }
    if delta.iter().any(|d| !d.is_finite()) {
        return Err(FitError::Singular);
    }
    let deltas: Vec<Vec<f64>> = free
        .iter()
        .enumerate()
        .map(|(block, columns)| {
            let mut d = vec![0.0; ranks[block]];
            for (a, &column) in columns.iter().enumerate() {
                d[column] = delta[offsets[block] + a];
            }
            d
        })
        .collect();
    let zeros = vec![0.0; input.x.len()];
    let mut first = zeros.clone();
    for (jacobian, d) in input.jacobians.iter().zip(&deltas) {
        let term = affine_rows(&zeros, jacobian, d);
        first.iter_mut().zip(&term).for_each(|(f, t)| *f += t);
    }
    let terms = input.model.step_terms(&deltas, input.rows.clone());
    let second = terms.as_ref().map(|t| &t.second);
    let pose = &delta[n_weights..];
    let step_sigma = free
        .iter()
        .enumerate()
        .flat_map(|(block, columns)| {
            let prior = &input.priors[block];
            columns
                .iter()
                .map(move |&column| (block, column, prior.spread[column]))
        })
        .map(|(block, column, spread)| (deltas[block][column] / spread).powi(2))
        .sum::<f64>()
        .sqrt();
    let longest = if step_sigma > input.trust.max_step_sigma {
        input.trust.max_step_sigma / step_sigma
    } else {
        1.0
    };
    for t in STEPS.map(|t| t * longest) {
        let weights: Vec<Vec<f64>> = input
            .weights
            .iter()
            .zip(&deltas)
            .map(|(w, d)| w.iter().zip(d).map(|(w, d)| w + t * d).collect())
            .collect();
        let x: Vec<f64> = match second {
            Some(second) => input
                .x
                .iter()
                .zip(&first)
                .zip(second.iter())
                .map(|((x, f), s)| x + t * f + t * t * s)
                .collect(),
            None => input.x.iter().zip(&first).map(|(x, f)| x + t * f).collect(),
        };
        let gamma = if input.has_pose {
            similarity_step(center, pose, t)
        } else {
            Similarity::identity()
        };
        let energy = pairs.fit_energy_moved(&x, Some(&gamma))
            + input
                .priors
                .iter()
                .zip(&weights)
                .map(|(p, w)| p.energy(w))
                .sum::<f64>();
        if energy < input.energy {
            return Ok(Some(JointUpdate {
                weights,
                x,
                gamma,
                energy,
                t,
                terms,
            }));
        }
    }
    Ok(None)
}
