//! Sphere-mesh offset at 2 mm on the 69k-vertex Bielefeld mean skull (constant 5 mm radii on the
//! outer region computed against the mean skin; a sphere when the data are absent), §4.1.
//!
//! `cargo bench -p cranio --bench sphere_mesh`. Figures: narrow-band pruned offset (target ≤ 1 s;
//! paper 67 s with pruning on 4 cores) beside the exact BVH evaluation at every sample, and the
//! unpruned linear scan (paper 19.5 min) on a coarse 16 mm grid, extrapolated per sample; the
//! union-of-spheres offset; closest sphere-mesh points for the skin vertices (BVH vs linear scan
//! on a subset).

use cranio::fstt::outer_region;
use cranio::marching_cubes::marching_cubes;
use cranio::sphere_mesh::offset::{fill_cavities, largest_component, sample_grid};
use cranio::sphere_mesh::{offset_surface, OffsetOptions, Pruning, SphereMesh};
use cranio::{shapes, DVec3, TriMesh};
use cranio_testkit::{median_seconds, shared_data};
use rayon::prelude::*;

fn load() -> (TriMesh, Vec<f64>, Vec<DVec3>, &'static str) {
    if let (Some(a), Some(b)) = (
        shared_data("bielefeld-mean/skull.off"),
        shared_data("bielefeld-mean/skin.off"),
    ) {
        let skull = cranio::io::read_mesh(&a).expect("skull reads");
        let skin = cranio::io::read_mesh(&b).expect("skin reads");
        let outer = outer_region(&skull, &skin, &Default::default());
        let radii = outer
            .iter()
            .map(|&o| if o { 5.0 } else { f64::NAN })
            .collect();
        return (
            skull,
            radii,
            skin.positions,
            "Bielefeld mean skull, outer region, r = 5 mm",
        );
    }
    let skull = shapes::icosphere(DVec3::ZERO, 90.0, 6);
    let skin = shapes::icosphere(DVec3::ZERO, 95.5, 5);
    let radii = vec![5.0; skull.vertex_count()];
    (skull, radii, skin.positions, "icosphere (data absent)")
}

fn main() {
    let (skull, radii, queries, name) = load();
    let sm = SphereMesh::new(&skull, &radii, &Default::default()).unwrap();
    println!("sphere-mesh offset: {name}, {} wedges", sm.len());
    let build = median_seconds(5, || {
        SphereMesh::new(&skull, &radii, &Default::default()).unwrap()
    });
    println!("  build wedges + BVH                                   {build}");
    let pruned_options = OffsetOptions::default();
    let pruned = offset_surface(&sm, &pruned_options);
    let t_pruned = median_seconds(5, || offset_surface(&sm, &pruned_options));
    println!(
        "  offset 2 mm, narrow band + blocks ({:?} grid, {} samples evaluated, {} v)   {t_pruned}",
        pruned.dims,
        pruned.evaluated_samples,
        pruned.mesh.vertex_count()
    );
    let mut per_stage = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..5 {
        let t = std::time::Instant::now();
        let (mut grid, _) = sample_grid(&sm, &pruned_options);
        per_stage[0].push(t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        fill_cavities(&mut grid);
        per_stage[1].push(t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let surface = marching_cubes(&grid, 0.0);
        per_stage[2].push(t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let _ = largest_component(&surface);
        per_stage[3].push(t.elapsed().as_secs_f64());
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2] * 1e3
    };
    println!(
        "    stages (median of 5): grid {:.0} ms, cavity fill {:.0} ms, marching cubes {:.0} ms, largest component {:.0} ms",
        median(&mut per_stage[0]),
        median(&mut per_stage[1]),
        median(&mut per_stage[2]),
        median(&mut per_stage[3])
    );
    let exact_options = OffsetOptions {
        pruning: Pruning::Exact,
        ..pruned_options
    };
    let exact = offset_surface(&sm, &exact_options);
    let t_exact = median_seconds(1, || offset_surface(&sm, &exact_options));
    println!("  offset 2 mm, exact SDF via BVH at every sample                  {t_exact}  ({:.1}× slower)", t_exact.median / t_pruned.median);
    println!(
        "    same surface as the narrow band: {}",
        exact.mesh.positions == pruned.mesh.positions
    );
    let coarse = OffsetOptions {
        voxel: 16.0,
        pruning: Pruning::None,
        ..pruned_options
    };
    let brute = offset_surface(&sm, &coarse);
    let t_brute = median_seconds(1, || offset_surface(&sm, &coarse));
    let samples = (pruned.dims[0] * pruned.dims[1] * pruned.dims[2]) as f64;
    let per_sample = t_brute.median / brute.evaluated_samples as f64;
    println!(
        "  unpruned linear scan, 16 mm grid ({} samples)           {t_brute}  → 2 mm extrapolated {:.0} s ({:.0}× slower)",
        brute.evaluated_samples, per_sample * samples, per_sample * samples / t_pruned.median
    );
    let spheres = SphereMesh::union_of_spheres(&skull, &radii, &Default::default()).unwrap();
    let t_spheres = median_seconds(5, || offset_surface(&spheres, &pruned_options));
    println!("  union-of-spheres offset 2 mm, narrow band                        {t_spheres}");
    let t_closest = median_seconds(5, || {
        queries
            .par_iter()
            .map(|p| sm.closest(*p).map(|h| h.hit.distance))
            .collect::<Vec<_>>()
    });
    println!(
        "  closest sphere-mesh point, {} skin vertices (BVH)          {t_closest}",
        queries.len()
    );
    let subset: Vec<DVec3> = queries.iter().step_by(100).copied().collect();
    let t_scan = median_seconds(1, || {
        subset
            .par_iter()
            .map(|p| sm.signed_distance_brute_force(*p))
            .collect::<Vec<_>>()
    });
    println!(
        "  linear scan, {} vertices                                   {t_scan}  → all extrapolated {:.1}× slower",
        subset.len(),
        t_scan.median * queries.len() as f64 / subset.len() as f64 / t_closest.median
    );
}
