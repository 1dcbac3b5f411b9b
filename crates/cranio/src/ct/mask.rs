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
//!
//! Connected components (labelling, the outside, cavities, hole filling) are found by union-find
//! over maximal runs of voxels along x (`Runs`, `Labels`): runs are listed per slab in
//! parallel and joined with the overlapping runs of neighbouring rows, so the work per voxel is
//! one sequential scan and the union-find touches runs, not voxels.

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
                let is_volume_slab = k >= PAD && k < nz - PAD;
                for (j, row) in slab.chunks_mut(nx).enumerate() {
                    if k == 0 || k == nz - 1 || j == 0 || j == ny - 1 {
                        row.fill(WALL);
                        continue;
                    }
                    row[0] = WALL;
                    row[nx - 1] = WALL;
                    if !is_volume_slab || j < PAD || j >= ny - PAD {
                        continue;
                    }
                    let w = nx * (j + ny * k);
                    let q = volume_dims[0] * ((j - PAD) + volume_dims[1] * (k - PAD));
                    for (i, v) in row.iter_mut().enumerate().take(nx - PAD).skip(PAD) {
                        if predicate(w + i, q + i - PAD) {
                            *v = FOREGROUND;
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

    /// Sets the given work-grid voxels to background (foreground ones only; margin walls stay).
    pub fn clear(&mut self, indices: impl IntoIterator<Item = usize>) {
        for w in indices {
            if self.data[w] == FOREGROUND {
                self.data[w] = BACKGROUND;
            }
        }
    }

    /// Every foreground component, in order of their smallest voxel index (deterministic).
    pub fn components(&self, connectivity: Connectivity) -> Vec<Component> {
        let labels = Labels::of(&self.data, self.dims, FOREGROUND, connectivity);
        labels
            .seeds
            .iter()
            .zip(&labels.sizes)
            .map(|(&seed, &voxel_count)| Component { seed, voxel_count })
            .collect()
    }

    /// Keeps only the largest foreground component (ties: the one found first). Returns the
    /// components removed (count, voxels) or `None` for an empty mask.
    pub fn keep_largest_component(&mut self, connectivity: Connectivity) -> Option<(usize, usize)> {
        let labels = Labels::of(&self.data, self.dims, FOREGROUND, connectivity);
        let (largest, &largest_size) =
            labels
                .sizes
                .iter()
                .enumerate()
                .reduce(|a, b| if b.1 > a.1 { b } else { a })?;
        let component = &labels.component;
        labels.runs.paint(
            &mut self.data,
            self.dims,
            |r| component[r] != largest,
            BACKGROUND,
            false,
        );
        let total: usize = labels.sizes.iter().sum();
        Some((labels.sizes.len() - 1, total - largest_size))
    }

    /// Foreground voxels of `self` 6-connected (through foreground of `self`) to a foreground
    /// voxel of `seeds` that is also in `self`: the 6-components of `self` that `seeds` touches.
    pub fn reachable_from(&self, seeds: &Mask) -> Mask {
        assert_eq!(self.dims, seeds.dims, "masks on different grids");
        let labels = Labels::of(&self.data, self.dims, FOREGROUND, Connectivity::Six);
        let is_touched: Vec<bool> = labels
            .runs
            .spans
            .par_iter()
            .map(|&[start, end]| (start..end).any(|w| seeds.contains(w)))
            .collect();
        let mut is_reached = vec![false; labels.sizes.len()];
        for (r, _) in is_touched.iter().enumerate().filter(|(_, &t)| t) {
            is_reached[labels.component[r]] = true;
        }
        let mut reached = self.clone();
        let component = &labels.component;
        labels.runs.paint(
            &mut reached.data,
            self.dims,
            |r| !is_reached[component[r]],
            BACKGROUND,
            false,
        );
        reached
    }

    /// The background voxels 6-connected to the margin (the outside), restricted to the volume's
    /// voxels, as a mask.
    pub fn outside(&self) -> Mask {
        let labels = Labels::of(&self.data, self.dims, BACKGROUND, Connectivity::Six);
        let mut outside = Mask::from_fn(self.dims.map(|n| n - 2 * PAD), |_| false);
        // The first background run is the margin's at (1, 1, 1): component 0.
        let component = &labels.component;
        labels.runs.paint(
            &mut outside.data,
            self.dims,
            |r| component[r] == 0,
            FOREGROUND,
            true,
        );
        outside
    }

    /// Fills enclosed background regions (6-connected, not reaching the outside) of at most
    /// `max_voxels` voxels (`usize::MAX`: all). Returns (regions filled, voxels filled).
    pub fn fill_cavities(&mut self, max_voxels: usize) -> (usize, usize) {
        let labels = Labels::of(&self.data, self.dims, BACKGROUND, Connectivity::Six);
        // Component 0 is the outside (the margin's run at (1, 1, 1) comes first).
        let is_filled: Vec<bool> = labels
            .sizes
            .iter()
            .enumerate()
            .map(|(c, &size)| c > 0 && size <= max_voxels)
            .collect();
        let filled = is_filled
            .iter()
            .zip(&labels.sizes)
            .filter(|(&f, _)| f)
            .fold((0, 0), |(n, v), (_, &size)| (n + 1, v + size));
        let component = &labels.component;
        labels.runs.paint(
            &mut self.data,
            self.dims,
            |r| is_filled[component[r]],
            FOREGROUND,
            false,
        );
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
        let holes: Vec<Vec<usize>> = (PAD..dims[axis] - PAD)
            .into_par_iter()
            .map(|s| {
                let at = |u: usize, v: usize| s * sn + u * sa + v * sb;
                // The slice as a one-slab work grid: its outermost ring is wall, the next the
                // (background) margin, so 6-connectivity there is 4-connectivity in the slice
                // and component 0 (the margin's run at (1, 1)) is what reaches the margin.
                let plane: Vec<u8> = (0..na * nb)
                    .map(|p| self.data[at(p % na, p / na)])
                    .collect();
                let labels = Labels::of(&plane, [na, nb, 1], BACKGROUND, Connectivity::Six);
                labels
                    .runs
                    .spans
                    .iter()
                    .zip(&labels.component)
                    .filter(|(_, &c)| c != 0)
                    .flat_map(|(&[start, end], _)| (start..end).map(|p| at(p % na, p / na)))
                    .collect()
            })
            .collect();
        for index in holes.into_iter().flatten() {
            self.data[index] = FOREGROUND;
        }
    }

    /// Erosion by the diamond (6-neighbour, city-block) element of radius `steps`: foreground
    /// voxels within L1 distance `steps` of background (the margin counts as background) become
    /// background. `steps` rounds of 6-neighbour erosion on a bit-packed copy.
    pub fn erode(&mut self, steps: usize) {
        if steps == 0 {
            return;
        }
        let kept = self.diamond_rounds(steps, false);
        self.apply_bits(&kept, FOREGROUND, false, BACKGROUND);
    }

    /// Dilation by the diamond element of radius `steps` (never into the margin): `steps` rounds
    /// of 6-neighbour dilation on a bit-packed copy.
    pub fn dilate(&mut self, steps: usize) {
        if steps == 0 {
            return;
        }
        let grown = self.diamond_rounds(steps, true);
        self.apply_bits(&grown, BACKGROUND, true, FOREGROUND);
    }

    /// Words of 64 voxels per row of the bit-packed copies.
    fn row_words(&self) -> usize {
        self.dims[0].div_ceil(64)
    }

    /// The foreground as bits (bit `b` of a row's word `w` is voxel `x = 64·w + b`), one slab
    /// per task.
    fn foreground_bits(&self) -> Vec<u64> {
        let [nx, ny, _] = self.dims;
        let words = self.row_words();
        let mut bits = vec![0u64; words * self.data.len() / nx];
        bits.par_chunks_mut(words * ny)
            .zip(self.data.par_chunks(nx * ny))
            .for_each(|(plane, slab)| {
                for (row_bits, row) in plane.chunks_mut(words).zip(slab.chunks(nx)) {
                    for (word, voxels) in row_bits.iter_mut().zip(row.chunks(64)) {
                        *word = voxels
                            .iter()
                            .enumerate()
                            .fold(0, |acc, (b, &v)| acc | (u64::from(v == FOREGROUND) << b));
                    }
                }
            });
        bits
    }

    /// `steps` rounds of 6-neighbour dilation (`is_dilate`, restricted to the volume's voxels)
    /// or erosion (everything outside the foreground counts as background) of the foreground
    /// bits. Each round reads a slab and its two neighbours and writes the slab, in parallel.
    fn diamond_rounds(&self, steps: usize, is_dilate: bool) -> Vec<u64> {
        let [nx, ny, nz] = self.dims;
        let words = self.row_words();
        let plane = words * ny;
        // The volume's x range [PAD, nx − PAD) as a row of bits.
        let volume_row: Vec<u64> = (0..words)
            .map(|w| {
                (0..64).fold(0u64, |acc, b| {
                    let x = 64 * w + b;
                    acc | (u64::from(x >= PAD && x < nx - PAD) << b)
                })
            })
            .collect();
        let mut current = self.foreground_bits();
        let mut next = vec![0u64; current.len()];
        for _ in 0..steps {
            next.par_chunks_mut(plane).enumerate().for_each(|(k, out)| {
                if k < PAD || k >= nz - PAD {
                    out.fill(0);
                    return;
                }
                for j in 0..ny {
                    let out_row = &mut out[j * words..(j + 1) * words];
                    if j < PAD || j >= ny - PAD {
                        out_row.fill(0);
                        continue;
                    }
                    let row = |k: usize, j: usize| {
                        let start = k * plane + j * words;
                        &current[start..start + words]
                    };
                    let centre = row(k, j);
                    let neighbours = [row(k, j - 1), row(k, j + 1), row(k - 1, j), row(k + 1, j)];
                    for w in 0..words {
                        let c = centre[w];
                        // Voxel x − 1 and x + 1 moved onto x.
                        let left = (c << 1) | if w > 0 { centre[w - 1] >> 63 } else { 0 };
                        let right = (c >> 1)
                            | if w + 1 < words {
                                centre[w + 1] << 63
                            } else {
                                0
                            };
                        out_row[w] = if is_dilate {
                            (neighbours
                                .iter()
                                .fold(c | left | right, |acc, n| acc | n[w]))
                                & volume_row[w]
                        } else {
                            neighbours
                                .iter()
                                .fold(c & left & right, |acc, n| acc & n[w])
                        };
                    }
                }
            });
            std::mem::swap(&mut current, &mut next);
        }
        current
    }

    /// Sets the volume voxels of class `from` whose bit equals `bit` to `to`.
    fn apply_bits(&mut self, bits: &[u64], from: u8, bit: bool, to: u8) {
        let [nx, ny, nz] = self.dims;
        let words = self.row_words();
        self.data
            .par_chunks_mut(nx * ny)
            .zip(bits.par_chunks(words * ny))
            .enumerate()
            .filter(|(k, _)| *k >= PAD && *k < nz - PAD)
            .for_each(|(_, (slab, plane))| {
                for j in PAD..ny - PAD {
                    let row = &mut slab[j * nx..(j + 1) * nx];
                    let row_bits = &plane[j * words..(j + 1) * words];
                    for (x, v) in row.iter_mut().enumerate().take(nx - PAD).skip(PAD) {
                        if *v == from && ((row_bits[x / 64] >> (x % 64)) & 1 == 1) == bit {
                            *v = to;
                        }
                    }
                }
            });
    }

    /// The smallest work-grid box `[min, max]` (inclusive) holding every foreground voxel.
    pub fn bounding_box(&self) -> Option<([usize; 3], [usize; 3])> {
        let [nx, ny, _] = self.dims;
        self.data
            .par_chunks(nx * ny)
            .enumerate()
            .filter_map(|(k, slab)| {
                let mut bounds: Option<([usize; 3], [usize; 3])> = None;
                for (j, row) in slab.chunks(nx).enumerate() {
                    let first = row.iter().position(|&v| v == FOREGROUND);
                    let last = row.iter().rposition(|&v| v == FOREGROUND);
                    if let (Some(i0), Some(i1)) = (first, last) {
                        let (lo, hi) = bounds.get_or_insert(([i0, j, k], [i1, j, k]));
                        lo[0] = lo[0].min(i0);
                        hi[0] = hi[0].max(i1);
                        hi[1] = j;
                    }
                }
                bounds
            })
            .reduce_with(|(lo_a, hi_a), (lo_b, hi_b)| {
                (
                    std::array::from_fn(|a| lo_a[a].min(lo_b[a])),
                    std::array::from_fn(|a| hi_a[a].max(hi_b[a])),
                )
            })
    }
}

/// Maximal runs along x of the voxels of one class, row by row (row `j + ny·k`), in index order.
struct Runs {
    /// `[first, end)` work-grid indices of each run.
    spans: Vec<[usize; 2]>,
    /// Row `r`'s runs are `spans[row_start[r]..row_start[r + 1]]` (`#rows + 1` entries).
    row_start: Vec<usize>,
}

impl Runs {
    /// The runs of `data[w] == class` on a grid of `dims` (x fastest), one slab per task.
    fn of(data: &[u8], dims: [usize; 3], class: u8) -> Self {
        let [nx, ny, _] = dims;
        let per_slab: Vec<(Vec<[usize; 2]>, Vec<usize>)> = data
            .par_chunks(nx * ny)
            .enumerate()
            .map(|(k, slab)| {
                let mut spans = Vec::new();
                let mut counts = Vec::with_capacity(ny);
                for (j, row) in slab.chunks(nx).enumerate() {
                    let before = spans.len();
                    let base = nx * (j + ny * k);
                    let mut i = 0;
                    while let Some(start) = row[i..].iter().position(|&v| v == class) {
                        let start = i + start;
                        let end = row[start..]
                            .iter()
                            .position(|&v| v != class)
                            .map_or(nx, |n| start + n);
                        spans.push([base + start, base + end]);
                        i = end;
                    }
                    counts.push(spans.len() - before);
                }
                (spans, counts)
            })
            .collect();
        let total = per_slab.iter().map(|(s, _)| s.len()).sum();
        let mut spans = Vec::with_capacity(total);
        let mut row_start = Vec::with_capacity(data.len() / nx.max(1) + 1);
        row_start.push(0);
        for (slab_spans, counts) in per_slab {
            for count in counts {
                row_start.push(row_start[row_start.len() - 1] + count);
            }
            spans.extend(slab_spans);
        }
        Self { spans, row_start }
    }

    fn row(&self, r: usize) -> std::ops::Range<usize> {
        self.row_start[r]..self.row_start[r + 1]
    }

    /// Sets the voxels of every run `r` with `select(r)` to `to`; with `is_volume_only`, only
    /// the runs' voxels inside the volume (not the margin). One slab per task.
    fn paint(
        &self,
        data: &mut [u8],
        dims: [usize; 3],
        select: impl Fn(usize) -> bool + Sync,
        to: u8,
        is_volume_only: bool,
    ) {
        let [nx, ny, nz] = dims;
        let slab = nx * ny;
        data.par_chunks_mut(slab)
            .enumerate()
            .for_each(|(k, values)| {
                if is_volume_only && (k < PAD || k >= nz - PAD) {
                    return;
                }
                for r in self.row_start[k * ny]..self.row_start[(k + 1) * ny] {
                    if !select(r) {
                        continue;
                    }
                    let [start, end] = self.spans[r].map(|w| w - k * slab);
                    let (start, end) = if is_volume_only {
                        let j = start / nx;
                        if j < PAD || j >= ny - PAD {
                            continue;
                        }
                        let row = j * nx;
                        (start.max(row + PAD), end.min(row + nx - PAD))
                    } else {
                        (start, end)
                    };
                    if start < end {
                        values[start..end].fill(to);
                    }
                }
            });
    }
}

/// Connected components of one voxel class by union-find over [`Runs`]: each run is joined with
/// the overlapping runs of the previous row and slab (6-connectivity), or of the four rows
/// before it whose voxels touch it at a face, edge or corner (26-connectivity).
struct Labels {
    runs: Runs,
    /// The component of each run; components are numbered in order of their first voxel.
    component: Vec<usize>,
    /// Voxels per component.
    sizes: Vec<usize>,
    /// The smallest work-grid index of each component.
    seeds: Vec<usize>,
}

impl Labels {
    fn of(data: &[u8], dims: [usize; 3], class: u8, connectivity: Connectivity) -> Self {
        let runs = Runs::of(data, dims, class);
        let [nx, ny, nz] = dims;
        let n = runs.spans.len();
        let mut parent: Vec<usize> = (0..n).collect();
        // Runs touch when their x ranges overlap (6) or overlap after growing by one (26).
        let reach = match connectivity {
            Connectivity::Six => 0,
            Connectivity::TwentySix => 1,
        };
        for k in 0..nz {
            for j in 0..ny {
                let r = j + ny * k;
                let previous = match connectivity {
                    Connectivity::Six => {
                        [(j > 0).then(|| r - 1), (k > 0).then(|| r - ny), None, None]
                    }
                    Connectivity::TwentySix => [
                        (j > 0).then(|| r - 1),
                        (k > 0 && j > 0).then(|| r - ny - 1),
                        (k > 0).then(|| r - ny),
                        (k > 0 && j + 1 < ny).then(|| r - ny + 1),
                    ],
                };
                for q in previous.into_iter().flatten() {
                    let (rows_a, rows_b) = (runs.row(r), runs.row(q));
                    let (mut a, mut b) = (rows_a.start, rows_b.start);
                    while a < rows_a.end && b < rows_b.end {
                        let [a0, a1] = runs.spans[a].map(|w| w - r * nx);
                        let [b0, b1] = runs.spans[b].map(|w| w - q * nx);
                        if a0 < b1 + reach && b0 < a1 + reach {
                            union(&mut parent, a, b);
                        }
                        if a1 < b1 {
                            a += 1;
                        } else {
                            b += 1;
                        }
                    }
                }
            }
        }
        // A set's root is its smallest run (unions hang the larger root under the smaller), so
        // one forward pass numbers the components by their first voxel.
        let mut component = vec![0; n];
        let (mut sizes, mut seeds) = (Vec::new(), Vec::new());
        for r in 0..n {
            let root = find(&mut parent, r);
            let c = if root == r {
                sizes.push(0);
                seeds.push(runs.spans[r][0]);
                sizes.len() - 1
            } else {
                component[root]
            };
            component[r] = c;
            sizes[c] += runs.spans[r][1] - runs.spans[r][0];
        }
        Self {
            runs,
            component,
            sizes,
            seeds,
        }
    }
}

/// The root of `x`'s set (path halving).
fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// Joins the sets of `a` and `b` under the smaller root.
fn union(parent: &mut [usize], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        parent[ra.max(rb)] = ra.min(rb);
    }
}

#[cfg(test)]
#[path = "mask_tests.rs"]
mod tests;
