use super::*;
use crate::rng::Rng;
use crate::shapes;
use faer::{Mat, Side};
use glam::{DAffine3, DQuat};

/// `L x` for a `#V` vector.
fn apply(l: &SparseColMat<usize, f64>, x: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; l.nrows()];
    for (j, &xj) in x.iter().enumerate() {
        let rows = l.symbolic().row_idx_of_col_raw(j);
        for (&i, &v) in rows.iter().zip(l.val_of_col(j)) {
            y[i] += v * xj;
        }
    }
    y
}

fn max_abs(values: impl IntoIterator<Item = f64>) -> f64 {
    values.into_iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// A grid whose interior vertices are moved in-plane at random (many obtuse triangles).
fn jittered_grid(n: u32, seed: u64) -> TriMesh {
    let mut rng = Rng::new(seed);
    let mut mesh = shapes::grid(n, n, 1.0);
    for p in &mut mesh.positions {
        let interior = p.x > 0.5 && p.x < n as f64 - 0.5 && p.y > 0.5 && p.y < n as f64 - 0.5;
        if interior {
            p.x += rng.range(-0.35, 0.35);
            p.y += rng.range(-0.35, 0.35);
        }
    }
    mesh
}

/// A sphere with noisy vertices, a degenerate face (three collinear points) and a cap triangle
/// (one angle ≈ 179.8°) appended as a separate component.
fn awkward_mesh() -> TriMesh {
    let mut rng = Rng::new(7);
    let mut mesh = shapes::icosphere(DVec3::ZERO, 1.0, 2);
    for p in &mut mesh.positions {
        *p *= 1.0 + 0.05 * rng.normal();
    }
    let base = mesh.positions.len() as u32;
    mesh.positions.extend([
        DVec3::new(3.0, 0.0, 0.0),
        DVec3::new(4.0, 0.0, 0.0),
        DVec3::new(5.0, 0.0, 0.0),
        DVec3::new(3.5, 0.001, 0.0),
    ]);
    mesh.faces.push([base, base + 1, base + 2]); // zero area
    mesh.faces.push([base, base + 1, base + 3]); // cap: angle at base+3 ≈ 179.8°
    mesh
}

fn fixtures() -> Vec<(&'static str, TriMesh)> {
    vec![
        (
            "icosphere",
            shapes::icosphere(DVec3::new(1.0, -2.0, 0.5), 3.0, 2),
        ),
        ("torus", shapes::torus(DVec3::ZERO, 3.0, 1.0, 24, 12)),
        ("grid", shapes::grid(6, 5, 0.7)),
        ("jittered grid", jittered_grid(8, 3)),
        ("awkward", awkward_mesh()),
    ]
}

#[test]
fn constants_are_in_the_null_space() {
    for (name, mesh) in fixtures() {
        let ones = vec![1.0; mesh.vertex_count()];
        for (kind, l) in [
            ("cot", cotangent_laplacian(&mesh)),
            ("uniform", uniform_laplacian(&mesh)),
        ] {
            let scale = max_abs(l.val().iter().copied());
            let residual = max_abs(apply(&l, &ones));
            assert!(
                residual <= 1e-12 * scale,
                "{name}/{kind}: |L·1| = {residual}"
            );
            assert!(
                l.val().iter().all(|v| v.is_finite()),
                "{name}/{kind}: non-finite entry"
            );
        }
    }
}

#[test]
fn symmetric_and_negative_semi_definite() {
    let mut rng = Rng::new(11);
    for (name, mesh) in fixtures() {
        for (kind, l) in [
            ("cot", cotangent_laplacian(&mesh)),
            ("uniform", uniform_laplacian(&mesh)),
        ] {
            let dense: Mat<f64> = l.to_dense();
            let n = dense.nrows();
            let scale = max_abs(l.val().iter().copied());
            for i in 0..n {
                for j in 0..n {
                    assert_eq!(
                        dense[(i, j)],
                        dense[(j, i)],
                        "{name}/{kind}: asymmetric at {i},{j}"
                    );
                }
            }
            for _ in 0..20 {
                let x: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
                let quad: f64 = x.iter().zip(apply(&l, &x)).map(|(a, b)| a * b).sum();
                assert!(
                    quad <= 1e-10 * scale * n as f64,
                    "{name}/{kind}: xᵀLx = {quad}"
                );
            }
            let eigenvalues = dense.self_adjoint_eigenvalues(Side::Lower).unwrap();
            let largest = eigenvalues.last().copied().unwrap();
            assert!(
                largest <= 1e-10 * scale,
                "{name}/{kind}: largest eigenvalue {largest}"
            );
            assert!(
                eigenvalues[0] < -1e-3 * scale,
                "{name}/{kind}: L is (almost) zero"
            );
        }
    }
}

#[test]
fn linear_functions_are_harmonic_on_flat_meshes() {
    for (name, mesh) in [
        ("grid", shapes::grid(7, 6, 0.5)),
        ("jittered", jittered_grid(9, 5)),
    ] {
        let l = cotangent_laplacian(&mesh);
        let bbox = mesh.bounding_box();
        let is_interior = |p: DVec3| {
            p.x > bbox.min.x + 1e-9
                && p.x < bbox.max.x - 1e-9
                && p.y > bbox.min.y + 1e-9
                && p.y < bbox.max.y - 1e-9
        };
        let functions: [fn(DVec3) -> f64; 3] = [|p| p.x, |p| p.y, |p| 2.0 * p.x - 3.0 * p.y + 1.0];
        for f in functions {
            let values: Vec<f64> = mesh.positions.iter().map(|&p| f(p)).collect();
            let lf = apply(&l, &values);
            let mut boundary_nonzero = false;
            for (i, &p) in mesh.positions.iter().enumerate() {
                if is_interior(p) {
                    assert!(lf[i].abs() < 1e-12, "{name}: (L f)_{i} = {}", lf[i]);
                } else {
                    boundary_nonzero |= lf[i].abs() > 1e-6;
                }
            }
            // The test must be able to fail: at the boundary L f is not 0.
            assert!(boundary_nonzero, "{name}: L f vanishes on the boundary too");
        }
    }
}

#[test]
fn mixed_areas_sum_to_the_total_area() {
    for (name, mesh) in fixtures() {
        let areas = mixed_voronoi_areas(&mesh);
        let total: f64 = areas.iter().sum();
        assert!(
            (total - mesh.area()).abs() <= 1e-12 * mesh.area(),
            "{name}: {total} vs {}",
            mesh.area()
        );
        assert!(areas.iter().all(|&a| a >= 0.0), "{name}: negative area");
        let m = mass_matrix(&mesh);
        assert_eq!(m.val(), &areas[..]);
        assert_eq!(
            m.symbolic().row_idx(),
            &(0..areas.len()).collect::<Vec<_>>()[..]
        );
    }
}

#[test]
fn mixed_areas_of_single_triangles() {
    // Right isosceles (non-obtuse boundary case): the right-angle corner gets 1/2 of the area
    // (its Voronoi part is the square up to the hypotenuse midpoint), the others 1/4 each.
    let right = TriMesh::new(vec![DVec3::ZERO, DVec3::X, DVec3::Y], vec![[0, 1, 2]]);
    let a = mixed_voronoi_areas(&right);
    assert!(
        (a[0] - 0.25).abs() < 1e-15 && (a[1] - 0.125).abs() < 1e-15 && (a[2] - 0.125).abs() < 1e-15,
        "{a:?}"
    );
    // Equilateral: a third each.
    let h = 3f64.sqrt() / 2.0;
    let equilateral = TriMesh::new(
        vec![DVec3::ZERO, DVec3::X, DVec3::new(0.5, h, 0.0)],
        vec![[0, 1, 2]],
    );
    let a = mixed_voronoi_areas(&equilateral);
    assert!(a.iter().all(|&x| (x - h / 6.0).abs() < 1e-15), "{a:?}");
    let w = cotangent_weights(&equilateral)[0];
    assert!(
        w.iter().all(|&x| (x - 0.5 / 3f64.sqrt()).abs() < 1e-15),
        "{w:?}"
    );
    // Obtuse at vertex 2: half of the area there.
    let obtuse = TriMesh::new(
        vec![
            DVec3::ZERO,
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(1.0, 0.2, 0.0),
        ],
        vec![[0, 1, 2]],
    );
    let a = mixed_voronoi_areas(&obtuse);
    assert!(
        (a[2] - 0.1).abs() < 1e-15 && (a[0] - 0.05).abs() < 1e-15,
        "{a:?}"
    );
}

#[test]
fn degenerate_faces_are_guarded() {
    let mesh = awkward_mesh();
    let w = cotangent_weights(&mesh);
    let n = w.len();
    assert_eq!(w[n - 2], [0.0; 3], "zero-area face must get no weight");
    let cap = w[n - 1];
    assert!(
        cap.iter().all(|x| x.abs() <= 0.5 * COTANGENT_BOUND + 1e-12),
        "{cap:?}"
    );
    let largest = max_abs(cap);
    assert!(
        (largest - 0.5 * COTANGENT_BOUND).abs() < 1e-9,
        "cap not scaled: {cap:?}"
    );
    assert!(cap[2] < 0.0, "the obtuse corner keeps its sign: {cap:?}");
    // The scaled face keeps cot·cot sums positive (its stiffness stays semi-definite).
    let [a, b, c] = cap;
    assert!(a * b + b * c + c * a > 0.0);
}

#[test]
fn invariant_under_rigid_motion_and_scaling() {
    let mut rng = Rng::new(5);
    let mut mesh = shapes::torus(DVec3::ZERO, 3.0, 1.2, 20, 10);
    for p in &mut mesh.positions {
        *p += 0.05 * rng.normal_vec3();
    }
    let l = cotangent_laplacian(&mesh);
    let areas = mixed_voronoi_areas(&mesh);
    for scale in [1e-3, 1.0, 1e3] {
        let motion = DAffine3::from_scale_rotation_translation(
            DVec3::splat(scale),
            DQuat::from_axis_angle(DVec3::new(1.0, 2.0, -0.5).normalize(), 0.7),
            DVec3::new(10.0, -4.0, 2.5),
        );
        let moved = mesh.transformed(&motion);
        let lm = cotangent_laplacian(&moved);
        assert_eq!(lm.symbolic().row_idx(), l.symbolic().row_idx());
        let diff = max_abs(l.val().iter().zip(lm.val()).map(|(a, b)| a - b));
        assert!(
            diff <= 1e-9 * max_abs(l.val().iter().copied()),
            "scale {scale}: ΔL = {diff}"
        );
        let am = mixed_voronoi_areas(&moved);
        for (a, b) in areas.iter().zip(&am) {
            assert!(
                (a * scale * scale - b).abs() <= 1e-9 * b.abs().max(1e-300),
                "scale {scale}: {a} vs {b}"
            );
        }
    }
}

#[test]
fn sphere_laplacian_of_positions_is_the_mean_curvature_normal() {
    // Δx = −2 H n with H = 1/r on a sphere; the weak form gives (L x)_i ≈ −2 A_i n_i / r.
    let r = 2.0;
    let mesh = shapes::icosphere(DVec3::ZERO, r, 4);
    let l = cotangent_laplacian(&mesh);
    let areas = mixed_voronoi_areas(&mesh);
    let coordinate = |k: usize| mesh.positions.iter().map(|p| p[k]).collect::<Vec<_>>();
    let lx: Vec<Vec<f64>> = (0..3).map(|k| apply(&l, &coordinate(k))).collect();
    let mut worst: f64 = 0.0;
    for (i, p) in mesh.positions.iter().enumerate() {
        let lxi = DVec3::new(lx[0][i], lx[1][i], lx[2][i]);
        let expected = -2.0 * areas[i] * (*p / r) / r;
        worst = worst.max((lxi - expected).length() / expected.length());
    }
    assert!(
        worst < 0.03,
        "relative error of the mean-curvature normal {worst}"
    );
}

#[test]
fn uniform_laplacian_counts_valences() {
    let mesh = shapes::icosphere(DVec3::ZERO, 1.0, 1);
    let l = uniform_laplacian(&mesh);
    let dense: Mat<f64> = l.to_dense();
    let valence_5 = (0..12).all(|i| dense[(i, i)] == -5.0);
    let valence_6 = (12..mesh.vertex_count()).all(|i| dense[(i, i)] == -6.0);
    assert!(valence_5 && valence_6);
    assert_eq!(l.val().len(), mesh.vertex_count() + 2 * 120);
}

#[test]
fn isolated_vertices_give_zero_rows() {
    let mut mesh = shapes::grid(2, 2, 1.0);
    mesh.positions.push(DVec3::new(9.0, 9.0, 9.0));
    let l = cotangent_laplacian(&mesh);
    let last = mesh.vertex_count() - 1;
    assert!(l.val_of_col(last).iter().all(|&v| v == 0.0));
    assert_eq!(mixed_voronoi_areas(&mesh)[last], 0.0);
}

#[test]
fn real_skull_laplacian_areas_and_harmonic_fill() {
    let Some(path) = cranio_testkit::shared_data("bielefeld-mean/skull.off") else {
        return;
    };
    let mesh = crate::io::read_mesh(&path).unwrap();
    assert_eq!(mesh.vertex_count(), 69122);
    let l = cotangent_laplacian(&mesh);
    let n = mesh.vertex_count();
    let scale = max_abs(l.val().iter().copied());
    assert!(l.val().iter().all(|v| v.is_finite()));
    assert!(max_abs(apply(&l, &vec![1.0; n])) <= 1e-12 * scale);
    let mut rng = Rng::new(21);
    for _ in 0..3 {
        let x: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let quad: f64 = x.iter().zip(apply(&l, &x)).map(|(a, b)| a * b).sum();
        assert!(quad < 0.0, "xᵀLx = {quad}");
    }
    let areas = mixed_voronoi_areas(&mesh);
    let total: f64 = areas.iter().sum();
    assert!((total - mesh.area()).abs() <= 1e-9 * mesh.area());
    // Harmonic fill of the y coordinate on 30 % unknowns: L x = 0 there, known values kept.
    let known: Vec<Option<f64>> = mesh
        .positions
        .iter()
        .map(|p| (rng.uniform() >= 0.3).then_some(p.y))
        .collect();
    let filled = crate::solve::harmonic_fill(l.as_ref(), &known).unwrap();
    let lx = apply(&l, &filled);
    let y_scale = max_abs(mesh.positions.iter().map(|p| p.y));
    for i in 0..n {
        match known[i] {
            Some(v) => assert_eq!(filled[i], v),
            None => assert!(
                lx[i].abs() <= 1e-9 * scale * y_scale,
                "(L x)_{i} = {}",
                lx[i]
            ),
        }
    }
}
