//! Bounding-volume hierarchy over a mesh's triangles for exact closest-point queries.
//!
//! [`Bvh::new`] builds a binned-SAH binary hierarchy ([`super::bvh_build`]) and collapses it
//! into four-wide nodes (each node takes its children's children), each two 64-byte cache lines
//! holding the four children's boxes in f32 (rounded outwards and padded, so a box distance never
//! exceeds the true one) and their references; a query tests the four boxes in one pass. The
//! triangles' corners are copied in leaf order (f64) so that a leaf is one contiguous read, each
//! with its own f32 box, which a query tests before the exact distance. Four-wide nodes and
//! the leaf boxes are for speed only (figures: docs/benchmarks.md, `closest_point` and
//! `registration` benches).
//!
//! [`Bvh::refit`] follows a mesh whose vertices moved (same faces): it keeps the tree and
//! recomputes the triangles and every box bottom-up with the same rounding and padding, which is
//! O(#F) instead of a SAH build; it rebuilds when the face set changed or the refitted boxes'
//! total area grew past [`REFIT_MAX_COST_RATIO`] times that of the build. The root's subtrees
//! (contiguous in the depth-first node order) are refitted in parallel.
//!
//! Queries ([`Bvh::closest_point`], [`Bvh::closest_point_within`], batched
//! [`Bvh::closest_points`]) visit a node's children nearest first: the leaves are tested at once,
//! the nearest inner child is descended into and the farther ones wait on a stack with their box
//! distances; every box farther than the best triangle so far is pruned. The answer is exact
//! and independent of the tree: the minimum of `(distance², triangle index)` over all triangles,
//! i.e. among equally close triangles the lowest index wins. Batches are sorted along a Morton
//! curve and each query is seeded with the previous query's triangle, which only tightens the
//! initial bound and so does not change any result.

use super::bvh_build::{self, MAX_LEAF};
use super::morton::par_map_along_morton_with;
use super::triangle::{closest_point_on_triangle_flagged, is_collinear};
use crate::mesh::{Aabb, TriMesh};
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// Marks a child reference as a leaf (`start | LEAF_BIT`, count in `counts`).
pub(super) const LEAF_BIT: u32 = 1 << 31;
/// Most levels of the builder's binary tree (the builder bounds its depth below this).
pub(super) const MAX_DEPTH: usize = 72;
/// Traversal stack depth of the four-wide tree: at most three pushes per level, and a level
/// per two binary levels.
const STACK_SIZE: usize = 3 * (MAX_DEPTH / 2 + 1);

/// A node of `W` children: their boxes (structure-of-arrays, f32) and references. The builder
/// makes a binary tree ([`BinaryNode`]), which [`super::bvh_build::widen`] collapses into the
/// four-wide tree the queries traverse ([`WideNode`]: two cache lines, the four box distances
/// in one vector pass).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
pub(super) struct Node<const W: usize> {
    pub(super) min_x: [f32; W],
    pub(super) min_y: [f32; W],
    pub(super) min_z: [f32; W],
    pub(super) max_x: [f32; W],
    pub(super) max_y: [f32; W],
    pub(super) max_z: [f32; W],
    /// Inner node index, or `leaf start | LEAF_BIT`.
    pub(super) children: [u32; W],
    /// Leaf triangle count (0 for inner nodes and for an empty leaf).
    pub(super) counts: [u32; W],
}

/// The builder's two-wide node.
pub(super) type BinaryNode = Node<2>;
/// The queried four-wide node.
pub(super) type WideNode = Node<4>;

impl<const W: usize> Node<W> {
    /// Empty leaves only (boxes at infinity).
    pub(super) const EMPTY: Self = Node {
        min_x: [f32::INFINITY; W],
        min_y: [f32::INFINITY; W],
        min_z: [f32::INFINITY; W],
        max_x: [f32::NEG_INFINITY; W],
        max_y: [f32::NEG_INFINITY; W],
        max_z: [f32::NEG_INFINITY; W],
        children: [LEAF_BIT; W],
        counts: [0; W],
    };

