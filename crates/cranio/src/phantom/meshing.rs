//! Turning signed distance functions into clean closed meshes: sampling on a grid (in parallel),
//! pushing samples off the iso-value (so that marching cubes makes no near-zero-length edges),
//! marching cubes, keeping the largest component, Taubin smoothing (λ|μ, no shrinkage) and a
//! Newton projection of every vertex back onto the zero set.

use crate::marching_cubes::{marching_cubes, Grid};
use crate::mesh::topology::vertex_neighbours;
use crate::mesh::{clean, topology, Aabb, TriMesh};
use glam::DVec3;
use rayon::prelude::*;

/// Samples are moved at least this fraction of a voxel away from the iso-value.
const SNAP_FRACTION: f64 = 0.12;

/// A grid covering `bounds` (plus one voxel of margin) with cubic voxels of `voxel` mm.
pub fn covering_grid(bounds: &Aabb, voxel: f64) -> (DVec3, [usize; 3]) {
    let origin = bounds.min - DVec3::splat(voxel);
    let extent = bounds.extent() + DVec3::splat(2.0 * voxel);
    let dims = [
        (extent.x / voxel).ceil() as usize + 1,
        (extent.y / voxel).ceil() as usize + 1,
        (extent.z / voxel).ceil() as usize + 1,
    ];
    (origin, dims)
}

/// `#V` samples of `sdf` at the grid nodes (x fastest), computed in parallel, each pushed at
/// least `SNAP_FRACTION` voxels away from zero (keeping its sign).
pub fn sample_grid(
    sdf: &(impl Fn(DVec3) -> f64 + Sync),
    origin: DVec3,
    voxel: f64,
    dims: [usize; 3],
) -> Grid {
    let [nx, ny, nz] = dims;
    let snap = SNAP_FRACTION * voxel;
    let mut values = vec![0f32; nx * ny * nz];
    values
        .par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(k, slice)| {
            for j in 0..ny {
                for i in 0..nx {
                    let p = origin + voxel * DVec3::new(i as f64, j as f64, k as f64);
                    slice[i + nx * j] = snap_off_zero(sdf(p), snap) as f32;
                }
            }
        });
    Grid {
        origin,
        spacing: DVec3::splat(voxel),
        dims,
        values,
    }
}

/// `value` moved to `±snap` if it is closer to zero than that (zero counts as positive).
pub fn snap_off_zero(value: f64, snap: f64) -> f64 {
    if value.abs() >= snap {
        value
    } else if value < 0.0 {
        -snap
    } else {
        snap
    }
}

/// Options of [`mesh_sdf`].
#[derive(Clone, Debug)]
pub struct SdfMeshOptions {
    /// Marching-cubes voxel size, mm.
    pub voxel: f64,
    /// Taubin smoothing iterations (each one λ step and one μ step).
    pub smoothing_iterations: usize,
    /// Newton steps projecting vertices back onto the zero set after smoothing.
    pub projection_steps: usize,
}

/// The zero set of `sdf` inside `bounds` as a closed mesh: the largest component of the
/// marching-cubes surface, Taubin-smoothed and projected back onto the zero set.
pub fn mesh_sdf(
    sdf: &(impl Fn(DVec3) -> f64 + Sync),
    bounds: &Aabb,
    options: &SdfMeshOptions,
) -> TriMesh {
    let (origin, dims) = covering_grid(bounds, options.voxel);
    let grid = sample_grid(sdf, origin, options.voxel, dims);
    let mesh = largest_component(&marching_cubes(&grid, 0.0));
    let mut mesh = taubin_smooth(&mesh, options.smoothing_iterations, 0.5, -0.53);
    if options.projection_steps > 0 {
        mesh.positions
            .par_iter_mut()
            .for_each(|p| *p = super::sdf::project_to_surface(sdf, *p, options.projection_steps));
    }
    mesh
}

/// The connected component with the most vertices (ties: the lowest component id).
pub fn largest_component(mesh: &TriMesh) -> TriMesh {
    let (ids, count) = topology::connected_components(mesh);
    if count <= 1 {
        return mesh.clone();
    }
    let mut sizes = vec![0usize; count];
    ids.iter().for_each(|&c| sizes[c as usize] += 1);
    let best = (0..count)
        .max_by_key(|&c| (sizes[c], std::cmp::Reverse(c)))
        .unwrap_or(0) as u32;
    let keep: Vec<bool> = ids.iter().map(|&c| c == best).collect();
    clean::submesh(mesh, &keep).0
}

/// Components with at least `min_fraction` of the vertices (the rest are dropped).
pub fn drop_small_components(mesh: &TriMesh, min_fraction: f64) -> TriMesh {
    let (ids, count) = topology::connected_components(mesh);
    if count <= 1 {
        return mesh.clone();
    }
    let mut sizes = vec![0usize; count];
    ids.iter().for_each(|&c| sizes[c as usize] += 1);
    let min = (min_fraction * mesh.vertex_count() as f64).ceil() as usize;
    let keep: Vec<bool> = ids.iter().map(|&c| sizes[c as usize] >= min).collect();
    clean::submesh(mesh, &keep).0
}

/// Taubin λ|μ smoothing with uniform weights: `iterations` pairs of steps
/// `x ← x + λ·(mean(neighbours) − x)` then the same with `μ < −λ`, which smooths without the
/// shrinkage of plain Laplacian smoothing. Boundary vertices move too (fine for closed meshes).
pub fn taubin_smooth(mesh: &TriMesh, iterations: usize, lambda: f64, mu: f64) -> TriMesh {
    let (offsets, neighbours) = vertex_neighbours(mesh);
    let mut positions = mesh.positions.clone();
    let step = |positions: &[DVec3], factor: f64| -> Vec<DVec3> {
        (0..positions.len())
            .into_par_iter()
            .map(|v| {
                let ring = &neighbours[offsets[v]..offsets[v + 1]];
                if ring.is_empty() {
                    return positions[v];
                }
                let mean =
                    ring.iter().map(|&u| positions[u as usize]).sum::<DVec3>() / ring.len() as f64;
                positions[v] + factor * (mean - positions[v])
            })
            .collect()
    };
    for _ in 0..iterations {
        positions = step(&positions, lambda);
        positions = step(&positions, mu);
    }
    TriMesh {
        positions,
        faces: mesh.faces.clone(),
        colors: mesh.colors.clone(),
    }
}
