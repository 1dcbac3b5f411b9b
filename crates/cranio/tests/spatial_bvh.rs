//! BVH closest point against brute force on perturbed fixtures and a degenerate triangle soup.

use cranio::mesh::TriMesh;
use cranio::rng::Rng;
use cranio::shapes::{icosphere, torus};
use cranio::spatial::{closest_point_on_triangle, Bvh, ClosestHit, Refit};
use cranio::DVec3;

/// Lexicographic minimum of `(d², triangle index)` over all faces, as `(index, distance)`.
fn brute_force(mesh: &TriMesh, p: DVec3) -> Option<(u32, f64)> {
    let mut best: Option<(u32, f64)> = None;
    for f in 0..mesh.face_count() {
        let [a, b, c] = mesh.triangle(f);
        let d2 = p.distance_squared(closest_point_on_triangle(p, a, b, c).0);
        if best.is_none_or(|(_, b)| d2 < b) {
            best = Some((f as u32, d2));
        }
    }
    best.map(|(f, d2)| (f, d2.sqrt()))
}

fn perturbed(mut mesh: TriMesh, noise: f64, seed: u64) -> TriMesh {
    let mut rng = Rng::new(seed);
    for p in &mut mesh.positions {
        *p += noise * rng.normal_vec3();
    }
    mesh
}

/// A random soup: ordinary, needle, collinear and point-like triangles.
fn soup(count: usize, seed: u64) -> TriMesh {
    let mut rng = Rng::new(seed);
    let mut positions = Vec::new();
    for i in 0..count {
        let a = rng.in_box(DVec3::splat(-10.0), DVec3::splat(10.0));
        let b = a + rng.in_box(DVec3::splat(-2.0), DVec3::splat(2.0));
        let c = match i % 5 {
            0 => a + rng.range(-1.0, 2.0) * (b - a),         // collinear
            1 => a + 0.3 * (b - a) + 1e-9 * rng.unit_vec3(), // needle
            2 => a,                                          // two corners coincide
            _ => a + rng.in_box(DVec3::splat(-2.0), DVec3::splat(2.0)),
        };
        let b = if i % 17 == 0 { a } else { b }; // a point
        positions.extend([a, b, c]);
    }
    let faces = (0..count as u32)
        .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
        .collect();
    TriMesh::new(positions, faces)
}

fn check_hit(mesh: &TriMesh, p: DVec3, hit: &ClosestHit, reference: (u32, f64)) {
    assert!(
        (hit.distance - reference.1).abs() <= 1e-12 * (1.0 + reference.1),
        "distance {} vs brute force {} at {p}",
        hit.distance,
        reference.1
    );
    let [u, v, w] = hit.barycentric;
    assert!(u >= 0.0 && v >= 0.0 && w >= 0.0);
    assert!((u + v + w - 1.0).abs() < 1e-12);
    let [a, b, c] = mesh.triangle(hit.triangle as usize);
    let scale = 1.0 + a.abs().max(b.abs()).max(c.abs()).max_element();
    assert!((u * a + v * b + w * c - hit.point).abs().max_element() < 1e-12 * scale);
    assert!((p.distance(hit.point) - hit.distance).abs() < 1e-12 * (1.0 + hit.distance));
}

/// Queries near the surface (vertices displaced ≤ `near`) and far away in a big box.
fn queries(mesh: &TriMesh, count: usize, near: f64, far: f64, seed: u64) -> Vec<DVec3> {
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|i| {
            if i % 2 == 0 {
                let v = mesh.positions[rng.below(mesh.vertex_count())];
                v + rng.range(0.0, near) * rng.unit_vec3()
            } else {
                rng.in_box(DVec3::splat(-far), DVec3::splat(far))
            }
        })
        .collect()
}

fn check_mesh(mesh: &TriMesh, seed: u64) {
    let bvh = Bvh::new(mesh);
    assert_eq!(bvh.triangle_count(), mesh.face_count());
    let points = queries(mesh, 400, 0.5, 40.0, seed);
    let batched = bvh.closest_points(&points, None);
    let max_distance = 0.3;
    let batched_within = bvh.closest_points(&points, Some(max_distance));
    for (i, &p) in points.iter().enumerate() {
        let reference = brute_force(mesh, p).expect("mesh is not empty");
        let hit = bvh.closest_point(p).expect("mesh is not empty");
        check_hit(mesh, p, &hit, reference);
        assert_eq!(batched[i], Some(hit), "batched result differs at {i}");
        // The within-variant: same hit when close enough, else None.
        let within = bvh.closest_point_within(p, max_distance);
        assert_eq!(batched_within[i], within);
        if reference.1 <= max_distance {
            assert_eq!(within, Some(hit));
        } else {
            assert_eq!(within, None);
        }
        // Inclusive at exactly the hit distance.
        assert_eq!(bvh.closest_point_within(p, hit.distance), Some(hit));
    }
}

