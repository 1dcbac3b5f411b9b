//! Plane sections of a triangle mesh, with every point on the section kept as a surface point
//! (triangle + barycentric coordinates), and the profile queries the landmark rules use.
//!
//! A section is the set of segments where the plane cuts the triangles (a vertex exactly on the
//! plane counts as on its positive side, so no segment degenerates). Segments that share a cut
//! mesh edge are connected; [`Section::components`] labels the connected curves.

use super::SurfacePoint;
use crate::mesh::TriMesh;
use glam::DVec3;
use std::collections::HashMap;

/// One segment of a section: both ends inside `triangle`.
#[derive(Clone, Copy, Debug)]
pub struct Segment {
    pub triangle: u32,
    /// The ends' barycentric coordinates in `triangle`.
    pub barycentric: [[f64; 3]; 2],
    /// The ends' positions.
    pub ends: [DVec3; 2],
    /// Indices of the ends' cut edges (shared by the segments meeting there).
    pub edges: [u32; 2],
}

impl Segment {
    /// The point at parameter `t ∈ [0, 1]` from end 0 to end 1.
    pub fn point(&self, t: f64) -> SurfacePoint {
        let [b0, b1] = self.barycentric;
        SurfacePoint {
            triangle: self.triangle,
            barycentric: [0, 1, 2].map(|k| (1.0 - t) * b0[k] + t * b1[k]),
            position: self.ends[0].lerp(self.ends[1], t),
        }
    }
}

/// The section of a mesh by a plane.
#[derive(Clone, Debug, Default)]
pub struct Section {
    pub segments: Vec<Segment>,
    /// Per segment, the label of its connected curve.
    pub components: Vec<u32>,
}

/// The section of `mesh` by the plane through `origin` with normal `normal`.
pub fn plane_section(mesh: &TriMesh, origin: DVec3, normal: DVec3) -> Section {
    let side: Vec<f64> = mesh
        .positions
        .iter()
        .map(|&p| (p - origin).dot(normal))
        .collect();
    let mut edge_ids: HashMap<(u32, u32), u32> = HashMap::new();
    let mut segments = Vec::new();
    for (f, face) in mesh.faces.iter().enumerate() {
        let mut ends = Vec::with_capacity(2);
        for k in 0..3 {
            let (a, b) = (face[k], face[(k + 1) % 3]);
            let (da, db) = (side[a as usize], side[b as usize]);
            if (da >= 0.0) == (db >= 0.0) {
                continue;
            }
            let t = da / (da - db);
            let mut barycentric = [0.0; 3];
            barycentric[k] = 1.0 - t;
            barycentric[(k + 1) % 3] = t;
            let position = mesh.positions[a as usize].lerp(mesh.positions[b as usize], t);
            let key = (a.min(b), a.max(b));
            let next = edge_ids.len() as u32;
            let edge = *edge_ids.entry(key).or_insert(next);
            ends.push((barycentric, position, edge));
        }
        if let [(b0, p0, e0), (b1, p1, e1)] = ends[..] {
            segments.push(Segment {
                triangle: f as u32,
                barycentric: [b0, b1],
                ends: [p0, p1],
                edges: [e0, e1],
            });
        }
    }
    let components = label_components(&segments, edge_ids.len());
    Section {
        segments,
        components,
    }
}

/// Union–find over the cut edges; a segment's label is its first edge's root.
fn label_components(segments: &[Segment], edge_count: usize) -> Vec<u32> {
    let mut parent: Vec<u32> = (0..edge_count as u32).collect();
    fn root(parent: &mut [u32], mut e: u32) -> u32 {
        while parent[e as usize] != e {
            let up = parent[parent[e as usize] as usize];
            parent[e as usize] = up;
            e = up;
        }
        e
    }
    for s in segments {
        let (a, b) = (root(&mut parent, s.edges[0]), root(&mut parent, s.edges[1]));
        if a != b {
            parent[a.max(b) as usize] = a.min(b);
        }
    }
    segments
        .iter()
        .map(|s| root(&mut parent, s.edges[0]))
        .collect()
}

