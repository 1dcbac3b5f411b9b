//! Benchmark of `cranio::laplace` and `cranio::solve` on the 69k-vertex Bielefeld mean skull
//! (`shared/data/bielefeld-mean/skull.off`; a 40k-vertex icosphere when the data are absent).
//!
//! `cargo bench -p cranio --bench laplace_solve`. Each figure is printed beside a baseline
//! measured in the same run: faer's own triplet assembly for the Laplacian, a full factorisation
//! (pattern + symbolic + numeric) for the refactorisation with a reused symbolic analysis.

use cranio::laplace::{cotangent_laplacian, laplacian_triplets, mixed_voronoi_areas};
use cranio::rng::Rng;
use cranio::solve::{harmonic_fill, CholeskyOptions, FixedQuadratic, LeastSquares, SparseCholesky};
use cranio::{shapes, DVec3, TriMesh};
use cranio_testkit::{median_seconds, shared_data, Timing};
use faer::sparse::{SparseColMat, Triplet};
use faer::Mat;

fn load_skull() -> (TriMesh, &'static str) {
    if let Some(path) = shared_data("bielefeld-mean/skull.off") {
        let mesh = cranio::io::read_mesh(&path).expect("skull.off reads");
        assert_eq!((mesh.vertex_count(), mesh.face_count()), (69122, 138496));
        return (mesh, "Bielefeld mean skull");
    }
    (
        shapes::icosphere(DVec3::ZERO, 80.0, 6),
        "icosphere (skull data absent)",
    )
}

fn row(label: &str, timing: Timing) {
    println!("  {label:<58} {}", timing);
}

fn ratio(label: &str, numerator: Timing, denominator: Timing) {
    println!(
        "  {label:<58} {:.2}×",
        denominator.median / numerator.median
    );
}

