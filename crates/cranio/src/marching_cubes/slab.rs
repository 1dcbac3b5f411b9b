//! One slab of z-layers: vertex numbering with edge caches and cell triangulation.
//!
//! A slab keeps two planes of caches (inside flags, x/y-edge vertex ids, per-row spans) and one
//! layer of z-edge ids, rolling upward. Rows are skipped outside their *spans* (the x range where
//! the row changes side), so empty space costs little beyond the inside test of each sample.

use super::tables::CaseTable;
use super::Grid;
use glam::DVec3;

/// Vertex ids of the next slab's first plane carry this bit until the slabs are concatenated.
pub(super) const FOREIGN: u32 = 1 << 31;
/// Interpolation parameters are clamped to `[EDGE_CLAMP, 1 − EDGE_CLAMP]`.
pub(super) const EDGE_CLAMP: f64 = 1e-4;

/// One slab's output: the vertices it owns and its faces in slab-local ids (see [`FOREIGN`]).
pub(super) struct Slab {
    pub(super) positions: Vec<DVec3>,
    pub(super) faces: Vec<[u32; 3]>,
}

/// Where a row of samples changes side: samples `x ≤ low` have the side `first`, samples
/// `x ≥ high` the side `last` (`low = nx`, `high = 0` for a row without change).
#[derive(Clone, Copy, Default)]
struct Span {
    first: bool,
    last: bool,
    low: usize,
    high: usize,
}

/// The inclusive sample range outside of which the rows `spans` are all on one common side, or
/// `None` if they agree everywhere.
fn active_range(spans: &[Span], nx: usize) -> Option<(usize, usize)> {
    let same = |side: fn(&Span) -> bool| spans.iter().all(|s| side(s) == side(&spans[0]));
    let low = if same(|s| s.first) {
        spans.iter().map(|s| s.low).min().unwrap_or(nx)
    } else {
        0
    };
    let high = if same(|s| s.last) {
        spans.iter().map(|s| s.high).max().unwrap_or(0)
    } else {
        nx - 1
    };
    (low <= high).then_some((low, high))
}

/// Per-plane caches: inside flags of the samples, per-row spans, and vertex ids of the x- and
/// y-edges (indexed by the edge's lower sample `x + nx·y`; entries of non-crossing edges are stale
/// and never read).
struct Plane {
    inside: Vec<bool>,
    spans: Vec<Span>,
    x_ids: Vec<u32>,
    y_ids: Vec<u32>,
}

impl Plane {
    fn new(nx: usize, ny: usize) -> Self {
        Self {
            inside: vec![false; nx * ny],
            spans: vec![Span::default(); ny],
            x_ids: vec![0; nx * ny],
            y_ids: vec![0; nx * ny],
        }
    }

    /// Marks the inside samples (`value < iso`) of plane `z` and the rows' spans.
    fn mark(&mut self, grid: &Grid, iso: f32, z: usize) {
        let [nx, ny, _] = grid.dims;
        let values = &grid.values[nx * ny * z..nx * ny * (z + 1)];
        for (flag, &v) in self.inside.iter_mut().zip(values) {
            *flag = v < iso;
        }
        for (row, span) in self.inside.chunks_exact(nx).zip(&mut self.spans) {
            let (first, last) = (row[0], row[nx - 1]);
            *span = Span {
                first,
                last,
                // The first sample on the other side is one past the first change.
                low: row.iter().position(|&f| f != first).map_or(nx, |x| x - 1),
                high: row.iter().rposition(|&f| f != last).map_or(0, |x| x + 1),
            };
        }
    }
}

/// The vertex on the edge from a sample at `pa` (value `va`) along `axis` to its neighbour
/// (value `vb`), `spacing` apart.
#[inline]
pub(super) fn edge_vertex(
    pa: DVec3,
    spacing: f64,
    axis: usize,
    va: f32,
    vb: f32,
    iso: f32,
) -> DVec3 {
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

/// Numbers the x- and y-edge crossings of plane `z` (already marked) in scan order, per sample its
/// +x edge, then its +y edge. Owned planes (`positions` given) continue the slab's ids and push the
/// vertices; the next slab's first plane gets ids `FOREIGN | 0..`, which that slab assigns to the
/// same edges in the same order.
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
        let row = plane.spans[y];
        let x_edges = (row.low < row.high).then(|| (row.low, row.high - 1));
        let y_edges = if y + 1 < ny {
            active_range(&[row, plane.spans[y + 1]], nx)
        } else {
            None
        };
        let (begin, end) = match (x_edges, y_edges) {
            (None, None) => continue,
            (Some(r), None) | (None, Some(r)) => r,
            (Some(a), Some(b)) => (a.0.min(b.0), a.1.max(b.1)),
        };
        for x in begin..=end {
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
    for y in 0..ny {
        let Some((begin, end)) = active_range(&[bottom.spans[y], top.spans[y]], nx) else {
            continue;
        };
        let row = nx * y;
        for (x, id) in z_ids[row + begin..=row + end].iter_mut().enumerate() {
            let (x, i) = (x + begin, row + begin + x);
            if bottom.inside[i] != top.inside[i] {
                *id = positions.len() as u32;
                positions.push(edge_vertex(
                    grid.position(x, y, z),
                    grid.spacing.z,
                    2,
                    grid.values[n * z + i],
                    grid.values[n * (z + 1) + i],
                    iso,
                ));
            }
        }
    }
}

/// Marches cell layers `z_begin..z_end`. The slab owns the x/y edges of planes `z_begin..z_end`
/// (and of the last plane if it is the last slab) and the z-edges of its layers.
pub(super) fn march_slab(
    grid: &Grid,
    iso: f32,
    table: &CaseTable,
    z_begin: usize,
    z_end: usize,
) -> Slab {
    let [nx, ny, nz] = grid.dims;
    let is_last = z_end == nz - 1;
    let mut positions = Vec::new();
    let mut faces = Vec::new();
    let (mut bottom, mut top) = (Plane::new(nx, ny), Plane::new(nx, ny));
    let mut z_ids = vec![0u32; nx * ny];
    bottom.mark(grid, iso, z_begin);
    number_plane(grid, iso, z_begin, &mut bottom, Some(&mut positions));
    for z in z_begin..z_end {
        // Global vertex order: plane z's x/y edges, layer z's z-edges, plane z+1's x/y edges, …
        top.mark(grid, iso, z + 1);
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
    table: &CaseTable,
    (bottom, top): (&Plane, &Plane),
    z_ids: &[u32],
    faces: &mut Vec<[u32; 3]>,
) {
    for y in 0..ny - 1 {
        let rows = [
            bottom.spans[y],
            bottom.spans[y + 1],
            top.spans[y],
            top.spans[y + 1],
        ];
        let Some((begin, end)) = active_range(&rows, nx) else {
            continue;
        };
        // Cells x with a corner in begin..=end.
        let (begin, end) = (begin.saturating_sub(1), end.min(nx - 2));
        // Corner bits of sample column x: (y, z) → bit 0, (y+1, z) → 2, (y, z+1) → 4, (y+1, z+1) → 6;
        // the cell's case is column(x) | column(x + 1) << 1.
        let column = |x: usize| {
            let i = x + nx * y;
            bottom.inside[i] as usize
                | (bottom.inside[i + nx] as usize) << 2
                | (top.inside[i] as usize) << 4
                | (top.inside[i + nx] as usize) << 6
        };
        let mut left = column(begin);
        for x in begin..=end {
            let right = column(x + 1);
            let case = left | right << 1;
            left = right;
            if case == 0 || case == 255 {
                continue;
            }
            let i = x + nx * y;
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
