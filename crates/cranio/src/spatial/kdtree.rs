//! Kd-tree over a point set for exact point-to-point nearest-neighbour queries.
//!
//! [`KdTree::new`] splits at the median of the widest axis down to leaves of at most
//! [`MAX_LEAF`] points, storing the points in leaf order. Queries descend the near side first and
//! visit the far side only when the splitting plane is within the current bound. Answers are exact
//! and tree-independent: neighbours are ordered by `(distance, index)`, so duplicate points resolve
//! to the lowest index. Entry points: [`KdTree::nearest`], [`KdTree::nearest_within`],
//! [`KdTree::k_nearest`], [`KdTree::within_radius`], batched [`KdTree::nearest_batch`].
//!
//! Written here rather than wrapping `kiddo` to get that index tie-break (kiddo leaves equal
//! distances in unspecified order); `benches/closest_point.rs` measures it beside kiddo.

use glam::DVec3;
use rayon::prelude::*;
use std::collections::BinaryHeap;

/// Most points per leaf.
const MAX_LEAF: usize = 8;

#[derive(Clone, Copy, Debug)]
enum KdNode {
    /// Points `start..start + count` of the leaf order.
    Leaf { start: u32, count: u32 },
    /// Left subtree holds coordinates ≤ `split` on `axis`, right ≥ `split`; `right` is its index
    /// (the left child follows the node).
    Inner { axis: u8, split: f64, right: u32 },
}

/// A kd-tree over `#P` points.
#[derive(Clone, Debug)]
pub struct KdTree {
    nodes: Vec<KdNode>,
    /// Points in leaf order with their original indices.
    points: Vec<(DVec3, u32)>,
}