fn main() {
    let (mesh, name) = load_skull();
    let n = mesh.vertex_count();
    println!(
        "laplace_solve on {name}: {n} vertices, {} faces, faer global parallelism {:?}",
        mesh.face_count(),
        faer::get_global_parallelism()
    );

    println!("\nLaplacian and areas");
    let assembly = median_seconds(15, || cotangent_laplacian(&mesh));
    row(
        "cotangent_laplacian (weights + deterministic CSC)",
        assembly,
    );
    let faer_assembly = median_seconds(15, || {
        let triplets: Vec<Triplet<usize, usize, f64>> = laplacian_triplets(&mesh)
            .into_iter()
            .map(|(row, col, val)| Triplet { row, col, val })
            .collect();
        SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets).unwrap()
    });
    row(
        "baseline: same triplets via faer try_new_from_triplets",
        faer_assembly,
    );
    ratio(
        "speed-up over faer triplet assembly",
        assembly,
        faer_assembly,
    );
    let areas = median_seconds(15, || mixed_voronoi_areas(&mesh));
    row("mixed_voronoi_areas", areas);

    // Bending-type system of nonrigid registration: k·‖L X‖² + Σ w_i ‖X_i − T_i‖², 3 RHS.
    println!("\nBending system  k·LᵀL + diag(w),  3 right-hand sides");
    let l = cotangent_laplacian(&mesh);
    let mut rng = Rng::new(1);
    let w: Vec<f64> = (0..n).map(|_| rng.range(0.5, 1.0)).collect();
    let targets = Mat::from_fn(n, 3, |i, j| mesh.positions[i][j]);
    let problem = |stiffness: f64, weights: &[f64]| {
        let mut p = LeastSquares::new(n, 3);
        let bend = p.add_block(stiffness, l.clone(), Mat::zeros(n, 3));
        let fit = p.add_diagonal(1.0, weights.to_vec(), Some(targets.clone()));
        (p, bend, fit)
    };
    let mut prepared = problem(10.0, &w).0.prepare().unwrap();
    let normal = prepared
        .normal_matrix()
        .to_row_major()
        .unwrap()
        .to_col_major()
        .unwrap();
    let options = CholeskyOptions::default();
    let symbolic = median_seconds(7, || {
        SparseCholesky::analyze(normal.symbolic(), options, "bench").unwrap()
    });
    let mut solver = SparseCholesky::analyze(normal.symbolic(), options, "bench").unwrap();
    let numeric = median_seconds(7, || solver.factor(normal.as_ref()).unwrap());
    println!(
        "  normal matrix nnz {}, factor nnz {}, supernodal: {}",
        normal.val().len(),
        solver.factor_nonzeros(),
        solver.is_supernodal()
    );
    row("symbolic analysis (AMD + elimination tree)", symbolic);
    row("numeric factorisation", numeric);
    let rhs = prepared.normal_rhs();
    let solve = median_seconds(15, || solver.solve(rhs.as_ref()));
    row("solve, 3 RHS", solve);

    // Stiffness schedule / ICP step: new weights on the same pattern.
    println!("\nRefactor with new weights (one stiffness step)");
    let (_, bend, fit) = problem(10.0, &w);
    let mut step = 0usize;
    let reuse = median_seconds(7, || {
        step += 1;
        prepared.set_block_weight(bend, 10.0 / (1 + step % 4) as f64);
        prepared.set_diagonal(fit, 1.0, &w);
        prepared.refactor().unwrap();
    });
    row(
        "PreparedLeastSquares refill + numeric (symbolic reused)",
        reuse,
    );
    let full = median_seconds(5, || problem(5.0, &w).0.prepare().unwrap());
    row(
        "baseline: full LeastSquares::prepare (LᵀL, pattern, symbolic, numeric)",
        full,
    );
    ratio("saving of the reused symbolic analysis", reuse, full);
    let faer_full = median_seconds(5, || {
        let symbolic = faer::sparse::linalg::solvers::SymbolicLlt::try_new(
            normal.symbolic(),
            faer::Side::Upper,
        )
        .unwrap();
        faer::sparse::linalg::solvers::Llt::try_new_with_symbolic(
            symbolic,
            normal.as_ref(),
            faer::Side::Upper,
        )
        .unwrap()
    });
    row(
        "baseline: faer SymbolicLlt + Llt on the assembled matrix",
        faer_full,
    );
    ratio("refactor vs faer symbolic + numeric", reuse, faer_full);

    // Determinism across thread counts on the full-size system.
    let before = faer::get_global_parallelism();
    let mut solutions = Vec::new();
    for par in [faer::Par::Seq, faer::Par::rayon(2)] {
        faer::set_global_parallelism(par);
        let s = SparseCholesky::new(normal.as_ref(), options, "bench").unwrap();
        solutions.push(s.solve(rhs.as_ref()));
    }
    faer::set_global_parallelism(before);
    let identical = (0..3)
        .all(|j| (0..n).all(|i| solutions[0][(i, j)].to_bits() == solutions[1][(i, j)].to_bits()));
    println!("  solution bit-identical for Par::Seq and Par::rayon(2): {identical}");

    // Harmonic fill with 30 % unknowns (FSTT radii without a partner).
    println!("\nHarmonic fill, 30 % unknowns");
    let mut rng = Rng::new(2);
    let known: Vec<Option<f64>> = mesh
        .positions
        .iter()
        .map(|p| (rng.uniform() >= 0.3).then_some(p.y))
        .collect();
    let unknowns = known.iter().filter(|v| v.is_none()).count();
    let fill = median_seconds(5, || harmonic_fill(l.as_ref(), &known).unwrap());
    row(
        &format!("harmonic_fill one-off ({unknowns} unknowns)"),
        fill,
    );
    let is_known: Vec<bool> = known.iter().map(Option::is_some).collect();
    let negated = SparseColMat::new(
        l.symbolic().to_owned().unwrap(),
        l.val().iter().map(|v| -v).collect(),
    );
    let prepared_fill =
        FixedQuadratic::new(negated.as_ref(), &is_known, options, "bench fill").unwrap();
    let values = Mat::from_fn(n, 3, |i, j| known[i].map_or(0.0, |v| v + j as f64));
    let fill_solve = median_seconds(15, || prepared_fill.solve(None, values.as_ref()).unwrap());
    row("prepared FixedQuadratic::solve, 3 columns", fill_solve);
    ratio(
        "prepared 3-column solve vs one-off 1-column fill",
        fill_solve,
        fill,
    );
    println!("\n(all figures are medians of repeated runs after one warm-up)");
}
