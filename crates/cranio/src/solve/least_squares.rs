//! Weighted stacked sparse least squares through the normal equations, with the sparsity pattern
//! and the symbolic Cholesky analysis kept across changes of weights and right-hand sides.

use super::{sparse_from_triplets, CholeskyOptions, Entry, SolveError, SparseCholesky};
use faer::sparse::linalg::matmul::sparse_sparse_matmul;
use faer::sparse::{SparseColMat, SparseColMatRef, SymbolicSparseColMat};
use faer::{Mat, MatRef};

const WHAT: &str = "least squares normal equations";

/// Handle of a block added by [`LeastSquares::add_block`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BlockId(usize);

/// Handle of a diagonal term added by [`LeastSquares::add_diagonal`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct DiagonalId(usize);

#[derive(Clone, Debug)]
struct Block {
    weight: f64,
    /// `m_k×n`.
    a: SparseColMat<usize, f64>,
    /// `m_k×k`.
    b: Mat<f64>,
}

#[derive(Clone, Debug)]
struct Diagonal {
    weight: f64,
    /// `n` per-unknown coefficients `c_i ≥ 0`.
    coefficients: Vec<f64>,
    /// `n×k` targets `T` (`None`: zero, plain Tikhonov).
    target: Option<Mat<f64>>,
}

/// A weighted sparse least-squares problem in `n` unknowns with `k` right-hand-side columns:
///
/// `min_X  Σ_k w_k ‖A_k X − B_k‖²_F  +  Σ_d w_d Σ_i c_{d,i} ‖X_i − T_{d,i}‖²`
///
/// (`X` is `n×k`, `A_k` is `m_k×n`, `B_k` is `m_k×k`; a diagonal term pulls row `X_i` towards the
/// target row `T_i` with weight `w_d c_i`: Tikhonov regularisation, soft landmarks, or the
/// per-vertex fit term of nonrigid registration). Solved through the normal equations
/// `(Σ w_k A_kᵀA_k + Σ w_d diag(c_d)) X = Σ w_k A_kᵀB_k + Σ w_d diag(c_d) T_d`, whose matrix is
/// sparse, symmetric and positive definite when the problem has a unique minimiser.
///
/// Build it with [`LeastSquares::new`] and the `add_*` methods, then either
/// [`LeastSquares::solve`] once or [`LeastSquares::prepare`] for repeated solves.
#[derive(Clone, Debug)]
pub struct LeastSquares {
    unknowns: usize,
    columns: usize,
    blocks: Vec<Block>,
    diagonals: Vec<Diagonal>,
    options: CholeskyOptions,
}

#[track_caller]
fn check_weight(weight: f64) {
    assert!(
        weight.is_finite() && weight >= 0.0,
        "least-squares weight must be finite and ≥ 0, got {weight}"
    );
}

impl LeastSquares {
    /// An empty problem in `unknowns` unknowns with `columns` right-hand-side columns.
    pub fn new(unknowns: usize, columns: usize) -> Self {
        Self {
            unknowns,
            columns,
            blocks: Vec::new(),
            diagonals: Vec::new(),
            options: CholeskyOptions::default(),
        }
    }

    /// The same problem with other factorisation options.
    pub fn with_options(mut self, options: CholeskyOptions) -> Self {
        self.options = options;
        self
    }

    /// Adds `w ‖A X − B‖²` with `A` `m×n` and `B` `m×k`.
    ///
    /// # Panics
    /// On a shape mismatch or a weight that is negative or not finite.
    #[track_caller]
    pub fn add_block(&mut self, weight: f64, a: SparseColMat<usize, f64>, b: Mat<f64>) -> BlockId {
        check_weight(weight);
        assert!(
            a.ncols() == self.unknowns && b.nrows() == a.nrows() && b.ncols() == self.columns,
            "block shapes: A is {}×{}, B is {}×{}, expected m×{} and m×{}",
            a.nrows(),
            a.ncols(),
            b.nrows(),
            b.ncols(),
            self.unknowns,
            self.columns
        );
        self.blocks.push(Block { weight, a, b });
        BlockId(self.blocks.len() - 1)
    }

