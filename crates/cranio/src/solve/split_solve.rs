//! Two-way parallel triangular solves with a supernodal Cholesky factor `LLᵀ` ([`SolveSplit`]).
//!
//! faer's supernodal solve visits the supernodes one after another (its parallelism is inside
//! each supernode's dense kernels, which are too small here to gain from it). But the
//! supernodes form an elimination tree, and disjoint subtrees do not depend on each other:
//! [`SolveSplit::new`] cuts the tree below its top (a few supernodes near the root: the last
//! separators) into two halves of about equal work, so that the forward solve `L y = b` runs
//! the halves side by side and then the top, and the backward solve `Lᵀ x = y` the top and then
//! the halves side by side. In the forward solve both halves update rows of the top; the
//! second half accumulates its updates in a buffer of its own that is added afterwards, so
//! the arithmetic does not depend on the thread count (it differs from faer's sequential order
//! only in the rounding of the top's rows). Each supernode runs faer's own dense kernels
//! (triangular solve, product), sequentially.
//!
//! It pays on large factors with few right-hand sides, such as the nonrigid registration's
//! system (`#V×3`; figures: docs/benchmarks.md, `registration` bench, docs/decisions.md D6).

use faer::linalg::matmul::matmul_with_conj;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place_with_conj, solve_upper_triangular_in_place_with_conj,
};
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::sparse::linalg::cholesky::supernodal::{SupernodalLltRef, SymbolicSupernodalCholesky};
use faer::{Accum, Conj, Mat, MatMut, Par};

/// The halves cut off the tree differ in work by at most this fraction of the total.
const BALANCE: f64 = 0.05;
/// The top may hold at most this fraction of the work (beyond it the split stops gaining).
const MAX_TOP_WORK: f64 = 0.3;
/// Factors with fewer stored entries are solved by faer's sequential loop (the threads cost
/// more than they gain).
pub(super) const MIN_SPLIT_VALUES: usize = 1 << 20;

/// Which part of a [`SolveSplit`] a supernode (or a row, by its supernode) belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(usize)]
enum Part {
    First,
    Second,
    Top,
}

/// The cut of a supernodal elimination tree into two independent halves and the top above
/// them (see the module docs).
#[derive(Clone, Debug)]
pub(super) struct SolveSplit {
    /// The supernodes of each half, ascending (children before parents).
    halves: [Vec<usize>; 2],
    /// The supernodes above the halves, ascending.
    top: Vec<usize>,
    /// The part of each row (factor column, in the factor's permuted order).
    row_part: Vec<Part>,
}

