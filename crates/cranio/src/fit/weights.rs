//! The energy of Eq. 6–8 for fixed pairs and the exact minimiser over one linear weight block.
//!
//! With pairs `(x_i, y_i)`, `x_i = Σ_c β_ic X_{v_ic}` (barycentric), weights `ω_i` (`W = Σ ω_i`),
//! the fit term is `E_fit = Σ ω_i d_iᵀ M_i d_i / W`, `d_i = x_i − y_i`, with the metric
//! `M_i = n_i n_iᵀ + μ (I − n_i n_iᵀ)` of the model's unit normal `n_i` at `x_i` (frozen for the
//! iteration) and `μ` = [`Pairs::tangential`]: `μ = 1` is the paper's point-to-point Eq. 6;
//! `μ < 1` discounts the tangential part of `d_i`, along which closest-point pairs carry no
//! information (point-to-plane ICP; see [`crate::fit::FitOptions::tangential_weight`]). Each pair
//! contributes the three rows `R_i (P_i w + x̄_i − y_i)`, `R_i = [n_i; √μ t_i; √μ s_i]`
//! (`R_iᵀ R_i = M_i`, `t_i`, `s_i` spanning the tangent plane). For a block `X = X̄ + J w`, with
//! `P_i = Σ_c β_ic J_{v_ic}` (`3 × r`), the block step solves
//!
//! `(Σ ω_i P_iᵀ M_i P_i / W + D) w = Σ ω_i P_iᵀ M_i (y_i − x̄_i) / W + D w̄`, `D = diag(λ / (r σ_k²))`
//!
//! over the free columns (`σ_k > fixed_spread · max σ`), the fixed ones held at `w̄_k`, through
//! the quadratic form of the pairs in the vertex positions (`quadratic.rs`, bit-identical for
//! any thread count).

use super::quadratic::{chunked_gram, Quadratic};
use super::FitError;
use faer::Mat;
use glam::DVec3;

/// Eigenvalues of the block system at most this fraction of the largest are null directions.
const NULL_EIGENVALUE: f64 = 1e-10;

/// The kept pairs of one iteration in part-local vertex indices (model frame).
#[derive(Clone, Debug, Default)]
pub(crate) struct Pairs {
    /// Corner vertices and barycentrics of the model point `x_i`.
    pub corners: Vec<([u32; 3], [f64; 3])>,
    /// Scan points `y_i` (model frame).
    pub targets: Vec<DVec3>,
    /// `ω_i`.
    pub weights: Vec<f64>,
    /// Unit model normals `n_i` at `x_i` (empty: point-to-point).
    pub normals: Vec<DVec3>,
    /// `μ ∈ (0, 1]`, the weight of the tangential part of `d_i` (module docs).
    pub tangential: f64,
}

/// An orthonormal basis `[n, t, s]` completing the unit vector `n`.
fn frame(n: DVec3) -> [DVec3; 3] {
    let t = n.any_orthonormal_vector();
    [n, t, n.cross(t)]
}

impl Pairs {
    pub fn len(&self) -> usize {
        self.corners.len()
    }

    /// The model points `x_i` for part coordinates `x` (`3 n_part`).
    pub fn model_points(&self, x: &[f64]) -> Vec<DVec3> {
        self.corners
            .iter()
            .map(|(v, b)| {
                (0..3).fold(DVec3::ZERO, |acc, c| {
                    let i = 3 * v[c] as usize;
                    acc + b[c] * DVec3::new(x[i], x[i + 1], x[i + 2])
                })
            })
            .collect()
    }

    /// Whether the metric is the identity (point-to-point).
    fn is_point_to_point(&self) -> bool {
        self.normals.is_empty() || self.tangential >= 1.0
    }

    /// The rows `R_i` of pair `i` (module docs); `None` for point-to-point.
    pub fn metric_rows(&self, i: usize) -> Option<[DVec3; 3]> {
        if self.is_point_to_point() {
            return None;
        }
        let [n, t, s] = frame(self.normals[i]);
        let root = self.tangential.max(0.0).sqrt();
        Some([n, root * t, root * s])
    }

    /// `d_iᵀ M_i d_i`.
    fn squared_norm(&self, i: usize, d: DVec3) -> f64 {
        if self.is_point_to_point() {
            return d.length_squared();
        }
        let normal = d.dot(self.normals[i]);
        normal * normal + self.tangential * (d.length_squared() - normal * normal)
    }

    /// `E_fit = Σ ω_i d_iᵀ M_i d_i / Σ ω_i` for part coordinates `x` (module docs).
    pub fn fit_energy(&self, x: &[f64]) -> f64 {
        let points = self.model_points(x);
        let mut sum = 0.0;
        let mut total = 0.0;
        for (i, ((p, y), w)) in points
            .iter()
            .zip(&self.targets)
            .zip(&self.weights)
            .enumerate()
        {
            sum += w * self.squared_norm(i, *p - *y);
            total += w;
        }
        sum / total.max(f64::MIN_POSITIVE)
    }

