use super::*;
use crate::mesh::topology::{
    boundary_loops, connected_components, edge_manifold_report, euler_characteristic,
};
use crate::rng::Rng;
use std::f64::consts::PI;

fn sphere_sdf(center: DVec3, radius: f64) -> impl Fn(DVec3) -> f32 + Sync {
    move |p| (p.distance(center) - radius) as f32
}

fn torus_sdf(center: DVec3, major: f64, minor: f64) -> impl Fn(DVec3) -> f32 + Sync {
    move |p| {
        let q = p - center;
        let ring = (q.x * q.x + q.y * q.y).sqrt() - major;
        ((ring * ring + q.z * q.z).sqrt() - minor) as f32
    }
}

/// A grid whose samples cover `[low, high]` (rounded up to whole steps) with spacing `spacing`.
fn grid_over(low: DVec3, high: DVec3, spacing: DVec3, f: impl Fn(DVec3) -> f32 + Sync) -> Grid {
    let count = ((high - low) / spacing).ceil();
    let dims = [
        count.x as usize + 1,
        count.y as usize + 1,
        count.z as usize + 1,
    ];
    Grid::from_fn(low, spacing, dims, f)
}

fn min_face_area(mesh: &TriMesh) -> f64 {
    mesh.face_areas().into_iter().fold(f64::INFINITY, f64::min)
}

/// Checks a closed genus-g single-component surface with volume close to `volume`.
#[track_caller]
fn assert_closed_surface(mesh: &TriMesh, euler: i64, volume: f64) {
    let report = edge_manifold_report(mesh);
    assert!(report.is_closed(), "{report:?}");
    assert_eq!(euler_characteristic(mesh), euler);
    assert_eq!(connected_components(mesh).1, 1);
    let v = mesh.signed_volume();
    assert!(v > 0.0, "volume {v} must be positive (outward normals)");
    assert!(
        (v / volume - 1.0).abs() < 0.03,
        "volume {v}, expected {volume}"
    );
    assert!(min_face_area(mesh) > 0.0);
}

#[test]
fn sphere_is_closed_outward_and_close_to_the_surface() {
    let (center, radius, h) = (DVec3::new(0.31, -0.22, 0.13), 10.0, 1.0);
    let grid = grid_over(
        DVec3::splat(-12.5),
        DVec3::splat(12.5),
        DVec3::splat(h),
        sphere_sdf(center, radius),
    );
    let mesh = marching_cubes(&grid, 0.0);
    assert_closed_surface(&mesh, 2, 4.0 / 3.0 * PI * radius.powi(3));
    let worst = mesh
        .positions
        .iter()
        .map(|p| (p.distance(center) - radius).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.1 * h, "max distance {worst}");
    // Normals point away from the centre.
    let normals = mesh.face_normals();
    for (f, normal) in normals.iter().enumerate() {
        let [a, b, c] = mesh.triangle(f);
        assert!(normal.dot((a + b + c) / 3.0 - center) > 0.0);
    }
}

#[test]
fn anisotropic_offset_sphere_is_closed_and_accurate() {
    let spacing = DVec3::new(0.5, 0.8, 1.1);
    let center = DVec3::new(-3.2, 10.7, 5.1);
    let radius = 7.0;
    let grid = grid_over(
        center - DVec3::splat(9.0),
        center + DVec3::splat(9.0),
        spacing,
        sphere_sdf(center, radius),
    );
    let mesh = marching_cubes(&grid, 0.0);
    assert_closed_surface(&mesh, 2, 4.0 / 3.0 * PI * radius.powi(3));
    let worst = mesh
        .positions
        .iter()
        .map(|p| (p.distance(center) - radius).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.1 * spacing.min_element(), "max distance {worst}");
}