impl SolveSplit {
    /// Cuts the tree of `symbolic`, or `None` when no cut leaves two halves within
    /// [`BALANCE`] with at most [`MAX_TOP_WORK`] of the work above them.
    pub(super) fn new(symbolic: &SymbolicSupernodalCholesky<usize>) -> Option<Self> {
        let count = symbolic.n_supernodes();
        let begin = symbolic.supernode_begin();
        let end = symbolic.supernode_end();
        let mut supernode_of_row = vec![0usize; symbolic.nrows()];
        for s in 0..count {
            supernode_of_row[begin[s]..end[s]].fill(s);
        }
        // The parent of a supernode owns the first row below its diagonal block; a parent
        // comes after its children.
        let col_ptr = symbolic.col_ptr_for_row_idx();
        let row_idx = symbolic.row_idx();
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); count];
        let mut roots = Vec::new();
        let mut work = vec![0.0f64; count];
        for s in 0..count {
            let pattern = &row_idx[col_ptr[s]..col_ptr[s + 1]];
            let columns = (end[s] - begin[s]) as f64;
            work[s] += columns * (columns + pattern.len() as f64);
            match pattern.iter().min() {
                Some(&row) => {
                    let parent = supernode_of_row[row];
                    debug_assert!(parent > s, "a parent follows its children");
                    children[parent].push(s);
                    work[parent] += work[s];
                }
                None => roots.push(s),
            }
        }
        // `work` is now the work of each subtree.
        let total: f64 = roots.iter().map(|&r| work[r]).sum();
        let mut frontier = roots;
        let mut top = Vec::new();
        let mut top_work = 0.0;
        let bins = loop {
            frontier.sort_by(|a, b| work[*b].total_cmp(&work[*a]).then(a.cmp(b)));
            let mut bins: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
            let mut loads = [0.0f64; 2];
            for &s in &frontier {
                let lighter = usize::from(loads[1] < loads[0]);
                bins[lighter].push(s);
                loads[lighter] += work[s];
            }
            if (loads[0] - loads[1]).abs() <= BALANCE * total && !bins[1].is_empty() {
                break bins;
            }
            let &heaviest = frontier.first()?;
            if children[heaviest].is_empty() {
                return None;
            }
            let own = work[heaviest] - children[heaviest].iter().map(|&c| work[c]).sum::<f64>();
            top_work += own;
            if top_work > MAX_TOP_WORK * total {
                return None;
            }
            frontier.swap_remove(0);
            frontier.extend_from_slice(&children[heaviest]);
            top.push(heaviest);
        };
        let mut part = vec![Part::Top; count];
        let halves = [Part::First, Part::Second].map(|which| {
            let index = usize::from(which == Part::Second);
            let mut members = Vec::new();
            let mut stack = bins[index].clone();
            while let Some(s) = stack.pop() {
                part[s] = which;
                members.push(s);
                stack.extend_from_slice(&children[s]);
            }
            members.sort_unstable();
            members
        });
        top.sort_unstable();
        let row_part = supernode_of_row.iter().map(|&s| part[s]).collect();
        Some(Self {
            halves,
            top,
            row_part,
        })
    }

    /// Solves `L Lᵀ x = b` in place for the factor `factor` (the permuted system: `x` holds
    /// `P b` on entry and `P x` on exit).
    pub(super) fn solve(&self, factor: SupernodalLltRef<'_, usize, f64>, mut x: MatMut<'_, f64>) {
        let k = x.ncols();
        // Forward: the halves side by side, the second accumulating its updates of the top's
        // rows in its own copy (those rows start at 0 there), then the top.
        let mut second = x.to_owned();
        for (i, part) in self.row_part.iter().enumerate() {
            if *part == Part::Top {
                for j in 0..k {
                    second[(i, j)] = 0.0;
                }
            }
        }
        rayon::join(
            || forward(factor, &self.halves[0], x.rb_mut()),
            || forward(factor, &self.halves[1], second.as_mut()),
        );
        for (i, part) in self.row_part.iter().enumerate() {
            match part {
                Part::Second => (0..k).for_each(|j| x[(i, j)] = second[(i, j)]),
                Part::Top => (0..k).for_each(|j| x[(i, j)] += second[(i, j)]),
                Part::First => {}
            }
        }
        forward(factor, &self.top, x.rb_mut());
        // Backward: the top, then the halves side by side (each reads the top's rows and
        // writes its own).
        backward(factor, &self.top, x.rb_mut());
        let mut second = x.to_owned();
        rayon::join(
            || backward(factor, &self.halves[0], x.rb_mut()),
            || backward(factor, &self.halves[1], second.as_mut()),
        );
        for (i, part) in self.row_part.iter().enumerate() {
            if *part == Part::Second {
                (0..k).for_each(|j| x[(i, j)] = second[(i, j)]);
            }
        }
    }
}

/// The forward substitution `L y = b` restricted to `supernodes` (ascending), in place, as
/// faer's supernodal solve does it for each.
fn forward(factor: SupernodalLltRef<'_, usize, f64>, supernodes: &[usize], mut x: MatMut<'_, f64>) {
    let k = x.ncols();
    let mut scratch = Mat::<f64>::zeros(0, k);
    for &s in supernodes {
        let node = factor.supernode(s);
        let size = node.val().ncols();
        let (top, below) = node.val().split_at_row(size);
        let pattern = node.pattern();
        let mut x_top = x.rb_mut().subrows_mut(node.start(), size);
        solve_lower_triangular_in_place_with_conj(top, Conj::No, x_top.rb_mut(), Par::Seq);
        if pattern.is_empty() {
            continue;
        }
        scratch.resize_with(pattern.len(), k, |_, _| 0.0);
        matmul_with_conj(
            scratch.as_mut(),
            Accum::Replace,
            below,
            Conj::No,
            x_top.rb(),
            Conj::No,
            1.0,
            Par::Seq,
        );
        for j in 0..k {
            for (idx, &i) in pattern.iter().enumerate() {
                x[(i, j)] -= scratch[(idx, j)];
            }
        }
    }
}

