//! Construction of the [`Bvh`](super::Bvh): binned surface-area heuristic (SAH) on triangle
//! centroids, flattened depth-first into two-wide nodes that hold both children's boxes, then
//! collapsed into the four-wide nodes the queries traverse ([`widen`]).
//!
//! Every split tries all three axes with [`BINS`] bins ([`SMALL_BINS`] for ranges of at most
//! `2 · BINS` triangles, where sweeping empty bins cost more than the binning: 12 % of the build
//! of a 196k-triangle scan) and keeps the cheapest SAH cost
//! `n_left·area_left + n_right·area_right`; a range becomes a leaf when it has at most
//! [`MAX_LEAF`] triangles or when no split beats the leaf cost. Below depth [`SAH_DEPTH`] the split
//! falls back to the median of the widest centroid axis, which bounds the depth (and so the query
//! stack) by `SAH_DEPTH + 32`.

use super::bvh::{BinaryNode as Node, WideNode, LEAF_BIT, MAX_DEPTH};
use crate::mesh::Aabb;
use glam::DVec3;

/// Bins per axis of the SAH sweep.
const BINS: usize = 16;
/// Bins per axis for small ranges ([`bin_count`]).
const SMALL_BINS: usize = 8;
/// Most triangles per leaf.
pub(super) const MAX_LEAF: usize = 4;
/// Depth after which splits are median splits.
const SAH_DEPTH: usize = 32;
/// Both children of a split have at least this many triangles: they are built in parallel.
const PARALLEL_MIN: usize = 4096;
/// Cost of visiting a node relative to testing one triangle.
const TRAVERSAL_COST: f64 = 1.0;

const _: () = assert!(SAH_DEPTH + 33 <= MAX_DEPTH);

/// One triangle's bounds, centroid and index during the build (the builder partitions the
/// items themselves, so its passes read memory in order).
struct Item {
    bounds: Aabb,
    centroid: DVec3,
    id: u32,
}

/// A child reference as it is built: an inner node or a leaf range of `order`.
#[derive(Clone, Copy)]
enum Child {
    Inner(u32),
    Leaf { start: u32, count: u32 },
}

/// The builder's output: nodes (root at 0) and the leaf order of the input triangles.
pub(super) struct Built {
    pub nodes: Vec<Node>,
    pub order: Vec<u32>,
}

/// Builds the hierarchy over `#F` triangle boxes (`boxes[f]`); `margin` (≥ 0) pads every f32 box
/// so that f32 query arithmetic never overestimates a box distance (see `Bvh::new`).
pub(super) fn build(boxes: &[Aabb], margin: f64) -> Built {
    let mut items: Vec<Item> = boxes
        .iter()
        .enumerate()
        .map(|(id, &bounds)| Item {
            bounds,
            centroid: bounds.center(),
            id: id as u32,
        })
        .collect();
    let mut builder = Builder {
        nodes: Vec::with_capacity(2 * boxes.len() / MAX_LEAF + 1),
        margin,
    };
    // The root is always an inner node; a single leaf gets an empty sibling.
    builder.nodes.push(Node::EMPTY);
    let count = items.len();
    if count <= MAX_LEAF {
        let bounds = bounds_of(&items);
        builder.nodes[0].set_child(
            0,
            Child::Leaf {
                start: 0,
                count: count as u32,
            }
            .encode(),
            bounds,
            margin,
        );
    } else {
        builder.split_into(0, &mut items, 0, 0);
    }
    Built {
        nodes: builder.nodes,
        order: items.iter().map(|item| item.id).collect(),
    }
}

impl Child {
    fn encode(self) -> (u32, u32) {
        match self {
            Child::Inner(i) => (i, 0),
            Child::Leaf { start, count } => (start | LEAF_BIT, count),
        }
    }
}

struct Builder {
    nodes: Vec<Node>,
    margin: f64,
}

fn bounds_of(items: &[Item]) -> Aabb {
    items
        .iter()
        .fold(Aabb::EMPTY, |b, item| b.union(item.bounds))
}

fn centroid_bounds(items: &[Item]) -> Aabb {
    items
        .iter()
        .fold(Aabb::EMPTY, |b, item| b.including(item.centroid))
}