    /// Stores child `slot`: reference `(child, count)` and its f64 box, rounded outwards to f32
    /// and padded by `margin`.
    pub(super) fn set_child(&mut self, slot: usize, (child, count): (u32, u32), b: Aabb, m: f64) {
        self.children[slot] = child;
        self.counts[slot] = count;
        let lo = (b.min - DVec3::splat(m)).to_array().map(round_down);
        let hi = (b.max + DVec3::splat(m)).to_array().map(round_up);
        [self.min_x[slot], self.min_y[slot], self.min_z[slot]] = lo;
        [self.max_x[slot], self.max_y[slot], self.max_z[slot]] = hi;
    }

    /// Copies child `from` of `other` (box and reference) into slot `slot`.
    pub(super) fn copy_child<const V: usize>(&mut self, slot: usize, other: &Node<V>, from: usize) {
        self.children[slot] = other.children[from];
        self.counts[slot] = other.counts[from];
        self.min_x[slot] = other.min_x[from];
        self.min_y[slot] = other.min_y[from];
        self.min_z[slot] = other.min_z[from];
        self.max_x[slot] = other.max_x[from];
        self.max_y[slot] = other.max_y[from];
        self.max_z[slot] = other.max_z[from];
    }

    /// Whether child `slot` is an inner node.
    pub(super) fn is_inner(&self, slot: usize) -> bool {
        self.children[slot] & LEAF_BIT == 0
    }

    /// The node of a subtree built with its root at 0, moved to start at index `base`.
    pub(super) fn relocated(mut self, base: u32) -> Self {
        for child in &mut self.children {
            if *child & LEAF_BIT == 0 {
                *child += base;
            }
        }
        self
    }

    /// Squared distances from `q` to all children's boxes (a lower bound of the true ones;
    /// infinite for an empty slot).
    #[inline(always)]
    fn child_distances(&self, q: Vec3) -> [f32; W] {
        let mut d = [0.0f32; W];
        for (s, d) in d.iter_mut().enumerate() {
            let dx = (self.min_x[s] - q.x).max(q.x - self.max_x[s]).max(0.0);
            let dy = (self.min_y[s] - q.y).max(q.y - self.max_y[s]).max(0.0);
            let dz = (self.min_z[s] - q.z).max(q.z - self.max_z[s]).max(0.0);
            *d = dx * dx + dy * dy + dz * dz;
        }
        d
    }
}

fn round_down(x: f64) -> f32 {
    let y = x as f32;
    if f64::from(y) > x {
        -next_up(-y)
    } else {
        y
    }
}

fn round_up(x: f64) -> f32 {
    let y = x as f32;
    if f64::from(y) < x {
        next_up(y)
    } else {
        y
    }
}

/// The next f32 above a finite `y` (`f32::next_up` needs Rust 1.86; the MSRV is 1.85).
fn next_up(y: f32) -> f32 {
    if y.is_nan() || y == f32::INFINITY {
        y
    } else if y == 0.0 {
        f32::from_bits(1)
    } else if y > 0.0 {
        f32::from_bits(y.to_bits() + 1)
    } else {
        f32::from_bits(y.to_bits() - 1)
    }
}

/// A triangle in leaf order: corners, original index, collinearity flag, and its own box (f32,
/// rounded outwards and padded like the child boxes; [`LeafTriangle::set_box`]), which a query
/// tests before the exact distance.
#[derive(Clone, Copy, Debug)]
struct LeafTriangle {
    a: DVec3,
    b: DVec3,
    c: DVec3,
    index: u32,
    is_collinear: bool,
    lo: [f32; 3],
    hi: [f32; 3],
}

impl LeafTriangle {
    /// Sets the box from the corners, rounded outwards to f32 and padded by `margin`.
    fn set_box(&mut self, margin: f64) {
        let pad = DVec3::splat(margin);
        self.lo = (self.a.min(self.b).min(self.c) - pad)
            .to_array()
            .map(round_down);
        self.hi = (self.a.max(self.b).max(self.c) + pad)
            .to_array()
            .map(round_up);
    }

