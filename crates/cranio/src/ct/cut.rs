//! The skull's cut plane (§3: "removing unwanted parts such as … the spine … in case of the
//! skull"), found from the bone mask itself, whatever the volume's orientation.
//!
//! Entry points: [`automatic_cut`] (bone mask → [`CutPlane`] and the [`SpineEnd`] found),
//! [`CutPlane`] (an axis-aligned world plane, automatic or given by the user) and [`Cut`] (what
//! was done, in the extraction report). The skull pipeline applies them
//! ([`super::skull::skull_mask`]).
//!
//! The rule. A header's frame is not trustworthy (the VTK `headsq` volume's sform says +k is
//! superior and +j anterior; its anatomy has the neck at +k and the face at −j), so the
//! superior–inferior axis is read from the bone:
//! 1. *Profiles.* For each of the three voxel axes `a` and each slice `s` ⟂ `a`, the slice's
//!    *width* is the smaller of the two in-plane extents (mm) of its bone: the skull is wide both
//!    ways (≈ 140 × 180 mm), the spine is narrow at least one way (≈ 50 × 40 mm), and the smaller
//!    extent needs no knowledge of which in-plane axis is left–right.
//! 2. *Spine end.* For each axis and direction, scanning from the widest slice towards that end,
//!    the first slice narrower than [`CUT_WIDTH_FRACTION`] of the widest starts the part to
//!    remove. That end is the spine's when the narrow part *leaves the field of view*: the bone's
//!    last slice that way is the volume's last slice (or the crop's) and the contiguous narrow run
//!    ending there has at least [`MIN_TAIL_SLICES`] slices. The vertex and the chin end inside
//!    the volume, and a skull truncated by the field of view is wide where it is cut; the neck,
//!    always cut by the scan, is the narrow column that leaves it.
//! 3. *Choice.* The header's inferior end (−world z along [`Volume::superior_axis`]) when it
//!    qualifies — well-oriented volumes keep the plain rule — else the qualifying end with the
//!    longest narrow tail; none: no cut.
//! 4. *Plane.* Halfway between the last kept and the first removed slice, along the world axis
//!    closest to the voxel axis, removing the spine's side ([`CutPlane`]). Other bone beyond it
//!    goes too (on headsq the chin's lowest 16 mm, which the field of view cuts as well).
//! 5. *Column above the plane.* The upper cervical vertebrae sit beside the mandible, above any
//!    plane that keeps the chin. From the plane upwards, slice by slice, each in-plane
//!    8-connected bone component that overlaps the previous slice's spine, grown by
//!    [`COLUMN_MARGIN_MM`] (the first: of the bone just beyond the plane, the component nearest
//!    to the middle of the widest slice — the spine leads to the foramen magnum, the chin and
//!    hyoid lie in front) and is itself narrow (its smaller extent below [`CUT_WIDTH_FRACTION`]
//!    of the widest slice) is spine and removed; the tracking stops at the first slice with none
//!    (the column has merged into the skull base or ended). The mandible is beside the column,
//!    never on it, so it stays.

use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;

use super::mask::{Mask, PAD};
use super::Volume;

/// Width of a slice, relative to the widest, below which it belongs to the spine.
pub const CUT_WIDTH_FRACTION: f64 = 0.4;

/// Fewest narrow slices at the field of view's edge that make an end the spine's.
pub const MIN_TAIL_SLICES: usize = 2;

/// Margin (mm) by which the spine's cross-section may move from one slice to the next while it
/// is tracked above the plane.
pub const COLUMN_MARGIN_MM: f64 = 4.0;

/// A world (RAS+) axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum WorldAxis {
    X,
    Y,
    Z,
}

impl WorldAxis {
    pub const ALL: [WorldAxis; 3] = [WorldAxis::X, WorldAxis::Y, WorldAxis::Z];

    pub fn index(self) -> usize {
        match self {
            WorldAxis::X => 0,
            WorldAxis::Y => 1,
            WorldAxis::Z => 2,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            WorldAxis::X => "x",
            WorldAxis::Y => "y",
            WorldAxis::Z => "z",
        }
    }
}

/// The side of a [`CutPlane`] whose bone is removed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// World coordinate < the plane's position.
    Below,
    /// World coordinate > the plane's position.
    Above,
}