    /// The weighted root mean square pair distance `sqrt(Σ ω_i ‖d_i‖² / Σ ω_i)` (mm).
    pub fn rms_distance(&self, x: &[f64]) -> f64 {
        let points = self.model_points(x);
        let mut sum = 0.0;
        let mut total = 0.0;
        for ((p, y), w) in points.iter().zip(&self.targets).zip(&self.weights) {
            sum += w * p.distance_squared(*y);
            total += w;
        }
        (sum / total.max(f64::MIN_POSITIVE)).sqrt()
    }
}

/// The prior of one block: mean, spread, which columns are free, and `λ / r`.
#[derive(Clone, Debug)]
pub(crate) struct BlockPrior {
    pub mean: Vec<f64>,
    pub spread: Vec<f64>,
    pub is_free: Vec<bool>,
    pub weight: f64,
}

impl BlockPrior {
    pub fn new(mean: Vec<f64>, spread: Vec<f64>, lambda: f64, fixed_spread: f64) -> Self {
        let largest = spread
            .iter()
            .copied()
            .filter(|s| s.is_finite())
            .fold(0.0f64, f64::max);
        let is_free = spread
            .iter()
            .map(|&s| s.is_finite() && s > fixed_spread * largest && s > 0.0)
            .collect();
        let weight = lambda / mean.len().max(1) as f64;
        Self {
            mean,
            spread,
            is_free,
            weight,
        }
    }

    /// `(λ / r) Σ_free ((w_k − w̄_k) / σ_k)²`.
    pub fn energy(&self, w: &[f64]) -> f64 {
        let sum: f64 = (0..w.len())
            .filter(|&k| self.is_free[k])
            .map(|k| ((w[k] - self.mean[k]) / self.spread[k]).powi(2))
            .sum();
        self.weight * sum
    }
}

/// The minimum-norm solution of the symmetric positive semi-definite `system δ = rhs` by its
/// eigen-decomposition (eigenvalues ≤ `NULL_EIGENVALUE` · max are null directions). Without a
/// prior the bilinear model has exactly null directions (`(α w_s, w_f / α)`, and `A(w̄_fstt)`
/// annihilates the near-constant skull column); any minimiser there has the same energy, and
/// the minimum-norm step does not move along them.
///
/// # Errors
/// [`FitError::Singular`] for a zero system or a failed eigen-solve.
pub(crate) fn minimum_norm_solve(system: &Mat<f64>, rhs: &[f64]) -> Result<Vec<f64>, FitError> {
    let n = rhs.len();
    let eigen = system
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| FitError::Singular)?;
    let (values, vectors) = (eigen.S().column_vector(), eigen.U());
    let largest = (0..n).map(|j| values[j]).fold(0.0f64, f64::max);
    if !(largest > 0.0 && largest.is_finite()) {
        return Err(FitError::Singular);
    }
    let mut delta = vec![0.0; n];
    for j in 0..n {
        if values[j] <= NULL_EIGENVALUE * largest {
            continue;
        }
        let projection: f64 = (0..n).map(|a| vectors[(a, j)] * rhs[a]).sum::<f64>() / values[j];
        for (a, d) in delta.iter_mut().enumerate() {
            *d += projection * vectors[(a, j)];
        }
    }
    if delta.iter().all(|d| d.is_finite()) {
        Ok(delta)
    } else {
        Err(FitError::Singular)
    }
}

/// The exact minimiser of `E` over one block (module docs) closest to `current` (the block's
/// weights before the step, at part coordinates `x`; it differs only along null directions of
/// the system). `jacobian`: `J` on the part (`3n × r`, row-major); the normal equations are
/// formed through `quadratic` (`quadratic.rs`): `(Jᵀ H J + D) δ = Jᵀ h − D (w − w̄)`.
///
/// # Errors
/// [`FitError::Singular`] when the system is zero (no pairs and no prior) or the eigen-solve
/// fails.
pub(crate) fn solve_block(
    pairs: &Pairs,
    quadratic: &Quadratic,
    x: &[f64],
    jacobian: &[f64],
    prior: &BlockPrior,
    current: &[f64],
) -> Result<Vec<f64>, FitError> {
    let r = prior.mean.len();
    let free: Vec<usize> = (0..r).filter(|&k| prior.is_free[k]).collect();
    let mut w = current.to_vec();
    if free.is_empty() {
        return Ok(w);
    }
    let n = free.len();
    let j = quadratic.gather(jacobian, r, &free);
    let hj = quadratic.apply(&j, n);
    let h = quadratic.residual(pairs, x);
    let mut z = vec![0.0; hj.len() + h.len()];
    for ((z, hj), h) in z.chunks_exact_mut(n + 1).zip(hj.chunks_exact(n)).zip(&h) {
        z[..n].copy_from_slice(hj);
        z[n] = *h;
    }
    let gram = chunked_gram(&j, n, &z, n + 1);
    let mut system = Mat::<f64>::zeros(n, n);
    let mut b = vec![0.0; n];
    for (a, &ka) in free.iter().enumerate() {
        let d = prior.weight / (prior.spread[ka] * prior.spread[ka]);
        b[a] = gram[(a, n)] - d * (current[ka] - prior.mean[ka]);
        for c in 0..n {
            system[(a, c)] = gram[(a, c)];
        }
        system[(a, a)] += d;
    }
    let delta = minimum_norm_solve(&system, &b)?;
    for (&k, d) in free.iter().zip(&delta) {
        w[k] = current[k] + d;
    }
    Ok(w)
}
