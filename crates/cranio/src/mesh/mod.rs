//! Indexed triangle meshes.
//!
//! [`TriMesh`] is the one mesh type of cranio: `#V` f64 positions (mm in the model frame), `#F`
//! triangles as `u32` vertex indices (counter-clockwise seen from outside, so normals point out),
//! and optional per-vertex RGB colours. A mesh without faces is a point cloud.
//!
//! Entry points:
//! - geometry: [`TriMesh::face_normals`], [`TriMesh::vertex_normals`], [`TriMesh::face_areas`],
//!   [`TriMesh::bounding_box`] ([`Aabb`]), [`TriMesh::transformed`];
//! - topology ([`topology`]): [`topology::connected_components`], [`topology::boundary_loops`],
//!   [`topology::edge_manifold_report`], [`topology::boundary_vertices`];
//! - cleaning ([`clean`]): [`clean::submesh`], [`clean::remove_unreferenced`],
//!   [`clean::weld`], [`clean::remove_degenerate_faces`];
//! - simplification ([`cluster`]): [`cluster::cluster_vertices`], a coarse mesh on a vertex subset.

pub mod clean;
pub mod cluster;
pub mod topology;

use glam::DVec3;

/// An axis-aligned bounding box. An empty box has `min > max`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: DVec3,
    pub max: DVec3,
}

impl Aabb {
    /// The empty box (the identity of [`Aabb::union`]).
    pub const EMPTY: Aabb = Aabb {
        min: DVec3::splat(f64::INFINITY),
        max: DVec3::splat(f64::NEG_INFINITY),
    };

    /// The smallest box holding all `points` ([`Aabb::EMPTY`] for none).
    pub fn from_points<'a>(points: impl IntoIterator<Item = &'a DVec3>) -> Self {
        points.into_iter().fold(Self::EMPTY, |b, &p| b.including(p))
    }

    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    pub fn including(self, p: DVec3) -> Self {
        Self {
            min: self.min.min(p),
            max: self.max.max(p),
        }
    }

    pub fn union(self, other: Self) -> Self {
        Self {
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }

    pub fn extent(&self) -> DVec3 {
        self.max - self.min
    }

    pub fn center(&self) -> DVec3 {
        0.5 * (self.min + self.max)
    }

    /// Length of the diagonal.
    pub fn diagonal(&self) -> f64 {
        self.extent().length()
    }

    /// Squared distance from `p` to the box (0 inside).
    pub fn distance_squared(&self, p: DVec3) -> f64 {
        let d = (self.min - p).max(p - self.max).max(DVec3::ZERO);
        d.length_squared()
    }

    /// The box grown by `margin` on every side.
    pub fn expanded(&self, margin: f64) -> Self {
        Self {
            min: self.min - DVec3::splat(margin),
            max: self.max + DVec3::splat(margin),
        }
    }
}

/// An indexed triangle mesh (or a point cloud when `faces` is empty).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// `#V` vertex positions.
    pub positions: Vec<DVec3>,
    /// `#F` triangles, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    /// Optional `#V` per-vertex RGB colours.
    pub colors: Option<Vec<[u8; 3]>>,
}

impl TriMesh {
    /// A mesh from positions and faces.
    ///
    /// # Panics
    /// If a face index is out of range (a programmer error; readers of user files check indices and
    /// return an error instead).
    #[track_caller]
    pub fn new(positions: Vec<DVec3>, faces: Vec<[u32; 3]>) -> Self {
        let n = positions.len();
        assert!(
            faces.iter().flatten().all(|&i| (i as usize) < n),
            "face index out of range for {n} vertices"
        );
        Self {
            positions,
            faces,
            colors: None,
        }
    }

    /// A point cloud (no faces).
    pub fn point_cloud(positions: Vec<DVec3>) -> Self {
        Self {
            positions,
            faces: Vec::new(),
            colors: None,
        }
    }

    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn face_count(&self) -> usize {
        self.faces.len()
    }

    pub fn is_point_cloud(&self) -> bool {
        self.faces.is_empty()
    }

