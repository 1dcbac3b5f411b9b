use super::*;
use crate::mesh::topology::edge_manifold_report;
use crate::rng::Rng;
use crate::shapes::icosphere;

/// Dense brute force of Eq. (1) for one wedge: a 200×200 barycentric grid, then two refinements
/// (41×41 around the best sample, each 10× finer).
fn brute_force(x: DVec3, c: [DVec3; 3], r: [f64; 3]) -> f64 {
    let f = |b: f64, g: f64| {
        let a = 1.0 - b - g;
        (x - (a * c[0] + b * c[1] + g * c[2])).length() - (a * r[0] + b * r[1] + g * r[2])
    };
    let (mut best, mut bb, mut bg) = (f64::INFINITY, 0.0, 0.0);
    let mut step = 1.0 / 200.0;
    let (mut lo_b, mut lo_g, mut n) = (0.0, 0.0, 201);
    for _ in 0..3 {
        for i in 0..n {
            for j in 0..n {
                let (b, g) = (lo_b + i as f64 * step, lo_g + j as f64 * step);
                if b < 0.0 || g < 0.0 || b + g > 1.0 {
                    continue;
                }
                let v = f(b, g);
                if v < best {
                    (best, bb, bg) = (v, b, g);
                }
            }
        }
        lo_b = bb - 20.0 * step / 10.0;
        lo_g = bg - 20.0 * step / 10.0;
        step /= 10.0;
        n = 41;
    }
    // Simplex edges exactly at the end (the grid may miss the boundary by rounding).
    best
}

fn random_wedge(rng: &mut Rng, case: usize) -> ([DVec3; 3], [f64; 3]) {
    let mut c = [rng.normal_vec3(), rng.normal_vec3(), rng.normal_vec3()];
    let mut r = [
        rng.range(0.0, 0.5),
        rng.range(0.0, 0.5),
        rng.range(0.0, 0.5),
    ];
    match case % 5 {
        1 => {
            r = [
                rng.range(0.0, 4.0),
                rng.range(0.0, 0.2),
                rng.range(2.0, 6.0),
            ]
        } // radii > triangle
        2 => r[rng.below(3)] = 0.0, // a zero radius
        3 => c[2] = c[0] + rng.range(-0.5, 1.5) * (c[1] - c[0]), // collinear
        4 => c[1] = c[0],           // coincident
        _ => {}
    }
    (c, r)
}

#[test]
fn wedge_distance_matches_dense_simplex_sampling() {
    let mut rng = Rng::new(41);
    for case in 0..40 {
        let (c, r) = random_wedge(&mut rng, case);
        let wedge = Wedge::new(c, r);
        for _ in 0..4 {
            let x = 2.0 * rng.normal_vec3();
            let hit = wedge.closest(x);
            let reference = brute_force(x, c, r);
            // Exact ≤ any sample; the refined sampling is within 1e-7 of the minimum.
            assert!(
                hit.distance <= reference + 1e-12,
                "case {case}: {} > {reference}",
                hit.distance
            );
            assert!(
                hit.distance >= reference - 1e-6,
                "case {case}: {} ≪ {reference}",
                hit.distance
            );
            let [a, b, g] = hit.barycentric;
            assert!(a >= 0.0 && b >= 0.0 && g >= 0.0 && (a + b + g - 1.0).abs() < 1e-12);
            let centre = a * c[0] + b * c[1] + g * c[2];
            assert!((centre - hit.center).length() < 1e-9);
            assert!(
                ((x - centre).length() - (a * r[0] + b * r[1] + g * r[2]) - hit.distance).abs()
                    < 1e-9
            );
        }
    }
}

#[test]
fn point_on_skeleton_has_distance_minus_radius_and_big_sphere_dominates() {
    let c = [DVec3::ZERO, DVec3::X * 4.0, DVec3::Y * 4.0];
    let wedge = Wedge::new(c, [1.0, 1.5, 2.0]);
    let x = DVec3::new(1.0, 1.0, 0.0);
    let r = 1.0 + 0.125 + 0.25;
    assert!((wedge.closest(x).distance + r).abs() < 1e-12);
    // Corner 3's sphere contains the others (radius gradient > 1): the minimum is at corner 3.
    let wedge = Wedge::new(c, [0.0, 0.0, 10.0]);
    let hit = wedge.closest(DVec3::new(1.0, 0.5, 0.3));
    assert_eq!(hit.barycentric, [0.0, 0.0, 1.0]);
}

fn fixture(subdivisions: u32, seed: u64) -> (crate::mesh::TriMesh, Vec<f64>) {
    let skull = icosphere(DVec3::new(3.0, -2.0, 1.0), 50.0, subdivisions);
    let mut rng = Rng::new(seed);
    let radii = skull
        .positions
        .iter()
        .map(|_| rng.range(2.0, 8.0))
        .collect();
    (skull, radii)
}