    /// Squared distance from `q` to the box (a lower bound of the true one).
    #[inline(always)]
    fn box_distance_squared(&self, q: Vec3) -> f32 {
        let dx = (self.lo[0] - q.x).max(q.x - self.hi[0]).max(0.0);
        let dy = (self.lo[1] - q.y).max(q.y - self.hi[1]).max(0.0);
        let dz = (self.lo[2] - q.z).max(q.z - self.hi[2]).max(0.0);
        dx * dx + dy * dy + dz * dz
    }
}

/// The closest surface point to a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestHit {
    /// The closest point on the mesh.
    pub point: DVec3,
    /// Index of the triangle it lies on (into `TriMesh::faces`).
    pub triangle: u32,
    /// `[u, v, w]` with `point = u·a + v·b + w·c` for that face's corners `[a, b, c]`.
    pub barycentric: [f64; 3],
    /// Euclidean distance from the query to `point`.
    pub distance: f64,
}

/// The best candidate of a running query: squared distance, leaf slot, point, barycentrics.
#[derive(Clone, Copy)]
struct Best {
    distance_squared: f64,
    slot: u32,
    index: u32,
    point: DVec3,
    barycentric: [f64; 3],
}

/// Bounding-volume hierarchy over the `#F` triangles of a [`TriMesh`] for closest-point queries.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<WideNode>,
    triangles: Vec<LeafTriangle>,
    /// `#F` of the mesh it was built from (faces with non-finite corners included).
    face_count: usize,
    /// [`box_cost`] of the tree as last built.
    built_cost: f64,
}

/// What [`Bvh::refit`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refit {
    /// The tree was kept and its boxes recomputed for the new positions.
    Refitted,
    /// The hierarchy was built anew ([`Bvh::new`]): the face count or the set of faces with
    /// finite corners changed, or the refitted boxes grew beyond [`REFIT_MAX_COST_RATIO`].
    Rebuilt,
}

/// A refitted tree whose box cost (the summed surface areas of its child boxes) exceeds this
/// multiple of its cost at build is rebuilt (its boxes overlap so much that queries slow down).
pub const REFIT_MAX_COST_RATIO: f64 = 1.5;

/// Sum of the half surface areas of all non-empty child boxes: proportional to the expected
/// number of boxes a query near the surface visits (the SAH cost without the triangle term).
fn box_cost(nodes: &[WideNode]) -> f64 {
    let mut cost = 0.0;
    for n in nodes {
        for s in 0..4 {
            let e = [
                n.max_x[s] - n.min_x[s],
                n.max_y[s] - n.min_y[s],
                n.max_z[s] - n.min_z[s],
            ]
            .map(f64::from);
            if e.iter().all(|x| *x >= 0.0) {
                cost += e[0] * e[1] + e[1] * e[2] + e[2] * e[0];
            }
        }
    }
    cost
}

/// The f32 box padding for a mesh whose largest absolute coordinate is `magnitude`: f32 query
/// rounding moves a query by ≤ 2⁻²⁴·|p|, and a pad of 2⁻²⁰ times the largest coordinate covers
/// that (and the f32 subtraction) for every query near the mesh; for far queries the relative
/// slack of `prune_bound` does.
fn box_margin(magnitude: f64) -> f64 {
    magnitude * 2f64.powi(-20)
}

/// Recomputes the child boxes of `node` (rounded outwards and padded by `margin`, as the build
/// does) from its leaves' triangles and its inner children's bounds `inner_bound(child)`;
/// returns the node's bound.
fn refit_node(
    node: &mut WideNode,
    triangles: &[LeafTriangle],
    inner_bound: impl Fn(usize) -> Aabb,
    margin: f64,
) -> Aabb {
    let mut total = Aabb::EMPTY;
    for slot in 0..4 {
        let (child, count) = (node.children[slot], node.counts[slot]);
        let b = if child & LEAF_BIT != 0 {
            let start = (child & !LEAF_BIT) as usize;
            triangles[start..start + count as usize]
                .iter()
                .fold(Aabb::EMPTY, |b, t| {
                    b.including(t.a).including(t.b).including(t.c)
                })
        } else {
            inner_bound(child as usize)
        };
        node.set_child(slot, (child, count), b, margin);
        total = total.union(b);
    }
    total
}

