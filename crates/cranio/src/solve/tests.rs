use super::*;
use crate::laplace::cotangent_laplacian;
use crate::rng::Rng;
use crate::shapes;
use faer::linalg::solvers::Solve;
use faer::sparse::SparseColMat;
use faer::{Mat, MatRef, Side};
use glam::DVec3;

/// A random `rows×cols` sparse matrix with `per_row` entries per row plus one entry per column
/// (so no column is empty), values normal.
fn random_sparse(
    rng: &mut Rng,
    rows: usize,
    cols: usize,
    per_row: usize,
) -> SparseColMat<usize, f64> {
    let mut triplets = Vec::new();
    for i in 0..rows {
        for _ in 0..per_row {
            triplets.push((i, rng.below(cols), rng.normal()));
        }
    }
    for j in 0..cols {
        triplets.push((rng.below(rows), j, rng.normal()));
    }
    sparse_from_triplets(rows, cols, &triplets)
}

fn random_dense(rng: &mut Rng, rows: usize, cols: usize) -> Mat<f64> {
    Mat::from_fn(rows, cols, |_, _| rng.normal())
}

fn max_abs_diff(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> f64 {
    assert_eq!((a.nrows(), a.ncols()), (b.nrows(), b.ncols()));
    let mut m: f64 = 0.0;
    for j in 0..a.ncols() {
        for i in 0..a.nrows() {
            m = m.max((a[(i, j)] - b[(i, j)]).abs());
        }
    }
    m
}

fn max_abs(a: MatRef<'_, f64>) -> f64 {
    max_abs_diff(a, Mat::<f64>::zeros(a.nrows(), a.ncols()).as_ref())
}

/// Dense reference: the normal equations `Σ w AᵀA + Σ diag`, solved by dense LLᵀ.
struct Dense {
    normal: Mat<f64>,
    rhs: Mat<f64>,
}

impl Dense {
    fn new(n: usize, k: usize) -> Self {
        Self {
            normal: Mat::zeros(n, n),
            rhs: Mat::zeros(n, k),
        }
    }
    fn block(&mut self, w: f64, a: &SparseColMat<usize, f64>, b: &Mat<f64>) {
        let a: Mat<f64> = a.to_dense();
        self.normal += faer::Scale(w) * (a.transpose() * &a);
        self.rhs += faer::Scale(w) * (a.transpose() * b);
    }
    fn diagonal(&mut self, w: f64, c: &[f64], t: &Mat<f64>) {
        for i in 0..c.len() {
            self.normal[(i, i)] += w * c[i];
            for j in 0..t.ncols() {
                self.rhs[(i, j)] += w * c[i] * t[(i, j)];
            }
        }
    }
    fn solve(&self) -> Mat<f64> {
        self.normal.llt(Side::Lower).unwrap().solve(&self.rhs)
    }
}

#[test]
fn least_squares_matches_dense_with_several_blocks_and_columns() {
    let mut rng = Rng::new(1);
    let (n, k) = (60, 3);
    let a1 = random_sparse(&mut rng, 90, n, 3);
    let b1 = random_dense(&mut rng, 90, k);
    let a2 = random_sparse(&mut rng, 40, n, 2);
    let b2 = random_dense(&mut rng, 40, k);
    let c: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
    let t = random_dense(&mut rng, n, k);
    let mut problem = LeastSquares::new(n, k);
    problem.add_block(2.0, a1.clone(), b1.clone());
    problem.add_block(0.5, a2.clone(), b2.clone());
    problem.add_diagonal(0.3, c.clone(), Some(t.clone()));
    problem.add_tikhonov(1e-3);
    let mut dense = Dense::new(n, k);
    dense.block(2.0, &a1, &b1);
    dense.block(0.5, &a2, &b2);
    dense.diagonal(0.3, &c, &t);
    dense.diagonal(1e-3, &vec![1.0; n], &Mat::zeros(n, k));
    let reference = dense.solve();

    let mut prepared = problem.clone().prepare().unwrap();
    let x = prepared.solve().unwrap();
    assert!(max_abs_diff(x.as_ref(), reference.as_ref()) <= 1e-9 * max_abs(reference.as_ref()));
    // The residual of the normal equations is tiny.
    let residual = &dense.normal * &x - &dense.rhs;
    assert!(max_abs(residual.as_ref()) <= 1e-11 * max_abs(dense.rhs.as_ref()));
    // The sparse normal matrix equals the dense one.
    let normal: Mat<f64> = prepared.normal_matrix().to_dense();
    assert!(
        max_abs_diff(normal.as_ref(), dense.normal.as_ref())
            <= 1e-12 * max_abs(dense.normal.as_ref())
    );
    // The one-off form agrees, and the minimiser has the lowest energy nearby.
    let once = problem.clone().solve().unwrap();
    assert_eq!(max_abs_diff(once.as_ref(), x.as_ref()), 0.0);
    let e0 = problem.energy(x.as_ref());
    for _ in 0..5 {
        let moved = &x + faer::Scale(1e-3) * random_dense(&mut rng, n, k);
        assert!(problem.energy(moved.as_ref()) > e0);
    }
}

#[test]
fn refactor_with_new_weights_equals_a_fresh_factorisation() {
    let mut rng = Rng::new(2);
    let (n, k) = (80, 2);
    let a1 = random_sparse(&mut rng, 120, n, 3);
    let b1 = random_dense(&mut rng, 120, k);
    let a2 = random_sparse(&mut rng, 50, n, 4);
    let b2 = random_dense(&mut rng, 50, k);
    let build = |w1: f64, w2: f64, wd: f64, c: &[f64], b1: &Mat<f64>| {
        let mut p = LeastSquares::new(n, k);
        let i1 = p.add_block(w1, a1.clone(), b1.clone());
        let i2 = p.add_block(w2, a2.clone(), b2.clone());
        let id = p.add_diagonal(wd, c.to_vec(), None);
        (p, i1, i2, id)
    };
    let c0 = vec![1.0; n];
    let (problem, i1, i2, id) = build(1.0, 1.0, 0.1, &c0, &b1);
    let mut prepared = problem.prepare().unwrap();
    let first = prepared.solve().unwrap();
    // Stiffness-schedule style: change every weight and the per-unknown coefficients.
    let c1: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
    let b1_new = random_dense(&mut rng, 120, k);
    prepared.set_block_weight(i1, 0.25);
    prepared.set_block_weight(i2, 4.0);
    prepared.set_diagonal(id, 0.02, &c1);
    prepared.set_block_rhs(i1, b1_new.clone());
    let reused = prepared.solve().unwrap();
    let fresh = build(0.25, 4.0, 0.02, &c1, &b1_new).0.solve().unwrap();
    assert_eq!(
        max_abs_diff(reused.as_ref(), fresh.as_ref()),
        0.0,
        "refactor must be bit-identical to a fresh solve"
    );
    assert!(
        max_abs_diff(reused.as_ref(), first.as_ref()) > 1e-3,
        "the weights had no effect"
    );
    // A zero weight removes a block.
    prepared.set_block_weight(i2, 0.0);
    let without = prepared.solve().unwrap();
    let mut p = LeastSquares::new(n, k);
    p.add_block(0.25, a1.clone(), b1_new.clone());
    p.add_diagonal(0.02, c1.clone(), None);
    let reference = p.solve().unwrap();
    assert!(
        max_abs_diff(without.as_ref(), reference.as_ref()) <= 1e-12 * max_abs(reference.as_ref())
    );
}

#[test]
fn diagonal_targets_change_without_refactoring() {
    // Registration-style fit term: min w_fit Σ c_i ‖x_i − t_i‖² + w_bend ‖L x‖².
    let mesh = shapes::icosphere(DVec3::ZERO, 1.0, 2);
    let n = mesh.vertex_count();
    let l = cotangent_laplacian(&mesh);
    let mut rng = Rng::new(3);
    let mut problem = LeastSquares::new(n, 3);
    problem.add_block(1.0, l.clone(), Mat::zeros(n, 3));
    let fit = problem.add_diagonal(1.0, vec![1.0; n], None);
    let mut prepared = problem.prepare().unwrap();
    for _ in 0..2 {
        let targets = random_dense(&mut rng, n, 3);
        prepared.set_diagonal_target(fit, targets.clone());
        let x = prepared.solve().unwrap();
        let mut dense = Dense::new(n, 3);
        dense.block(1.0, &l, &Mat::zeros(n, 3));
        dense.diagonal(1.0, &vec![1.0; n], &targets);
        let reference = dense.solve();
        assert!(max_abs_diff(x.as_ref(), reference.as_ref()) <= 1e-9 * max_abs(reference.as_ref()));
    }
}

#[test]
fn one_off_least_squares_matches_dense() {
    let mut rng = Rng::new(4);
    let a = random_sparse(&mut rng, 200, 70, 4);
    let b = random_dense(&mut rng, 200, 1);
    let x = least_squares(a.clone(), b.clone()).unwrap();
    let mut dense = Dense::new(70, 1);
    dense.block(1.0, &a, &b);
    let reference = dense.solve();
    assert!(max_abs_diff(x.as_ref(), reference.as_ref()) <= 1e-9 * max_abs(reference.as_ref()));
}

/// A bending-type SPD system `LᵀL + diag(w)` on an icosphere: large enough for supernodes.
pub(super) fn bending_system(subdivisions: u32, seed: u64) -> SparseColMat<usize, f64> {
    let mesh = shapes::icosphere(DVec3::ZERO, 10.0, subdivisions);
    let n = mesh.vertex_count();
    let mut rng = Rng::new(seed);
    let mut problem = LeastSquares::new(n, 1);
    problem.add_block(1.0, cotangent_laplacian(&mesh), Mat::zeros(n, 1));
    problem.add_diagonal(1.0, (0..n).map(|_| rng.uniform()).collect(), None);
    problem
        .prepare()
        .unwrap()
        .normal_matrix()
        .to_row_major()
        .unwrap()
        .to_col_major()
        .unwrap()
}

#[test]
fn sparse_cholesky_solves_and_refactors_on_simplicial_and_supernodal_paths() {
    let mut rng = Rng::new(5);
    let mut paths = Vec::new();
    for subdivisions in [1, 4] {
        let a = bending_system(subdivisions, 9);
        let n = a.nrows();
        let mut solver =
            SparseCholesky::new(a.as_ref(), CholeskyOptions::default(), "test").unwrap();
        paths.push(solver.is_supernodal());
        let b = random_dense(&mut rng, n, 3);
        let x = solver.solve(b.as_ref());
        let dense: Mat<f64> = a.to_dense();
        let residual = &dense * &x - &b;
        assert!(
            max_abs(residual.as_ref()) <= 1e-10 * max_abs(b.as_ref()),
            "n = {n}"
        );
        if n < 200 {
            let reference = dense.llt(Side::Lower).unwrap().solve(&b);
            assert!(
                max_abs_diff(x.as_ref(), reference.as_ref()) <= 1e-9 * max_abs(reference.as_ref())
            );
        }
        // New values on the same pattern: refactor equals a fresh factorisation.
        let scaled = bending_system(subdivisions, 10);
        assert_eq!(scaled.symbolic().row_idx(), a.symbolic().row_idx());
        solver.factor(scaled.as_ref()).unwrap();
        let fresh =
            SparseCholesky::new(scaled.as_ref(), CholeskyOptions::default(), "test").unwrap();
        assert_eq!(
            max_abs_diff(
                solver.solve(b.as_ref()).as_ref(),
                fresh.solve(b.as_ref()).as_ref()
            ),
            0.0
        );
    }
    assert_eq!(
        paths,
        [false, true],
        "expected one simplicial and one supernodal system"
    );
}

#[test]
fn pivot_tolerance_is_checked_on_both_factorisation_paths() {
    // With a tolerance close to 1 a well-posed system with varied pivots is rejected; the
    // reported ratio is the smallest pivot over the largest diagonal entry, in (0, tolerance].
    for subdivisions in [1, 4] {
        let a = bending_system(subdivisions, 11);
        let strict = CholeskyOptions {
            singular_tolerance: 0.99,
            ..Default::default()
        };
        match SparseCholesky::new(a.as_ref(), strict, "strict") {
            Err(SolveError::Singular { ratio, .. }) => {
                assert!(ratio > 0.0 && ratio <= 0.99, "{ratio}")
            }
            other => panic!("expected Singular, got {other:?}"),
        }
        assert!(SparseCholesky::new(a.as_ref(), CholeskyOptions::default(), "default").is_ok());
    }
}

#[test]
fn singular_and_indefinite_systems_are_errors() {
    // The cotangent Laplacian alone is singular (constants), on both factorisation paths.
    for subdivisions in [1, 4] {
        let mesh = shapes::icosphere(DVec3::ZERO, 1.0, subdivisions);
        let l = cotangent_laplacian(&mesh);
        let negated = SparseColMat::new(
            l.symbolic().to_owned().unwrap(),
            l.val().iter().map(|v| -v).collect(),
        );
        let result = SparseCholesky::new(negated.as_ref(), CholeskyOptions::default(), "−L");
        assert!(
            matches!(
                result,
                Err(SolveError::Singular { .. } | SolveError::NotPositiveDefinite { .. })
            ),
            "{result:?}"
        );
    }
    // Indefinite.
    let a = sparse_from_triplets(2, 2, &[(0, 0, 1.0), (0, 1, 2.0), (1, 0, 2.0), (1, 1, 1.0)]);
    let err =
        SparseCholesky::new(a.as_ref(), CholeskyOptions::default(), "indefinite").unwrap_err();
    assert!(
        matches!(err, SolveError::NotPositiveDefinite { pivot: 2, .. }),
        "{err}"
    );
    assert!(err
        .to_string()
        .starts_with("indefinite: matrix is not positive definite"));
    // A rank-deficient least-squares design (a column never used).
    let mut rng = Rng::new(6);
    let a = random_sparse(&mut rng, 30, 10, 2);
    let mut triplets: Vec<Entry> = a
        .triplet_iter()
        .map(|t| (t.row, t.col, *t.val))
        .filter(|t| t.1 != 4)
        .collect();
    triplets.push((0, 0, 1.0));
    let deficient = sparse_from_triplets(30, 10, &triplets);
    let err = least_squares(deficient, Mat::zeros(30, 1)).unwrap_err();
    assert!(
        matches!(
            err,
            SolveError::Singular { .. } | SolveError::NotPositiveDefinite { .. }
        ),
        "{err}"
    );
    // NaN in the matrix or the right-hand side.
    let mut nan = a.clone();
    nan.val_mut()[3] = f64::NAN;
    assert!(matches!(
        least_squares(nan, Mat::zeros(30, 1)),
        Err(SolveError::NonFinite { .. })
    ));
    let b = Mat::from_fn(30, 1, |i, _| if i == 5 { f64::INFINITY } else { 0.0 });
    assert!(matches!(
        least_squares(a, b),
        Err(SolveError::NonFinite {
            location: "right-hand side",
            ..
        })
    ));
}

#[test]
fn fixed_values_match_a_dense_solve_of_the_eliminated_system() {
    let mut rng = Rng::new(7);
    let (n, k) = (50, 2);
    let a = random_sparse(&mut rng, 80, n, 3);
    let mut p = LeastSquares::new(n, 1);
    p.add_block(1.0, a, Mat::zeros(80, 1));
    let q = p
        .prepare()
        .unwrap()
        .normal_matrix()
        .to_row_major()
        .unwrap()
        .to_col_major()
        .unwrap();
    let c = random_dense(&mut rng, n, k);
    let is_fixed: Vec<bool> = (0..n).map(|_| rng.uniform() < 0.3).collect();
    let values = random_dense(&mut rng, n, k);
    let x = solve_with_fixed(q.as_ref(), Some(c.as_ref()), &is_fixed, values.as_ref()).unwrap();
    // Dense: Q_uu x_u = c_u − Q_uf y_f.
    let dense: Mat<f64> = q.to_dense();
    let free: Vec<usize> = (0..n).filter(|&i| !is_fixed[i]).collect();
    let fixed: Vec<usize> = (0..n).filter(|&i| is_fixed[i]).collect();
    let q_uu = Mat::from_fn(free.len(), free.len(), |a, b| dense[(free[a], free[b])]);
    let rhs = Mat::from_fn(free.len(), k, |a, j| {
        c[(free[a], j)]
            - fixed
                .iter()
                .map(|&f| dense[(free[a], f)] * values[(f, j)])
                .sum::<f64>()
    });
    let reference = q_uu.llt(Side::Lower).unwrap().solve(&rhs);
    for (a, &i) in free.iter().enumerate() {
        for j in 0..k {
            assert!((x[(i, j)] - reference[(a, j)]).abs() <= 1e-9 * max_abs(reference.as_ref()));
        }
    }
    for &i in &fixed {
        for j in 0..k {
            assert_eq!(
                x[(i, j)],
                values[(i, j)],
                "fixed values must be kept exactly"
            );
        }
    }
}

#[test]
fn harmonic_fill_reproduces_linear_functions_on_a_flat_grid() {
    let mut rng = Rng::new(8);
    let nx = 14;
    let mut mesh = shapes::grid(nx, nx, 1.0);
    let interior =
        |p: DVec3| p.x > 0.5 && p.x < nx as f64 - 0.5 && p.y > 0.5 && p.y < nx as f64 - 0.5;
    for p in &mut mesh.positions {
        if interior(*p) {
            p.x += rng.range(-0.3, 0.3);
            p.y += rng.range(-0.3, 0.3);
        }
    }
    let l = cotangent_laplacian(&mesh);
    let f = |p: DVec3| 2.0 * p.x - 3.0 * p.y + 1.0;
    let known: Vec<Option<f64>> = mesh
        .positions
        .iter()
        .map(|&p| {
            if interior(p) && rng.uniform() < 0.3 {
                None
            } else {
                Some(f(p))
            }
        })
        .collect();
    let unknowns = known.iter().filter(|v| v.is_none()).count();
    assert!(unknowns > 20);
    let x = harmonic_fill(l.as_ref(), &known).unwrap();
    for (i, &p) in mesh.positions.iter().enumerate() {
        assert!(
            (x[i] - f(p)).abs() <= 1e-9 * 40.0,
            "vertex {i}: {} vs {}",
            x[i],
            f(p)
        );
        if let Some(v) = known[i] {
            assert_eq!(x[i], v);
        }
    }
    // Multi-column: (x, y, f) at once.
    let values = Mat::from_fn(mesh.vertex_count(), 3, |i, j| {
        let p = mesh.positions[i];
        [p.x, p.y, f(p)][j]
    });
    let is_known: Vec<bool> = known.iter().map(Option::is_some).collect();
    let filled = harmonic_fill_columns(l.as_ref(), &is_known, values.as_ref()).unwrap();
    assert!(max_abs_diff(filled.as_ref(), values.as_ref()) <= 1e-9 * 40.0);
}

#[test]
fn harmonic_fill_without_any_known_value_in_a_component_is_an_error() {
    let mut mesh = shapes::grid(3, 3, 1.0);
    // A second grid component with no known vertex.
    let other = shapes::grid(2, 2, 1.0);
    let base = mesh.vertex_count() as u32;
    mesh.positions.extend(
        other
            .positions
            .iter()
            .map(|p| *p + DVec3::new(10.0, 0.0, 0.0)),
    );
    mesh.faces
        .extend(other.faces.iter().map(|f| f.map(|v| v + base)));
    let l = cotangent_laplacian(&mesh);
    let known: Vec<Option<f64>> = (0..mesh.vertex_count())
        .map(|i| if i < base as usize { Some(1.0) } else { None })
        .collect();
    let err = harmonic_fill(l.as_ref(), &known).unwrap_err();
    assert!(
        matches!(
            err,
            SolveError::Singular { .. } | SolveError::NotPositiveDefinite { .. }
        ),
        "{err}"
    );
    assert!(err.to_string().starts_with("harmonic fill:"), "{err}");
    // NaN as a known value.
    let mut nan_known = vec![Some(1.0); mesh.vertex_count()];
    nan_known[0] = Some(f64::NAN);
    nan_known[1] = None;
    assert!(matches!(
        harmonic_fill(l.as_ref(), &nan_known),
        Err(SolveError::NonFinite { .. })
    ));
}

#[test]
fn triplet_assembly_sums_duplicates_in_order() {
    let m = sparse_from_triplets(
        3,
        2,
        &[
            (2, 1, 1.0),
            (0, 1, 2.0),
            (2, 1, 0.5),
            (1, 0, -1.0),
            (0, 1, 1e-20),
        ],
    );
    assert_eq!(m.symbolic().col_ptr(), &[0, 1, 3]);
    assert_eq!(m.symbolic().row_idx(), &[1, 0, 2]);
    assert_eq!(m.val(), &[-1.0, 2.0 + 1e-20, 1.5]);
    let d = sparse_diagonal(&[1.0, 2.0]);
    let dense: Mat<f64> = d.to_dense();
    assert_eq!(
        (dense[(0, 0)], dense[(1, 1)], dense[(0, 1)]),
        (1.0, 2.0, 0.0)
    );
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let a = bending_system(4, 12);
    let mut rng = Rng::new(13);
    let b = random_dense(&mut rng, a.nrows(), 3);
    let before = faer::get_global_parallelism();
    let mut solutions = Vec::new();
    for par in [faer::Par::Seq, faer::Par::rayon(2), faer::Par::rayon(4)] {
        faer::set_global_parallelism(par);
        let solver = SparseCholesky::new(a.as_ref(), CholeskyOptions::default(), "par").unwrap();
        solutions.push(solver.solve(b.as_ref()));
    }
    faer::set_global_parallelism(before);
    let sequential = CholeskyOptions {
        parallelism: Parallelism::Sequential,
        ..Default::default()
    };
    let solver = SparseCholesky::new(a.as_ref(), sequential, "sequential").unwrap();
    solutions.push(solver.solve(b.as_ref()));
    for x in &solutions[1..] {
        assert_eq!(max_abs_diff(x.as_ref(), solutions[0].as_ref()), 0.0);
    }
}
