//! Binary voxel masks and the voxel-level operations of CT extraction: thresholding, connected
//! components, flood fill from the outside, cavity filling, slice-wise hole filling and
//! morphology.
//!
//! A [`Mask`] lives on the *work grid*: the volume's voxels plus a margin of [`PAD`] voxels on
//! every side. The outermost layer is a wall that no flood enters (so neighbour offsets need no
//! bounds checks) and the layer inside it is background, joining all of the volume's border into
//! one outside region and keeping every extracted surface closed. Work-grid voxel `p` is volume
//! voxel `p − PAD`.
//!
//! Connectivity (digital topology pairs foreground and background connectivities): foreground
//! components use [`Connectivity::TwentySix`] where thin structures must stay whole (bone) and
//! [`Connectivity::Six`] where thin bridges should separate (head vs table); background regions
//! (outside air, cavities) always use 6-connectivity, so air never leaks through a diagonal gap
//! between two skin voxels.

use rayon::prelude::*;

/// Margin (in voxels) of the work grid around the volume.
pub const PAD: usize = 2;

const BACKGROUND: u8 = 0;
const FOREGROUND: u8 = 1;
const WALL: u8 = 2;

/// Voxel neighbourhoods for connected components.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Connectivity {
    /// Face neighbours.
    Six,
    /// Face, edge and corner neighbours.
    TwentySix,
}

/// A binary mask on the padded work grid: `#nx·ny·nz` bytes, x fastest.
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    /// Work-grid dimensions (volume dims + 2·[`PAD`]).
    pub dims: [usize; 3],
    data: Vec<u8>,
}

/// Size and one voxel of a connected component.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Component {
    pub seed: usize,
    pub voxel_count: usize,
}

impl Mask {
    /// The mask `predicate(volume voxel index)` on the work grid for a volume of `volume_dims`.
    pub fn from_fn(volume_dims: [usize; 3], predicate: impl Fn(usize) -> bool + Sync) -> Self {
        Self::build(volume_dims, |_, q| predicate(q))
    }

    /// The mask `predicate(work-grid index)` (evaluated on volume voxels only; the margin stays
    /// background).
    pub fn from_work_fn(volume_dims: [usize; 3], predicate: impl Fn(usize) -> bool + Sync) -> Self {
        Self::build(volume_dims, |w, _| predicate(w))
    }

    fn build(volume_dims: [usize; 3], predicate: impl Fn(usize, usize) -> bool + Sync) -> Self {
        let dims = volume_dims.map(|n| n + 2 * PAD);
        let [nx, ny, nz] = dims;
        let mut data = vec![BACKGROUND; nx * ny * nz];
        data.par_chunks_mut(nx * ny)
            .enumerate()
            .for_each(|(k, slab)| {
                for j in 0..ny {
                    for i in 0..nx {
                        let is_wall = [i, j, k]
                            .iter()
                            .zip(dims)
                            .any(|(&c, n)| c == 0 || c == n - 1);
                        let is_volume = [i, j, k]
                            .iter()
                            .zip(dims)
                            .all(|(&c, n)| c >= PAD && c < n - PAD);
                        slab[i + nx * j] = if is_wall {
                            WALL
                        } else if is_volume {
                            let q = (i - PAD)
                                + volume_dims[0] * ((j - PAD) + volume_dims[1] * (k - PAD));
                            if predicate(k * nx * ny + j * nx + i, q) {
                                FOREGROUND
                            } else {
                                BACKGROUND
                            }
                        } else {
                            BACKGROUND
                        }
                    }
                }
            });
        Self { dims, data }
    }

    /// Voxels with `values[q] >= threshold` (NaN counts as below).
    pub fn threshold(volume_dims: [usize; 3], values: &[f32], threshold: f32) -> Self {
        Self::from_fn(volume_dims, |q| values[q] >= threshold)
    }

