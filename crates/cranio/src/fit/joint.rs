//! The joint Gauss–Newton step that follows the block steps of an iteration (an accelerator of
//! the §5.3 block-coordinate descent, for the same fixed pairs and the same energy `E`).
//!
//! Block-coordinate descent on a bilinear model crawls when the blocks are correlated (skull
//! size vs. similarity scale, `w_skull` vs. `w_fstt`). The joint step linearises `E` in all
//! parameters at once — the free columns of every weight block and, unless the pose is fixed, the
//! similarity `Γ(y) = c + e^{δs} R(δω) (y − c) + δt` about the pairs' target centroid `c` — solves
//! the regularised linear least squares (minimum-norm: null directions such as `(α w_s, w_f / α)`
//! stay put), and backtracks `t ∈ {1, ½, ¼, ⅛}` on the exact energy: Eq. 5 along the step is
//! `X(w + tδ) = X + t Σ_b J_b δ_b + t² M ×_s δ_s ×_f δ_f` (exact, bilinear). The step is taken only
//! if it lowers `E`, so `E` still never increases.

use super::blocks::{affine_rows, BlockModel, SecondOrder};
use super::quadratic::{chunked_gram, Quadratic};
use super::weights::{minimum_norm_solve, BlockPrior, Pairs};
use super::FitError;
use crate::procrustes::Similarity;
use faer::Mat;
use glam::{DMat3, DVec3};
use std::ops::Range;

/// Backtracking factors of the step.
const STEPS: [f64; 4] = [1.0, 0.5, 0.25, 0.125];

/// An accepted joint step.
pub(crate) struct JointUpdate {
    pub weights: Vec<Vec<f64>>,
    /// Part coordinates at the new weights.
    pub x: Vec<f64>,
    /// The target update `Γ` (identity for a fixed pose).
    pub gamma: Similarity,
    pub energy: f64,
    /// `J_0` at the new weights when the model provides it ([`super::blocks::SecondOrder`]).
    pub jacobian0: Option<Vec<f64>>,
}

/// The inputs of [`joint_step`], all at the current parameters.
pub(crate) struct JointInput<'a> {
    pub model: &'a dyn BlockModel,
    pub rows: Range<usize>,
    pub pairs: &'a Pairs,
    /// The quadratic form of `pairs` (`quadratic.rs`).
    pub quadratic: &'a Quadratic,
    /// Part coordinates `X` (`3 n_part`).
    pub x: &'a [f64],
    /// `J_b` on the part rows (row-major, `r_b` columns) for every block.
    pub jacobians: &'a [&'a [f64]],
    pub priors: &'a [BlockPrior],
    pub weights: &'a [Vec<f64>],
    pub has_pose: bool,
    /// Whether the weight blocks take part (`false`: a pose-only step; `jacobians` may be empty).
    pub has_weights: bool,
    /// `E` at the current parameters.
    pub energy: f64,
}

fn cross_matrix_row(u: DVec3, k: usize) -> [f64; 3] {
    match k {
        0 => [0.0, -u.z, u.y],
        1 => [u.z, 0.0, -u.x],
        _ => [-u.y, u.x, 0.0],
    }
}