/// The backward substitution `Lᵀ x = y` restricted to `supernodes` (visited descending), in
/// place, as faer's supernodal solve does it for each.
fn backward(
    factor: SupernodalLltRef<'_, usize, f64>,
    supernodes: &[usize],
    mut x: MatMut<'_, f64>,
) {
    let k = x.ncols();
    let mut scratch = Mat::<f64>::zeros(0, k);
    for &s in supernodes.iter().rev() {
        let node = factor.supernode(s);
        let size = node.val().ncols();
        let (top, below) = node.val().split_at_row(size);
        let pattern = node.pattern();
        scratch.resize_with(pattern.len(), k, |_, _| 0.0);
        for j in 0..k {
            for (idx, &i) in pattern.iter().enumerate() {
                scratch[(idx, j)] = x[(i, j)];
            }
        }
        let mut x_top = x.rb_mut().subrows_mut(node.start(), size);
        if !pattern.is_empty() {
            matmul_with_conj(
                x_top.rb_mut(),
                Accum::Add,
                below.transpose(),
                Conj::No,
                scratch.as_ref(),
                Conj::No,
                -1.0,
                Par::Seq,
            );
        }
        solve_upper_triangular_in_place_with_conj(
            top.transpose(),
            Conj::No,
            x_top.rb_mut(),
            Par::Seq,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::solve::tests::bending_system;
    use crate::solve::{CholeskyOptions, SparseCholesky};
    use faer::linalg::solvers::Solve;
    use faer::Side;

    fn max_abs(m: &Mat<f64>) -> f64 {
        let mut largest = 0.0f64;
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                largest = largest.max(m[(i, j)].abs());
            }
        }
        largest
    }

    /// A bending system (40962 unknowns) whose factor is large enough to be split.
    fn split_system() -> (faer::sparse::SparseColMat<usize, f64>, SparseCholesky) {
        let a = bending_system(6, 3);
        let solver = SparseCholesky::new(a.as_ref(), CholeskyOptions::default(), "test").unwrap();
        (a, solver)
    }

    #[test]
    fn the_cut_leaves_two_balanced_halves_that_do_not_depend_on_each_other() {
        let (_, solver) = split_system();
        let (split, symbolic) = solver.split().expect("a large supernodal factor is split");
        let count = symbolic.n_supernodes();
        let mut part = vec![None; count];
        for (which, members) in [
            (Part::First, &split.halves[0]),
            (Part::Second, &split.halves[1]),
            (Part::Top, &split.top),
        ] {
            assert!(members.windows(2).all(|w| w[0] < w[1]), "ascending");
            for &s in members {
                assert!(part[s].is_none(), "supernode {s} in two parts");
                part[s] = Some(which);
            }
        }
        assert!(
            part.iter().all(Option::is_some),
            "every supernode has a part"
        );
        let (begin, end) = (symbolic.supernode_begin(), symbolic.supernode_end());
        let (col_ptr, row_idx) = (symbolic.col_ptr_for_row_idx(), symbolic.row_idx());
        let part_of_row = |row: usize| {
            let s = (0..count)
                .find(|&s| begin[s] <= row && row < end[s])
                .unwrap();
            part[s].unwrap()
        };
        let mut work = [0.0f64; 3];
        for s in 0..count {
            let own = part[s].unwrap();
            let pattern = &row_idx[col_ptr[s]..col_ptr[s + 1]];
            let columns = (end[s] - begin[s]) as f64;
            work[own as usize] += columns * (columns + pattern.len() as f64);
            for &row in pattern {
                // A supernode updates rows of its own part or of the top only, and the top
                // updates the top only.
                let target = part_of_row(row);
                assert!(
                    target == own || target == Part::Top,
                    "{s}: {own:?} → {target:?}"
                );
            }
        }
        let total: f64 = work.iter().sum();
        assert!(work[0] > 0.0 && work[1] > 0.0);
        assert!((work[0] - work[1]).abs() <= BALANCE * total, "{work:?}");
        assert!(work[2] <= MAX_TOP_WORK * total, "{work:?}");
    }

    #[test]
    fn the_split_solve_matches_the_sequential_one_on_any_thread_count() {
        let (a, solver) = split_system();
        assert!(solver.split().is_some());
        let mut rng = Rng::new(17);
        let b = Mat::from_fn(a.nrows(), 3, |_, _| rng.uniform() - 0.5);
        let x = solver.solve(b.as_ref());
        let reference = a.as_ref().sp_cholesky(Side::Upper).unwrap().solve(&b);
        let difference = &x - &reference;
        assert!(
            max_abs(&difference) <= 1e-11 * max_abs(&reference),
            "{} vs {}",
            max_abs(&difference),
            max_abs(&reference)
        );
        let residual = &a * &x - &b;
        assert!(max_abs(&residual) <= 1e-10 * max_abs(&b));
        // The same bits on one thread: the halves' arithmetic does not depend on who runs them.
        let one_thread = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let sequential = one_thread.install(|| solver.solve(b.as_ref()));
        assert_eq!(max_abs(&(&x - &sequential)), 0.0);
    }
}
