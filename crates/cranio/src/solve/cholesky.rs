//! [`SparseCholesky`]: faer's sparse `LLᵀ` with the symbolic analysis (AMD ordering, elimination
//! tree, supernodes) kept for refactoring matrices of the same sparsity pattern; the solves of a
//! large supernodal factor run its tree's two halves side by side ([`super::split_solve`]).

use super::split_solve::{SolveSplit, MIN_SPLIT_VALUES};
use super::SolveError;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::linalg::solvers::LltError;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, supernodal::SupernodalLltRef, LltRef, SymbolicCholesky,
    SymbolicCholeskyRaw, SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat, SymbolicSparseColMatRef};
use faer::{Conj, Mat, MatMut, MatRef, Par, Side};
use std::sync::Arc;

/// Options of [`SparseCholesky`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CholeskyOptions {
    /// A factorisation whose smallest pivot `L_kk²` is at most `singular_tolerance · max_k A_kk`
    /// is rejected as numerically singular ([`SolveError::Singular`]). Such a matrix has a
    /// condition number of at least `1 / singular_tolerance`, beyond what f64 solves reliably.
    pub singular_tolerance: f64,
    /// Threads of faer's kernels in the numeric factorisation and the solves (the symbolic
    /// analysis is sequential). The results do not depend on it.
    pub parallelism: Parallelism,
    /// The solves of a large supernodal factor run the two independent halves of its
    /// elimination tree side by side on rayon's pool, whatever [`CholeskyOptions::parallelism`]
    /// (`solve/split_solve.rs`; the results do not depend on the thread count, and differ from
    /// faer's sequential loop only in rounding). `false`: faer's loop.
    pub split_solves: bool,
}

impl Default for CholeskyOptions {
    fn default() -> Self {
        Self {
            singular_tolerance: 1e-12,
            parallelism: Parallelism::default(),
            split_solves: true,
        }
    }
}

/// Threads used by [`SparseCholesky`] (see [`CholeskyOptions::parallelism`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Parallelism {
    /// faer's global setting (`faer::get_global_parallelism`: the rayon pool by default).
    #[default]
    Global,
    /// faer's kernels on one thread: for a caller whose factorisations and solves are too small
    /// to gain from faer's parallel supernodal kernels on few cores (they lose to the
    /// synchronisation when the cores are busy; see `registration::nonrigid`).
    Sequential,
}

impl Parallelism {
    fn par(self) -> Par {
        match self {
            Parallelism::Global => faer::get_global_parallelism(),
            Parallelism::Sequential => Par::Seq,
        }
    }
}

/// A prepared sparse Cholesky solver for a symmetric positive definite `n×n` matrix `A`.
///
/// [`SparseCholesky::analyze`] does the symbolic work once for a sparsity pattern;
/// [`SparseCholesky::factor`] computes the numeric factor for any values on that pattern (call it
/// again when the values change: the symbolic analysis is reused); [`SparseCholesky::solve`]
/// solves for any number of right-hand-side columns. Only the upper triangle of `A` is read, so
/// full symmetric storage and upper-triangle storage both work.
#[derive(Clone, Debug)]
pub struct SparseCholesky {
    symbolic: Arc<SymbolicCholesky<usize>>,
    /// The two-way parallel solve of a large supernodal factor ([`SolveSplit`]).
    split: Option<Arc<SolveSplit>>,
    pattern: SymbolicSparseColMat<usize>,
    factor: Vec<f64>,
    is_factored: bool,
    options: CholeskyOptions,
    what: &'static str,
}