impl Builder {
    /// Splits `items` (which start at `offset` in the leaf order) into the two children of node
    /// `node`, recursing depth-first; two large inner children are built in parallel
    /// ([`PARALLEL_MIN`]) as separate node lists that are appended left, then right — the same
    /// tree for any thread count.
    fn split_into(&mut self, node: usize, items: &mut [Item], offset: usize, depth: usize) {
        let mid = partition(items, depth);
        let (left, right) = items.split_at_mut(mid);
        let bounds = [bounds_of(left), bounds_of(right)];
        let is_leaf = [
            left.len() <= MAX_LEAF || leaf_is_cheaper(left, bounds[0]),
            right.len() <= MAX_LEAF || leaf_is_cheaper(right, bounds[1]),
        ];
        let margin = self.margin;
        if !is_leaf[0] && !is_leaf[1] && left.len().min(right.len()) >= PARALLEL_MIN {
            let subtree = |items: &mut [Item], offset: usize| {
                let mut builder = Builder {
                    nodes: vec![Node::EMPTY],
                    margin,
                };
                builder.split_into(0, items, offset, depth + 1);
                builder.nodes
            };
            let (left_nodes, right_nodes) =
                rayon::join(|| subtree(left, offset), || subtree(right, offset + mid));
            for (slot, nodes) in [left_nodes, right_nodes].into_iter().enumerate() {
                let base = self.nodes.len() as u32;
                self.nodes
                    .extend(nodes.into_iter().map(|n| n.relocated(base)));
                self.nodes[node].set_child(slot, Child::Inner(base).encode(), bounds[slot], margin);
            }
            return;
        }
        for (slot, (part, part_offset)) in [(left, offset), (right, offset + mid)]
            .into_iter()
            .enumerate()
        {
            let child = if is_leaf[slot] {
                Child::Leaf {
                    start: part_offset as u32,
                    count: part.len() as u32,
                }
            } else {
                let index = self.nodes.len();
                self.nodes.push(Node::EMPTY);
                self.split_into(index, part, part_offset, depth + 1);
                Child::Inner(index as u32)
            };
            self.nodes[node].set_child(slot, child.encode(), bounds[slot], margin);
        }
    }
}

/// Leaves of up to 2·MAX_LEAF triangles are kept when the best split does not pay.
fn leaf_is_cheaper(items: &[Item], bounds: Aabb) -> bool {
    if items.len() > 2 * MAX_LEAF {
        return false;
    }
    let leaf_cost = items.len() as f64 * half_area(bounds);
    match best_sah_split(items, &Bins::new(&centroid_bounds(items), items.len())) {
        Some((_, _, cost)) => leaf_cost <= cost + TRAVERSAL_COST * half_area(bounds),
        None => true,
    }
}

/// Reorders `items` so that `items[..mid]` and `items[mid..]` are the two children;
/// `0 < mid < len`.
fn partition(items: &mut [Item], depth: usize) -> usize {
    let centroids = centroid_bounds(items);
    if depth < SAH_DEPTH {
        let bins = Bins::new(&centroids, items.len());
        if let Some((axis, split, _)) = best_sah_split(items, &bins) {
            let mid = partition_in_place(items, |item| bins.of(item.centroid[axis], axis) < split);
            if mid > 0 && mid < items.len() {
                return mid;
            }
        }
    }
    // Median of the widest centroid axis (ties broken by triangle index: deterministic).
    let axis = widest_axis(centroids.extent());
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| {
        a.centroid[axis]
            .total_cmp(&b.centroid[axis])
            .then(a.id.cmp(&b.id))
    });
    mid
}

/// The cheapest binned split `(axis, first bin of the right side, cost)` of `items` over the
/// `bins` of their centroid bounds, or `None` when all centroids coincide. One pass over the
/// triangles bins all three axes.
fn best_sah_split(items: &[Item], bins: &Bins) -> Option<(usize, usize, f64)> {
    // A flat axis has scale 0 (every centroid in one bin): no split along it.
    let is_active = [0, 1, 2].map(|axis| bins.scale[axis] > 0.0);
    if !is_active.contains(&true) {
        return None;
    }
    let mut bin_bounds = [[Aabb::EMPTY; BINS]; 3];
    let mut bin_counts = [[0usize; BINS]; 3];
    for item in items {
        for axis in (0..3).filter(|&a| is_active[a]) {
            let bin = bins.of(item.centroid[axis], axis);
            bin_bounds[axis][bin] = bin_bounds[axis][bin].union(item.bounds);
            bin_counts[axis][bin] += 1;
        }
    }
    let mut best: Option<(usize, usize, f64)> = None;
    for axis in (0..3).filter(|&a| is_active[a]) {
        let (bin_bounds, bin_counts) = (&bin_bounds[axis], &bin_counts[axis]);
        // Sweep from the right: right_cost[s] = n·area of bins s..bins.count.
        let mut right_cost = [0.0; BINS];
        let (mut bounds, mut count) = (Aabb::EMPTY, 0usize);
        for s in (1..bins.count).rev() {
            bounds = bounds.union(bin_bounds[s]);
            count += bin_counts[s];
            right_cost[s] = count as f64 * half_area(bounds);
        }
        let (mut bounds, mut count) = (Aabb::EMPTY, 0usize);
        for s in 1..bins.count {
            bounds = bounds.union(bin_bounds[s - 1]);
            count += bin_counts[s - 1];
            if count == 0 || count == items.len() {
                continue;
            }
            let cost = count as f64 * half_area(bounds) + right_cost[s];
            if best.is_none_or(|(_, _, c)| cost < c) {
                best = Some((axis, s, cost));
            }
        }
    }
    best
}