/// An axis-aligned world plane `p[axis] = position_mm`; bone on the `removed` side goes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CutPlane {
    pub axis: WorldAxis,
    pub position_mm: f64,
    pub removed: Side,
}

impl CutPlane {
    /// Removes world z below `z` (the plain cut of an upright RAS+ volume).
    pub fn below_z(z: f64) -> Self {
        Self {
            axis: WorldAxis::Z,
            position_mm: z,
            removed: Side::Below,
        }
    }

    /// True when world point `p` lies on the removed side.
    pub fn removes(&self, p: DVec3) -> bool {
        let c = p[self.axis.index()];
        match self.removed {
            Side::Below => c < self.position_mm,
            Side::Above => c > self.position_mm,
        }
    }
}

/// Where the automatic rule found the spine.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SpineEnd {
    /// Voxel axis (0, 1, 2) along which the spine leaves the skull.
    pub voxel_axis: usize,
    /// +1 when the spine lies towards increasing index on that axis (inferior = +index), −1
    /// otherwise.
    pub inferior_index_sign: i8,
    /// Whether the header agrees (its −world z end along [`Volume::superior_axis`]).
    pub is_header_inferior: bool,
    /// Widest slice width (mm, the smaller in-plane extent) along the axis, and that slice.
    pub widest_mm: f64,
    pub widest_slice: usize,
    /// Length (mm) of the narrow run that leaves the field of view.
    pub tail_mm: f64,
    /// The first removed slice (index along `voxel_axis`); the last kept one is its neighbour
    /// away from the spine.
    pub first_removed_slice: usize,
}

impl SpineEnd {
    /// The last kept slice (the neighbour of the first removed one away from the spine).
    pub fn last_kept_slice(&self) -> usize {
        if self.inferior_index_sign > 0 {
            self.first_removed_slice - 1
        } else {
            self.first_removed_slice + 1
        }
    }
}

/// The cut used for the skull (`report.json`: `extraction.cut`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Cut {
    /// The plane; `None`: nothing was cut.
    pub plane: Option<CutPlane>,
    pub is_automatic: bool,
    /// Automatic cuts: the spine end that placed the plane.
    pub spine: Option<SpineEnd>,
    /// Bone voxels removed by the plane.
    pub plane_voxels_removed: usize,
    /// Spine voxels removed above the plane (step 5 of the module docs), and in how many slices.
    pub column_voxels_removed: usize,
    pub column_slices: usize,
}

/// Per axis, per slice: the in-plane voxel index ranges `[lo_b, hi_b, lo_c, hi_c]` of the bone
/// (`b < c` the other two axes; `lo > hi` for an empty slice).
type Profiles = [Vec<[usize; 4]>; 3];

const EMPTY: [usize; 4] = [usize::MAX, 0, usize::MAX, 0];

fn widen(range: &mut [usize; 4], b: [usize; 2], c: [usize; 2]) {
    range[0] = range[0].min(b[0]);
    range[1] = range[1].max(b[1]);
    range[2] = range[2].min(c[0]);
    range[3] = range[3].max(c[1]);
}

fn profiles(dims: [usize; 3], bone: &Mask) -> Profiles {
    let work = bone.dims;
    let init = || -> Profiles { dims.map(|n| vec![EMPTY; n]) };
    (0..dims[2])
        .into_par_iter()
        .fold(init, |mut acc, k| {
            for j in 0..dims[1] {
                let row = PAD + work[0] * ((j + PAD) + work[1] * (k + PAD));
                let mut span: Option<(usize, usize)> = None;
                for (i, range) in acc[0].iter_mut().enumerate() {
                    if bone.contains(row + i) {
                        widen(range, [j, j], [k, k]);
                        span = Some(span.map_or((i, i), |(first, _)| (first, i)));
                    }
                }
                if let Some((first, last)) = span {
                    widen(&mut acc[1][j], [first, last], [k, k]);
                    widen(&mut acc[2][k], [first, last], [j, j]);
                }
            }
            acc
        })
        .reduce(init, |mut a, b| {
            for (pa, pb) in a.iter_mut().zip(&b) {
                for (ra, rb) in pa.iter_mut().zip(pb) {
                    widen(ra, [rb[0], rb[1]], [rb[2], rb[3]]);
                }
            }
            a
        })
}

/// The two voxel axes other than `axis`, ascending.
pub(crate) fn in_plane(axis: usize) -> [usize; 2] {
    match axis {
        0 => [1, 2],
        1 => [0, 2],
        _ => [0, 1],
    }
}