impl KdTree {
    /// Builds the tree over `points` (`#P`; non-finite points are left out, so they are never
    /// returned). An empty set gives a tree whose queries return nothing.
    pub fn new(points: &[DVec3]) -> KdTree {
        let mut items: Vec<(DVec3, u32)> = points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.is_finite())
            .map(|(i, &p)| (p, i as u32))
            .collect();
        let mut nodes = Vec::with_capacity(2 * items.len() / MAX_LEAF + 1);
        build(&mut nodes, &mut items, 0);
        KdTree {
            nodes,
            points: items,
        }
    }

    /// Number of points in the tree.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The nearest point `(index, distance)`; `None` for an empty tree or a non-finite query.
    pub fn nearest(&self, p: DVec3) -> Option<(u32, f64)> {
        self.nearest_squared(p, f64::INFINITY)
            .map(|(i, d2)| (i, d2.sqrt()))
    }

    /// The nearest point if it is at most `radius` away.
    pub fn nearest_within(&self, p: DVec3, radius: f64) -> Option<(u32, f64)> {
        if radius.is_nan() || radius < 0.0 {
            return None;
        }
        self.nearest_squared(p, radius * radius)
            .map(|(i, d2)| (i, d2.sqrt()))
    }

    /// The `k` nearest points `(index, distance)`, sorted by distance then index (fewer when the
    /// tree holds fewer than `k`).
    pub fn k_nearest(&self, p: DVec3, k: usize) -> Vec<(u32, f64)> {
        if k == 0 || self.is_empty() || !p.is_finite() {
            return Vec::new();
        }
        // Max-heap of the best k by (d² bits, index): d² ≥ 0, so its bits order like the value.
        let mut heap: BinaryHeap<(u64, u32)> = BinaryHeap::with_capacity(k + 1);
        self.visit(p, |d2, index, bound| {
            let key = (d2.to_bits(), index);
            if heap.len() < k {
                heap.push(key);
            } else if key < *heap.peek().expect("heap holds k > 0 items") {
                heap.pop();
                heap.push(key);
            }
            if heap.len() == k {
                *bound = f64::from_bits(heap.peek().expect("heap holds k > 0 items").0);
            }
        });
        let mut out: Vec<(u64, u32)> = heap.into_vec();
        out.sort_unstable();
        out.into_iter()
            .map(|(bits, i)| (i, f64::from_bits(bits).sqrt()))
            .collect()
    }

    /// All points at most `radius` away, `(index, distance)` sorted by distance then index.
    pub fn within_radius(&self, p: DVec3, radius: f64) -> Vec<(u32, f64)> {
        if radius.is_nan() || radius < 0.0 || !p.is_finite() {
            return Vec::new();
        }
        let mut r2 = radius * radius;
        let mut found: Vec<(u64, u32)> = Vec::new();
        self.visit_with_bound(p, &mut r2, |d2, index, bound| {
            if d2 <= *bound {
                found.push((d2.to_bits(), index));
            }
        });
        found.sort_unstable();
        found
            .into_iter()
            .map(|(bits, i)| (i, f64::from_bits(bits).sqrt()))
            .collect()
    }

    /// [`KdTree::nearest`] for every point of `queries`, in parallel (result `i` for `queries[i]`).
    pub fn nearest_batch(&self, queries: &[DVec3]) -> Vec<Option<(u32, f64)>> {
        queries
            .par_iter()
            .with_min_len(256)
            .map(|&p| self.nearest(p))
            .collect()
    }

    /// Nearest `(index, d²)` with `d² ≤ bound`, ties to the lowest index.
    fn nearest_squared(&self, p: DVec3, bound: f64) -> Option<(u32, f64)> {
        if self.is_empty() || !p.is_finite() {
            return None;
        }
        let mut best: Option<(u32, f64)> = None;
        let mut current = bound;
        self.visit_with_bound(p, &mut current, |d2, index, bound| {
            let better = match best {
                None => d2 <= *bound,
                Some((i, b)) => d2 < b || (d2 == b && index < i),
            };
            if better {
                best = Some((index, d2));
                *bound = d2;
            }
        });
        best
    }

    /// Calls `f(d², index, &mut bound)` for every point whose cell is within the bound that `f`
    /// maintains (initially unbounded).
    fn visit(&self, p: DVec3, f: impl FnMut(f64, u32, &mut f64)) {
        let mut bound = f64::INFINITY;
        self.visit_with_bound(p, &mut bound, f);
    }

    fn visit_with_bound(&self, p: DVec3, bound: &mut f64, mut f: impl FnMut(f64, u32, &mut f64)) {
        if self.nodes.is_empty() {
            return;
        }
        let mut stack: Vec<(u32, f64)> = Vec::with_capacity(64);
        let mut node = 0u32;
        loop {
            match self.nodes[node as usize] {
                KdNode::Leaf { start, count } => {
                    for &(q, index) in &self.points[start as usize..(start + count) as usize] {
                        f(p.distance_squared(q), index, bound);
                    }
                }
                KdNode::Inner { axis, split, right } => {
                    let diff = p[axis as usize] - split;
                    let (near, far) = if diff <= 0.0 {
                        (node + 1, right)
                    } else {
                        (right, node + 1)
                    };
                    stack.push((far, diff * diff));
                    node = near;
                    continue;
                }
            }
            loop {
                let Some((next, d2)) = stack.pop() else {
                    return;
                };
                // Non-strict: points exactly at the bound may still win a tie by index.
                if d2 <= *bound {
                    node = next;
                    break;
                }
            }
        }
    }
}

/// Appends the subtree over `items` (in place reordered to leaf order; `offset` is the position of
/// `items[0]` in the full leaf order) to `nodes`.
fn build(nodes: &mut Vec<KdNode>, items: &mut [(DVec3, u32)], offset: usize) {
    if items.len() <= MAX_LEAF {
        nodes.push(KdNode::Leaf {
            start: offset as u32,
            count: items.len() as u32,
        });
        return;
    }
    let (lo, hi) = items.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), &(p, _)| (lo.min(p), hi.max(p)),
    );
    let extent = hi - lo;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| {
        a.0[axis].total_cmp(&b.0[axis]).then(a.1.cmp(&b.1))
    });
    let split = items[mid].0[axis];
    let index = nodes.len();
    nodes.push(KdNode::Leaf { start: 0, count: 0 });
    let (left, right) = items.split_at_mut(mid);
    build(nodes, left, offset);
    let right_index = nodes.len() as u32;
    build(nodes, right, offset + mid);
    nodes[index] = KdNode::Inner {
        axis: axis as u8,
        split,
        right: right_index,
    };
}
