//! Quadratic minimisation with Dirichlet (fixed-value) constraints, and harmonic fill.

use super::least_squares::{all_finite, sparse_times_dense};
use super::{sparse_from_triplets, CholeskyOptions, Entry, SolveError, SparseCholesky};
use faer::sparse::{SparseColMat, SparseColMatRef};
use faer::{Mat, MatRef};

/// A prepared solver for `min_x xᵀQx − 2xᵀc` subject to `x_i = y_i` for the fixed `i`
/// (libigl `min_quad_with_fixed`), for `n×k` data (one column per right-hand side).
///
/// The fixed unknowns are eliminated: with `u` the free and `f` the fixed indices,
/// `Q_uu x_u = c_u − Q_uf y_f`. `Q_uu` is factored once ([`FixedQuadratic::new`]) and reused for
/// any `c` and `y` ([`FixedQuadratic::solve`]). `Q` must be symmetric with both triangles stored
/// and positive definite on the free unknowns. For a least-squares energy `‖AX − B‖²` use
/// `Q = AᵀA`, `c = AᵀB` (e.g. [`super::PreparedLeastSquares::normal_matrix`] / `normal_rhs`).
#[derive(Clone, Debug)]
pub struct FixedQuadratic {
    is_fixed: Vec<bool>,
    /// Free index of each unknown (`usize::MAX` for a fixed one).
    free_index: Vec<usize>,
    free: Vec<usize>,
    /// `#free×n` block `Q_u·` restricted to fixed columns (free columns are zero).
    q_uf: SparseColMat<usize, f64>,
    cholesky: SparseCholesky,
}

impl FixedQuadratic {
    /// Eliminates the unknowns with `is_fixed[i]` from the `n×n` matrix `Q` and factors `Q_uu`.
    /// `what` names the system in errors.
    ///
    /// # Errors
    /// [`SolveError`] when `Q_uu` is not positive definite or singular — e.g. for a Laplacian, a
    /// connected region of free vertices without any fixed vertex.
    ///
    /// # Panics
    /// If `Q` is not square or `is_fixed.len() != n`.
    #[track_caller]
    pub fn new(
        q: SparseColMatRef<'_, usize, f64>,
        is_fixed: &[bool],
        options: CholeskyOptions,
        what: &'static str,
    ) -> Result<Self, SolveError> {
        let n = q.nrows();
        assert!(
            q.ncols() == n && is_fixed.len() == n,
            "{what}: Q is {}×{}, is_fixed has {} entries",
            q.nrows(),
            q.ncols(),
            is_fixed.len()
        );
        let free: Vec<usize> = (0..n).filter(|&i| !is_fixed[i]).collect();
        let mut free_index = vec![usize::MAX; n];
        for (u, &i) in free.iter().enumerate() {
            free_index[i] = u;
        }
        let mut uu: Vec<Entry> = Vec::new();
        let mut uf: Vec<Entry> = Vec::new();
        for j in 0..n {
            let rows = q.symbolic().row_idx_of_col_raw(j);
            for (&i, &v) in rows.iter().zip(q.val_of_col(j)) {
                if is_fixed[i] {
                    continue;
                }
                if is_fixed[j] {
                    uf.push((free_index[i], j, v));
                } else {
                    uu.push((free_index[i], free_index[j], v));
                }
            }
        }
        let m = free.len();
        let q_uu = sparse_from_triplets(m, m, &uu);
        let q_uf = sparse_from_triplets(m, n, &uf);
        let cholesky = SparseCholesky::new(q_uu.as_ref(), options, what)?;
        Ok(Self {
            is_fixed: is_fixed.to_vec(),
            free_index,
            free,
            q_uf,
            cholesky,
        })
    }

    /// The prepared harmonic fill of [`harmonic_fill_columns`] (`Q = −L`, the rows with
    /// `is_known` fixed), for filling many data with one factorisation.
    ///
    /// # Errors
    /// As [`harmonic_fill_columns`].
    #[track_caller]
    pub fn harmonic(
        laplacian: SparseColMatRef<'_, usize, f64>,
        is_known: &[bool],
        what: &'static str,
    ) -> Result<Self, SolveError> {
        let (symbolic, v) = laplacian.parts();
        let negated = SparseColMat::new(
            symbolic.to_owned().map_err(|e| SolveError::Faer {
                what,
                cause: format!("{e:?}"),
            })?,
            v.iter().map(|x| -x).collect(),
        );
        Self::new(negated.as_ref(), is_known, CholeskyOptions::default(), what)
    }

    /// Number of free unknowns.
    pub fn free_count(&self) -> usize {
        self.free.len()
    }

