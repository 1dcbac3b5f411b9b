//! The prepared bending + fit system of the nonrigid deformation ([`NonrigidSolver`]): `G = AᵀA`
//! of the area-normalised Laplacian `A = ē·M^{-½}L` and its symbolic Cholesky analysis once per
//! template, a numeric factorisation of `diag(c) + k·G` per stiffness step (optionally on a
//! thread of its own), solves for `#V×3` targets or a `#V` scalar field.

use super::RegistrationError;
use crate::laplace::{laplacian_triplets, mixed_voronoi_areas};
use crate::mesh::TriMesh;
use crate::solve::{
    sparse_from_triplets, CholeskyOptions, Parallelism, SolveError, SparseCholesky,
};
use faer::sparse::linalg::matmul::sparse_sparse_matmul;
use faer::sparse::{SparseColMat, SparseColMatRef, SymbolicSparseColMat};
use faer::Mat;
use glam::DVec3;
use std::sync::Arc;

/// The prepared bending + fit system of one template (see [`super`]): the normal matrix
/// `diag(c) + k·G` with the Gram matrix `G = AᵀA` of `A = ē·M^{-½}L` assembled once (upper
/// triangle plus the full diagonal), its symbolic Cholesky analysis done once, and a numeric
/// refactorisation only when `k` or `c` change ([`NonrigidSolver::set_weights`], or
/// [`NonrigidSolver::begin_weights`] on another thread while the current factor still solves).
#[derive(Clone, Debug)]
pub struct NonrigidSolver {
    rest: Vec<DVec3>,
    /// `A` (`#V×#V`).
    bending: SparseColMat<usize, f64>,
    system: Arc<NormalSystem>,
    /// `G·X₀` (`#V×3`).
    bending_rhs: Mat<f64>,
    cholesky: SparseCholesky,
    /// The factor storage of the next [`NonrigidSolver::begin_weights`] (the previous factor).
    spare: Option<SparseCholesky>,
    stiffness: f64,
    coefficients: Vec<f64>,
    is_stale: bool,
    /// Number of numeric factorisations done so far.
    pub factorizations: usize,
}

/// The normal matrix `diag(c) + k·G` of a [`NonrigidSolver`] for any `k` and `c`: `G` on the
/// matrix's pattern (upper triangle, every diagonal entry present).
#[derive(Debug)]
struct NormalSystem {
    pattern: SymbolicSparseColMat<usize>,
    gram: Vec<f64>,
    /// Slot of diagonal entry `i` in the values.
    diagonal_slots: Vec<usize>,
}

impl NormalSystem {
    /// Factors `diag(c) + k·G` into `cholesky` (analysed for this pattern).
    fn factor(
        &self,
        cholesky: &mut SparseCholesky,
        stiffness: f64,
        coefficients: &[f64],
    ) -> Result<(), SolveError> {
        let mut values: Vec<f64> = self.gram.iter().map(|g| stiffness * g).collect();
        for (&s, &c) in self.diagonal_slots.iter().zip(coefficients) {
            values[s] += c;
        }
        cholesky.factor(SparseColMatRef::new(self.pattern.as_ref(), &values))
    }
}

/// A factorisation of [`NonrigidSolver::begin_weights`] running on its own thread.
#[derive(Debug)]
pub struct PendingWeights {
    stiffness: f64,
    coefficients: Vec<f64>,
    factoring: std::thread::JoinHandle<(SparseCholesky, Result<(), SolveError>)>,
}

impl PendingWeights {
    /// The coefficients `c` being factored.
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }
}

fn to_mat(points: &[DVec3]) -> Mat<f64> {
    Mat::from_fn(points.len(), 3, |i, j| points[i][j])
}

fn from_mat(m: &Mat<f64>) -> Vec<DVec3> {
    (0..m.nrows())
        .map(|i| DVec3::new(m[(i, 0)], m[(i, 1)], m[(i, 2)]))
        .collect()
}