#[test]
fn perturbed_icosphere_matches_brute_force() {
    let mesh = perturbed(icosphere(DVec3::new(1.0, -2.0, 3.0), 10.0, 3), 0.2, 1);
    check_mesh(&mesh, 2);
}

#[test]
fn perturbed_torus_matches_brute_force() {
    let mesh = perturbed(torus(DVec3::ZERO, 12.0, 4.0, 48, 24), 0.1, 3);
    check_mesh(&mesh, 4);
}

#[test]
fn degenerate_soup_matches_brute_force() {
    let mesh = soup(1500, 5);
    check_mesh(&mesh, 6);
}

#[test]
fn ties_resolve_to_lowest_triangle_index() {
    // The same triangle three times, then a copy shifted away: every hit is on face 0.
    let positions = vec![DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::new(5.0, 5.0, 5.0)];
    let faces = vec![[0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 1, 3]];
    let mesh = TriMesh::new(positions, faces);
    let bvh = Bvh::new(&mesh);
    let mut rng = Rng::new(7);
    for _ in 0..200 {
        let p = rng.in_box(DVec3::splat(-2.0), DVec3::splat(2.0)) - DVec3::Z * 3.0;
        let hit = bvh.closest_point(p).unwrap();
        let reference = brute_force(&mesh, p).unwrap();
        assert_eq!(hit.triangle, reference.0);
    }
    // A vertex shared by all faces: equally close to all four.
    let hit = bvh.closest_point(DVec3::new(-1.0, -1.0, -1.0)).unwrap();
    assert_eq!(hit.triangle, 0);
}

#[test]
fn large_duplicate_soup_ties_and_depth() {
    // 3000 copies of one triangle (all centroids equal) plus a line of tiny triangles
    // (exponentially spaced, a worst case for SAH depth).
    let mut positions = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
    let mut faces = vec![[0u32, 1, 2]; 3000];
    for k in 0..60 {
        let x = 1.5f64.powi(k);
        let base = positions.len() as u32;
        positions.extend([
            DVec3::new(x, 0.0, 1.0),
            DVec3::new(x, 1e-3, 1.0),
            DVec3::new(x, 0.0, 1.001),
        ]);
        faces.push([base, base + 1, base + 2]);
    }
    let mesh = TriMesh::new(positions, faces);
    let bvh = Bvh::new(&mesh);
    let points = queries(&mesh, 200, 0.1, 1e6, 8);
    for (p, hit) in points.iter().zip(bvh.closest_points(&points, None)) {
        let hit = hit.unwrap();
        let reference = brute_force(&mesh, *p).unwrap();
        check_hit(&mesh, *p, &hit, reference);
        assert_eq!(hit.triangle, reference.0);
    }
}

#[test]
fn empty_mesh_and_bad_queries_give_none() {
    let bvh = Bvh::new(&TriMesh::default());
    assert_eq!(bvh.triangle_count(), 0);
    assert_eq!(bvh.closest_point(DVec3::ZERO), None);
    assert_eq!(bvh.closest_point_within(DVec3::ZERO, 1.0), None);
    assert_eq!(bvh.closest_points(&[DVec3::ZERO; 3], None), vec![None; 3]);
    let bvh = Bvh::new(&icosphere(DVec3::ZERO, 1.0, 1));
    assert_eq!(bvh.closest_point(DVec3::NAN), None);
    assert_eq!(bvh.closest_point_within(DVec3::ZERO, -1.0), None);
    assert_eq!(bvh.closest_point_within(DVec3::ZERO, f64::NAN), None);
    assert_eq!(bvh.closest_point_within(DVec3::ZERO, 0.5), None);
    assert!(bvh.closest_point_within(DVec3::ZERO, 1.0).is_some());
}

/// The tree is built in parallel above `PARALLEL_MIN` triangles per child (20,480 faces here):
/// built and queried with one or three threads, the answers are identical and exact.
#[test]
fn build_and_batch_are_identical_across_thread_counts() {
    let mesh = perturbed(icosphere(DVec3::ZERO, 50.0, 5), 0.5, 9);
    let points = queries(&mesh, 3000, 5.0, 100.0, 10);
    let pool = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    };
    let (one, three) = (pool(1), pool(3));
    let bvh = three.install(|| Bvh::new(&mesh));
    let serial = one.install(|| Bvh::new(&mesh));
    let a = one.install(|| serial.closest_points(&points, Some(20.0)));
    let b = three.install(|| bvh.closest_points(&points, Some(20.0)));
    assert_eq!(a, b);
    for (p, hit) in points.iter().zip(&a).step_by(7) {
        assert_eq!(*hit, bvh.closest_point_within(*p, 20.0));
    }
    for (p, hit) in points.iter().zip(&b).step_by(61) {
        match (hit, brute_force(&mesh, *p)) {
            (Some(hit), Some(reference)) if reference.1 <= 20.0 => {
                check_hit(&mesh, *p, hit, reference)
            }
            (None, reference) => assert!(reference.is_none_or(|r| r.1 > 20.0 * (1.0 - 1e-9))),
            (Some(hit), reference) => panic!("hit {hit:?} beyond the bound: {reference:?}"),
        }
    }
}

