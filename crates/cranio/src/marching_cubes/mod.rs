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

mod tables;
#[cfg(test)]
mod tests;

use crate::mesh::TriMesh;
use glam::DVec3;
use rayon::prelude::*;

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
/// Vertex ids of the next slab's first plane carry this bit until the slabs are concatenated.
const FOREIGN: u32 = 1 << 31;
/// Interpolation parameters are clamped to `[EDGE_CLAMP, 1 − EDGE_CLAMP]`.
const EDGE_CLAMP: f64 = 1e-4;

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

/// One slab's output: the vertices it owns and its faces in slab-local ids (see [`FOREIGN`]).
struct Slab {
    positions: Vec<DVec3>,
    faces: Vec<[u32; 3]>,
}

/// Per-plane caches: inside flags of the samples and vertex ids of the x- and y-edges (indexed
/// by the edge's lower sample `x + nx·y`; entries of non-crossing edges are stale and never read).
struct Plane {
    inside: Vec<bool>,
    x_ids: Vec<u32>,
    y_ids: Vec<u32>,
}

impl Plane {
    fn new(n: usize) -> Self {
        Self {
            inside: vec![false; n],
            x_ids: vec![0; n],
            y_ids: vec![0; n],
        }
    }
}

/// The vertex on the edge from sample `a` (world position `pa`, value `va`) along `axis`.
#[inline]
fn edge_vertex(pa: DVec3, spacing: f64, axis: usize, va: f32, vb: f32, iso: f32) -> DVec3 {
    let (va, vb, iso) = (va as f64, vb as f64, iso as f64);
    let t = (iso - va) / (vb - va);
    let t = if t.is_finite() {
        t.clamp(EDGE_CLAMP, 1.0 - EDGE_CLAMP)
    } else {
        0.5
    };
    let mut p = pa;
    p[axis] += t * spacing;
    p
}

/// Marks the inside samples (`value < iso`) of plane `z`.
fn mark_inside(grid: &Grid, iso: f32, z: usize, plane: &mut Plane) {
    let n = grid.dims[0] * grid.dims[1];
    for (flag, &v) in plane
        .inside
        .iter_mut()
        .zip(&grid.values[n * z..n * (z + 1)])
    {
        *flag = v < iso;
    }
}

/// Numbers the x- and y-edge crossings of plane `z` (inside flags already marked) in scan order,
/// per sample its +x edge, then its +y edge. Owned planes (`positions` given) continue the slab's
/// ids and push the vertices; the next slab's first plane gets ids `FOREIGN | 0..`, which that slab
/// assigns to the same edges in the same order.
fn number_plane(
    grid: &Grid,
    iso: f32,
    z: usize,
    plane: &mut Plane,
    mut positions: Option<&mut Vec<DVec3>>,
) {
    let [nx, ny, _] = grid.dims;
    let values = &grid.values[nx * ny * z..nx * ny * (z + 1)];
    let (mut next, tag) = match &positions {
        Some(p) => (p.len() as u32, 0),
        None => (0, FOREIGN),
    };
    for y in 0..ny {
        for x in 0..nx {
            let i = x + nx * y;
            for (axis, neighbour, exists) in [(0, i + 1, x + 1 < nx), (1, i + nx, y + 1 < ny)] {
                if !exists || plane.inside[i] == plane.inside[neighbour] {
                    continue;
                }
                let ids = if axis == 0 {
                    &mut plane.x_ids
                } else {
                    &mut plane.y_ids
                };
                ids[i] = tag | next;
                next += 1;
                if let Some(positions) = positions.as_deref_mut() {
                    positions.push(edge_vertex(
                        grid.position(x, y, z),
                        grid.spacing[axis],
                        axis,
                        values[i],
                        values[neighbour],
                        iso,
                    ));
                }
            }
        }
    }
}

/// Numbers the z-edge crossings between planes `z` and `z + 1` in scan order.
fn number_z_edges(
    grid: &Grid,
    iso: f32,
    z: usize,
    (bottom, top): (&Plane, &Plane),
    z_ids: &mut [u32],
    positions: &mut Vec<DVec3>,
) {
    let [nx, ny, _] = grid.dims;
    let n = nx * ny;
    for (i, id) in z_ids.iter_mut().enumerate().take(n) {
        if bottom.inside[i] != top.inside[i] {
            *id = positions.len() as u32;
            positions.push(edge_vertex(
                grid.position(i % nx, i / nx, z),
                grid.spacing.z,
                2,
                grid.values[n * z + i],
                grid.values[n * (z + 1) + i],
                iso,
            ));
        }
    }
}

/// Marches cell layers `z_begin..z_end`. The slab owns the x/y edges of planes `z_begin..z_end`
/// (and of the last plane if it is the last slab) and the z-edges of its layers.
fn march_slab(
    grid: &Grid,
    iso: f32,
    table: &tables::CaseTable,
    z_begin: usize,
    z_end: usize,
) -> Slab {
    let [nx, ny, nz] = grid.dims;
    let n = nx * ny;
    let is_last = z_end == nz - 1;
    let mut positions = Vec::new();
    let mut faces = Vec::new();
    let (mut bottom, mut top) = (Plane::new(n), Plane::new(n));
    let mut z_ids = vec![0u32; n];
    mark_inside(grid, iso, z_begin, &mut bottom);
    number_plane(grid, iso, z_begin, &mut bottom, Some(&mut positions));
    for z in z_begin..z_end {
        // Global vertex order: plane z's x/y edges, layer z's z-edges, plane z+1's x/y edges, …
        mark_inside(grid, iso, z + 1, &mut top);
        number_z_edges(grid, iso, z, (&bottom, &top), &mut z_ids, &mut positions);
        let owns_top = z + 1 < z_end || is_last;
        number_plane(
            grid,
            iso,
            z + 1,
            &mut top,
            owns_top.then_some(&mut positions),
        );
        march_layer(nx, ny, table, (&bottom, &top), &z_ids, &mut faces);
        std::mem::swap(&mut bottom, &mut top);
    }
    Slab { positions, faces }
}

/// Emits the triangles of the cells between planes `bottom` and `top`.
fn march_layer(
    nx: usize,
    ny: usize,
    table: &tables::CaseTable,
    (bottom, top): (&Plane, &Plane),
    z_ids: &[u32],
    faces: &mut Vec<[u32; 3]>,
) {
    for y in 0..ny - 1 {
        for x in 0..nx - 1 {
            let i = x + nx * y;
            let corners = [i, i + 1, i + nx, i + nx + 1];
            let mut case = 0usize;
            for (bit, &c) in corners.iter().enumerate() {
                case |= (bottom.inside[c] as usize) << bit;
                case |= (top.inside[c] as usize) << (bit + 4);
            }
            if case == 0 || case == 255 {
                continue;
            }
            let edge_id = |e: u8| -> u32 {
                let (low, high) = ((e & 1) as usize, (e >> 1 & 1) as usize);
                match e / 4 {
                    // x-edge at (y + low, z + high)
                    0 => [bottom, top][high].x_ids[i + nx * low],
                    // y-edge at (x + low, z + high)
                    1 => [bottom, top][high].y_ids[i + low],
                    // z-edge at (x + low, y + high)
                    _ => z_ids[i + low + nx * high],
                }
            };
            faces.extend(table.triangles(case).iter().map(|t| t.map(edge_id)));
        }
    }
}