    /// The `n×k` minimiser: rows of fixed unknowns are copied from `values` (exactly), the free
    /// rows solve `Q_uu x_u = c_u − Q_uf y_f`. `linear` is the `n×k` term `c` (`None` = 0);
    /// rows of `values` at free unknowns are ignored.
    ///
    /// # Errors
    /// [`SolveError::NonFinite`] for NaN/∞ in the used rows of `values` or in `linear`.
    ///
    /// # Panics
    /// On a shape mismatch.
    #[track_caller]
    pub fn solve(
        &self,
        linear: Option<MatRef<'_, f64>>,
        values: MatRef<'_, f64>,
    ) -> Result<Mat<f64>, SolveError> {
        let n = self.is_fixed.len();
        let k = values.ncols();
        assert!(
            values.nrows() == n,
            "values has {} rows for {n} unknowns",
            values.nrows()
        );
        if let Some(c) = linear {
            assert!(
                c.nrows() == n && c.ncols() == k,
                "linear term shape mismatch"
            );
            if !all_finite(c) {
                return Err(self.non_finite("linear term"));
            }
        }
        // y_f: the fixed values, zero at free rows (Q_uf has no free columns anyway).
        let y = Mat::from_fn(n, k, |i, j| {
            if self.is_fixed[i] {
                values[(i, j)]
            } else {
                0.0
            }
        });
        if !all_finite(y.as_ref()) {
            return Err(self.non_finite("fixed values"));
        }
        let q_uf_y = sparse_times_dense(self.q_uf.as_ref(), y.as_ref());
        let rhs = Mat::from_fn(self.free.len(), k, |u, j| {
            linear.map_or(0.0, |c| c[(self.free[u], j)]) - q_uf_y[(u, j)]
        });
        let x_free = self.cholesky.solve(rhs.as_ref());
        Ok(Mat::from_fn(n, k, |i, j| match self.free_index[i] {
            usize::MAX => y[(i, j)],
            u => x_free[(u, j)],
        }))
    }

    fn non_finite(&self, location: &'static str) -> SolveError {
        SolveError::NonFinite {
            what: "fixed-value solve",
            location,
        }
    }
}

/// One-off [`FixedQuadratic`]: `argmin xᵀQx − 2xᵀc` with `x_i = values_i` where `is_fixed[i]`.
///
/// # Errors
/// As [`FixedQuadratic::new`] and [`FixedQuadratic::solve`].
#[track_caller]
pub fn solve_with_fixed(
    q: SparseColMatRef<'_, usize, f64>,
    linear: Option<MatRef<'_, f64>>,
    is_fixed: &[bool],
    values: MatRef<'_, f64>,
) -> Result<Mat<f64>, SolveError> {
    FixedQuadratic::new(q, is_fixed, CholeskyOptions::default(), "fixed-value solve")?
        .solve(linear, values)
}

/// Harmonic fill of `#V×k` data: solves `L x = 0` at the unknown rows with the known rows held
/// at `values` (`L`: a `#V×#V` Laplacian, negative semi-definite as in [`crate::laplace`], so
/// `Q = −L`). Rows of `values` at unknown vertices are ignored.
///
/// # Errors
/// [`SolveError::Singular`] / [`SolveError::NotPositiveDefinite`] when a connected group of unknown
/// vertices touches no known vertex; [`SolveError::NonFinite`] for NaN/∞ known values.
///
/// # Panics
/// On a shape mismatch.
#[track_caller]
pub fn harmonic_fill_columns(
    laplacian: SparseColMatRef<'_, usize, f64>,
    is_known: &[bool],
    values: MatRef<'_, f64>,
) -> Result<Mat<f64>, SolveError> {
    FixedQuadratic::harmonic(laplacian, is_known, "harmonic fill")?.solve(None, values)
}

/// Harmonic fill of one scalar per vertex: `known[i] = Some(v)` is kept, `None` is filled so that
/// `(L x)_i = 0` (e.g. FSTT radii where the skull has no partner, §4.2).
///
/// # Errors
/// As [`harmonic_fill_columns`].
#[track_caller]
pub fn harmonic_fill(
    laplacian: SparseColMatRef<'_, usize, f64>,
    known: &[Option<f64>],
) -> Result<Vec<f64>, SolveError> {
    let is_known: Vec<bool> = known.iter().map(Option::is_some).collect();
    let values = Mat::from_fn(known.len(), 1, |i, _| known[i].unwrap_or(0.0));
    let x = harmonic_fill_columns(laplacian, &is_known, values.as_ref())?;
    Ok((0..known.len()).map(|i| x[(i, 0)]).collect())
}
