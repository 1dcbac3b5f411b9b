//! The energy of Eq. 6–8 for fixed pairs and the exact minimiser over one linear weight block.
//!
//! With pairs `(x_i, y_i)`, `x_i = Σ_c β_ic X_{v_ic}` (barycentric), weights `ω_i` (`W = Σ ω_i`),
//! and a block `X = X̄ + J w`, the pair Jacobian is `P_i = Σ_c β_ic J_{v_ic}` (`3 × r`) and the
//! block step solves
//!
//! `(Σ ω_i P_iᵀ P_i / W + D) w = Σ ω_i P_iᵀ (y_i − x̄_i) / W + D w̄`, `D = diag(λ / (r σ_k²))`
//!
//! over the free columns (`σ_k > fixed_spread · max σ`), the fixed ones held at `w̄_k`. The Gram
//! matrix and right-hand side are summed over the model's vertices (`quadratic.rs`).

use super::quadratic::{BlockColumns, VertexQuadratic};
use super::FitError;
use crate::procrustes::Similarity;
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
    /// Point-to-plane pairs: the unit model normal `n_i` of each pair, whose residual counts as
    /// `r_iᵀ P_i r_i` with `P_i = μ I + (1 − μ) n_i n_iᵀ` (`μ = tangential`); empty: `P_i = I`,
    /// point to point (Eq. 6).
    pub normals: Vec<DVec3>,
    pub tangential: f64,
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

    /// The `ω`-weighted centroid of the targets (the centre of the joint step's similarity).
    pub fn target_centroid(&self) -> DVec3 {
        let total: f64 = self.weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
        self.targets
            .iter()
            .zip(&self.weights)
            .fold(DVec3::ZERO, |acc, (y, w)| acc + *w * *y)
            / total
    }

    /// Whether the pairs are point to plane (`P_i ≠ I`, see [`Pairs::normals`]).
    pub fn is_point_to_plane(&self) -> bool {
        !self.normals.is_empty()
    }

    /// `P_i v` (see [`Pairs::normals`]).
    pub fn apply_metric(&self, i: usize, v: DVec3) -> DVec3 {
        if self.normals.is_empty() {
            return v;
        }
        crate::registration::correspondence::point_to_plane(v, self.normals[i], self.tangential)
    }

    /// `E_fit = Σ ω_i r_iᵀ P_i r_i / Σ ω_i`, `r_i = y_i − x_i`, for part coordinates `x`
    /// (`Σ ω_i ‖x_i − y_i‖² / Σ ω_i` for point-to-point pairs).
    pub fn fit_energy(&self, x: &[f64]) -> f64 {
        self.fit_energy_moved(x, None)
    }

    /// [`Pairs::fit_energy`] with every target `y_i` replaced by `Γ(y_i)` (`None`: as they are),
    /// without a copy of the pairs.
    pub fn fit_energy_moved(&self, x: &[f64], gamma: Option<&Similarity>) -> f64 {
        let points = self.model_points(x);
        let mut sum = 0.0;
        let mut total = 0.0;
        for (i, ((p, y), w)) in points
            .iter()
            .zip(&self.targets)
            .zip(&self.weights)
            .enumerate()
        {
            let y = gamma.map_or(*y, |g| g.apply(*y));
            let r = y - *p;
            sum += w * r.dot(self.apply_metric(i, r));
            total += w;
        }
        sum / total.max(f64::MIN_POSITIVE)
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
/// weights before the step; it differs only along null directions of the system).
/// `mean`: `X̄` on the part (`3 n`), `jacobian`: `J` (`3n × r`, row-major).
///
/// # Errors
/// [`FitError::Singular`] when the system is zero (no pairs and no prior) or the eigen-solve
/// fails.
pub(crate) fn solve_block(
    quadratic: &VertexQuadratic,
    pairs: &Pairs,
    mean: &[f64],
    jacobian: &[f64],
    prior: &BlockPrior,
    current: &[f64],
) -> Result<Vec<f64>, FitError> {
    let r = prior.mean.len();
    let all: Vec<usize> = (0..r).collect();
    let block = BlockColumns {
        jacobian,
        rank: r,
        columns: &all,
    };
    let (gram, rhs) = quadratic.normal_equations(pairs, mean, &[block], None);
    let free: Vec<usize> = (0..r).filter(|&k| prior.is_free[k]).collect();
    let mut w = prior.mean.clone();
    if free.is_empty() {
        return Ok(w);
    }
    let n = free.len();
    let mut system = Mat::<f64>::zeros(n, n);
    let mut b = vec![0.0; n];
    for (a, &ka) in free.iter().enumerate() {
        let mut value = rhs[ka];
        for k in 0..r {
            if !prior.is_free[k] {
                value -= gram[(ka, k)] * prior.mean[k];
            }
        }
        let d = prior.weight / (prior.spread[ka] * prior.spread[ka]);
        b[a] = value + d * prior.mean[ka];
        for (c, &kc) in free.iter().enumerate() {
            system[(a, c)] = gram[(ka, kc)];
        }
        system[(a, a)] += d;
    }
    // Relative to the current weights: `system δ = b − system w_current`.
    for (a, value) in b.iter_mut().enumerate() {
        for (c, &kc) in free.iter().enumerate() {
            *value -= system[(a, c)] * current[kc];
        }
    }
    let delta = minimum_norm_solve(&system, &b)?;
    for (&k, d) in free.iter().zip(&delta) {
        w[k] = current[k] + d;
    }
    Ok(w)
}