/// Width (mm) of a slice from its ranges: the smaller in-plane extent; `None` when empty.
fn width(range: &[usize; 4], axis: usize, size: DVec3) -> Option<f64> {
    if range[0] > range[1] {
        return None;
    }
    let [b, c] = in_plane(axis);
    let eb = (range[1] - range[0]) as f64 * size[b];
    let ec = (range[3] - range[2]) as f64 * size[c];
    Some(eb.min(ec))
}

/// The slice range `[first, last]` along `axis` that the crop leaves (all slices when there is
/// no crop or the crop, in world z, does not cut across this axis).
fn allowed_slices(volume: &Volume, axis: usize, crop: Option<(f64, f64)>) -> (usize, usize) {
    let n = volume.dims[axis];
    let full = (0, n - 1);
    let Some((z0, z1)) = crop else {
        return full;
    };
    if volume.superior_axis().0 != axis {
        return full;
    }
    let half_step = 0.5 * volume.world_from_voxel.matrix3.col(axis).z.abs();
    let inside = |s: usize| {
        let z = slice_centre(volume, axis, s as f64).z;
        z >= z0 - half_step && z <= z1 + half_step
    };
    let first = (0..n).find(|&s| inside(s));
    let last = (0..n).rev().find(|&s| inside(s));
    match (first, last) {
        (Some(a), Some(b)) => (a, b),
        _ => full,
    }
}

/// World position of the volume's centre moved to slice coordinate `s` along `axis`.
fn slice_centre(volume: &Volume, axis: usize, s: f64) -> DVec3 {
    let mut c = volume.dims.map(|d| (d as f64 - 1.0) / 2.0);
    c[axis] = s;
    volume
        .world_from_voxel
        .transform_point3(DVec3::from_array(c))
}

/// Step 2 of the module docs for `axis` and spine direction `sign` (+1: towards +index).
fn candidate(
    widths: &[Option<f64>],
    axis: usize,
    sign: i8,
    allowed: (usize, usize),
    size: f64,
) -> Option<SpineEnd> {
    let n = widths.len();
    // Slices in scan order: from the far end towards the candidate spine end.
    let order: Vec<usize> = if sign > 0 {
        (0..n).collect()
    } else {
        (0..n).rev().collect()
    };
    let w = |s: usize| widths[s].unwrap_or(0.0);
    let widest = order
        .iter()
        .copied()
        .reduce(|a, b| if w(b) > w(a) { b } else { a })?;
    let max_width = w(widest);
    if max_width <= 0.0 {
        return None;
    }
    let narrow = |s: usize| widths[s].is_some_and(|v| v < CUT_WIDTH_FRACTION * max_width);
    let from = order.iter().position(|&s| s == widest)?;
    let pair = order[from..].windows(2).find(|pair| narrow(pair[1]))?;
    let last = *order.iter().rev().find(|&&s| widths[s].is_some())?;
    let edge = if sign > 0 { allowed.1 } else { allowed.0 };
    if last.abs_diff(edge) > 1 {
        return None;
    }
    let tail = order
        .iter()
        .rev()
        .skip_while(|&&s| widths[s].is_none())
        .take_while(|&&s| narrow(s))
        .count();
    if tail < MIN_TAIL_SLICES {
        return None;
    }
    Some(SpineEnd {
        voxel_axis: axis,
        inferior_index_sign: sign,
        is_header_inferior: false,
        widest_mm: max_width,
        widest_slice: widest,
        tail_mm: tail as f64 * size,
        first_removed_slice: pair[1],
    })
}

