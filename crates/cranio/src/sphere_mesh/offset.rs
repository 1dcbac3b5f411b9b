//! The offset surface of a [`SphereMesh`]: Eq. (1) on a regular grid, then marching cubes (§4.1).
//!
//! Pruning ([`Pruning::NarrowBand`], the default): marching cubes only needs exact values near
//! the zero set and the sign elsewhere. The SDF is 1-Lipschitz (a minimum of 1-Lipschitz
//! functions), so a sign-change edge has both samples within one voxel of zero: a band
//! `b ≥ 1` voxel gives the same surface as the exact evaluation (default 1.25 voxels, the
//! margin absorbs rounding). The grid is visited as an octree of blocks (8³ samples, split in
//! halves down to single samples): a block of centre `c` and half diagonal `h` is filled with
//! `±b` when its parent's exact value `d_p` at `c_p` proves it (`|d_p| − ‖c − c_p‖ − h ≥ b`),
//! else one clamped query at `c` with band `b + h` either proves it or gives an exact value `d`
//! that certifies its children; single samples are evaluated clamped to `±b`. Each query starts
//! from the parent's closest primitive (a tight initial best, so the BVH prunes most wedges),
//! and every clamped query skips primitives whose bound is `≥` the band
//! ([`SphereMesh::signed_distance_clamped`]; the per-wedge bound is the distance to the disc
//! holding the skeleton minus the largest radius).
//! [`Pruning::Exact`] evaluates the exact SDF at every sample through the BVH, and
//! [`Pruning::None`] scans all wedges at every sample (the paper's baseline, §4.1).
//!
//! Outer component only: positive samples not reachable from the grid border through positive
//! samples (closed cavities, e.g. between the two sheets of a closed skull's offset) are set
//! inside before marching cubes, and of the resulting surface only the connected component of
//! largest area is kept. Where the FSTT region is open (an open outer-skull patch), the inner
//! sheet of the offset — at distance r inside the bone — belongs to the same component and stays.

use super::SphereMesh;
use crate::marching_cubes::{marching_cubes, Grid};
use crate::mesh::{clean::submesh, topology::connected_components, TriMesh};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::VecDeque;

const BLOCK: usize = 8;

/// How the grid samples are evaluated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Pruning {
    /// Narrow band plus block classification (see the module docs).
    #[default]
    NarrowBand,
    /// The exact SDF at every sample, found through the BVH.
    Exact,
    /// The exact SDF at every sample by a linear scan over all primitives (reference baseline).
    None,
}

/// Options of [`offset_surface`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OffsetOptions {
    /// Grid spacing in mm (the paper uses 2 mm).
    pub voxel: f64,
    /// Half-width of the exactly evaluated band, in voxels.
    pub band_voxels: f64,
    /// How samples are evaluated.
    pub pruning: Pruning,
    /// Keep only the outer component (flood fill + largest component); `false` keeps every sheet.
    pub is_outer_only: bool,
}

impl Default for OffsetOptions {
    fn default() -> Self {
        Self {
            voxel: 2.0,
            band_voxels: 1.25,
            pruning: Pruning::NarrowBand,
            is_outer_only: true,
        }
    }
}

/// An offset surface and how it was computed.
#[derive(Clone, Debug)]
pub struct OffsetSurface {
    /// The iso-surface (outward normals), in the skull's frame.
    pub mesh: TriMesh,
    /// Grid sample counts along x, y, z.
    pub dims: [usize; 3],
    /// Samples whose value was evaluated individually (not classified with their block).
    pub evaluated_samples: usize,
}

