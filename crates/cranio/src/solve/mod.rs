//! Prepared sparse linear solves on faer 0.24: factor once, solve many times.
//!
//! Used by the FSTT radii optimisation (Eq. 2 of §4.2), nonrigid registration (fit + bending
//! energy under a stiffness schedule, §3/§4.3) and harmonic fill of undefined radii (§4.2).
//!
//! Entry points (STYLE.md rule 3: a one-off function plus a prepared struct):
//! - [`SparseCholesky`]: sparse `LLᵀ` of a symmetric positive definite matrix with AMD ordering;
//!   the symbolic analysis is kept, so [`SparseCholesky::factor`] on new values of the same
//!   pattern only redoes the numeric part. [`CholeskyOptions`]: the singular-pivot tolerance
//!   and the [`Parallelism`] of faer's kernels (its global setting, or one thread). The solves
//!   of a factor with at least 2²⁰ entries run the two independent halves of its elimination
//!   tree side by side (`split_solve.rs`; same results on any thread count).
//! - [`LeastSquares`] → [`PreparedLeastSquares`]: weighted stacked blocks
//!   `Σ_k w_k ‖A_k X − B_k‖² + Σ_d w_d Σ_i c_i ‖X_i − T_i‖²` solved through the normal equations;
//!   block weights, diagonal weights and right-hand sides can change between solves while the
//!   pattern and the symbolic analysis are reused. [`least_squares`] is the one-off form.
//! - [`FixedQuadratic`] / [`solve_with_fixed`]: minimise `xᵀQx − 2xᵀc` with the unknowns on a
//!   subset held at given values (libigl `min_quad_with_fixed`); [`harmonic_fill`] and
//!   [`harmonic_fill_columns`] solve `L x = 0` on the unknown vertices.
//! - [`sparse_from_triplets`], [`sparse_diagonal`]: deterministic CSC assembly.
//!
//! All matrices are `faer::sparse::SparseColMat<usize, f64>`; dense data are `faer::Mat<f64>`
//! with one column per right-hand side (`#V×3` for xyz). Failures on bad data (not positive
//! definite, numerically singular, NaN/∞) are [`SolveError`]s naming the system that failed;
//! shape mismatches are programmer errors and panic.

mod assemble;
mod cholesky;
mod fixed;
mod least_squares;
mod split_solve;
#[cfg(test)]
mod tests;

pub use assemble::{sparse_diagonal, sparse_from_triplets, Entry};
pub use cholesky::{CholeskyOptions, Parallelism, SparseCholesky};
pub use fixed::{harmonic_fill, harmonic_fill_columns, solve_with_fixed, FixedQuadratic};
pub use least_squares::{least_squares, BlockId, DiagonalId, LeastSquares, PreparedLeastSquares};

/// Why a sparse solve failed. `what` names the system (e.g. `"harmonic fill"`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// Cholesky met a pivot ≤ 0 (or NaN): the matrix is not positive definite.
    #[error("{what}: matrix is not positive definite (Cholesky pivot {pivot} of {size} is not positive)")]
    NotPositiveDefinite {
        what: &'static str,
        pivot: usize,
        size: usize,
    },
    /// Cholesky succeeded but its smallest pivot is negligible: the system is (numerically)
    /// singular, e.g. an unknown region with no fixed value or a rank-deficient design.
    #[error("{what}: matrix is numerically singular (smallest pivot / largest diagonal = {ratio:.3e} ≤ tolerance {tolerance:.1e})")]
    Singular {
        what: &'static str,
        ratio: f64,
        tolerance: f64,
    },
    /// NaN or infinity in the input.
    #[error("{what}: non-finite value in the {location}")]
    NonFinite {
        what: &'static str,
        location: &'static str,
    },
    /// faer failed for a non-numerical reason (out of memory, index overflow).
    #[error("{what}: sparse linear algebra failed: {cause}")]
    Faer { what: &'static str, cause: String },
}