/// The automatic cut plane of a bone mask (largest component, on the work grid of `volume`)
/// and the spine end that placed it, by steps 1–4 of the module docs; `None` when no end of any
/// axis looks like a spine leaving the field of view. `crop` is the crop in world z, if any.
pub fn automatic_cut(
    volume: &Volume,
    bone: &Mask,
    crop: Option<(f64, f64)>,
) -> Option<(CutPlane, SpineEnd)> {
    let size = volume.voxel_size();
    let ranges = profiles(volume.dims, bone);
    let (header_axis, header_sign) = volume.superior_axis();
    let header_inferior = if header_sign > 0.0 { -1 } else { 1 };
    let mut candidates = Vec::new();
    for (axis, ranges) in ranges.iter().enumerate() {
        let widths: Vec<Option<f64>> = ranges.iter().map(|r| width(r, axis, size)).collect();
        let allowed = allowed_slices(volume, axis, crop);
        for sign in [1i8, -1] {
            if let Some(mut c) = candidate(&widths, axis, sign, allowed, size[axis]) {
                c.is_header_inferior = axis == header_axis && sign == header_inferior;
                candidates.push(c);
            }
        }
    }
    let chosen = candidates
        .iter()
        .find(|c| c.is_header_inferior)
        .or_else(|| {
            candidates
                .iter()
                .reduce(|a, b| if b.tail_mm > a.tail_mm { b } else { a })
        })?;
    let axis = chosen.voxel_axis;
    let column = volume.world_from_voxel.matrix3.col(axis);
    let world = WorldAxis::ALL
        .into_iter()
        .max_by(|a, b| column[a.index()].abs().total_cmp(&column[b.index()].abs()))?;
    let (first_removed, last_kept) = (chosen.first_removed_slice, chosen.last_kept_slice());
    let mid = 0.5 * (first_removed as f64 + last_kept as f64);
    let position_mm = slice_centre(volume, axis, mid)[world.index()];
    // The removed side is where the first removed slice lies.
    let removed_coordinate = slice_centre(volume, axis, first_removed as f64)[world.index()];
    let removed = if removed_coordinate > position_mm {
        Side::Above
    } else {
        Side::Below
    };
    Some((
        CutPlane {
            axis: world,
            position_mm,
            removed,
        },
        *chosen,
    ))
}

/// The 8-connected components of the cells `[x, y]` of an `nb × nc` slice where `is_set` holds,
/// in order of their first cell (x fastest).
fn slice_components(
    nb: usize,
    nc: usize,
    is_set: impl Fn([usize; 2]) -> bool,
) -> Vec<Vec<[usize; 2]>> {
    let mut seen = vec![false; nb * nc];
    let mut components = Vec::new();
    for start in 0..nb * nc {
        let p = [start % nb, start / nb];
        if seen[start] || !is_set(p) {
            continue;
        }
        seen[start] = true;
        let mut component = vec![p];
        let mut next = 0;
        while next < component.len() {
            let q = component[next];
            next += 1;
            for y in q[1].saturating_sub(1)..(q[1] + 2).min(nc) {
                for x in q[0].saturating_sub(1)..(q[0] + 2).min(nb) {
                    if !seen[x + nb * y] && is_set([x, y]) {
                        seen[x + nb * y] = true;
                        component.push([x, y]);
                    }
                }
            }
        }
        components.push(component);
    }
    components
}

/// Bounding box `(lo, hi)` of cells `[x, y]` (inclusive; `None` for no cells).
fn cells_bounds(cells: &[[usize; 2]]) -> Option<([usize; 2], [usize; 2])> {
    let (lo, hi) = cells
        .iter()
        .fold(([usize::MAX; 2], [0usize; 2]), |(lo, hi), q| {
            (
                [lo[0].min(q[0]), lo[1].min(q[1])],
                [hi[0].max(q[0]), hi[1].max(q[1])],
            )
        });
    (lo[0] <= hi[0]).then_some((lo, hi))
}

/// Smaller in-plane extent (mm) of a set of cells with edge lengths `size` (mm).
fn cells_width(cells: &[[usize; 2]], size: [f64; 2]) -> f64 {
    let Some((lo, hi)) = cells_bounds(cells) else {
        return 0.0;
    };
    ((hi[0] - lo[0]) as f64 * size[0]).min((hi[1] - lo[1]) as f64 * size[1])
}