impl Section {
    /// Every crossing of the line `{p : p·up = height}` (in the section plane) with the section.
    pub fn crossings(&self, up: DVec3, height: f64) -> Vec<(SurfacePoint, u32)> {
        let mut found = Vec::new();
        for (s, &label) in self.segments.iter().zip(&self.components) {
            let (h0, h1) = (s.ends[0].dot(up), s.ends[1].dot(up));
            if (h0 - height) * (h1 - height) > 0.0 || h0 == h1 {
                continue;
            }
            found.push((s.point((height - h0) / (h1 - h0)), label));
        }
        found
    }

    /// The crossing of the line `{p : p·up = height}` with the largest `p·forward` (only on
    /// the curve labelled `component` when given); `None` when the line misses.
    pub fn extreme_at_height(
        &self,
        up: DVec3,
        height: f64,
        forward: DVec3,
        component: Option<u32>,
    ) -> Option<SurfacePoint> {
        self.crossings(up, height)
            .into_iter()
            .filter(|(_, label)| component.is_none_or(|c| c == *label))
            .map(|(p, _)| p)
            .max_by(|a, b| a.position.dot(forward).total_cmp(&b.position.dot(forward)))
    }

    /// The segment end with the largest `p·direction` among those `keep` accepts; of the ends
    /// within `tie` of that largest value, the one nearest to their centroid (a flat extreme is
    /// placed at its middle).
    pub fn extreme_point(
        &self,
        direction: DVec3,
        tie: f64,
        keep: impl Fn(DVec3, u32) -> bool,
    ) -> Option<SurfacePoint> {
        let mut kept = Vec::new();
        for (s, &label) in self.segments.iter().zip(&self.components) {
            for end in 0..2 {
                if keep(s.ends[end], label) {
                    kept.push(s.point(end as f64));
                }
            }
        }
        let top = kept
            .iter()
            .map(|p| p.position.dot(direction))
            .fold(f64::NEG_INFINITY, f64::max);
        let near: Vec<SurfacePoint> = kept
            .into_iter()
            .filter(|p| p.position.dot(direction) >= top - tie)
            .collect();
        let centroid = near.iter().map(|p| p.position).sum::<DVec3>() / near.len().max(1) as f64;
        near.into_iter().min_by(|a, b| {
            a.position
                .distance_squared(centroid)
                .total_cmp(&b.position.distance_squared(centroid))
        })
    }
}

/// A profile: the section's extreme crossing along `forward` at heights `from, from + step, …`
/// up to `to` (either order), `None` where the line misses.
pub struct Profile {
    pub heights: Vec<f64>,
    pub points: Vec<Option<SurfacePoint>>,
    pub forward: DVec3,
}

impl Profile {
    pub fn new(section: &Section, up: DVec3, forward: DVec3, range: [f64; 2], step: f64) -> Self {
        let (lo, hi) = (range[0].min(range[1]), range[0].max(range[1]));
        let n = ((hi - lo) / step).floor() as usize + 1;
        let heights: Vec<f64> = (0..n).map(|i| lo + i as f64 * step).collect();
        let points = heights
            .iter()
            .map(|&h| section.extreme_at_height(up, h, forward, None))
            .collect();
        Profile {
            heights,
            points,
            forward,
        }
    }

    /// The profile's value (`p·forward`) at sample `i`.
    pub fn value(&self, i: usize) -> Option<f64> {
        self.points[i].map(|p| p.position.dot(self.forward))
    }