#[test]
fn torus_has_genus_one() {
    let (center, major, minor, h) = (DVec3::new(0.1, 0.2, -0.3), 8.0, 3.0, 0.5);
    let grid = grid_over(
        DVec3::new(-12.0, -12.0, -4.5),
        DVec3::new(12.0, 12.0, 4.5),
        DVec3::splat(h),
        torus_sdf(center, major, minor),
    );
    let mesh = marching_cubes(&grid, 0.0);
    assert_closed_surface(&mesh, 0, 2.0 * PI * PI * major * minor * minor);
    let sdf = torus_sdf(center, major, minor);
    let worst = mesh
        .positions
        .iter()
        .map(|&p| sdf(p).abs() as f64)
        .fold(0.0, f64::max);
    assert!(worst < 0.1 * h, "max distance {worst}");
}

#[test]
fn two_spheres_give_two_closed_components() {
    let a = sphere_sdf(DVec3::new(-5.0, 0.0, 0.0), 3.0);
    let b = sphere_sdf(DVec3::new(5.0, 0.3, 0.0), 3.5);
    let grid = grid_over(
        DVec3::new(-10.0, -5.0, -5.0),
        DVec3::new(10.0, 5.0, 5.0),
        DVec3::splat(0.5),
        move |p| a(p).min(b(p)),
    );
    let mesh = marching_cubes(&grid, 0.0);
    assert!(edge_manifold_report(&mesh).is_closed());
    assert_eq!(connected_components(&mesh).1, 2);
    assert_eq!(euler_characteristic(&mesh), 4);
}

/// Random samples in `[−1, 1)`; with `pad`, the border samples are outside.
fn noise_grid(seed: u64, dims: [usize; 3], pad: bool, levels: Option<u32>) -> Grid {
    let mut rng = Rng::new(seed);
    let mut grid = Grid::new(
        DVec3::new(1.5, -2.0, 0.25),
        DVec3::new(1.0, 0.7, 1.3),
        dims,
        vec![0.0; dims[0] * dims[1] * dims[2]],
    );
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let border = x == 0
                    || y == 0
                    || z == 0
                    || x + 1 == dims[0]
                    || y + 1 == dims[1]
                    || z + 1 == dims[2];
                let mut v = rng.range(-1.0, 1.0);
                if let Some(n) = levels {
                    v = (v * n as f64).round() / n as f64; // many samples exactly at iso 0
                }
                let i = grid.index(x, y, z);
                grid.values[i] = if pad && border { 1.0 } else { v as f32 };
            }
        }
    }
    grid
}

#[test]
fn noise_fields_are_edge_manifold_and_consistently_oriented() {
    for seed in 0..6 {
        for rule in [
            AmbiguousFaces::SeparateInside,
            AmbiguousFaces::SeparateOutside,
        ] {
            let options = MarchingCubesOptions {
                ambiguous_faces: rule,
            };
            // Open at the border: 1 or 2 faces per edge, never more, consistent orientation, and
            // every boundary edge lies on the grid's border.
            let grid = noise_grid(seed, [9, 8, 10], false, None);
            let mesh = marching_cubes_with(&grid, 0.0, &options);
            let report = edge_manifold_report(&mesh);
            assert!(
                report.is_edge_manifold(),
                "seed {seed}, {rule:?}: {report:?}"
            );
            assert!(report.boundary_edges > 0);
            let low = grid.origin;
            let high = grid.position(8, 7, 9);
            let on_border = |p: DVec3| {
                (0..3).any(|k| (p[k] - low[k]).abs() < 1e-9 || (p[k] - high[k]).abs() < 1e-9)
            };
            for cycle in boundary_loops(&mesh) {
                assert!(cycle.iter().all(|&v| on_border(mesh.positions[v as usize])));
            }
            // Padded with outside samples: closed.
            let padded = noise_grid(seed + 100, [9, 8, 10], true, None);
            let mesh = marching_cubes_with(&padded, 0.0, &options);
            let report = edge_manifold_report(&mesh);
            assert!(report.is_closed(), "seed {seed}, {rule:?}: {report:?}");
            assert!(mesh.signed_volume() > 0.0);
        }
    }
}