/// Step 5 of the module docs: removes the spine column above the plane from `bone`, tracking it
/// slice by slice along `end`'s axis from its last kept slice. `bone` is the mask after the
/// plane cut, `below` the in-plane voxel coordinates `[b, c]` (the other two axes, ascending)
/// of the bone in `end`'s first removed slice before the cut, `centre` the in-plane centre of
/// the widest slice's bone (the cranium's). The column starts at the component of `below`
/// nearest to `centre` — the spine runs up to the foramen magnum, near the middle of the
/// cranium, while the chin or the hyoid, also cut by the plane, lie at the front. Returns
/// (voxels removed, slices touched).
pub(crate) fn remove_column(
    volume: &Volume,
    bone: &mut Mask,
    end: &SpineEnd,
    below: &[[usize; 2]],
    centre: [f64; 2],
) -> (usize, usize) {
    let axis = end.voxel_axis;
    let [b, c] = in_plane(axis);
    let (nb, nc) = (volume.dims[b], volume.dims[c]);
    let size = volume.voxel_size();
    let plane_size = [size[b], size[c]];
    let margin = [
        (COLUMN_MARGIN_MM / size[b]).round().max(1.0) as usize,
        (COLUMN_MARGIN_MM / size[c]).round().max(1.0) as usize,
    ];
    let max_width = CUT_WIDTH_FRACTION * end.widest_mm;
    let work = bone.dims;
    let work_index = |s: usize, p: [usize; 2]| {
        let mut v = [0usize; 3];
        v[axis] = s;
        v[b] = p[0];
        v[c] = p[1];
        (v[0] + PAD) + work[0] * ((v[1] + PAD) + work[1] * (v[2] + PAD))
    };
    // A set of cells grown by the margin, as an nb × nc bitmap.
    let grow = |cells: &[[usize; 2]]| {
        let mut map = vec![false; nb * nc];
        for p in cells {
            for y in p[1].saturating_sub(margin[1])..(p[1] + margin[1] + 1).min(nc) {
                for x in p[0].saturating_sub(margin[0])..(p[0] + margin[0] + 1).min(nb) {
                    map[x + nb * y] = true;
                }
            }
        }
        map
    };
    let mut below_map = vec![false; nb * nc];
    for p in below {
        below_map[p[0] + nb * p[1]] = true;
    }
    let distance = |cells: &[[usize; 2]]| {
        let n = cells.len() as f64;
        let (sx, sy) = cells.iter().fold((0.0, 0.0), |(sx, sy), p| {
            (sx + p[0] as f64, sy + p[1] as f64)
        });
        ((sx / n - centre[0]) * plane_size[0]).hypot((sy / n - centre[1]) * plane_size[1])
    };
    let Some(seed) = slice_components(nb, nc, |p| below_map[p[0] + nb * p[1]])
        .into_iter()
        .min_by(|x, y| distance(x).total_cmp(&distance(y)))
    else {
        return (0, 0);
    };
    let mut footprint = grow(&seed);
    let step: isize = if end.inferior_index_sign > 0 { -1 } else { 1 };
    let (mut removed, mut slices) = (0, 0);
    let mut s = end.last_kept_slice() as isize;
    while s >= 0 && (s as usize) < volume.dims[axis] {
        let slice = s as usize;
        let spine: Vec<[usize; 2]> =
            slice_components(nb, nc, |p| bone.contains(work_index(slice, p)))
                .into_iter()
                .filter(|component| {
                    component.iter().any(|q| footprint[q[0] + nb * q[1]])
                        && cells_width(component, plane_size) < max_width
                })
                .flatten()
                .collect();
        if spine.is_empty() {
            break;
        }
        bone.clear(spine.iter().map(|&p| work_index(slice, p)));
        removed += spine.len();
        slices += 1;
        footprint = grow(&spine);
        s += step;
    }
    (removed, slices)
}

/// The bone voxels of slice `s` ⟂ `axis` as in-plane coordinates `[b, c]` (the other two voxel
/// axes, ascending).
pub(crate) fn slice_cells(volume: &Volume, bone: &Mask, axis: usize, s: usize) -> Vec<[usize; 2]> {
    let [b, c] = in_plane(axis);
    let work = bone.dims;
    let mut cells = Vec::new();
    for y in 0..volume.dims[c] {
        for x in 0..volume.dims[b] {
            let mut v = [0usize; 3];
            v[axis] = s;
            v[b] = x;
            v[c] = y;
            if bone.contains((v[0] + PAD) + work[0] * ((v[1] + PAD) + work[1] * (v[2] + PAD))) {
                cells.push([x, y]);
            }
        }
    }
    cells
}

/// Centre of the bounding box of cells `[x, y]` (`[0, 0]` for none).
pub(crate) fn box_centre(cells: &[[usize; 2]]) -> [f64; 2] {
    let Some((lo, hi)) = cells_bounds(cells) else {
        return [0.0, 0.0];
    };
    [0.5 * (lo[0] + hi[0]) as f64, 0.5 * (lo[1] + hi[1]) as f64]
}
