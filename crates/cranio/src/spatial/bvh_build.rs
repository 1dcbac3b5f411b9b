//! Construction of the [`Bvh`](super::Bvh): binned surface-area heuristic (SAH) on triangle
//! centroids, flattened depth-first into two-wide nodes that hold both children's boxes.
//!
//! Every split tries all three axes with [`BINS`] bins and keeps the cheapest SAH cost
//! `n_left·area_left + n_right·area_right`; a range becomes a leaf when it has at most
//! [`MAX_LEAF`] triangles or when no split beats the leaf cost. Below depth [`SAH_DEPTH`] the split
//! falls back to the median of the widest centroid axis, which bounds the depth (and so the query
//! stack) by `SAH_DEPTH + 32`.

use super::bvh::{Node, LEAF_BIT, STACK_SIZE};
use crate::mesh::Aabb;
use glam::DVec3;

/// Bins per axis of the SAH sweep.
const BINS: usize = 16;
/// Most triangles per leaf.
pub(super) const MAX_LEAF: usize = 4;
/// Depth after which splits are median splits.
const SAH_DEPTH: usize = 32;
/// Both children of a split have at least this many triangles: they are built in parallel.
const PARALLEL_MIN: usize = 4096;
/// Cost of visiting a node relative to testing one triangle.
const TRAVERSAL_COST: f64 = 1.0;

const _: () = assert!(SAH_DEPTH + 33 <= STACK_SIZE);

/// One triangle's bounds and centroid during the build.
struct Item {
    bounds: Aabb,
    centroid: DVec3,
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
    let items: Vec<Item> = boxes
        .iter()
        .map(|&bounds| Item {
            bounds,
            centroid: bounds.center(),
        })
        .collect();
    let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
    let mut builder = Builder {
        items: &items,
        nodes: Vec::with_capacity(2 * boxes.len() / MAX_LEAF + 1),
        margin,
    };
    // The root is always an inner node; a single leaf gets an empty sibling.
    builder.nodes.push(Node::EMPTY);
    let count = order.len();
    if count <= MAX_LEAF {
        let bounds = builder.bounds_of(&order);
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
        builder.split_into(0, &mut order, 0, 0);
    }
    Built {
        nodes: builder.nodes,
        order,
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

struct Builder<'a> {
    items: &'a [Item],
    nodes: Vec<Node>,
    margin: f64,
}

impl Builder<'_> {
    fn bounds_of(&self, ids: &[u32]) -> Aabb {
        ids.iter()
            .fold(Aabb::EMPTY, |b, &i| b.union(self.items[i as usize].bounds))
    }