    /// [`LeastSquares::add_block`] with `A` (`rows×n`) given as triplets (duplicates summed).
    ///
    /// # Panics
    /// As [`LeastSquares::add_block`], or on a triplet out of range.
    #[track_caller]
    pub fn add_block_triplets(
        &mut self,
        weight: f64,
        rows: usize,
        triplets: &[Entry],
        b: Mat<f64>,
    ) -> BlockId {
        let a = sparse_from_triplets(rows, self.unknowns, triplets);
        self.add_block(weight, a, b)
    }

    /// Adds `w Σ_i c_i ‖X_i − T_i‖²` (`c`: `n` coefficients ≥ 0; `T`: `n×k`, `None` = 0).
    ///
    /// # Panics
    /// On a shape mismatch, or a negative or non-finite weight or coefficient.
    #[track_caller]
    pub fn add_diagonal(
        &mut self,
        weight: f64,
        coefficients: Vec<f64>,
        target: Option<Mat<f64>>,
    ) -> DiagonalId {
        check_weight(weight);
        self.check_diagonal(&coefficients, target.as_ref().map(|t| t.as_ref()));
        self.diagonals.push(Diagonal {
            weight,
            coefficients,
            target,
        });
        DiagonalId(self.diagonals.len() - 1)
    }

    /// Adds the Tikhonov term `w ‖X‖²`.
    pub fn add_tikhonov(&mut self, weight: f64) -> DiagonalId {
        self.add_diagonal(weight, vec![1.0; self.unknowns], None)
    }

    #[track_caller]
    fn check_diagonal(&self, coefficients: &[f64], target: Option<MatRef<'_, f64>>) {
        assert!(
            coefficients.len() == self.unknowns,
            "diagonal term has {} coefficients for {} unknowns",
            coefficients.len(),
            self.unknowns
        );
        assert!(
            coefficients.iter().all(|c| c.is_finite() && *c >= 0.0),
            "diagonal coefficients must be finite and ≥ 0"
        );
        if let Some(t) = target {
            assert!(
                t.nrows() == self.unknowns && t.ncols() == self.columns,
                "diagonal target is {}×{}, expected {}×{}",
                t.nrows(),
                t.ncols(),
                self.unknowns,
                self.columns
            );
        }
    }

    /// Number of unknowns `n`.
    pub fn unknowns(&self) -> usize {
        self.unknowns
    }

    /// Number of right-hand-side columns `k`.
    pub fn columns(&self) -> usize {
        self.columns
    }

    /// Builds the normal-equation pattern, analyses and factors it.
    ///
    /// # Errors
    /// [`SolveError`] for non-finite data, a singular or indefinite normal matrix.
    pub fn prepare(self) -> Result<PreparedLeastSquares, SolveError> {
        PreparedLeastSquares::new(self)
    }

    /// One-off solve: the `n×k` minimiser `X`.
    ///
    /// # Errors
    /// As [`LeastSquares::prepare`] and [`PreparedLeastSquares::solve`].
    pub fn solve(self) -> Result<Mat<f64>, SolveError> {
        self.prepare()?.solve()
    }

    /// The energy of the problem at the `n×k` point `x`.
    ///
    /// # Panics
    /// If `x` is not `n×k`.
    #[track_caller]
    pub fn energy(&self, x: MatRef<'_, f64>) -> f64 {
        assert!(x.nrows() == self.unknowns && x.ncols() == self.columns);
        let mut energy = 0.0;
        for block in &self.blocks {
            let residual = sparse_times_dense(block.a.as_ref(), x);
            energy +=
                block.weight * frobenius_distance_squared(residual.as_ref(), block.b.as_ref());
        }
        for d in &self.diagonals {
            for (i, &c) in d.coefficients.iter().enumerate() {
                let row: f64 = (0..self.columns)
                    .map(|j| {
                        let t = d.target.as_ref().map_or(0.0, |t| t[(i, j)]);
                        (x[(i, j)] - t).powi(2)
                    })
                    .sum();
                energy += d.weight * c * row;
            }
        }
        energy
    }
}