    #[inline]
    pub fn contains(&self, index: usize) -> bool {
        self.data[index] == FOREGROUND
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Number of foreground voxels.
    pub fn count(&self) -> usize {
        self.data
            .par_chunks(1 << 16)
            .map(|c| c.iter().filter(|&&v| v == FOREGROUND).count())
            .sum()
    }

    /// Work-grid coordinates of a linear index.
    pub fn coordinates(&self, index: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [index % nx, (index / nx) % ny, index / (nx * ny)]
    }

    fn offsets(&self, connectivity: Connectivity) -> Vec<isize> {
        let (sx, sy) = (1isize, self.dims[0] as isize);
        let sz = sy * self.dims[1] as isize;
        let mut offsets = Vec::new();
        for dz in -1..=1isize {
            for dy in -1..=1isize {
                for dx in -1..=1isize {
                    let order = dx.abs() + dy.abs() + dz.abs();
                    let wanted = match connectivity {
                        Connectivity::Six => order == 1,
                        Connectivity::TwentySix => order >= 1,
                    };
                    if wanted {
                        offsets.push(dx * sx + dy * sy + dz * sz);
                    }
                }
            }
        }
        // Floods use a stack (depth first): pushing ±x last makes them walk along rows, which
        // keeps memory access local (a breadth-first wave over a whole volume thrashes caches).
        offsets.sort_by_key(|o| std::cmp::Reverse(o.abs()));
        offsets
    }

    /// Sets every voxel for which `keep(work index)` is false to background.
    pub fn retain(&mut self, keep: impl Fn(usize) -> bool + Sync) {
        let chunk = 1 << 16;
        self.data
            .par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(c, values)| {
                for (offset, v) in values.iter_mut().enumerate() {
                    if *v == FOREGROUND && !keep(c * chunk + offset) {
                        *v = BACKGROUND;
                    }
                }
            });
    }

    /// Sets every volume (non-margin) background voxel for which `add(work index)` is true to
    /// foreground.
    pub fn set_where(&mut self, add: impl Fn(usize) -> bool + Sync) {
        let dims = self.dims;
        let slab = dims[0] * dims[1];
        self.data
            .par_chunks_mut(slab)
            .enumerate()
            .skip(PAD)
            .take(dims[2] - 2 * PAD)
            .for_each(|(k, values)| {
                for j in PAD..dims[1] - PAD {
                    for i in PAD..dims[0] - PAD {
                        let local = i + dims[0] * j;
                        if values[local] == BACKGROUND && add(k * slab + local) {
                            values[local] = FOREGROUND;
                        }
                    }
                }
            });
    }

    /// Every foreground component, in order of their smallest voxel index (deterministic).
    pub fn components(&self, connectivity: Connectivity) -> Vec<Component> {
        let offsets = self.offsets(connectivity);
        let mut is_seen = vec![false; self.data.len()];
        let mut queue = Vec::new();
        let mut components = Vec::new();
        for seed in 0..self.data.len() {
            if self.data[seed] != FOREGROUND || is_seen[seed] {
                continue;
            }
            let voxel_count = flood(
                &self.data,
                FOREGROUND,
                seed,
                &offsets,
                &mut is_seen,
                &mut queue,
            );
            components.push(Component { seed, voxel_count });
        }
        components
    }

    /// Keeps only the largest foreground component (ties: the one found first). Returns the
    /// components removed (count, voxels) or `None` for an empty mask. One labelling pass: each
    /// voxel gets its component's number (`u32`), so no second flood is needed.
    pub fn keep_largest_component(&mut self, connectivity: Connectivity) -> Option<(usize, usize)> {
        let offsets = self.offsets(connectivity);
        let mut label = vec![0u32; self.data.len()];
        let mut sizes: Vec<usize> = Vec::new();
        let mut queue = Vec::new();
        for seed in 0..self.data.len() {
            if self.data[seed] != FOREGROUND || label[seed] != 0 {
                continue;
            }
            sizes.push(0);
            let id = sizes.len() as u32;
            label[seed] = id;
            queue.push(seed);
            while let Some(index) = queue.pop() {
                sizes[id as usize - 1] += 1;
                for &o in &offsets {
                    let next = (index as isize + o) as usize;
                    if label[next] == 0 && self.data[next] == FOREGROUND {
                        label[next] = id;
                        queue.push(next);
                    }
                }
            }
        }
        let (largest, &largest_size) =
            sizes
                .iter()
                .enumerate()
                .reduce(|a, b| if b.1 > a.1 { b } else { a })?;
        let keep = largest as u32 + 1;
        self.retain(|i| label[i] == keep);
        let total: usize = sizes.iter().sum();
        Some((sizes.len() - 1, total - largest_size))
    }