/// The sampled grid of Eq. (1) around the sphere-mesh (two voxels of margin) as marching cubes
/// reads it (f32, clamped to `±band` under [`Pruning::NarrowBand`]), and the number of samples
/// evaluated individually.
///
/// # Panics
/// If `options.voxel` is not positive and finite (a programmer error; the CLI checks it).
#[track_caller]
pub fn sample_grid(sphere_mesh: &SphereMesh, options: &OffsetOptions) -> (Grid, usize) {
    let voxel = options.voxel;
    assert!(
        voxel.is_finite() && voxel > 0.0,
        "voxel size must be > 0, got {voxel}"
    );
    let bounds = sphere_mesh.bounds().expanded(2.0 * voxel);
    let dims = (bounds.extent() / voxel).ceil().as_uvec3();
    let dims = [
        dims.x as usize + 1,
        dims.y as usize + 1,
        dims.z as usize + 1,
    ];
    let origin = bounds.min;
    let spacing = DVec3::splat(voxel);
    let position =
        |x: usize, y: usize, z: usize| origin + spacing * DVec3::new(x as f64, y as f64, z as f64);
    let band = options.band_voxels.max(0.5) * voxel;
    let plane = dims[0] * dims[1];
    let mut values = vec![0f32; plane * dims[2]];
    let evaluated: usize = values
        .par_chunks_mut(plane * BLOCK)
        .enumerate()
        .map(|(block_z, slab)| {
            let z0 = block_z * BLOCK;
            let layers = slab.len() / plane;
            let mut evaluated = 0usize;
            match options.pruning {
                Pruning::Exact | Pruning::None => {
                    for (i, value) in slab.iter_mut().enumerate() {
                        let (x, y, z) = (i % dims[0], (i / dims[0]) % dims[1], z0 + i / plane);
                        let p = position(x, y, z);
                        *value = if options.pruning == Pruning::Exact {
                            sphere_mesh.signed_distance(p)
                        } else {
                            sphere_mesh.signed_distance_brute_force(p)
                        } as f32;
                    }
                    evaluated += slab.len();
                }
                Pruning::NarrowBand => {
                    let mut octree = Octree {
                        sphere_mesh,
                        band,
                        origin: position(0, 0, z0),
                        voxel,
                        row: dims[0],
                        plane,
                        slab,
                        evaluated: 0,
                    };
                    for y0 in (0..dims[1]).step_by(BLOCK) {
                        for x0 in (0..dims[0]).step_by(BLOCK) {
                            let hi = [(x0 + BLOCK).min(dims[0]), (y0 + BLOCK).min(dims[1]), layers];
                            octree.visit([x0, y0, 0], hi, None);
                        }
                    }
                    evaluated += octree.evaluated;
                }
            }
            evaluated
        })
        .sum();
    (Grid::new(origin, spacing, dims, values), evaluated)
}

/// The recursive block classification of one slab of [`BLOCK`] grid layers (see the module docs).
struct Octree<'a, 's> {
    sphere_mesh: &'a SphereMesh,
    band: f64,
    /// Position of the slab's sample `(0, 0, 0)`.
    origin: DVec3,
    voxel: f64,
    row: usize,
    plane: usize,
    slab: &'s mut [f32],
    evaluated: usize,
}

/// An exact SDF value `d` at `centre` with the primitive attaining it: by 1-Lipschitz continuity
/// `|sdf(x) − d| ≤ ‖x − centre‖` everywhere.
#[derive(Clone, Copy)]
struct Certificate {
    centre: DVec3,
    value: f64,
    primitive: u32,
}

impl Octree<'_, '_> {
    fn fill(&mut self, lo: [usize; 3], hi: [usize; 3], value: f32) {
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                let row = z * self.plane + y * self.row;
                self.slab[row + lo[0]..row + hi[0]].fill(value);
            }
        }
    }

    /// Samples `lo..hi` (slab coordinates, `hi` exclusive): filled with `±band` when a bound
    /// proves them all outside the band, else split in up to 8 children; single samples are
    /// evaluated, clamped to `±band`.
    fn visit(&mut self, lo: [usize; 3], hi: [usize; 3], parent: Option<Certificate>) {
        let band = self.band;
        let first = self.origin + self.voxel * DVec3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64);
        let half = DVec3::new(
            (hi[0] - lo[0] - 1) as f64,
            (hi[1] - lo[1] - 1) as f64,
            (hi[2] - lo[2] - 1) as f64,
        ) * (0.5 * self.voxel);
        let centre = first + half;
        let h = half.length();
        // The parent's exact value bounds every sample here.
        let mut hint = None;
        if let Some(p) = parent {
            let reach = (centre - p.centre).length() + h;
            if p.value - reach >= band {
                return self.fill(lo, hi, band as f32);
            }
            if p.value + reach <= -band {
                return self.fill(lo, hi, -band as f32);
            }
            hint = Some(p.primitive);
        }
        let cutoff = band + h;
        let (d, primitive) = self.sphere_mesh.clamped_with_hint(centre, cutoff, hint);
        if h == 0.0 {
            self.evaluated += 1;
            self.slab[lo[2] * self.plane + lo[1] * self.row + lo[0]] = d.clamp(-band, band) as f32;
            return;
        }
        let Some(primitive) = primitive.filter(|_| d.abs() < cutoff) else {
            return self.fill(lo, hi, band.copysign(d) as f32);
        };
        let certificate = Certificate {
            centre,
            value: d,
            primitive,
        };
        let mid: [usize; 3] = std::array::from_fn(|k| lo[k] + (hi[k] - lo[k]).div_ceil(2));
        for child in 0..8 {
            let mut a = lo;
            let mut b = hi;
            let mut is_empty = false;
            for k in 0..3 {
                if child >> k & 1 == 0 {
                    b[k] = mid[k];
                } else {
                    a[k] = mid[k];
                }
                is_empty |= a[k] >= b[k];
            }
            if !is_empty {
                self.visit(a, b, Some(certificate));
            }
        }
    }
}