/// Refits the subtree stored at `base..base + nodes.len()` (depth first) bottom-up;
/// `bounds[i]` becomes the bound of node `base + i`.
fn refit_subtree(
    nodes: &mut [WideNode],
    bounds: &mut [Aabb],
    base: usize,
    triangles: &[LeafTriangle],
    margin: f64,
) {
    for i in (0..nodes.len()).rev() {
        let bound = refit_node(
            &mut nodes[i],
            triangles,
            |child| bounds[child - base],
            margin,
        );
        bounds[i] = bound;
    }
}

/// Triangle `index` of `mesh` (its box not set yet: [`LeafTriangle::set_box`]).
fn leaf_triangle(mesh: &TriMesh, index: u32) -> LeafTriangle {
    let [a, b, c] = mesh.triangle(index as usize);
    LeafTriangle {
        a,
        b,
        c,
        index,
        is_collinear: is_collinear(a, b, c),
        lo: [f32::INFINITY; 3],
        hi: [f32::NEG_INFINITY; 3],
    }
}

impl Bvh {
    /// Builds the hierarchy over `mesh.faces` (a point cloud gives an empty hierarchy whose
    /// queries return `None`). Triangles with non-finite corners are left out.
    pub fn new(mesh: &TriMesh) -> Bvh {
        let mut kept: Vec<u32> = Vec::with_capacity(mesh.faces.len());
        let mut boxes: Vec<Aabb> = Vec::with_capacity(mesh.faces.len());
        let mut magnitude = 0.0f64;
        for f in 0..mesh.faces.len() {
            let corners = mesh.triangle(f);
            if corners.iter().all(|c| c.is_finite()) {
                let b = Aabb::from_points(&corners);
                magnitude = magnitude.max(b.min.abs().max(b.max.abs()).max_element());
                kept.push(f as u32);
                boxes.push(b);
            }
        }
        let margin = box_margin(magnitude);
        let built = bvh_build::build(&boxes, margin);
        let triangles = built
            .order
            .iter()
            .map(|&k| {
                let mut t = leaf_triangle(mesh, kept[k as usize]);
                t.set_box(margin);
                t
            })
            .collect();
        let nodes = bvh_build::widen(&built.nodes);
        Bvh {
            built_cost: box_cost(&nodes),
            nodes,
            triangles,
            face_count: mesh.faces.len(),
        }
    }

    /// Moves the hierarchy to the current positions of `mesh`, which has the faces it was built
    /// from (same order) with moved vertices: the tree is kept, the triangles are re-read and
    /// every box is recomputed bottom-up, rounded outwards and padded exactly as by
    /// [`Bvh::new`], so queries stay exact — the same answers as a fresh build, only the tree
    /// (and so the query time) differs. Falls back to a fresh build when the refit cannot keep
    /// the tree ([`Refit::Rebuilt`]). O(#F), no allocation besides one box per node.
    pub fn refit(&mut self, mesh: &TriMesh) -> Refit {
        if mesh.faces.len() != self.face_count || !self.refit_boxes(mesh) {
            *self = Bvh::new(mesh);
            return Refit::Rebuilt;
        }
        if box_cost(&self.nodes) > REFIT_MAX_COST_RATIO * self.built_cost {
            *self = Bvh::new(mesh);
            return Refit::Rebuilt;
        }
        Refit::Refitted
    }