    /// Foreground voxels of `self` 6-connected (through foreground of `self`) to a foreground
    /// voxel of `seeds` that is also in `self`, as a bool per work voxel.
    pub fn reachable_from(&self, seeds: &Mask) -> Vec<bool> {
        assert_eq!(self.dims, seeds.dims, "masks on different grids");
        let offsets = self.offsets(Connectivity::Six);
        let mut is_reached = vec![false; self.data.len()];
        let mut queue: Vec<usize> = (0..self.data.len())
            .filter(|&w| self.contains(w) && seeds.contains(w))
            .collect();
        for &w in &queue {
            is_reached[w] = true;
        }
        while let Some(index) = queue.pop() {
            for &o in &offsets {
                let next = (index as isize + o) as usize;
                if !is_reached[next] && self.data[next] == FOREGROUND {
                    is_reached[next] = true;
                    queue.push(next);
                }
            }
        }
        is_reached
    }

    /// Background voxels 6-connected to the margin (the outside), as a bool per work voxel.
    pub fn outside(&self) -> Vec<bool> {
        let offsets = self.offsets(Connectivity::Six);
        let mut is_outside = vec![false; self.data.len()];
        let seed = self.dims[0] * self.dims[1] + self.dims[0] + 1; // (1, 1, 1): margin
        flood(
            &self.data,
            BACKGROUND,
            seed,
            &offsets,
            &mut is_outside,
            &mut Vec::new(),
        );
        is_outside
    }

    /// Fills enclosed background regions (6-connected, not reaching the outside) of at most
    /// `max_voxels` voxels (`usize::MAX`: all). Returns (regions filled, voxels filled).
    pub fn fill_cavities(&mut self, max_voxels: usize) -> (usize, usize) {
        let offsets = self.offsets(Connectivity::Six);
        let mut is_seen = self.outside();
        let mut queue = Vec::new();
        let mut filled = (0, 0);
        let mut region = Vec::new();
        for seed in 0..self.data.len() {
            if self.data[seed] != BACKGROUND || is_seen[seed] {
                continue;
            }
            region.clear();
            let count = flood_collect(
                &self.data,
                BACKGROUND,
                seed,
                &offsets,
                &mut is_seen,
                &mut queue,
                &mut region,
            );
            if count <= max_voxels {
                for &i in &region {
                    self.data[i] = FOREGROUND;
                }
                filled.0 += 1;
                filled.1 += count;
            }
        }
        filled
    }