/// `min ‖A X − B‖²` for `A` `m×n` (full column rank) and `B` `m×k`: the one-off form.
///
/// # Errors
/// As [`LeastSquares::solve`]; [`SolveError::Singular`] when `A` is rank-deficient.
#[track_caller]
pub fn least_squares(a: SparseColMat<usize, f64>, b: Mat<f64>) -> Result<Mat<f64>, SolveError> {
    let mut problem = LeastSquares::new(a.ncols(), b.ncols());
    problem.add_block(1.0, a, b);
    problem.solve()
}

/// A [`LeastSquares`] problem with its normal-equation pattern, the block Gram matrices `A_kᵀA_k`
/// and `A_kᵀB_k`, and the symbolic Cholesky analysis computed once.
///
/// Changing weights or coefficients ([`PreparedLeastSquares::set_block_weight`],
/// [`PreparedLeastSquares::set_diagonal`]) marks the matrix stale: the next
/// [`PreparedLeastSquares::solve`] (or an explicit [`PreparedLeastSquares::refactor`]) refills
/// the values in place — a weighted sum of the stored Gram values, no sparse product — and redoes
/// only the numeric factorisation. Changing right-hand sides or targets needs no refactorisation.
#[derive(Clone, Debug)]
pub struct PreparedLeastSquares {
    problem: LeastSquares,
    /// `n×n` normal matrix (full symmetric storage, every diagonal entry present).
    normal: SparseColMat<usize, f64>,
    /// Per block: the values of `A_kᵀA_k` and their slots in `normal`'s value array.
    grams: Vec<(Vec<f64>, Vec<usize>)>,
    /// Slot of diagonal entry `i` in `normal`'s value array.
    diagonal_slots: Vec<usize>,
    /// Per block: `A_kᵀB_k` (`n×k`).
    block_rhs: Vec<Mat<f64>>,
    cholesky: SparseCholesky,
    is_stale: bool,
}