    /// Splits `ids` (which start at `offset` in the leaf order) into the two children of node
    /// `node`, recursing depth-first; two large inner children are built in parallel
    /// ([`PARALLEL_MIN`]) as separate node lists that are appended left, then right — the same
    /// tree for any thread count.
    fn split_into(&mut self, node: usize, ids: &mut [u32], offset: usize, depth: usize) {
        let mid = self.partition(ids, depth);
        let (left, right) = ids.split_at_mut(mid);
        let bounds = [self.bounds_of(left), self.bounds_of(right)];
        let is_leaf = [
            left.len() <= MAX_LEAF || self.leaf_is_cheaper(left, bounds[0]),
            right.len() <= MAX_LEAF || self.leaf_is_cheaper(right, bounds[1]),
        ];
        let margin = self.margin;
        if !is_leaf[0] && !is_leaf[1] && left.len().min(right.len()) >= PARALLEL_MIN {
            let subtree = |ids: &mut [u32], offset: usize| {
                let mut builder = Builder {
                    items: self.items,
                    nodes: vec![Node::EMPTY],
                    margin,
                };
                builder.split_into(0, ids, offset, depth + 1);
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

    /// Leaves of up to 2·MAX_LEAF triangles are kept when the best split does not pay.
    fn leaf_is_cheaper(&self, ids: &[u32], bounds: Aabb) -> bool {
        if ids.len() > 2 * MAX_LEAF {
            return false;
        }
        let leaf_cost = ids.len() as f64 * half_area(bounds);
        match self.best_sah_split(ids, &self.centroid_bounds(ids)) {
            Some((_, _, cost)) => leaf_cost <= cost + TRAVERSAL_COST * half_area(bounds),
            None => true,
        }
    }

    /// Reorders `ids` so that `ids[..mid]` and `ids[mid..]` are the two children; `0 < mid < len`.
    fn partition(&self, ids: &mut [u32], depth: usize) -> usize {
        let centroids = self.centroid_bounds(ids);
        if depth < SAH_DEPTH {
            if let Some((axis, split, _)) = self.best_sah_split(ids, &centroids) {
                let mid = partition_in_place(ids, |i| {
                    bin_of(self.items[i as usize].centroid[axis], &centroids, axis) < split
                });
                if mid > 0 && mid < ids.len() {
                    return mid;
                }
            }
        }
        // Median of the widest centroid axis (ties broken by triangle index: deterministic).
        let axis = widest_axis(centroids.extent());
        let mid = ids.len() / 2;
        ids.select_nth_unstable_by(mid, |&i, &j| {
            let (ci, cj) = (
                self.items[i as usize].centroid,
                self.items[j as usize].centroid,
            );
            ci[axis].total_cmp(&cj[axis]).then(i.cmp(&j))
        });
        mid
    }

    fn centroid_bounds(&self, ids: &[u32]) -> Aabb {
        ids.iter().fold(Aabb::EMPTY, |b, &i| {
            b.including(self.items[i as usize].centroid)
        })
    }

    /// The cheapest binned split `(axis, first bin of the right side, cost)` of `ids`, whose
    /// centroid bounds are `centroids`, or `None` when all centroids coincide. One pass over
    /// the triangles bins all three axes.
    fn best_sah_split(&self, ids: &[u32], centroids: &Aabb) -> Option<(usize, usize, f64)> {
        let extent = centroids.extent();
        let is_active = [0, 1, 2].map(|axis| extent[axis] > 0.0);
        if !is_active.contains(&true) {
            return None;
        }
        let mut bin_bounds = [[Aabb::EMPTY; BINS]; 3];
        let mut bin_counts = [[0usize; BINS]; 3];
        for &i in ids {
            let item = &self.items[i as usize];
            for axis in (0..3).filter(|&a| is_active[a]) {
                let bin = bin_of(item.centroid[axis], centroids, axis);
                bin_bounds[axis][bin] = bin_bounds[axis][bin].union(item.bounds);
                bin_counts[axis][bin] += 1;
            }
        }
        let mut best: Option<(usize, usize, f64)> = None;
        for axis in (0..3).filter(|&a| is_active[a]) {
            let (bin_bounds, bin_counts) = (&bin_bounds[axis], &bin_counts[axis]);
            // Sweep from the right: right_cost[s] = n·area of bins s..BINS.
            let mut right_cost = [0.0; BINS];
            let (mut bounds, mut count) = (Aabb::EMPTY, 0usize);
            for s in (1..BINS).rev() {
                bounds = bounds.union(bin_bounds[s]);
                count += bin_counts[s];
                right_cost[s] = count as f64 * half_area(bounds);
            }
            let (mut bounds, mut count) = (Aabb::EMPTY, 0usize);
            for s in 1..BINS {
                bounds = bounds.union(bin_bounds[s - 1]);
                count += bin_counts[s - 1];
                if count == 0 || count == ids.len() {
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
}

fn bin_of(value: f64, centroids: &Aabb, axis: usize) -> usize {
    let extent = centroids.extent()[axis];
    let t = (value - centroids.min[axis]) / extent * BINS as f64;
    (t as usize).min(BINS - 1)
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
fn partition_in_place(ids: &mut [u32], is_left: impl Fn(u32) -> bool) -> usize {
    let mut mid = 0;
    for k in 0..ids.len() {
        if is_left(ids[k]) {
            ids.swap(mid, k);
            mid += 1;
        }
    }
    mid
}
