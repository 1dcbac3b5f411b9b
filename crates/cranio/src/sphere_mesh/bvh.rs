//! A bounding-volume hierarchy over sphere-swept primitives (wedges, spheres, plain triangles).
//!
//! Each primitive is given by the axis-aligned box of its skeleton and its largest radius; a node
//! stores the union box and the largest radius below it, so `‖x − box‖ − max_radius` is a lower
//! bound of the signed distance from `x` to everything in the node (every skeleton point is in the
//! box, every radius ≤ max_radius). A node also stores the union of its primitives' boxes each
//! grown by its own radius, which holds every primitive's volume: outside it, the distance to it
//! is a (much tighter) lower bound, since a sphere-swept primitive's signed distance is the
//! Euclidean distance to its volume there. Queries are depth-first, nearer child first, pruned by that
//! bound against the best distance so far (and by a caller's cutoff). The same tree answers ray
//! casts (slab test on the boxes) for primitives without radius.

use crate::mesh::Aabb;
use glam::DVec3;

const LEAF_SIZE: usize = 4;

#[derive(Clone, Copy, Debug)]
struct Node {
    min: DVec3,
    max: DVec3,
    max_radius: f64,
    /// Union of the primitives' skeleton boxes each grown by its own radius.
    grown_min: DVec3,
    grown_max: DVec3,
    /// Leaf: first slot in `order`; inner: index of the right child (the left one is next).
    first: u32,
    /// Leaf: primitive count (> 0); inner: 0.
    count: u32,
}

impl Node {
    #[inline]
    fn lower_bound(&self, x: DVec3) -> f64 {
        let d = (self.min - x).max(x - self.max).max(DVec3::ZERO);
        let bound = d.length() - self.max_radius;
        let outside = (self.grown_min - x)
            .max(x - self.grown_max)
            .max(DVec3::ZERO);
        if outside != DVec3::ZERO {
            // Outside every primitive: the distance to the grown box bounds each one's distance.
            return bound.max(outside.length());
        }
        bound
    }

    /// Entry parameter of the ray `o + t·d` (`inv = 1/d`) into the box, if it enters before `t_max`.
    #[inline]
    fn ray_entry(&self, origin: DVec3, inverse: DVec3, t_max: f64) -> Option<f64> {
        let t1 = (self.min - origin) * inverse;
        let t2 = (self.max - origin) * inverse;
        let near = t1.min(t2).max_element().max(0.0);
        let far = t1.max(t2).min_element().min(t_max);
        (near <= far).then_some(near)
    }
}

/// The hierarchy: nodes plus the primitive order of its leaves.
#[derive(Clone, Debug, Default)]
pub(crate) struct SphereBvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

impl SphereBvh {
    /// Builds over `#P` primitives given as (skeleton box, largest radius); median splits on the
    /// longest axis of the box centres (deterministic).
    pub(crate) fn new(primitives: &[(Aabb, f64)]) -> Self {
        let mut bvh = Self {
            nodes: Vec::with_capacity(2 * primitives.len() / LEAF_SIZE + 1),
            order: (0..primitives.len() as u32).collect(),
        };
        if !primitives.is_empty() {
            let mut order = std::mem::take(&mut bvh.order);
            bvh.build(primitives, &mut order, 0);
            bvh.order = order;
        }
        bvh
    }

    fn build(&mut self, primitives: &[(Aabb, f64)], slots: &mut [u32], offset: usize) -> usize {
        let mut bounds = Aabb::EMPTY;
        let mut centres = Aabb::EMPTY;
        let mut max_radius = 0.0f64;
        let mut grown = Aabb::EMPTY;
        for &p in slots.iter() {
            let (b, r) = primitives[p as usize];
            bounds = bounds.union(b);
            grown = grown.union(b.expanded(r));
            centres = centres.including(b.center());
            max_radius = max_radius.max(r);
        }
        let index = self.nodes.len();
        self.nodes.push(Node {
            min: bounds.min,
            max: bounds.max,
            max_radius,
            grown_min: grown.min,
            grown_max: grown.max,
            first: offset as u32,
            count: slots.len() as u32,
        });
        if slots.len() <= LEAF_SIZE {
            return index;
        }
        let extent = centres.extent();
        let axis = if extent.x >= extent.y && extent.x >= extent.z {
            0
        } else if extent.y >= extent.z {
            1
        } else {
            2
        };
        let mid = slots.len() / 2;
        slots.select_nth_unstable_by(mid, |&a, &b| {
            let ca = primitives[a as usize].0.center()[axis];
            let cb = primitives[b as usize].0.center()[axis];
            ca.total_cmp(&cb).then(a.cmp(&b))
        });
        let (left, right) = slots.split_at_mut(mid);
        self.build(primitives, left, offset);
        let right_index = self.build(primitives, right, offset + mid);
        self.nodes[index].first = right_index as u32;
        self.nodes[index].count = 0;
        index
    }