#[test]
fn samples_exactly_at_iso_give_no_degenerate_triangles() {
    for seed in 0..4 {
        let grid = noise_grid(seed, [10, 10, 10], true, Some(1)); // values in {-1, 0, 1}
        assert!(grid.values.iter().filter(|&&v| v == 0.0).count() > 100);
        let mesh = marching_cubes(&grid, 0.0);
        assert!(edge_manifold_report(&mesh).is_closed());
        assert!(
            min_face_area(&mesh) > 1e-10,
            "seed {seed}: {}",
            min_face_area(&mesh)
        );
    }
    // A plane through a layer of samples: the vertices sit just below it, all distinct.
    let grid = Grid::from_fn(DVec3::ZERO, DVec3::ONE, [6, 5, 7], |p| (p.z - 3.0) as f32);
    let mesh = marching_cubes(&grid, 0.0);
    assert_eq!(mesh.vertex_count(), 6 * 5);
    assert_eq!(mesh.face_count(), 2 * 5 * 4);
    assert!(mesh
        .positions
        .iter()
        .all(|p| (p.z - (3.0 - EDGE_CLAMP)).abs() < 1e-12));
    assert_eq!(boundary_loops(&mesh).len(), 1);
    assert!(mesh.face_normals().iter().all(|n| n.z > 0.999));
}

/// Reference: the same table applied cell by cell to a triangle soup with positions computed
/// from each cell's own corners. The edge-cached mesh must have exactly these triangles.
#[test]
fn matches_a_per_cell_triangle_soup() {
    let grid = noise_grid(7, [7, 6, 11], false, None);
    let mesh = marching_cubes(&grid, 0.1);
    let table = tables::case_table(AmbiguousFaces::SeparateInside);
    let [nx, ny, nz] = grid.dims;
    let mut soup = Vec::new();
    for z in 0..nz - 1 {
        for y in 0..ny - 1 {
            for x in 0..nx - 1 {
                let corner = |c: usize| (x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1));
                let case = (0..8).fold(0, |case, c| {
                    let (i, j, k) = corner(c);
                    case | ((grid.value(i, j, k) < 0.1) as usize) << c
                });
                for t in table.triangles(case) {
                    soup.push(t.map(|e| {
                        let [a, b] = tables::EDGE_CORNERS[e as usize].map(corner);
                        let axis = e as usize / 4;
                        edge_vertex(
                            grid.position(a.0, a.1, a.2),
                            grid.spacing[axis],
                            axis,
                            grid.value(a.0, a.1, a.2),
                            grid.value(b.0, b.1, b.2),
                            0.1,
                        )
                    }));
                }
            }
        }
    }
    assert_eq!(mesh.face_count(), soup.len());
    for (f, expected) in soup.iter().enumerate() {
        assert_eq!(&mesh.triangle(f), expected, "face {f}");
    }
    // One vertex per crossing edge: no two vertices coincide.
    let mut keys: Vec<[u64; 3]> = mesh
        .positions
        .iter()
        .map(|p| p.to_array().map(f64::to_bits))
        .collect();
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(keys.len(), mesh.vertex_count());
}

fn bits(mesh: &TriMesh) -> (Vec<[u64; 3]>, Vec<[u32; 3]>) {
    let positions = mesh
        .positions
        .iter()
        .map(|p| p.to_array().map(f64::to_bits))
        .collect();
    (positions, mesh.faces.clone())
}

#[test]
fn output_is_identical_for_any_thread_count() {
    let grid = grid_over(
        DVec3::splat(-6.0),
        DVec3::splat(6.0),
        DVec3::splat(0.4),
        torus_sdf(DVec3::ZERO, 4.0, 1.5),
    );
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| bits(&marching_cubes(&grid, 0.0)))
    };
    let one = run(1);
    assert!(!one.1.is_empty());
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
}

#[test]
fn negative_spacing_keeps_normals_outward() {
    let f = sphere_sdf(DVec3::ZERO, 3.0);
    let grid = Grid::from_fn(
        DVec3::new(4.0, -4.0, -4.0),
        DVec3::new(-0.5, 0.5, 0.5),
        [17, 17, 17],
        f,
    );
    let mesh = marching_cubes(&grid, 0.0);
    assert!(edge_manifold_report(&mesh).is_closed());
    assert!(mesh.signed_volume() > 0.0);
}