#[test]
fn pruned_clamped_and_closest_queries_match_linear_scan() {
    let (skull, mut radii) = fixture(2, 7);
    radii[3] = f64::NAN;
    radii[5] = 0.1; // raised to the floor
    for sm in [
        SphereMesh::new(&skull, &radii, &Default::default()).unwrap(),
        SphereMesh::union_of_spheres(&skull, &radii, &Default::default()).unwrap(),
    ] {
        let mut rng = Rng::new(3);
        for _ in 0..300 {
            let x = DVec3::new(3.0, -2.0, 1.0) + rng.unit_vec3() * rng.range(0.0, 70.0);
            let exact = sm.signed_distance_brute_force(x);
            assert_eq!(sm.signed_distance(x), exact);
            let band = 3.0;
            let clamped = sm.signed_distance_clamped(x, band);
            if exact.abs() < band {
                assert_eq!(clamped, exact);
            } else {
                assert_eq!(clamped, band.copysign(exact));
            }
            let hit = sm.closest(x).unwrap();
            assert_eq!(hit.hit.distance, exact);
            let hint = rng.below(sm.len()) as u32;
            assert_eq!(sm.clamped_with_hint(x, band, Some(hint)).0, clamped);
            for max in [1.0, 8.0] {
                let within = sm.closest_within(x, max, None);
                let hinted = sm.closest_within(x, max, Some(hint));
                if exact.abs() <= max {
                    assert_eq!(within, Some(hit));
                    assert_eq!(hinted.map(|h| h.hit.distance), Some(exact));
                } else {
                    assert!(within.is_none() && hinted.is_none(), "{exact} beyond {max}");
                }
            }
            if exact > 1e-6 {
                // s lies on the zero set: it is at distance ≈ 0 of the whole sphere-mesh.
                assert!(sm.signed_distance(hit.point).abs() < 1e-9 * 50.0);
                assert!(((x - hit.point).length() - exact).abs() < 1e-9);
            }
        }
    }
    let wedges = SphereMesh::new(&skull, &radii, &Default::default()).unwrap();
    let floor_wedge = wedges
        .wedges()
        .iter()
        .find(|w| w.radii.contains(&RADIUS_FLOOR));
    assert!(
        floor_wedge.is_some(),
        "the 0.1 radius is raised to the floor"
    );
}

#[test]
fn constant_radius_offset_of_a_sphere_is_a_closed_sphere_and_pruning_is_exact() {
    let (skull, _) = fixture(3, 1);
    let radii = vec![5.0; skull.vertex_count()];
    let sm = SphereMesh::new(&skull, &radii, &Default::default()).unwrap();
    let options = OffsetOptions::default();
    let pruned = offset_surface(&sm, &options);
    let exact = offset_surface(
        &sm,
        &OffsetOptions {
            pruning: Pruning::Exact,
            ..options
        },
    );
    // In the band every sample is exact, and sign-change edges lie in the band: same surface.
    assert_eq!(pruned.mesh.positions, exact.mesh.positions);
    assert_eq!(pruned.mesh.faces, exact.mesh.faces);
    assert!(
        pruned.evaluated_samples * 10 < exact.evaluated_samples * 6,
        "{} of {} samples evaluated",
        pruned.evaluated_samples,
        exact.evaluated_samples
    );
    let report = edge_manifold_report(&pruned.mesh);
    assert!(report.is_closed() && report.is_edge_manifold());
    // Outer sheet only (the inner sheet at 45 mm is a closed cavity and is filled).
    let centre = DVec3::new(3.0, -2.0, 1.0);
    for p in &pruned.mesh.positions {
        let d = (*p - centre).length();
        // Offset of the inscribed polyhedron: between 55 − sagitta and 55, plus MC error.
        assert!((53.5..=55.6).contains(&d), "offset vertex at {d}");
    }
    assert!(pruned.mesh.signed_volume() > 0.0, "outward orientation");
}

#[test]
fn union_of_spheres_is_bumpier_than_the_sphere_mesh() {
    let (skull, _) = fixture(2, 1);
    let radii = vec![4.0; skull.vertex_count()];
    let centre = DVec3::new(3.0, -2.0, 1.0);
    let options = OffsetOptions {
        voxel: 1.0,
        ..Default::default()
    };
    let spread = |m: &crate::mesh::TriMesh| {
        let d: Vec<f64> = m.positions.iter().map(|p| (*p - centre).length()).collect();
        d.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - d.iter().cloned().fold(f64::INFINITY, f64::min)
    };
    let wedges = SphereMesh::new(&skull, &radii, &Default::default()).unwrap();
    let spheres = SphereMesh::union_of_spheres(&skull, &radii, &Default::default()).unwrap();
    let a = spread(&offset_surface(&wedges, &options).mesh);
    let b = spread(&offset_surface(&spheres, &options).mesh);
    assert!(
        b > 1.5 * a,
        "union of spheres spread {b} vs sphere-mesh {a}"
    );
}

#[test]
fn bad_radii_are_errors() {
    let (skull, radii) = fixture(1, 1);
    assert!(matches!(
        SphereMesh::new(&skull, &radii[1..], &Default::default()),
        Err(SphereMeshError::RadiusCount { .. })
    ));
    let none = vec![f64::NAN; skull.vertex_count()];
    assert!(matches!(
        SphereMesh::new(&skull, &none, &Default::default()),
        Err(SphereMeshError::Empty { .. })
    ));
}
