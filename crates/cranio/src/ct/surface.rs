//! From a tissue mask to a world-space surface: the scalar field that marching cubes contours,
//! the voxel-to-world mapping with orientation fix, component cleaning and optional smoothing.
//!
//! The field keeps the CT values wherever the mask agrees with the threshold, so the surface
//! keeps its sub-voxel position; where the mask overrides the threshold (filled cavities, the
//! removed table) the value is forced to `iso ± contrast` so that the surface follows the mask.

use rayon::prelude::*;

use super::mask::{Mask, PAD};
use super::Volume;
use glam::DVec3;

use crate::marching_cubes::{marching_cubes, Grid};
use crate::mesh::clean::submesh;
use crate::mesh::topology::connected_components;
use crate::mesh::TriMesh;

/// Options of [`mask_surface`].
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceOptions {
    /// The iso-value (the tissue threshold).
    pub iso: f32,
    /// Mesh components with fewer faces than this fraction of the largest are dropped
    /// (1.0 = keep only the largest).
    pub min_component_fraction: f64,
    /// Taubin smoothing iterations (0 = none).
    pub smoothing_iterations: usize,
}

/// The surface of `mask` (on the work grid of `volume`) in world RAS+ mm, normals out; also the
/// number of mesh components dropped.
pub fn mask_surface(volume: &Volume, mask: &Mask, options: &SurfaceOptions) -> (TriMesh, usize) {
    let Some((lo, hi)) = mask.bounding_box() else {
        return (TriMesh::new(Vec::new(), Vec::new()), 0);
    };
    // The box grown by one voxel stays inside the work grid (the mask never touches the margin).
    let lo = lo.map(|c| c - 1);
    let hi = hi.map(|c| c + 1);
    let dims: [usize; 3] = std::array::from_fn(|a| hi[a] - lo[a] + 1);
    let field = field_values(volume, mask, lo, dims, options.iso);
    let mesh = contour(dims, field, options.iso);
    // Box-local voxel coordinates → volume voxel coordinates → world.
    let shift = DVec3::new(
        lo[0] as f64 - PAD as f64,
        lo[1] as f64 - PAD as f64,
        lo[2] as f64 - PAD as f64,
    );
    let affine = volume.world_from_voxel;
    let mut mesh = mesh.map_positions(|p| affine.transform_point3(p + shift));
    if volume.is_left_handed() {
        mesh.flip_orientation();
    }
    let (mesh, removed) = keep_large_components(&mesh, options.min_component_fraction);
    let mesh = if options.smoothing_iterations > 0 {
        taubin_smooth(&mesh, options.smoothing_iterations)
    } else {
        mesh
    };
    (mesh, removed)
}

/// `#dims` field values over the work-grid box starting at `lo`, x fastest: the CT value where
/// the mask agrees with `value ≥ iso`, else `iso + contrast` (in the mask) / `iso − contrast`.
fn field_values(
    volume: &Volume,
    mask: &Mask,
    lo: [usize; 3],
    dims: [usize; 3],
    iso: f32,
) -> Vec<f32> {
    let (min, _) = volume.value_range();
    let contrast = if min.is_finite() && min < iso {
        0.5 * (iso - min)
    } else {
        1.0
    };
    let work = mask.dims;
    let [vx, vy, vz] = volume.dims;
    let mut field = vec![0f32; dims[0] * dims[1] * dims[2]];
    field
        .par_chunks_mut(dims[0] * dims[1])
        .enumerate()
        .for_each(|(k, slab)| {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let c = [lo[0] + i, lo[1] + j, lo[2] + k];
                    let w = c[0] + work[0] * (c[1] + work[1] * c[2]);
                    let is_volume = (0..3).all(|a| c[a] >= PAD && c[a] < PAD + [vx, vy, vz][a]);
                    let value = if is_volume {
                        volume.values[(c[0] - PAD) + vx * ((c[1] - PAD) + vy * (c[2] - PAD))]
                    } else {
                        f32::NEG_INFINITY
                    };
                    let is_above = value >= iso;
                    slab[i + dims[0] * j] = match (mask.contains(w), is_above) {
                        (true, true) if value.is_finite() => value.max(just_above(iso)),
                        (false, false) if value.is_finite() => value,
                        (true, _) => iso + contrast,
                        (false, _) => iso - contrast,
                    };
                }
            }
        });
    field
}

/// The smallest f32 step above `iso` (marching cubes counts `value == iso` as outside).
fn just_above(iso: f32) -> f32 {
    iso + (iso.abs() * f32::EPSILON).max(f32::MIN_POSITIVE)
}

/// Marching cubes of the box-local field at `iso`, in box voxel coordinates, normals out of the
/// tissue. The shared marching cubes treats `value < iso` as inside with normals towards
/// increasing value, so it contours the negated field (tissue = high CT values).
fn contour(dims: [usize; 3], mut values: Vec<f32>, iso: f32) -> TriMesh {
    values.par_iter_mut().for_each(|v| *v = -*v);
    let grid = Grid::new(DVec3::ZERO, DVec3::ONE, dims, values);
    marching_cubes(&grid, -iso)
}

/// Drops mesh components with fewer than `fraction` × the largest component's faces.
pub fn keep_large_components(mesh: &TriMesh, fraction: f64) -> (TriMesh, usize) {
    if mesh.faces.is_empty() {
        return (mesh.clone(), 0);
    }
    let (vertex_component, count) = connected_components(mesh);
    let mut faces_per = vec![0usize; count];
    for face in &mesh.faces {
        faces_per[vertex_component[face[0] as usize] as usize] += 1;
    }
    let largest = faces_per.iter().copied().max().unwrap_or(0);
    let is_kept: Vec<bool> = faces_per
        .iter()
        .map(|&n| n > 0 && (n == largest || n as f64 >= fraction * largest as f64))
        .collect();
    let removed = faces_per
        .iter()
        .zip(&is_kept)
        .filter(|(&n, &kept)| n > 0 && !kept)
        .count();
    let keep_vertex: Vec<bool> = vertex_component
        .iter()
        .map(|&c| is_kept[c as usize])
        .collect();
    let (kept, _) = submesh(mesh, &keep_vertex);
    (kept, removed)
}

/// Taubin λ|μ smoothing (λ = 0.5, μ = −0.53) with uniform umbrella weights: removes marching
/// cubes' voxel staircase without shrinking the surface.
pub fn taubin_smooth(mesh: &TriMesh, iterations: usize) -> TriMesh {
    let n = mesh.vertex_count();
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
    for f in &mesh.faces {
        for e in 0..3 {
            let (a, b) = (f[e], f[(e + 1) % 3]);
            neighbours[a as usize].push(b);
            neighbours[b as usize].push(a);
        }
    }
    for list in &mut neighbours {
        list.sort_unstable();
        list.dedup();
    }
    let mut positions = mesh.positions.clone();
    for _ in 0..iterations {
        for factor in [0.5, -0.53] {
            positions = (0..n)
                .into_par_iter()
                .map(|v| {
                    let list = &neighbours[v];
                    if list.is_empty() {
                        return positions[v];
                    }
                    let mean = list
                        .iter()
                        .fold(glam::DVec3::ZERO, |s, &u| s + positions[u as usize])
                        / list.len() as f64;
                    positions[v] + factor * (mean - positions[v])
                })
                .collect();
        }
    }
    let mut smoothed = mesh.clone();
    smoothed.positions = positions;
    smoothed
}