/// `A·X` for `A` (CSC) and `X` `#V` points (or scalars).
fn sparse_times_points<T>(a: &SparseColMat<usize, f64>, x: &[T]) -> Vec<T>
where
    T: Copy + Default + std::ops::AddAssign + std::ops::Mul<f64, Output = T>,
{
    let mut out = vec![T::default(); a.nrows()];
    for (j, &xj) in x.iter().enumerate() {
        let rows = a.symbolic().row_idx_of_col_raw(j);
        for (&i, &v) in rows.iter().zip(a.val_of_col(j)) {
            out[i] += xj * v;
        }
    }
    out
}

/// `Aᵀ·Y` for `A` (CSC) and `Y` `#rows` points.
fn transpose_times_points(a: &SparseColMat<usize, f64>, y: &[DVec3]) -> Vec<DVec3> {
    (0..a.ncols())
        .map(|j| {
            let rows = a.symbolic().row_idx_of_col_raw(j);
            rows.iter()
                .zip(a.val_of_col(j))
                .map(|(&i, &v)| v * y[i])
                .sum()
        })
        .collect()
}

impl NonrigidSolver {
    /// Assembles `ē·M^{-½}L` of `template` (its positions are `X₀`) and `G`, and analyses the
    /// pattern (stiffness 1 and coefficients 1 until [`NonrigidSolver::set_weights`]); the
    /// factorisations and solves run with `parallelism`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] if the pattern cannot be analysed.
    pub fn new(template: &TriMesh, parallelism: Parallelism) -> Result<Self, RegistrationError> {
        let options = CholeskyOptions {
            parallelism,
            ..Default::default()
        };
        Self::with_options(template, options)
    }

