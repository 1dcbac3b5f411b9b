//! Deterministic assembly of compressed-sparse-column matrices from triplets.

use faer::sparse::{SparseColMat, SymbolicSparseColMat};

/// One matrix entry `(row, column, value)`.
pub type Entry = (usize, usize, f64);

/// An `nrows × ncols` CSC matrix from `(row, column, value)` triplets; duplicates are summed in
/// input order (so the result is bit-identical for the same input), rows sorted in each column.
///
/// Unlike faer's `try_new_from_triplets`, the summation order is fixed by the input order and the
/// work is one counting sort by column plus a small sort per column.
///
/// # Panics
/// If an index is out of range (a programmer error).
#[track_caller]
pub fn sparse_from_triplets(
    nrows: usize,
    ncols: usize,
    triplets: &[Entry],
) -> SparseColMat<usize, f64> {
    assert!(
        triplets.iter().all(|&(i, j, _)| i < nrows && j < ncols),
        "triplet index out of range for a {nrows}×{ncols} matrix"
    );
    // Counting sort by column (stable: keeps input order within a column).
    let mut start = vec![0usize; ncols + 1];
    for &(_, j, _) in triplets {
        start[j + 1] += 1;
    }
    for j in 0..ncols {
        start[j + 1] += start[j];
    }
    let mut next = start.clone();
    let mut by_column = vec![(0usize, 0.0f64); triplets.len()];
    for &(i, j, v) in triplets {
        by_column[next[j]] = (i, v);
        next[j] += 1;
    }
    let mut col_ptr = Vec::with_capacity(ncols + 1);
    let mut row_idx = Vec::with_capacity(triplets.len());
    let mut values = Vec::with_capacity(triplets.len());
    col_ptr.push(0);
    for j in 0..ncols {
        let column = &mut by_column[start[j]..start[j + 1]];
        column.sort_by_key(|&(i, _)| i); // stable
        for &(i, v) in column.iter() {
            if row_idx.len() > col_ptr[j] && row_idx.last() == Some(&i) {
                *values.last_mut().unwrap() += v;
            } else {
                row_idx.push(i);
                values.push(v);
            }
        }
        col_ptr.push(row_idx.len());
    }
    // `new_checked` verifies the invariants (sorted, in range).
    let symbolic = SymbolicSparseColMat::new_checked(nrows, ncols, col_ptr, None, row_idx);
    SparseColMat::new(symbolic, values)
}

/// The diagonal `n × n` matrix `diag(d)`.
pub fn sparse_diagonal(d: &[f64]) -> SparseColMat<usize, f64> {
    let n = d.len();
    let symbolic =
        SymbolicSparseColMat::new_checked(n, n, (0..=n).collect(), None, (0..n).collect());
    SparseColMat::new(symbolic, d.to_vec())
}