    /// The refit of [`Bvh::refit`]; `false` (hierarchy left inconsistent, to be rebuilt) when
    /// the set of faces with finite corners changed.
    fn refit_boxes(&mut self, mesh: &TriMesh) -> bool {
        // (all corners finite, largest coordinate magnitude); the maximum does not depend on
        // the order of the reduction.
        let (is_finite, magnitude) = self
            .triangles
            .par_iter_mut()
            .with_min_len(4096)
            .map(|t| {
                *t = leaf_triangle(mesh, t.index);
                let is_finite = t.a.is_finite() && t.b.is_finite() && t.c.is_finite();
                (
                    is_finite,
                    t.a.abs().max(t.b.abs()).max(t.c.abs()).max_element(),
                )
            })
            .reduce(|| (true, 0.0f64), |a, b| (a.0 && b.0, a.1.max(b.1)));
        if !is_finite {
            return false;
        }
        // The kept triangles are distinct and finite: the set is unchanged when no left-out face
        // became finite.
        if self.triangles.len() < self.face_count {
            let finite = (0..mesh.faces.len())
                .filter(|&f| mesh.triangle(f).iter().all(|c| c.is_finite()))
                .count();
            if finite != self.triangles.len() {
                return false;
            }
        }
        let margin = box_margin(magnitude);
        self.triangles
            .par_iter_mut()
            .with_min_len(4096)
            .for_each(|t| t.set_box(margin));
        // The tree is stored depth first (children after their parent), so the subtree of each
        // inner child of the root is the range from that child to the next one (or the end):
        // the subtrees are refitted in parallel, each bottom-up, then the root.
        let len = self.nodes.len();
        let mut bounds = vec![Aabb::EMPTY; len];
        let root = self.nodes[0];
        let mut starts: Vec<usize> = (0..4)
            .filter(|&s| root.is_inner(s))
            .map(|s| root.children[s] as usize)
            .collect();
        starts.sort_unstable();
        let triangles = &self.triangles;
        let mut nodes = &mut self.nodes[1..];
        let mut node_bounds = &mut bounds[1..];
        let mut subtrees = Vec::with_capacity(starts.len());
        let mut at = 1;
        for (k, &start) in starts.iter().enumerate() {
            let end = starts.get(k + 1).copied().unwrap_or(len);
            debug_assert_eq!(start, at, "depth-first layout");
            let (own, after) = std::mem::take(&mut nodes).split_at_mut(end - start);
            let (own_bounds, after_bounds) =
                std::mem::take(&mut node_bounds).split_at_mut(end - start);
            subtrees.push((start, own, own_bounds));
            (nodes, node_bounds, at) = (after, after_bounds, end);
        }
        debug_assert_eq!(at, len, "the root's subtrees cover the tree");
        subtrees.into_par_iter().for_each(|(base, nodes, bounds)| {
            refit_subtree(nodes, bounds, base, triangles, margin);
        });
        let mut root = self.nodes[0];
        refit_node(&mut root, triangles, |child| bounds[child], margin);
        self.nodes[0] = root;
        true
    }

    /// Number of triangles in the hierarchy (faces with non-finite corners are not counted).
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The closest point of the mesh to `p`; `None` only for an empty mesh (or a non-finite `p`).
    pub fn closest_point(&self, p: DVec3) -> Option<ClosestHit> {
        self.query(p, f64::INFINITY, None).map(|b| self.hit(p, b))
    }

    /// The closest point of the mesh to `p` if it is at most `max_distance` away (inclusive:
    /// `hit.distance <= max_distance`), else `None`.
    pub fn closest_point_within(&self, p: DVec3, max_distance: f64) -> Option<ClosestHit> {
        let bound = squared_search_bound(max_distance)?;
        self.query(p, bound, None)
            .map(|b| self.hit(p, b))
            .filter(|hit| hit.distance <= max_distance)
    }

    /// [`Bvh::closest_point`] (or [`Bvh::closest_point_within`] when `max_distance` is given) for
    /// every point of `points`, in parallel. Result `i` belongs to `points[i]` and is identical to
    /// the single-query answer, whatever the thread count.
    pub fn closest_points(
        &self,
        points: &[DVec3],
        max_distance: Option<f64>,
    ) -> Vec<Option<ClosestHit>> {
        let (bound, max_distance) = match max_distance {
            Some(r) => match squared_search_bound(r) {
                Some(bound) => (bound, r),
                None => return vec![None; points.len()],
            },
            None => (f64::INFINITY, f64::INFINITY),
        };
        par_map_along_morton_with(points, |seed: &mut Option<u32>, i| {
            let p = points[i];
            let best = self.query(p, bound, *seed);
            *seed = best.map(|b| b.slot).or(*seed);
            let hit = best.map(|b| self.hit(p, b));
            hit.filter(|hit| hit.distance <= max_distance)
        })
    }

    fn hit(&self, p: DVec3, best: Best) -> ClosestHit {
        ClosestHit {
            point: best.point,
            triangle: best.index,
            barycentric: best.barycentric,
            distance: p.distance(best.point),
        }
    }

