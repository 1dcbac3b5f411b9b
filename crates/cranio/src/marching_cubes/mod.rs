//! Marching cubes: watertight iso-surfaces with shared vertices on a regular grid (§4.1 extracts the
//! FSTT offset surface from a sphere-mesh SDF this way; CT extraction uses it too).
//!
//! Entry points: [`Grid`] (samples, [`Grid::from_fn`] evaluates a function in parallel) and
//! [`marching_cubes`] / [`marching_cubes_with`] ([`MarchingCubesOptions`]).
//!
//! Conventions:
//! - a sample is **inside** when `value < iso` and **outside** otherwise: a value exactly equal to
//!   `iso` is outside, and so is NaN (NaN never compares below iso);
//! - the surface has **one vertex per grid edge** whose two samples differ in side, shared by the
//!   (up to four) cells around that edge (edge-cached, no welding), placed by linear interpolation
//!   `t = (iso − v₀)/(v₁ − v₀)`, clamped to `[1e-4, 1 − 1e-4]` along the edge so that two vertices
//!   never coincide at a sample exactly equal to iso (no zero-length edges or zero-area triangles;
//!   exact collinearity can only arise in non-generic configurations and is not removed). An edge to
//!   a NaN or infinite sample gets its vertex at the clamped interpolation, or the midpoint if that
//!   is not finite;
//! - **orientation**: triangles are counter-clockwise seen from outside, so normals point toward
//!   increasing value — for a signed distance that is negative inside, outward. A negative spacing
//!   component (a mirrored grid) is compensated so this still holds;
//! - ambiguous faces (two diagonally opposite inside corners, two outside) are resolved from the
//!   face's four signs alone ([`AmbiguousFaces`]), so neighbouring cells agree: for a closed
//!   iso-surface that does not touch the grid border every edge has exactly two faces, consistently
//!   oriented (see the table's generation in `tables.rs`). Surfaces that reach the border are cut
//!   open there (boundary edges on the border cells' outer faces);
//! - **determinism**: vertices come plane by plane (z slowest): the x- and y-edge vertices of
//!   plane z in scan order (x fastest; per sample its +x edge before its +y edge), then the z-edge
//!   vertices between planes z and z + 1; faces follow the cell order (x fastest, z slowest) and the
//!   table order within a cell. The output is bit-identical for any thread count
//!   and any slab partition: slabs of z-layers run in parallel and are concatenated in slab order.

mod slab;
mod tables;
#[cfg(test)]
mod tests;

use crate::mesh::TriMesh;
use glam::DVec3;
use rayon::prelude::*;
#[cfg(test)]
use slab::{edge_vertex, EDGE_CLAMP};
use slab::{march_slab, Slab, FOREIGN};

/// Samples on a regular grid: `dims[0]·dims[1]·dims[2]` f32 values, x fastest
/// (`index = x + dims[0]·(y + dims[1]·z)`); sample `(x, y, z)` sits at
/// `origin + spacing ⊙ (x, y, z)` (component-wise product; anisotropic spacing is allowed).
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    /// Position of sample `(0, 0, 0)`.
    pub origin: DVec3,
    /// Distance between neighbouring samples along x, y and z.
    pub spacing: DVec3,
    /// Sample counts along x, y and z.
    pub dims: [usize; 3],
    /// `dims[0]·dims[1]·dims[2]` samples, x fastest.
    pub values: Vec<f32>,
}

impl Grid {
    /// A grid from its samples.
    ///
    /// # Panics
    /// If `values.len()` is not `dims[0]·dims[1]·dims[2]`.
    #[track_caller]
    pub fn new(origin: DVec3, spacing: DVec3, dims: [usize; 3], values: Vec<f32>) -> Self {
        assert_eq!(
            values.len(),
            dims[0] * dims[1] * dims[2],
            "grid of dims {dims:?} needs {} values",
            dims[0] * dims[1] * dims[2]
        );
        Self {
            origin,
            spacing,
            dims,
            values,
        }
    }