impl SparseCholesky {
    /// Symbolic analysis of the pattern of `A` (AMD fill-reducing ordering, elimination tree,
    /// supernodal structure). `what` names the system in error messages (e.g. `"harmonic fill"`).
    ///
    /// # Errors
    /// [`SolveError::Faer`] when faer runs out of memory or index range.
    ///
    /// # Panics
    /// If `pattern` is not square.
    #[track_caller]
    pub fn analyze(
        pattern: SymbolicSparseColMatRef<'_, usize>,
        options: CholeskyOptions,
        what: &'static str,
    ) -> Result<Self, SolveError> {
        assert!(
            pattern.nrows() == pattern.ncols(),
            "{what}: Cholesky needs a square matrix, got {}×{}",
            pattern.nrows(),
            pattern.ncols()
        );
        let symbolic = factorize_symbolic_cholesky(
            pattern,
            Side::Upper,
            SymmetricOrdering::Amd,
            Default::default(),
        )
        .map_err(|e| SolveError::Faer {
            what,
            cause: format!("{e:?}"),
        })?;
        let split = match symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(s)
                if options.split_solves && symbolic.len_val() >= MIN_SPLIT_VALUES =>
            {
                SolveSplit::new(s).map(Arc::new)
            }
            _ => None,
        };
        Ok(Self {
            factor: vec![0.0; symbolic.len_val()],
            symbolic: Arc::new(symbolic),
            split,
            pattern: pattern.to_owned().map_err(|e| SolveError::Faer {
                what,
                cause: format!("{e:?}"),
            })?,
            is_factored: false,
            options,
            what,
        })
    }

    /// A solver for the same pattern sharing this one's symbolic analysis, with its own factor
    /// storage (not factored yet).
    pub fn sibling(&self) -> Self {
        Self {
            symbolic: Arc::clone(&self.symbolic),
            split: self.split.clone(),
            pattern: self.pattern.clone(),
            factor: vec![0.0; self.factor.len()],
            is_factored: false,
            options: self.options,
            what: self.what,
        }
    }

    /// [`SparseCholesky::analyze`] followed by [`SparseCholesky::factor`].
    ///
    /// # Errors
    /// As those two.
    #[track_caller]
    pub fn new(
        a: SparseColMatRef<'_, usize, f64>,
        options: CholeskyOptions,
        what: &'static str,
    ) -> Result<Self, SolveError> {
        let mut solver = Self::analyze(a.symbolic(), options, what)?;
        solver.factor(a)?;
        Ok(solver)
    }

    /// Numeric factorisation of `A`, which must have the pattern given to
    /// [`SparseCholesky::analyze`] (the symbolic analysis is reused).
    ///
    /// # Errors
    /// [`SolveError::NonFinite`] for NaN/∞ entries, [`SolveError::NotPositiveDefinite`] for a
    /// non-positive pivot, [`SolveError::Singular`] for a pivot below the tolerance of
    /// [`CholeskyOptions`]. After an error the solver holds no factor until the next success.
    ///
    /// # Panics
    /// If the pattern of `a` differs from the analysed one (a programmer error).
    #[track_caller]
    pub fn factor(&mut self, a: SparseColMatRef<'_, usize, f64>) -> Result<(), SolveError> {
        assert!(
            a.symbolic().col_ptr() == self.pattern.col_ptr()
                && a.symbolic().row_idx() == self.pattern.row_idx(),
            "{}: matrix pattern differs from the analysed pattern",
            self.what
        );
        self.is_factored = false;
        let what = self.what;
        if a.val().iter().any(|v| !v.is_finite()) {
            return Err(SolveError::NonFinite {
                what,
                location: "matrix",
            });
        }
        let par = self.options.parallelism.par();
        let scratch = self
            .symbolic
            .factorize_numeric_llt_scratch::<f64>(par, Default::default());
        let mut buffer = MemBuffer::try_new(scratch).map_err(|_| SolveError::Faer {
            what,
            cause: "out of memory for the factorisation workspace".into(),
        })?;
        let result = self.symbolic.factorize_numeric_llt::<f64>(
            &mut self.factor,
            a,
            Side::Upper,
            LltRegularization::default(),
            par,
            MemStack::new(&mut buffer),
            Default::default(),
        );
        if let Err(LltError::NonPositivePivot { index }) = result {
            return Err(SolveError::NotPositiveDefinite {
                what,
                pivot: index,
                size: a.nrows(),
            });
        }
        let largest_diagonal = upper_diagonal(a).fold(0.0f64, |m, d| m.max(d));
        let smallest_pivot = self.pivots().fold(f64::INFINITY, f64::min);
        if smallest_pivot <= self.options.singular_tolerance * largest_diagonal {
            return Err(SolveError::Singular {
                what,
                ratio: smallest_pivot / largest_diagonal,
                tolerance: self.options.singular_tolerance,
            });
        }
        self.is_factored = true;
        Ok(())
    }

    /// The pivots `L_kk²` of the current factor (in the permuted order).
    fn pivots(&self) -> impl Iterator<Item = f64> + '_ {
        let diagonal: Vec<f64> = match self.symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                // Simplicial columns store their diagonal entry first.
                let col_ptr = s.col_ptr();
                (0..s.nrows()).map(|k| self.factor[col_ptr[k]]).collect()
            }
            SymbolicCholeskyRaw::Supernodal(s) => {
                let factor = SupernodalLltRef::new(s, &self.factor);
                (0..s.n_supernodes())
                    .flat_map(|k| {
                        let block = factor.supernode(k).val();
                        (0..block.ncols()).map(move |j| block[(j, j)])
                    })
                    .collect()
            }
        };
        diagonal.into_iter().map(|d| d * d)
    }

    /// Dimension `n` of the system.
    pub fn dimension(&self) -> usize {
        self.symbolic.nrows()
    }

    /// Whether faer chose the supernodal (blocked) factorisation rather than the simplicial one.
    pub fn is_supernodal(&self) -> bool {
        matches!(self.symbolic.raw(), SymbolicCholeskyRaw::Supernodal(_))
    }

    /// The split of the factor's solves and its supernodal structure, if it has one.
    #[cfg(test)]
    pub(super) fn split(
        &self,
    ) -> Option<(
        &SolveSplit,
        &faer::sparse::linalg::cholesky::supernodal::SymbolicSupernodalCholesky<usize>,
    )> {
        match (&self.split, self.symbolic.raw()) {
            (Some(split), SymbolicCholeskyRaw::Supernodal(s)) => Some((split, s)),
            _ => None,
        }
    }

    /// Number of stored entries of the Cholesky factor `L` (fill-in included).
    pub fn factor_nonzeros(&self) -> usize {
        self.factor.len()
    }

    /// Whether a numeric factor is present (the last [`SparseCholesky::factor`] succeeded).
    pub fn is_factored(&self) -> bool {
        self.is_factored
    }

    /// Overwrites the `n×k` `rhs` with `A⁻¹ rhs`.
    ///
    /// # Panics
    /// If there is no factor (the caller ignored a factorisation error) or `rhs` has the wrong
    /// number of rows.
    #[track_caller]
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>) {
        assert!(
            self.is_factored,
            "{}: solve without a successful factorisation",
            self.what
        );
        assert!(
            rhs.nrows() == self.dimension(),
            "{}: right-hand side has {} rows, the system {}",
            self.what,
            rhs.nrows(),
            self.dimension()
        );
        if let (Some(split), SymbolicCholeskyRaw::Supernodal(supernodal)) =
            (&self.split, self.symbolic.raw())
        {
            let mut rhs = rhs;
            let perm = self.symbolic.perm();
            let mut x = match perm {
                Some(perm) => {
                    let fwd = perm.arrays().0;
                    Mat::from_fn(rhs.nrows(), rhs.ncols(), |i, j| rhs[(fwd[i], j)])
                }
                None => rhs.to_owned(),
            };
            split.solve(SupernodalLltRef::new(supernodal, &self.factor), x.as_mut());
            match perm {
                Some(perm) => {
                    let inv = perm.arrays().1;
                    for j in 0..rhs.ncols() {
                        for (i, &p) in inv.iter().enumerate() {
                            rhs[(i, j)] = x[(p, j)];
                        }
                    }
                }
                None => rhs.copy_from(&x),
            }
            return;
        }
        let par = self.options.parallelism.par();
        let scratch = self
            .symbolic
            .solve_in_place_scratch::<f64>(rhs.ncols(), par);
        LltRef::new(&self.symbolic, &self.factor).solve_in_place_with_conj(
            Conj::No,
            rhs,
            par,
            MemStack::new(&mut MemBuffer::new(scratch)),
        );
    }

    /// `A⁻¹ rhs` for an `n×k` right-hand side.
    ///
    /// # Panics
    /// As [`SparseCholesky::solve_in_place`].
    #[track_caller]
    pub fn solve(&self, rhs: MatRef<'_, f64>) -> Mat<f64> {
        let mut x = rhs.to_owned();
        self.solve_in_place(x.as_mut());
        x
    }
}

/// The diagonal entries stored in `a` (absent ones are 0 and not yielded).
fn upper_diagonal<'a>(a: SparseColMatRef<'a, usize, f64>) -> impl Iterator<Item = f64> + 'a {
    (0..a.ncols()).filter_map(move |j| {
        let rows = a.symbolic().row_idx_of_col_raw(j);
        rows.iter()
            .position(|&i| i == j)
            .map(|p| a.val_of_col(j)[p])
    })
}