#[test]
fn nan_samples_are_outside_and_border_cuts_open() {
    // A NaN sample inside a sphere leaves a closed cavity around it.
    let mut grid = grid_over(
        DVec3::splat(-5.0),
        DVec3::splat(5.0),
        DVec3::ONE,
        sphere_sdf(DVec3::ZERO, 4.0),
    );
    let centre = grid.index(5, 5, 5);
    grid.values[centre] = f32::NAN;
    let mesh = marching_cubes(&grid, 0.0);
    assert!(edge_manifold_report(&mesh).is_closed());
    assert_eq!(connected_components(&mesh).1, 2);
    assert!(mesh.positions.iter().all(|p| p.is_finite()));
    // A sphere larger than the grid is cut open at the border.
    let grid = grid_over(
        DVec3::splat(-3.0),
        DVec3::splat(3.0),
        DVec3::splat(0.5),
        sphere_sdf(DVec3::ZERO, 4.0),
    );
    let report = edge_manifold_report(&marching_cubes(&grid, 0.0));
    assert!(report.is_edge_manifold() && report.boundary_edges > 0);
}

#[test]
fn trivial_grids_give_empty_meshes() {
    let outside = Grid::new(DVec3::ZERO, DVec3::ONE, [3, 3, 3], vec![1.0; 27]);
    assert!(marching_cubes(&outside, 0.0).faces.is_empty());
    let inside = Grid::new(DVec3::ZERO, DVec3::ONE, [3, 3, 3], vec![-1.0; 27]);
    assert!(marching_cubes(&inside, 0.0).positions.is_empty());
    let flat = Grid::new(DVec3::ZERO, DVec3::ONE, [4, 1, 4], vec![-1.0; 16]);
    assert!(marching_cubes(&flat, 0.0).positions.is_empty());
}

#[test]
fn from_fn_matches_sequential_evaluation() {
    let (origin, spacing) = (DVec3::new(1.0, 2.0, 3.0), DVec3::new(0.5, 0.25, 2.0));
    let grid = Grid::from_fn(origin, spacing, [4, 3, 5], |p| {
        (p.x + 10.0 * p.y + 100.0 * p.z) as f32
    });
    for z in 0..5 {
        for y in 0..3 {
            for x in 0..4 {
                let p = origin + spacing * DVec3::new(x as f64, y as f64, z as f64);
                assert_eq!(grid.position(x, y, z), p);
                assert_eq!(
                    grid.values[x + 4 * (y + 3 * z)],
                    (p.x + 10.0 * p.y + 100.0 * p.z) as f32
                );
                assert_eq!(grid.value(x, y, z), grid.values[grid.index(x, y, z)]);
            }
        }
    }
}

/// Real data: the occupancy of the Yahoo skull's vertices on a coarse grid (a field full of
/// ambiguous configurations) gives a closed, consistently oriented surface.
#[test]
fn skull_vertex_occupancy_is_closed() {
    let Some(path) = cranio_testkit::shared_data("yahoo-skull/skull.obj") else {
        return;
    };
    let points = crate::procrustes::tests::obj_vertices(&path);
    assert!(points.len() > 10_000);
    let bounds = crate::mesh::Aabb::from_points(&points);
    let h = bounds.extent().max_element() / 60.0;
    let origin = bounds.min - DVec3::splat(2.0 * h);
    let dims = ((bounds.extent() / h).ceil() + DVec3::splat(5.0))
        .to_array()
        .map(|d| d as usize);
    let mut grid = Grid::new(
        origin,
        DVec3::splat(h),
        dims,
        vec![1.0; dims.iter().product()],
    );
    for p in &points {
        let [x, y, z] = ((*p - origin) / h).round().to_array().map(|c| c as usize);
        let i = grid.index(x, y, z);
        grid.values[i] = -1.0;
    }
    let mesh = marching_cubes(&grid, 0.0);
    let report = edge_manifold_report(&mesh);
    assert!(report.is_closed(), "{report:?}");
    assert!(mesh.signed_volume() > 0.0);
}