#[test]
fn real_skull_sample_matches_brute_force() {
    let Some(path) = cranio_testkit::shared_data("bielefeld-mean/skull.off") else {
        return;
    };
    // Temporary reader until `cranio::io` lands (see benches/closest_point.rs).
    let mesh = cranio::io::read_mesh(&path).unwrap();
    assert_eq!((mesh.vertex_count(), mesh.face_count()), (69122, 138496));
    let bvh = Bvh::new(&mesh);
    let points = queries(&mesh, 20, 5.0, 150.0, 11);
    for (p, hit) in points.iter().zip(bvh.closest_points(&points, None)) {
        let reference = brute_force(&mesh, *p).unwrap();
        check_hit(&mesh, *p, &hit.unwrap(), reference);
    }
}

/// The mesh with every vertex moved by a smooth field (amplitude `amplitude`) plus noise.
fn deformed(mesh: &TriMesh, amplitude: f64, noise: f64, seed: u64) -> TriMesh {
    let mut rng = Rng::new(seed);
    let mut moved = mesh.clone();
    for p in &mut moved.positions {
        let wave = DVec3::new((0.1 * p.y).sin(), (0.1 * p.z).cos(), (0.1 * p.x).sin());
        *p += amplitude * wave + noise * rng.normal_vec3();
    }
    moved
}

/// A refitted hierarchy answers every query exactly as a fresh build on the moved mesh (which
/// matches brute force): same triangle, point, barycentrics and distance.
fn check_refit_matches_fresh_build(bvh: &mut Bvh, moved: &TriMesh, expected: Refit, seed: u64) {
    assert_eq!(bvh.refit(moved), expected);
    let fresh = Bvh::new(moved);
    assert_eq!(bvh.triangle_count(), fresh.triangle_count());
    let points = queries(moved, 300, 1.0, 60.0, seed);
    let refitted = bvh.closest_points(&points, None);
    assert_eq!(refitted, fresh.closest_points(&points, None));
    for (&p, hit) in points.iter().zip(&refitted).step_by(3) {
        let reference = brute_force(moved, p).expect("mesh is not empty");
        check_hit(moved, p, &hit.expect("mesh is not empty"), reference);
        assert_eq!(
            bvh.closest_point_within(p, 0.5),
            fresh.closest_point_within(p, 0.5)
        );
    }
}

#[test]
fn refit_after_small_deformations_matches_fresh_build() {
    let torus = perturbed(torus(DVec3::ZERO, 12.0, 4.0, 48, 24), 0.1, 12);
    let mut bvh = Bvh::new(&torus);
    // Several successive moves, as in nonrigid registration: the tree is kept throughout.
    for (k, amplitude) in [0.3, 0.8, 1.5].into_iter().enumerate() {
        let moved = deformed(&torus, amplitude, 0.05, 13 + k as u64);
        check_refit_matches_fresh_build(&mut bvh, &moved, Refit::Refitted, 20 + k as u64);
    }
    let soup = soup(1200, 14);
    let mut bvh = Bvh::new(&soup);
    let moved = deformed(&soup, 0.2, 0.01, 15);
    check_refit_matches_fresh_build(&mut bvh, &moved, Refit::Refitted, 24);
}

#[test]
fn refit_rebuilds_when_the_tree_no_longer_fits() {
    let sphere = perturbed(icosphere(DVec3::ZERO, 20.0, 3), 0.1, 16);
    let mut bvh = Bvh::new(&sphere);
    // Vertices scattered: the old tree's boxes would overlap everywhere.
    let mut rng = Rng::new(17);
    let mut scattered = sphere.clone();
    for p in &mut scattered.positions {
        *p = rng.in_box(DVec3::splat(-20.0), DVec3::splat(20.0));
    }
    check_refit_matches_fresh_build(&mut bvh, &scattered, Refit::Rebuilt, 25);
    // A vertex becoming non-finite drops its faces, and they come back when it is finite again.
    let mut broken = sphere.clone();
    broken.positions[5] = DVec3::new(f64::NAN, 0.0, 0.0);
    let mut bvh = Bvh::new(&sphere);
    check_refit_matches_fresh_build(&mut bvh, &broken, Refit::Rebuilt, 26);
    assert!(bvh.triangle_count() < sphere.face_count());
    check_refit_matches_fresh_build(&mut bvh, &sphere, Refit::Rebuilt, 27);
    assert_eq!(bvh.triangle_count(), sphere.face_count());
    // Another mesh (face count differs).
    let other = icosphere(DVec3::ZERO, 20.0, 2);
    check_refit_matches_fresh_build(&mut bvh, &other, Refit::Rebuilt, 28);
}