    /// A grid whose sample `(x, y, z)` is `f(position(x, y, z))`, evaluated in parallel (rows of x).
    pub fn from_fn(
        origin: DVec3,
        spacing: DVec3,
        dims: [usize; 3],
        f: impl Fn(DVec3) -> f32 + Sync,
    ) -> Self {
        let mut grid = Self {
            origin,
            spacing,
            dims,
            values: vec![0.0; dims[0] * dims[1] * dims[2]],
        };
        if dims[0] > 0 {
            let layout = grid.clone_layout();
            grid.values
                .par_chunks_mut(dims[0])
                .enumerate()
                .for_each(|(row, values)| {
                    let (y, z) = (row % dims[1], row / dims[1]);
                    for (x, value) in values.iter_mut().enumerate() {
                        *value = f(layout.position(x, y, z));
                    }
                });
        }
        grid
    }

    /// A value-less copy of the layout (for closures that must not borrow `values`).
    fn clone_layout(&self) -> Grid {
        Grid {
            values: Vec::new(),
            ..*self
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Linear index of sample `(x, y, z)`.
    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }

    /// World position of sample `(x, y, z)`.
    #[inline]
    pub fn position(&self, x: usize, y: usize, z: usize) -> DVec3 {
        self.origin + self.spacing * DVec3::new(x as f64, y as f64, z as f64)
    }

    /// Sample `(x, y, z)`.
    #[inline]
    pub fn value(&self, x: usize, y: usize, z: usize) -> f32 {
        self.values[self.index(x, y, z)]
    }
}

/// How a face with two diagonally opposite inside corners (and two outside) is split.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum AmbiguousFaces {
    /// Cut off each inside corner: the outside region stays connected across the face (thin
    /// inside features may break apart at voxel scale).
    #[default]
    SeparateInside,
    /// Cut off each outside corner: the inside region stays connected across the face (thin gaps
    /// may close at voxel scale).
    SeparateOutside,
}

/// Options of [`marching_cubes_with`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MarchingCubesOptions {
    pub ambiguous_faces: AmbiguousFaces,
}

/// The iso-surface `{value = iso}` of `grid` with default options (see the module docs for the
/// conventions: inside is `value < iso`, normals point toward increasing value).
///
/// # Panics
/// If `grid.values.len()` does not match `grid.dims`, or the surface would have 2³¹ vertices or more.
#[track_caller]
pub fn marching_cubes(grid: &Grid, iso: f32) -> TriMesh {
    marching_cubes_with(grid, iso, &MarchingCubesOptions::default())
}

/// Cell layers per parallel slab. Any value gives the same output (see the module docs).
const SLAB_LAYERS: usize = 4;

/// [`marching_cubes`] with options.
///
/// # Panics
/// As [`marching_cubes`].
#[track_caller]
pub fn marching_cubes_with(grid: &Grid, iso: f32, options: &MarchingCubesOptions) -> TriMesh {
    assert_eq!(
        grid.values.len(),
        grid.dims[0] * grid.dims[1] * grid.dims[2],
        "grid values do not match dims {:?}",
        grid.dims
    );
    let [nx, ny, nz] = grid.dims;
    if nx < 2 || ny < 2 || nz < 2 {
        return TriMesh::default();
    }
    let table = tables::case_table(options.ambiguous_faces);
    let layers = nz - 1;
    let slab_count = layers.div_ceil(SLAB_LAYERS);
    let slabs: Vec<Slab> = (0..slab_count)
        .into_par_iter()
        .map(|s| {
            let z_end = ((s + 1) * SLAB_LAYERS).min(layers);
            march_slab(grid, iso, table, s * SLAB_LAYERS, z_end)
        })
        .collect();

    let mut bases = Vec::with_capacity(slab_count + 1);
    let mut total = 0usize;
    for slab in &slabs {
        bases.push(total as u32);
        total += slab.positions.len();
    }
    bases.push(total as u32);
    assert!(
        total < FOREIGN as usize,
        "marching cubes: {total} vertices exceed the u32 range"
    );

    let flip = grid.spacing.x * grid.spacing.y * grid.spacing.z < 0.0;
    let mut positions = Vec::with_capacity(total);
    let mut faces = Vec::with_capacity(slabs.iter().map(|s| s.faces.len()).sum());
    for (s, slab) in slabs.iter().enumerate() {
        positions.extend_from_slice(&slab.positions);
        let global = |id: u32| {
            if id & FOREIGN != 0 {
                bases[s + 1] + (id & !FOREIGN)
            } else {
                bases[s] + id
            }
        };
        faces.extend(slab.faces.iter().map(|f| {
            let [a, b, c] = f.map(global);
            if flip {
                [a, c, b]
            } else {
                [a, b, c]
            }
        }));
    }
    TriMesh::new(positions, faces)
}