    /// Indices of the samples with heights in `[lo, hi]`.
    pub fn indices(&self, lo: f64, hi: f64) -> impl DoubleEndedIterator<Item = usize> + '_ {
        (0..self.heights.len()).filter(move |&i| self.heights[i] >= lo && self.heights[i] <= hi)
    }

    /// The sample in `[lo, hi]` with the largest `sign · value` (sign +1: most forward, −1: most
    /// backward). Among samples within `tie` of the extreme that are contiguous with it, the
    /// middle one (a flat extreme is placed at its middle, not at an end chosen by sampling).
    pub fn extreme(&self, lo: f64, hi: f64, sign: f64, tie: f64) -> Option<SurfacePoint> {
        self.extreme_where(lo, hi, sign, tie, |_| true)
    }

    /// [`Profile::extreme`] over the samples whose value `keep` accepts (the others count as
    /// misses).
    pub fn extreme_where(
        &self,
        lo: f64,
        hi: f64,
        sign: f64,
        tie: f64,
        keep: impl Fn(f64) -> bool,
    ) -> Option<SurfacePoint> {
        let kept = |i: usize| self.value(i).is_some_and(&keep);
        let candidates: Vec<usize> = self.indices(lo, hi).filter(|&i| kept(i)).collect();
        let score = |i: usize| sign * self.value(i).unwrap_or(f64::NAN);
        let best = *candidates
            .iter()
            .max_by(|&&a, &&b| score(a).total_cmp(&score(b)))?;
        let top = score(best);
        let within = |i: usize| kept(i) && score(i) >= top - tie;
        let (mut first, mut last) = (best, best);
        while first > 0 && self.heights[first - 1] >= lo && within(first - 1) {
            first -= 1;
        }
        while last + 1 < self.heights.len() && self.heights[last + 1] <= hi && within(last + 1) {
            last += 1;
        }
        self.points[(first + last) / 2]
    }

    /// The sample between heights `a` and `b` farthest behind the chord from the profile point
    /// at `a` to the one at `b` (the deepest point of a concavity), with `up` the height axis.
    pub fn deepest_below_chord(&self, a: f64, b: f64, up: DVec3) -> Option<SurfacePoint> {
        let at = |h: f64| {
            self.indices(h - 0.5, h + 0.5)
                .filter_map(|i| self.points[i])
                .min_by(|p, q| {
                    (p.position.dot(up) - h)
                        .abs()
                        .total_cmp(&(q.position.dot(up) - h).abs())
                })
        };
        let (pa, pb) = (at(a)?.position, at(b)?.position);
        let (ha, hb) = (pa.dot(up), pb.dot(up));
        let (fa, fb) = (pa.dot(self.forward), pb.dot(self.forward));
        let (lo, hi) = (ha.min(hb), ha.max(hb));
        let depth = |p: DVec3| {
            let t = (p.dot(up) - ha) / (hb - ha);
            fa + t * (fb - fa) - p.dot(self.forward)
        };
        self.indices(lo, hi)
            .filter_map(|i| self.points[i])
            .max_by(|p, q| depth(p.position).total_cmp(&depth(q.position)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::icosphere;

    /// The equator of a sphere: one closed curve, every point at the radius and on its triangle.
    #[test]
    fn the_section_of_a_sphere_is_one_circle_of_surface_points() {
        let sphere = icosphere(DVec3::ZERO, 10.0, 3);
        let section = plane_section(&sphere, DVec3::new(0.0, 0.0, 1.5), DVec3::Z);
        assert!(!section.segments.is_empty());
        let first = section.components[0];
        assert!(section.components.iter().all(|&c| c == first));
        let ring = (100.0f64 - 1.5 * 1.5).sqrt();
        for s in &section.segments {
            for t in [0.0, 0.5, 1.0] {
                let p = s.point(t);
                let [a, b, c] = sphere.triangle(p.triangle as usize);
                let from_barycentric =
                    p.barycentric[0] * a + p.barycentric[1] * b + p.barycentric[2] * c;
                assert!(from_barycentric.distance(p.position) < 1e-9);
                assert!((p.position.z - 1.5).abs() < 1e-9);
                // Chords of the icosphere's faces lie inside the sphere, within its sagitta.
                let r = p.position.truncate().length();
                assert!(r <= ring + 1e-9 && r > ring - 0.5, "{r}");
            }
        }
        // The most +x crossing at height y = 0 is near (ring, 0).
        let p = section
            .extreme_at_height(DVec3::Y, 0.0, DVec3::X, None)
            .unwrap();
        assert!((p.position.x - ring).abs() < 0.5 && p.position.y.abs() < 1e-9);
    }
}