/// Sets every outside sample (value ≥ 0) that is not connected to the grid border through outside
/// samples (6-neighbourhood) to a small negative value: closed cavities become inside.
pub fn fill_cavities(grid: &mut Grid) {
    let [nx, ny, nz] = grid.dims;
    let mut is_reached = vec![false; grid.values.len()];
    let mut queue = VecDeque::new();
    let is_outside = |v: f32| v >= 0.0 || v.is_nan();
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let on_border =
                    x == 0 || y == 0 || z == 0 || x + 1 == nx || y + 1 == ny || z + 1 == nz;
                let i = grid.index(x, y, z);
                if on_border && is_outside(grid.values[i]) {
                    is_reached[i] = true;
                    queue.push_back((x, y, z));
                }
            }
        }
    }
    while let Some((x, y, z)) = queue.pop_front() {
        let neighbours = [
            (x.wrapping_sub(1), y, z),
            (x + 1, y, z),
            (x, y.wrapping_sub(1), z),
            (x, y + 1, z),
            (x, y, z.wrapping_sub(1)),
            (x, y, z + 1),
        ];
        for (a, b, c) in neighbours {
            if a < nx && b < ny && c < nz {
                let i = grid.index(a, b, c);
                if !is_reached[i] && is_outside(grid.values[i]) {
                    is_reached[i] = true;
                    queue.push_back((a, b, c));
                }
            }
        }
    }
    let fill = -(grid.spacing.min_element() as f32) * 0.5;
    for (value, &reached) in grid.values.iter_mut().zip(&is_reached) {
        if !reached && is_outside(*value) {
            *value = fill;
        }
    }
}

/// The connected component of `mesh` with the largest area (ties: lowest component id).
pub fn largest_component(mesh: &TriMesh) -> TriMesh {
    let (component, count) = connected_components(mesh);
    if count <= 1 {
        return mesh.clone();
    }
    let mut area = vec![0.0f64; count];
    for (face, a) in mesh.faces.iter().zip(mesh.face_areas()) {
        area[component[face[0] as usize] as usize] += a;
    }
    let best = (0..count).fold(0, |b, c| if area[c] > area[b] { c } else { b });
    let keep: Vec<bool> = component.iter().map(|&c| c as usize == best).collect();
    submesh(mesh, &keep).0
}

/// The offset surface of `sphere_mesh` (§4.1): sampled grid, cavities filled, marching cubes at 0,
/// largest component (the last two only with `is_outer_only`).
///
/// # Panics
/// As [`sample_grid`].
#[track_caller]
pub fn offset_surface(sphere_mesh: &SphereMesh, options: &OffsetOptions) -> OffsetSurface {
    let (mut grid, evaluated_samples) = sample_grid(sphere_mesh, options);
    if options.is_outer_only {
        fill_cavities(&mut grid);
    }
    let surface = marching_cubes(&grid, 0.0);
    let mesh = if options.is_outer_only {
        largest_component(&surface)
    } else {
        surface
    };
    OffsetSurface {
        mesh,
        dims: grid.dims,
        evaluated_samples,
    }
}

/// One-off: the sphere-mesh (wedge) offset of `skull` with `radii` (`#V`, `NaN` = no radius).
///
/// # Errors
/// As [`SphereMesh::new`].
///
/// # Panics
/// As [`sample_grid`].
#[track_caller]
pub fn sphere_mesh_offset(
    skull: &TriMesh,
    radii: &[f64],
    options: &OffsetOptions,
) -> Result<TriMesh, super::SphereMeshError> {
    let sphere_mesh = SphereMesh::new(skull, radii, &Default::default())?;
    Ok(offset_surface(&sphere_mesh, options).mesh)
}