    /// Fills, in every slice perpendicular to `axis`, the background regions (4-connected in the
    /// slice) that do not reach the slice's margin: tubes along `axis` (airway) become solid.
    pub fn fill_slice_holes(&mut self, axis: usize) {
        let dims = self.dims;
        let (a, b) = match axis {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let stride = |d: usize| match d {
            0 => 1,
            1 => dims[0],
            _ => dims[0] * dims[1],
        };
        let (sa, sb, sn) = (stride(a), stride(b), stride(axis));
        let (na, nb) = (dims[a], dims[b]);
        let slices: Vec<Vec<usize>> = (PAD..dims[axis] - PAD)
            .into_par_iter()
            .map(|s| {
                let base = s * sn;
                let at = |u: usize, v: usize| base + u * sa + v * sb;
                let mut is_reached = vec![false; na * nb];
                let mut stack = vec![(1usize, 1usize)];
                is_reached[1 + na] = true;
                while let Some((u, v)) = stack.pop() {
                    for (du, dv) in [(1isize, 0isize), (-1, 0), (0, 1), (0, -1)] {
                        let (nu, nv) = ((u as isize + du) as usize, (v as isize + dv) as usize);
                        if nu == 0 || nv == 0 || nu >= na - 1 || nv >= nb - 1 {
                            continue;
                        }
                        let local = nu + na * nv;
                        if !is_reached[local] && self.data[at(nu, nv)] == BACKGROUND {
                            is_reached[local] = true;
                            stack.push((nu, nv));
                        }
                    }
                }
                let mut holes = Vec::new();
                for v in PAD..nb - PAD {
                    for u in PAD..na - PAD {
                        if !is_reached[u + na * v] && self.data[at(u, v)] == BACKGROUND {
                            holes.push(at(u, v));
                        }
                    }
                }
                holes
            })
            .collect();
        for index in slices.into_iter().flatten() {
            self.data[index] = FOREGROUND;
        }
    }

    /// Erosion by the diamond (6-neighbour, city-block) element of radius `steps`: foreground
    /// voxels within L1 distance `steps` of background (the margin counts as background) become
    /// background. Equal to `steps` rounds of 6-neighbour erosion, in six sweeps.
    pub fn erode(&mut self, steps: usize) {
        if steps == 0 {
            return;
        }
        let distance = self.l1_distance(BACKGROUND, 1, steps);
        let limit = steps.min(u16::MAX as usize - 1) as u16;
        self.relabel(|w, v| v == FOREGROUND && distance[w] <= limit, BACKGROUND);
    }

    /// Dilation by the diamond element of radius `steps` (never into the margin). Equal to
    /// `steps` rounds of 6-neighbour dilation, in six sweeps.
    pub fn dilate(&mut self, steps: usize) {
        if steps == 0 {
            return;
        }
        let distance = self.l1_distance(FOREGROUND, PAD, steps);
        let limit = steps.min(u16::MAX as usize - 1) as u16;
        self.relabel(|w, v| v == BACKGROUND && distance[w] <= limit, FOREGROUND);
    }

    /// Sets volume voxels with `select(index, value)` to `to`.
    fn relabel(&mut self, select: impl Fn(usize, u8) -> bool + Sync, to: u8) {
        let dims = self.dims;
        let slab = dims[0] * dims[1];
        self.data
            .par_chunks_mut(slab)
            .enumerate()
            .skip(PAD)
            .take(dims[2] - 2 * PAD)
            .for_each(|(k, values)| {
                for j in PAD..dims[1] - PAD {
                    for i in PAD..dims[0] - PAD {
                        let local = i + dims[0] * j;
                        if select(k * slab + local, values[local]) {
                            values[local] = to;
                        }
                    }
                }
            });
    }

    /// City-block (L1) distance, capped at `cap + 1`, from the voxels of class `source`, over the
    /// box of voxels at least `inset` from the grid's faces (`PAD`: the volume; 1: the volume and
    /// the background margin). Exact by separability: a forward and a backward sweep of
    /// `d[i] = min(d[i], d[i∓1] + 1)` along x, then y, then z. Voxels outside the box keep the cap.
    fn l1_distance(&self, source: u8, inset: usize, cap: usize) -> Vec<u16> {
        let cap = (cap.min(u16::MAX as usize - 2) + 1) as u16;
        let [nx, ny, nz] = self.dims;
        let slab = nx * ny;
        let inside = |c: usize, n: usize| c >= inset && c < n - inset;
        let mut d: Vec<u16> = self
            .data
            .par_iter()
            .enumerate()
            .map(|(w, &v)| {
                let (i, j, k) = (w % nx, (w / nx) % ny, w / slab);
                if v == source && inside(i, nx) && inside(j, ny) && inside(k, nz) {
                    0
                } else {
                    cap
                }
            })
            .collect();
        let (lo_x, hi_x) = (inset, nx - inset);
        let (lo_y, hi_y) = (inset, ny - inset);
        // x and y: lines inside each z-slab.
        d.par_chunks_mut(slab)
            .enumerate()
            .filter(|(k, _)| inside(*k, nz))
            .for_each(|(_, plane)| {
                for j in lo_y..hi_y {
                    let row = &mut plane[j * nx..(j + 1) * nx];
                    for i in lo_x + 1..hi_x {
                        row[i] = row[i].min(row[i - 1].saturating_add(1));
                    }
                    for i in (lo_x..hi_x - 1).rev() {
                        row[i] = row[i].min(row[i + 1].saturating_add(1));
                    }
                }
                for i in lo_x..hi_x {
                    for j in lo_y + 1..hi_y {
                        plane[i + j * nx] =
                            plane[i + j * nx].min(plane[i + (j - 1) * nx].saturating_add(1));
                    }
                    for j in (lo_y..hi_y - 1).rev() {
                        plane[i + j * nx] =
                            plane[i + j * nx].min(plane[i + (j + 1) * nx].saturating_add(1));
                    }
                }
            });
        // z: slab against slab, each slab update split over rows.
        let sweep = |d: &mut [u16], from: usize, to: usize| {
            let (a, b) = if from < to {
                let (head, tail) = d.split_at_mut(to * slab);
                (&head[from * slab..(from + 1) * slab], &mut tail[..slab])
            } else {
                let (head, tail) = d.split_at_mut(from * slab);
                (&tail[..slab], &mut head[to * slab..(to + 1) * slab])
            };
            b.par_chunks_mut(nx)
                .zip(a.par_chunks(nx))
                .for_each(|(target, previous)| {
                    for (t, p) in target.iter_mut().zip(previous) {
                        *t = (*t).min(p.saturating_add(1));
                    }
                });
        };
        for k in inset + 1..nz - inset {
            sweep(&mut d, k - 1, k);
        }
        for k in (inset..nz - inset - 1).rev() {
            sweep(&mut d, k + 1, k);
        }
        // Columns outside the x-y box started at the cap and z sweeps stay within a column.
        d
    }

    /// The smallest work-grid box `[min, max]` (inclusive) holding every foreground voxel.
    pub fn bounding_box(&self) -> Option<([usize; 3], [usize; 3])> {
        let mut bounds: Option<([usize; 3], [usize; 3])> = None;
        for (index, &v) in self.data.iter().enumerate() {
            if v == FOREGROUND {
                let c = self.coordinates(index);
                bounds = Some(match bounds {
                    None => (c, c),
                    Some((lo, hi)) => (
                        std::array::from_fn(|a| lo[a].min(c[a])),
                        std::array::from_fn(|a| hi[a].max(c[a])),
                    ),
                });
            }
        }
        bounds
    }
}

/// BFS over voxels equal to `class` from `seed`, marking `is_seen`; returns the region's size.
fn flood(
    data: &[u8],
    class: u8,
    seed: usize,
    offsets: &[isize],
    is_seen: &mut [bool],
    queue: &mut Vec<usize>,
) -> usize {
    let mut count = 0;
    is_seen[seed] = true;
    queue.push(seed);
    while let Some(index) = queue.pop() {
        count += 1;
        for &o in offsets {
            let next = (index as isize + o) as usize;
            if !is_seen[next] && data[next] == class {
                is_seen[next] = true;
                queue.push(next);
            }
        }
    }
    count
}

/// [`flood`] that also records the region's voxels.
fn flood_collect(
    data: &[u8],
    class: u8,
    seed: usize,
    offsets: &[isize],
    is_seen: &mut [bool],
    queue: &mut Vec<usize>,
    region: &mut Vec<usize>,
) -> usize {
    is_seen[seed] = true;
    queue.push(seed);
    while let Some(index) = queue.pop() {
        region.push(index);
        for &o in offsets {
            let next = (index as isize + o) as usize;
            if !is_seen[next] && data[next] == class {
                is_seen[next] = true;
                queue.push(next);
            }
        }
    }
    region.len()
}

#[cfg(test)]
#[path = "mask_tests.rs"]
mod tests;