    /// Tests leaf slot `slot` against the running best (lexicographic `(d², index)`, accepting
    /// `d² = bound` while nothing has been found so that `max_distance` is inclusive); `q` is
    /// `p` in f32, for the triangle's box.
    #[inline(always)]
    fn test_triangle(
        &self,
        p: DVec3,
        q: Vec3,
        slot: u32,
        best: &mut Option<Best>,
        bound: &mut f64,
    ) {
        let t = &self.triangles[slot as usize];
        if t.box_distance_squared(q) > prune_bound(*bound) {
            return;
        }
        let (point, barycentric) =
            closest_point_on_triangle_flagged(p, t.a, t.b, t.c, t.is_collinear);
        let d2 = p.distance_squared(point);
        let better = match best {
            None => d2 <= *bound,
            Some(b) => d2 < b.distance_squared || (d2 == b.distance_squared && t.index < b.index),
        };
        if better {
            *bound = d2;
            *best = Some(Best {
                distance_squared: d2,
                slot,
                index: t.index,
                point,
                barycentric,
            });
        }
    }

    /// Exact closest triangle within `bound` (squared), optionally testing leaf slot `seed` first.
    fn query(&self, p: DVec3, mut bound: f64, seed: Option<u32>) -> Option<Best> {
        if self.triangles.is_empty() || !p.is_finite() {
            return None;
        }
        let mut best = None;
        let q = p.as_vec3();
        if let Some(slot) = seed {
            self.test_triangle(p, q, slot, &mut best, &mut bound);
        }
        let mut stack = [(0u32, 0.0f32); STACK_SIZE];
        let mut top = 0usize;
        let mut node = 0u32;
        loop {
            let n = &self.nodes[node as usize];
            let d = n.child_distances(q);
            // The children nearest first (an insertion sort of four; empty slots are infinitely
            // far and come last).
            let mut order = [0usize, 1, 2, 3];
            for i in 1..4 {
                let mut j = i;
                while j > 0 && d[order[j]] < d[order[j - 1]] {
                    order.swap(j, j - 1);
                    j -= 1;
                }
            }
            // Leaves are tested at once (tightening the bound); the nearest inner child is
            // descended into, the farther ones are pushed farthest first.
            let mut next = None;
            let mut later = [0usize; 3];
            let mut later_count = 0;
            for &s in &order {
                if d[s] > prune_bound(bound) {
                    break;
                }
                let child = n.children[s];
                if child & LEAF_BIT != 0 {
                    let start = child & !LEAF_BIT;
                    for slot in start..start + n.counts[s] {
                        self.test_triangle(p, q, slot, &mut best, &mut bound);
                    }
                } else if next.is_none() {
                    next = Some(child);
                } else {
                    later[later_count] = s;
                    later_count += 1;
                }
            }
            for &s in later[..later_count].iter().rev() {
                stack[top] = (n.children[s], d[s]);
                top += 1;
            }
            if let Some(child) = next {
                node = child;
                continue;
            }
            // Pop the nearest remaining candidate that can still beat the best.
            loop {
                if top == 0 {
                    return best;
                }
                top -= 1;
                let (child, d) = stack[top];
                if d <= prune_bound(bound) {
                    node = child;
                    break;
                }
            }
        }
    }
}

/// The squared search bound for `max_distance`, rounded up a few ulps so that every triangle whose
/// computed distance is ≤ `max_distance` is found (the caller filters by distance); `None` for a
/// negative or NaN `max_distance`.
fn squared_search_bound(max_distance: f64) -> Option<f64> {
    (max_distance >= 0.0).then_some((max_distance * max_distance) * (1.0 + 8.0 * f64::EPSILON))
}

/// The f32 pruning threshold for a squared distance bound: a box is skipped only when its f32
/// distance exceeds the bound with a relative slack of 1e-5 (covering f32 rounding).
#[inline(always)]
fn prune_bound(bound: f64) -> f32 {
    (bound * (1.0 + 1e-5)) as f32
}

const _: () = assert!(MAX_LEAF < LEAF_BIT as usize);

#[cfg(test)]
mod tests;