    /// The three corner positions of face `f`.
    #[inline]
    pub fn triangle(&self, f: usize) -> [DVec3; 3] {
        let [a, b, c] = self.faces[f];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// `#F` unit face normals (zero for degenerate faces).
    pub fn face_normals(&self) -> Vec<DVec3> {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f);
                (b - a).cross(c - a).normalize_or_zero()
            })
            .collect()
    }

    /// `#F` face areas.
    pub fn face_areas(&self) -> Vec<f64> {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f);
                0.5 * (b - a).cross(c - a).length()
            })
            .collect()
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        self.face_areas().iter().sum()
    }

    /// `#V` unit vertex normals: the area-weighted mean of the incident face normals (zero for
    /// isolated vertices).
    pub fn vertex_normals(&self) -> Vec<DVec3> {
        let mut normals = vec![DVec3::ZERO; self.positions.len()];
        for (f, face) in self.faces.iter().enumerate() {
            let [a, b, c] = self.triangle(f);
            // The unnormalised cross product is twice the area times the unit normal.
            let n = (b - a).cross(c - a);
            for &v in face {
                normals[v as usize] += n;
            }
        }
        normals.iter_mut().for_each(|n| *n = n.normalize_or_zero());
        normals
    }

    /// Signed volume enclosed by the mesh (positive for a closed, outward-oriented surface).
    pub fn signed_volume(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Bounding box of all vertices.
    pub fn bounding_box(&self) -> Aabb {
        Aabb::from_points(&self.positions)
    }

    /// Mean of the vertex positions (zero for an empty mesh).
    pub fn centroid(&self) -> DVec3 {
        if self.positions.is_empty() {
            return DVec3::ZERO;
        }
        self.positions.iter().sum::<DVec3>() / self.positions.len() as f64
    }

    /// A copy with every vertex mapped by `f`; faces and colours are kept.
    pub fn map_positions(&self, f: impl Fn(DVec3) -> DVec3) -> Self {
        Self {
            positions: self.positions.iter().map(|&p| f(p)).collect(),
            faces: self.faces.clone(),
            colors: self.colors.clone(),
        }
    }

    /// Both meshes as one (`other`'s vertices after `self`'s, its faces renumbered); colours
    /// only if both have them.
    pub fn disjoint_union(&self, other: &Self) -> Self {
        let offset = self.vertex_count() as u32;
        let colors = match (&self.colors, &other.colors) {
            (Some(a), Some(b)) => Some(a.iter().chain(b).copied().collect()),
            _ => None,
        };
        Self {
            positions: self
                .positions
                .iter()
                .chain(&other.positions)
                .copied()
                .collect(),
            faces: (self.faces.iter().copied())
                .chain(other.faces.iter().map(|f| f.map(|v| v + offset)))
                .collect(),
            colors,
        }
    }

    /// A copy mapped by the affine transform `transform`. If its linear part has a negative
    /// determinant (a reflection), triangle orientation is flipped so normals keep pointing out.
    pub fn transformed(&self, transform: &glam::DAffine3) -> Self {
        let mut out = self.map_positions(|p| transform.transform_point3(p));
        if transform.matrix3.determinant() < 0.0 {
            out.flip_orientation();
        }
        out
    }

    /// Reverses the orientation of every triangle.
    pub fn flip_orientation(&mut self) {
        for f in &mut self.faces {
            f.swap(1, 2);
        }
    }

    /// Mean edge length (0 for a point cloud).
    pub fn mean_edge_length(&self) -> f64 {
        if self.faces.is_empty() {
            return 0.0;
        }
        let total: f64 = (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f);
                a.distance(b) + b.distance(c) + c.distance(a)
            })
            .sum();
        total / (3 * self.faces.len()) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;

    #[test]
    fn sphere_area_volume_and_normals() {
        let sphere = shapes::icosphere(DVec3::ZERO, 2.0, 4);
        let pi = std::f64::consts::PI;
        assert!((sphere.area() / (4.0 * pi * 4.0) - 1.0).abs() < 0.01);
        assert!((sphere.signed_volume() / (4.0 / 3.0 * pi * 8.0) - 1.0).abs() < 0.02);
        for (p, n) in sphere.positions.iter().zip(sphere.vertex_normals()) {
            assert!(p.normalize().dot(n) > 0.999);
        }
    }

    #[test]
    fn reflection_keeps_normals_outward() {
        let sphere = shapes::icosphere(DVec3::ZERO, 1.0, 2);
        let mirror = glam::DAffine3::from_scale(DVec3::new(-1.0, 1.0, 1.0));
        let mirrored = sphere.transformed(&mirror);
        assert!(mirrored.signed_volume() > 0.0);
    }

    #[test]
    fn aabb_distance() {
        let b = Aabb::from_points(&[DVec3::ZERO, DVec3::ONE]);
        assert_eq!(b.distance_squared(DVec3::splat(0.5)), 0.0);
        assert!((b.distance_squared(DVec3::new(3.0, 0.5, 0.5)) - 4.0).abs() < 1e-15);
        assert!(Aabb::EMPTY.is_empty());
    }
}