    /// [`NonrigidSolver::new`] with all the options of its sparse Cholesky factor.
    ///
    /// # Errors
    /// As [`NonrigidSolver::new`].
    pub fn with_options(
        template: &TriMesh,
        options: CholeskyOptions,
    ) -> Result<Self, RegistrationError> {
        const WHAT: &str = "nonrigid normal equations";
        let n = template.vertex_count();
        let areas = mixed_voronoi_areas(template);
        let mean_area = areas.iter().sum::<f64>() / n.max(1) as f64;
        let floor = 1e-3 * mean_area.max(f64::MIN_POSITIVE);
        let edge = template.mean_edge_length();
        let row_scale: Vec<f64> = areas.iter().map(|a| edge / a.max(floor).sqrt()).collect();
        let mut triplets = laplacian_triplets(template);
        for (i, _, v) in &mut triplets {
            *v *= row_scale[*i];
        }
        let bending = sparse_from_triplets(n, n, &triplets);
        drop(triplets);
        if bending.val().iter().any(|v| !v.is_finite()) {
            return Err(SolveError::NonFinite {
                what: WHAT,
                location: "bending matrix",
            }
            .into());
        }
        let faer_error = |e: faer::sparse::FaerError| SolveError::Faer {
            what: WHAT,
            cause: format!("{e:?}"),
        };
        let transposed = bending
            .as_ref()
            .transpose()
            .to_col_major()
            .map_err(faer_error)?;
        let gram = sparse_sparse_matmul(
            transposed.as_ref(),
            bending.as_ref(),
            1.0,
            faer::get_global_parallelism(),
        )
        .map_err(faer_error)?;
        // Upper triangle of G plus the full diagonal (an isolated vertex has an empty column),
        // read off G's sorted columns; the diagonal is each column's last entry.
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::with_capacity(gram.val().len() / 2 + n);
        let mut values = Vec::with_capacity(gram.val().len() / 2 + n);
        col_ptr.push(0);
        for j in 0..n {
            let rows = gram.symbolic().row_idx_of_col_raw(j);
            let mut diagonal = 0.0;
            for (&i, &v) in rows.iter().zip(gram.val_of_col(j)) {
                if i < j {
                    row_idx.push(i);
                    values.push(v);
                } else if i == j {
                    diagonal = v;
                }
            }
            row_idx.push(j);
            values.push(diagonal);
            col_ptr.push(row_idx.len());
        }
        let diagonal_slots: Vec<usize> = col_ptr[1..].iter().map(|&end| end - 1).collect();
        let normal = SparseColMat::new(
            SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx),
            values,
        );
        let rest = template.positions.clone();
        let bending_rhs = to_mat(&{
            let ax0 = sparse_times_points(&bending, &rest);
            // Aᵀ(A X₀) = G X₀.
            sparse_times_points(&transposed, &ax0)
        });
        let cholesky = SparseCholesky::analyze(normal.symbolic(), options, WHAT)?;
        let (pattern, gram) = normal.into_parts();
        Ok(Self {
            rest,
            bending,
            system: Arc::new(NormalSystem {
                pattern,
                gram,
                diagonal_slots,
            }),
            bending_rhs,
            cholesky,
            spare: None,
            stiffness: 1.0,
            coefficients: vec![1.0; n],
            is_stale: true,
            factorizations: 0,
        })
    }

    /// The undeformed positions `X₀`.
    pub fn rest(&self) -> &[DVec3] {
        &self.rest
    }

    /// Measures the bending from `rest` (`#V`; e.g. the template after an affine fit) instead:
    /// the energy becomes `k ‖A (X − rest)‖²` with the operator `A` of the original template.
    ///
    /// # Panics
    /// If `rest` is not `#V` long.
    #[track_caller]
    pub fn set_rest(&mut self, rest: Vec<DVec3>) {
        assert_eq!(rest.len(), self.rest.len(), "#V points expected");
        let a_rest = sparse_times_points(&self.bending, &rest);
        self.bending_rhs = to_mat(&transpose_times_points(&self.bending, &a_rest));
        self.rest = rest;
    }

    /// Sets stiffness `k` and coefficients `c` (`#V`), and refactors numerically (the symbolic
    /// analysis is reused).
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] on a failed factorisation.
    ///
    /// # Panics
    /// If `coefficients` is not `#V` long, or a weight is negative or not finite.
    #[track_caller]
    pub fn set_weights(
        &mut self,
        stiffness: f64,
        coefficients: &[f64],
    ) -> Result<(), RegistrationError> {
        self.check_weights(stiffness, coefficients);
        self.stiffness = stiffness;
        self.coefficients.copy_from_slice(coefficients);
        self.refactor()
    }

    /// [`NonrigidSolver::set_weights`] in two halves: the factorisation for `k` and `c` starts
    /// on a thread of its own, into a second factor, while [`NonrigidSolver::solve`] goes on
    /// with the current weights; [`NonrigidSolver::finish_weights`] waits for it and makes the
    /// new weights current. The same factor as `set_weights`, bit for bit.
    ///
    /// # Panics
    /// As [`NonrigidSolver::set_weights`].
    #[track_caller]
    pub fn begin_weights(&mut self, stiffness: f64, coefficients: Vec<f64>) -> PendingWeights {
        self.check_weights(stiffness, &coefficients);
        let mut cholesky = self.spare.take().unwrap_or_else(|| self.cholesky.sibling());
        let system = Arc::clone(&self.system);
        let c = coefficients.clone();
        let factoring = std::thread::spawn(move || {
            let result = system.factor(&mut cholesky, stiffness, &c);
            (cholesky, result)
        });
        PendingWeights {
            stiffness,
            coefficients,
            factoring,
        }
    }

    /// Waits for the factorisation of [`NonrigidSolver::begin_weights`] and makes its weights
    /// current (the previous factor becomes the next one's storage).
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] on a failed factorisation (the solver then holds no factor
    /// until the next success).
    pub fn finish_weights(&mut self, pending: PendingWeights) -> Result<(), RegistrationError> {
        let (cholesky, result) = match pending.factoring.join() {
            Ok(done) => done,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        self.stiffness = pending.stiffness;
        self.coefficients = pending.coefficients;
        self.factorizations += 1;
        self.spare = Some(std::mem::replace(&mut self.cholesky, cholesky));
        self.is_stale = result.is_err();
        Ok(result?)
    }

    #[track_caller]
    fn check_weights(&self, stiffness: f64, coefficients: &[f64]) {
        assert_eq!(
            coefficients.len(),
            self.rest.len(),
            "one coefficient per vertex"
        );
        assert!(
            stiffness.is_finite()
                && stiffness >= 0.0
                && coefficients.iter().all(|c| c.is_finite() && *c >= 0.0),
            "stiffness and coefficients must be finite and ≥ 0"
        );
    }

    fn refactor(&mut self) -> Result<(), RegistrationError> {
        self.is_stale = true;
        self.factorizations += 1;
        self.system
            .factor(&mut self.cholesky, self.stiffness, &self.coefficients)?;
        self.is_stale = false;
        Ok(())
    }

    /// The energy `Σ c_i ‖X_i − T_i‖² + k ‖A (X − X₀)‖²` at `x`.
    fn energy(&self, x: &[DVec3], targets: &[DVec3]) -> f64 {
        let displacement: Vec<DVec3> = x.iter().zip(&self.rest).map(|(a, b)| *a - *b).collect();
        let bending: f64 = sparse_times_points(&self.bending, &displacement)
            .iter()
            .map(|v| v.length_squared())
            .sum();
        let fit: f64 = x
            .iter()
            .zip(targets)
            .zip(&self.coefficients)
            .map(|((a, t), c)| c * a.distance_squared(*t))
            .sum();
        fit + self.stiffness * bending
    }

    /// Minimises the energy for targets `T` (`#V`); returns `(X, energy at current, energy at X)`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`].
    ///
    /// # Panics
    /// If `current` or `targets` is not `#V` long.
    #[track_caller]
    pub fn solve(
        &mut self,
        current: &[DVec3],
        targets: &[DVec3],
    ) -> Result<(Vec<DVec3>, f64, f64), RegistrationError> {
        let n = self.rest.len();
        assert!(
            current.len() == n && targets.len() == n,
            "#V points expected"
        );
        let k = self.stiffness;
        let rhs = Mat::from_fn(n, 3, |i, j| {
            k * self.bending_rhs[(i, j)] + self.coefficients[i] * targets[i][j]
        });
        let x = from_mat(&self.solve_normal_equations(rhs, "nonrigid normal equations")?);
        let energy_start = self.energy(current, targets);
        let energy = self.energy(&x, targets);
        Ok((x, energy_start, energy))
    }

    /// Minimises `Σ c_i (a_i − τ_i)² + k ‖A a‖²` over a scalar field `a` (`#V`) with the current
    /// factor (the bending of `a` is measured from 0); returns `(a, energy at current, energy at
    /// a)`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`].
    ///
    /// # Panics
    /// If `current` or `targets` is not `#V` long.
    #[track_caller]
    pub fn solve_scalar(
        &mut self,
        current: &[f64],
        targets: &[f64],
    ) -> Result<(Vec<f64>, f64, f64), RegistrationError> {
        let n = self.rest.len();
        assert!(
            current.len() == n && targets.len() == n,
            "#V values expected"
        );
        let rhs = Mat::from_fn(n, 1, |i, _| self.coefficients[i] * targets[i]);
        let x = self.solve_normal_equations(rhs, "normal-offset normal equations")?;
        let a: Vec<f64> = (0..n).map(|i| x[(i, 0)]).collect();
        let energy = |a: &[f64]| {
            let fit: f64 = (a.iter().zip(targets))
                .zip(&self.coefficients)
                .map(|((a, t), c)| c * (a - t) * (a - t))
                .sum();
            let bending: f64 = (sparse_times_points(&self.bending, a).iter())
                .map(|b| b * b)
                .sum();
            fit + self.stiffness * bending
        };
        let (energy_start, energy_end) = (energy(current), energy(&a));
        Ok((a, energy_start, energy_end))
    }

    /// `rhs` (`#V×k`) solved with the normal matrix, refactored first if stale; `what` names
    /// the system when `rhs` is not finite.
    fn solve_normal_equations(
        &mut self,
        mut rhs: Mat<f64>,
        what: &'static str,
    ) -> Result<Mat<f64>, RegistrationError> {
        if self.is_stale {
            self.refactor()?;
        }
        if !(0..rhs.ncols()).all(|j| (0..rhs.nrows()).all(|i| rhs[(i, j)].is_finite())) {
            return Err(SolveError::NonFinite {
                what,
                location: "right-hand side",
            }
            .into());
        }
        self.cholesky.solve_in_place(rhs.as_mut());
        Ok(rhs)
    }
}