impl PreparedLeastSquares {
    fn new(problem: LeastSquares) -> Result<Self, SolveError> {
        let n = problem.unknowns;
        let faer_error = |e: faer::sparse::FaerError| SolveError::Faer {
            what: WHAT,
            cause: format!("{e:?}"),
        };
        let mut grams_csc = Vec::with_capacity(problem.blocks.len());
        for block in &problem.blocks {
            if block.a.val().iter().any(|v| !v.is_finite()) {
                return Err(SolveError::NonFinite {
                    what: WHAT,
                    location: "block matrix",
                });
            }
            let at = block
                .a
                .as_ref()
                .transpose()
                .to_col_major()
                .map_err(faer_error)?;
            let gram = sparse_sparse_matmul(
                at.as_ref(),
                block.a.as_ref(),
                1.0,
                faer::get_global_parallelism(),
            )
            .map_err(faer_error)?;
            grams_csc.push(gram);
        }
        // Union pattern: every Gram entry plus the full diagonal, sorted per column.
        let mut columns: Vec<Vec<usize>> = (0..n).map(|j| vec![j]).collect();
        for gram in &grams_csc {
            for (j, column) in columns.iter_mut().enumerate() {
                column.extend_from_slice(gram.symbolic().row_idx_of_col_raw(j));
            }
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for column in &mut columns {
            column.sort_unstable();
            column.dedup();
            row_idx.extend_from_slice(column);
            col_ptr.push(row_idx.len());
        }
        drop(columns);
        let slot = |i: usize, j: usize| -> usize {
            let rows = &row_idx[col_ptr[j]..col_ptr[j + 1]];
            col_ptr[j]
                + rows
                    .binary_search(&i)
                    .expect("entry is in the union pattern")
        };
        let diagonal_slots: Vec<usize> = (0..n).map(|i| slot(i, i)).collect();
        let grams: Vec<(Vec<f64>, Vec<usize>)> = grams_csc
            .iter()
            .map(|gram| {
                let mut slots = Vec::with_capacity(gram.val().len());
                for j in 0..n {
                    for &i in gram.symbolic().row_idx_of_col_raw(j) {
                        slots.push(slot(i, j));
                    }
                }
                (gram.val().to_vec(), slots)
            })
            .collect();
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let normal = SparseColMat::new(pattern, vec![0.0; nnz]);
        let block_rhs = problem
            .blocks
            .iter()
            .map(|block| transpose_times_dense(block.a.as_ref(), block.b.as_ref()))
            .collect();
        let cholesky = SparseCholesky::analyze(normal.symbolic(), problem.options, WHAT)?;
        let mut prepared = Self {
            problem,
            normal,
            grams,
            diagonal_slots,
            block_rhs,
            cholesky,
            is_stale: true,
        };
        prepared.refactor()?;
        Ok(prepared)
    }

    /// The problem as currently weighted.
    pub fn problem(&self) -> &LeastSquares {
        &self.problem
    }

    /// Sets the weight `w_k` of a block (the matrix becomes stale).
    ///
    /// # Panics
    /// On a negative or non-finite weight.
    #[track_caller]
    pub fn set_block_weight(&mut self, id: BlockId, weight: f64) {
        check_weight(weight);
        self.problem.blocks[id.0].weight = weight;
        self.is_stale = true;
    }

    /// Replaces the right-hand side `B_k` (`m_k×k`) of a block; no refactorisation needed.
    ///
    /// # Panics
    /// On a shape mismatch.
    #[track_caller]
    pub fn set_block_rhs(&mut self, id: BlockId, b: Mat<f64>) {
        let block = &mut self.problem.blocks[id.0];
        assert!(
            b.nrows() == block.b.nrows() && b.ncols() == block.b.ncols(),
            "block right-hand side is {}×{}, expected {}×{}",
            b.nrows(),
            b.ncols(),
            block.b.nrows(),
            block.b.ncols()
        );
        self.block_rhs[id.0] = transpose_times_dense(block.a.as_ref(), b.as_ref());
        block.b = b;
    }

    /// Sets the weight `w_d` and the `n` coefficients `c_d` of a diagonal term (the matrix
    /// becomes stale).
    ///
    /// # Panics
    /// On a length mismatch or negative / non-finite values.
    #[track_caller]
    pub fn set_diagonal(&mut self, id: DiagonalId, weight: f64, coefficients: &[f64]) {
        check_weight(weight);
        self.problem.check_diagonal(coefficients, None);
        let d = &mut self.problem.diagonals[id.0];
        d.weight = weight;
        d.coefficients.copy_from_slice(coefficients);
        self.is_stale = true;
    }

    /// Sets the weight `w_d` of a diagonal term (the matrix becomes stale).
    #[track_caller]
    pub fn set_diagonal_weight(&mut self, id: DiagonalId, weight: f64) {
        check_weight(weight);
        self.problem.diagonals[id.0].weight = weight;
        self.is_stale = true;
    }

    /// Replaces the `n×k` target `T_d` of a diagonal term; no refactorisation needed.
    ///
    /// # Panics
    /// On a shape mismatch.
    #[track_caller]
    pub fn set_diagonal_target(&mut self, id: DiagonalId, target: Mat<f64>) {
        self.problem.check_diagonal(
            &self.problem.diagonals[id.0].coefficients,
            Some(target.as_ref()),
        );
        self.problem.diagonals[id.0].target = Some(target);
    }

    /// Refills the normal matrix from the current weights and refactors it numerically, reusing
    /// the symbolic analysis.
    ///
    /// # Errors
    /// [`SolveError`] when the weighted normal matrix is singular or not positive definite (then
    /// [`PreparedLeastSquares::solve`] retries the factorisation).
    pub fn refactor(&mut self) -> Result<(), SolveError> {
        let values = self.normal.val_mut();
        values.fill(0.0);
        for (block, (gram, slots)) in self.problem.blocks.iter().zip(&self.grams) {
            let w = block.weight;
            if w != 0.0 {
                for (&s, &v) in slots.iter().zip(gram) {
                    values[s] += w * v;
                }
            }
        }
        for d in &self.problem.diagonals {
            for (&s, &c) in self.diagonal_slots.iter().zip(&d.coefficients) {
                values[s] += d.weight * c;
            }
        }
        self.is_stale = true;
        self.cholesky.factor(self.normal.as_ref())?;
        self.is_stale = false;
        Ok(())
    }

    /// The `n×n` normal matrix as of the last [`PreparedLeastSquares::refactor`] (full symmetric
    /// storage).
    pub fn normal_matrix(&self) -> SparseColMatRef<'_, usize, f64> {
        self.normal.as_ref()
    }