/// The bins of one range's centroid bounds: `bin = ⌊(c − min) · count / extent⌋` per axis
/// ([`bin_count`] bins), the division done once per range (a flat axis gets scale 0: every
/// centroid in bin 0).
#[derive(Clone, Copy)]
struct Bins {
    min: DVec3,
    scale: DVec3,
    count: usize,
}

/// Bins for a range of `items` triangles: [`BINS`], or [`SMALL_BINS`] for a small range
/// (≤ 2·BINS triangles), where the sweeps over empty bins would cost more than the binning.
fn bin_count(items: usize) -> usize {
    if items <= 2 * BINS {
        SMALL_BINS
    } else {
        BINS
    }
}

impl Bins {
    fn new(centroids: &Aabb, items: usize) -> Self {
        let extent = centroids.extent();
        let count = bin_count(items);
        let scale = DVec3::from_array([0, 1, 2].map(|a| {
            if extent[a] > 0.0 {
                count as f64 / extent[a]
            } else {
                0.0
            }
        }));
        Self {
            min: centroids.min,
            scale,
            count,
        }
    }

    #[inline(always)]
    fn of(&self, value: f64, axis: usize) -> usize {
        (((value - self.min[axis]) * self.scale[axis]) as usize).min(self.count - 1)
    }
}

fn widest_axis(extent: DVec3) -> usize {
    if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    }
}

/// Half the surface area of a box (0 for an empty or flat-point box).
fn half_area(b: Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    let e = b.extent();
    e.x * e.y + e.y * e.z + e.z * e.x
}

/// Stable-enough in-place partition: moves the elements satisfying `is_left` to the front and
/// returns their count. Deterministic (depends only on the input order).
fn partition_in_place(items: &mut [Item], is_left: impl Fn(&Item) -> bool) -> usize {
    let mut mid = 0;
    for k in 0..items.len() {
        if is_left(&items[k]) {
            items.swap(mid, k);
            mid += 1;
        }
    }
    mid
}

/// The four-wide tree of a binary one (root at 0, children after their parents): each node
/// takes its binary node's children, an inner child replaced by its own two children, so a
/// wide level spans two binary levels; empty leaves are dropped. The boxes are copied, so a
/// refit (which recomputes them from the triangles) reproduces them bit for bit.
pub(super) fn widen(binary: &[Node]) -> Vec<WideNode> {
    let mut wide = Vec::with_capacity(binary.len() / 2 + 1);
    wide.push(WideNode::EMPTY);
    widen_into(binary, 0, 0, &mut wide);
    wide
}

fn widen_into(binary: &[Node], from: usize, to: usize, wide: &mut Vec<WideNode>) {
    let node = &binary[from];
    let mut built = WideNode::EMPTY;
    let mut slots = 0;
    let mut take = |source: &Node, s: usize| {
        if source.is_inner(s) || source.counts[s] > 0 {
            built.copy_child(slots, source, s);
            slots += 1;
        }
    };
    for s in 0..2 {
        if node.is_inner(s) {
            let inner = &binary[node.children[s] as usize];
            take(inner, 0);
            take(inner, 1);
        } else {
            take(node, s);
        }
    }
    for slot in 0..4 {
        if built.is_inner(slot) {
            let child = wide.len();
            wide.push(WideNode::EMPTY);
            widen_into(binary, built.children[slot] as usize, child, wide);
            built.children[slot] = child as u32;
        }
    }
    wide[to] = built;
}