    /// The smallest `distance(p)` over primitives `p` whose node bound is below both the best so
    /// far and `cutoff`: `(distance, primitive)`, or `None` when every primitive is provably at
    /// `≥ cutoff`. `distance(p, best)` may return `None` to skip `p` (e.g. by its own bound).
    /// The search stops early once the best is `< stop_below` (any value below it will do).
    pub(crate) fn nearest(
        &self,
        x: DVec3,
        cutoff: f64,
        stop_below: f64,
        mut distance: impl FnMut(u32, f64) -> Option<f64>,
    ) -> Option<(f64, u32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let mut best = cutoff;
        let mut best_primitive = None;
        let mut stack: Vec<(u32, f64)> = Vec::with_capacity(64);
        stack.push((0, self.nodes[0].lower_bound(x)));
        while let Some((index, bound)) = stack.pop() {
            if bound >= best {
                continue;
            }
            let node = &self.nodes[index as usize];
            if node.count > 0 {
                let range = node.first as usize..(node.first + node.count) as usize;
                for &p in &self.order[range] {
                    if let Some(d) = distance(p, best) {
                        if d < best {
                            best = d;
                            best_primitive = Some(p);
                        }
                    }
                }
                if best < stop_below {
                    break;
                }
                continue;
            }
            let (left, right) = (index + 1, node.first);
            let bl = self.nodes[left as usize].lower_bound(x);
            let br = self.nodes[right as usize].lower_bound(x);
            // Push the farther child first so the nearer one is searched first.
            if bl <= br {
                stack.push((right, br));
                stack.push((left, bl));
            } else {
                stack.push((left, bl));
                stack.push((right, br));
            }
        }
        best_primitive.map(|p| (best, p))
    }

    /// The first hit `t ∈ (0, t_max]` of the ray `origin + t·direction` among primitives, where
    /// `hit(p, t_best)` returns the ray parameter of primitive `p`'s hit (if any).
    pub(crate) fn ray_first(
        &self,
        origin: DVec3,
        direction: DVec3,
        t_max: f64,
        mut hit: impl FnMut(u32) -> Option<f64>,
    ) -> Option<(f64, u32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let inverse = DVec3::ONE / direction;
        let mut best = t_max;
        let mut best_primitive = None;
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(index) = stack.pop() {
            let node = &self.nodes[index as usize];
            if node.ray_entry(origin, inverse, best).is_none() {
                continue;
            }
            if node.count > 0 {
                let range = node.first as usize..(node.first + node.count) as usize;
                for &p in &self.order[range] {
                    if let Some(t) = hit(p) {
                        if t > 0.0 && t < best {
                            best = t;
                            best_primitive = Some(p);
                        }
                    }
                }
            } else {
                stack.push(node.first);
                stack.push(index + 1);
            }
        }
        best_primitive.map(|p| (best, p))
    }
}

/// Möller–Trumbore: the parameter `t` where the ray `origin + t·direction` crosses triangle
/// `abc` (either side, edges included up to a relative tolerance of 1e-9), if it does.
#[inline]
pub(crate) fn ray_triangle(origin: DVec3, direction: DVec3, [a, b, c]: [DVec3; 3]) -> Option<f64> {
    let (e1, e2) = (b - a, c - a);
    let p = direction.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-300 {
        return None;
    }
    let inverse = 1.0 / det;
    let s = origin - a;
    let u = s.dot(p) * inverse;
    // A small tolerance so that rays through an edge or a vertex are not lost between faces.
    const SLACK: f64 = 1e-9;
    if !(-SLACK..=1.0 + SLACK).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = direction.dot(q) * inverse;
    if v < -SLACK || u + v > 1.0 + SLACK {
        return None;
    }
    Some(e2.dot(q) * inverse)
}