    /// The `n×k` right-hand side `Σ w_k A_kᵀB_k + Σ w_d diag(c_d) T_d` of the normal equations.
    pub fn normal_rhs(&self) -> Mat<f64> {
        let (n, k) = (self.problem.unknowns, self.problem.columns);
        let mut rhs = Mat::<f64>::zeros(n, k);
        for (block, atb) in self.problem.blocks.iter().zip(&self.block_rhs) {
            if block.weight != 0.0 {
                rhs += faer::Scale(block.weight) * atb;
            }
        }
        for d in &self.problem.diagonals {
            if let Some(t) = &d.target {
                for j in 0..k {
                    for i in 0..n {
                        rhs[(i, j)] += d.weight * d.coefficients[i] * t[(i, j)];
                    }
                }
            }
        }
        rhs
    }

    /// The `n×k` minimiser for the current weights and right-hand sides (refactors first if the
    /// weights changed).
    ///
    /// # Errors
    /// [`SolveError`] from the refactorisation, or [`SolveError::NonFinite`] for a non-finite
    /// right-hand side.
    pub fn solve(&mut self) -> Result<Mat<f64>, SolveError> {
        if self.is_stale {
            self.refactor()?;
        }
        let rhs = self.normal_rhs();
        if !all_finite(rhs.as_ref()) {
            return Err(SolveError::NonFinite {
                what: WHAT,
                location: "right-hand side",
            });
        }
        Ok(self.cholesky.solve(rhs.as_ref()))
    }
}

pub(super) fn all_finite(m: MatRef<'_, f64>) -> bool {
    (0..m.ncols()).all(|j| (0..m.nrows()).all(|i| m[(i, j)].is_finite()))
}

/// `AᵀB` for `A` `m×n` (CSC) and `B` `m×k`, by column dot products (fixed order).
pub(super) fn transpose_times_dense(
    a: SparseColMatRef<'_, usize, f64>,
    b: MatRef<'_, f64>,
) -> Mat<f64> {
    Mat::from_fn(a.ncols(), b.ncols(), |j, c| {
        let rows = a.symbolic().row_idx_of_col_raw(j);
        rows.iter()
            .zip(a.val_of_col(j))
            .map(|(&i, &v)| v * b[(i, c)])
            .sum()
    })
}

/// `A X` for `A` `m×n` (CSC) and `X` `n×k` (fixed order).
pub(super) fn sparse_times_dense(
    a: SparseColMatRef<'_, usize, f64>,
    x: MatRef<'_, f64>,
) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(a.nrows(), x.ncols());
    for c in 0..x.ncols() {
        for j in 0..a.ncols() {
            let xj = x[(j, c)];
            for (&i, &v) in a
                .symbolic()
                .row_idx_of_col_raw(j)
                .iter()
                .zip(a.val_of_col(j))
            {
                out[(i, c)] += v * xj;
            }
        }
    }
    out
}

fn frobenius_distance_squared(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> f64 {
    (0..a.ncols())
        .flat_map(|j| (0..a.nrows()).map(move |i| (a[(i, j)] - b[(i, j)]).powi(2)))
        .sum()
}