/// `Γ_t` of the module docs.
fn similarity_step(center: DVec3, pose: &[f64], t: f64) -> Similarity {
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

/// Row `k` of the pose columns `K_i` of a pair with target offset `u = y − c`.
fn pose_row(u: DVec3, k: usize, row: &mut [f64]) {
    row[k] = -1.0;
    row[3..6].copy_from_slice(&cross_matrix_row(u, k));
    row[6] = -u[k];
}

/// The Gauss–Newton system `(Jᵀ M J, Jᵀ M r)` in `[free weights…, pose]` (`n_weights + 7` or
/// `n_weights` unknowns; no prior yet): the weight rows through the quadratic form of the pairs
/// (`quadratic.rs`), the pose block and its right-hand side summed over the pairs.
fn normal_system(
    input: &JointInput,
    free: &[Vec<usize>],
    offsets: &[usize],
    n_weights: usize,
    center: DVec3,
) -> (Mat<f64>, Vec<f64>) {
    let pairs = input.pairs;
    let n_pose = if input.has_pose { 7 } else { 0 };
    let n = n_weights + n_pose;
    let mut system = Mat::<f64>::zeros(n, n);
    let mut rhs = vec![0.0; n];
    let points = pairs.model_points(input.x);
    if n_weights > 0 {
        let q = input.quadratic;
        let mut j = vec![0.0; 3 * q.len() * n_weights];
        for (b, jacobian) in input.jacobians.iter().enumerate() {
            let r = input.priors[b].mean.len();
            let part = q.gather(jacobian, r, &free[b]);
            let width = free[b].len();
            for (row, source) in j
                .chunks_exact_mut(n_weights)
                .zip(part.chunks_exact(width.max(1)))
            {
                row[offsets[b]..offsets[b] + width].copy_from_slice(&source[..width]);
            }
        }
        let hj = q.apply(&j, n_weights);
        let coupling = if input.has_pose {
            q.scatter_pairs(pairs, 7, &|i, k, row| {
                pose_row(pairs.targets[i] - center, k, row)
            })
        } else {
            Vec::new()
        };
        let h = q.residual(pairs, input.x);
        let width = n_weights + n_pose + 1;
        let mut z = vec![0.0; 3 * q.len() * width];
        for (row, z) in z.chunks_exact_mut(width).enumerate() {
            z[..n_weights].copy_from_slice(&hj[row * n_weights..(row + 1) * n_weights]);
            if n_pose > 0 {
                z[n_weights..n_weights + 7].copy_from_slice(&coupling[row * 7..(row + 1) * 7]);
            }
            z[width - 1] = h[row];
        }
        let gram = chunked_gram(&j, n_weights, &z, width);
        for a in 0..n_weights {
            for c in 0..n_weights + n_pose {
                system[(a, c)] = gram[(a, c)];
                system[(c, a)] = gram[(a, c)];
            }
            rhs[a] = gram[(a, width - 1)];
        }
    }
    if n_pose > 0 {
        let total = pairs.weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
        for (i, point) in points.iter().enumerate() {
            let y = pairs.targets[i];
            let residual = y - *point;
            let mut k_rows = [[0.0; 7]; 3];
            for (k, row) in k_rows.iter_mut().enumerate() {
                pose_row(y - center, k, row);
            }
            let scale = pairs.weights[i] / total;
            // Rows R_i K_i and R_i r_i (R_iᵀ R_i = M_i).
            let metric = pairs
                .metric_rows(i)
                .unwrap_or([DVec3::X, DVec3::Y, DVec3::Z]);
            for m in metric {
                let mut row = [0.0; 7];
                for (c, value) in row.iter_mut().enumerate() {
                    *value = m.x * k_rows[0][c] + m.y * k_rows[1][c] + m.z * k_rows[2][c];
                }
                let r = m.dot(residual);
                for a in 0..7 {
                    rhs[n_weights + a] += scale * row[a] * r;
                    for c in 0..7 {
                        system[(n_weights + a, n_weights + c)] += scale * row[a] * row[c];
                    }
                }
            }
        }
    }
    (system, rhs)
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
        .map(|p| {
            (0..p.mean.len())
                .filter(|&k| input.has_weights && p.is_free[k])
                .collect()
        })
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
    let total: f64 = pairs.weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let center = pairs
        .targets
        .iter()
        .zip(&pairs.weights)
        .fold(DVec3::ZERO, |acc, (y, w)| acc + *w * *y)
        / total;
    let ranks: Vec<usize> = input.priors.iter().map(|p| p.mean.len()).collect();
    let (mut system, rhs) = normal_system(input, &free, &offsets, n_weights, center);
    let mut b = rhs;
    for (block, prior) in input.priors.iter().enumerate() {
        for (a, &column) in free[block].iter().enumerate() {
            let d = prior.weight / (prior.spread[column] * prior.spread[column]);
            let i = offsets[block] + a;
            system[(i, i)] += d;
            b[i] -= d * (input.weights[block][column] - prior.mean[column]);
        }
    }
    let delta = minimum_norm_solve(&system, &b)?;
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
    let second = if n_weights > 0 {
        input.model.second_order(&deltas, input.rows.clone())
    } else {
        None
    };
    let pose = &delta[n_weights..];
    for t in STEPS {
        let weights: Vec<Vec<f64>> = input
            .weights
            .iter()
            .zip(&deltas)
            .map(|(w, d)| w.iter().zip(d).map(|(w, d)| w + t * d).collect())
            .collect();
        let x: Vec<f64> = match &second {
            Some(second) => input
                .x
                .iter()
                .zip(&first)
                .zip(&second.term)
                .map(|((x, f), s)| x + t * f + t * t * s)
                .collect(),
            None => input.x.iter().zip(&first).map(|(x, f)| x + t * f).collect(),
        };
        let gamma = if input.has_pose {
            similarity_step(center, pose, t)
        } else {
            Similarity::identity()
        };
        let mut moved = pairs.clone();
        moved.targets.iter_mut().for_each(|y| *y = gamma.apply(*y));
        let energy = moved.fit_energy(&x)
            + input
                .priors
                .iter()
                .zip(&weights)
                .map(|(p, w)| p.energy(w))
                .sum::<f64>();
        if energy < input.energy {
            let jacobian0 = match (&second, input.jacobians.first()) {
                (Some(SecondOrder { jacobian0_step, .. }), Some(j0)) => Some(
                    j0.iter()
                        .zip(jacobian0_step)
                        .map(|(j, s)| j + t * s)
                        .collect(),
                ),
                _ => None,
            };
            return Ok(Some(JointUpdate {
                weights,
                x,
                gamma,
                energy,
                jacobian0,
            }));
        }
    }
    Ok(None)
}
