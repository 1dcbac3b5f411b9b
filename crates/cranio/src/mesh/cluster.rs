//! Vertex-clustering simplification that keeps a subset of the original vertices.
//!
//! [`cluster_vertices`] puts the vertices into a uniform grid of cubic cells, picks in each
//! occupied cell the original vertex nearest to the cell's vertex centroid, and maps every face to
//! the representatives of its corners; faces whose corners fall into fewer than three cells
//! disappear, duplicates are kept once. The cell size is chosen from the surface area for the
//! requested vertex count and corrected from the count it gives (a few passes of an `O(#V)`
//! grid). The coarse mesh may be non-manifold where a cell spans two sheets; it is meant for
//! closest-point queries and normals at a coarse level (the coarse stage of the model fit,
//! [`crate::fit`]), where what matters is that its vertices *are* vertices of the original, so
//! that anything defined per vertex (model rows, masks) carries over by indexing.

use super::TriMesh;
use glam::DVec3;
use std::collections::HashMap;

/// A coarse mesh on a subset of a mesh's vertices.
#[derive(Clone, Debug, PartialEq)]
pub struct Clustered {
    /// Original indices of the kept vertices (ascending).
    pub vertices: Vec<u32>,
    /// Faces in indices into `vertices`, oriented as the first original face that produced them.
    pub faces: Vec<[u32; 3]>,
    /// The cell edge length used (mesh units).
    pub cell: f64,
}

/// Grid cell of `p` for edge length `cell` and origin `origin`.
fn cell_of(p: DVec3, origin: DVec3, cell: f64) -> (i64, i64, i64) {
    let q = (p - origin) / cell;
    (q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64)
}

/// One clustering pass at edge length `cell`.
fn cluster_at(mesh: &TriMesh, cell: f64) -> Clustered {
    let origin = mesh.bounding_box().min;
    let mut index: HashMap<(i64, i64, i64), usize> = HashMap::new();
    let mut cluster_of = Vec::with_capacity(mesh.vertex_count());
    let mut sums: Vec<(DVec3, usize)> = Vec::new();
    for &p in &mesh.positions {
        let next = sums.len();
        let c = *index.entry(cell_of(p, origin, cell)).or_insert(next);
        if c == next {
            sums.push((DVec3::ZERO, 0));
        }
        sums[c].0 += p;
        sums[c].1 += 1;
        cluster_of.push(c);
    }
    // The representative: the member nearest to the cluster's centroid (lowest index on ties).
    let mut best: Vec<(f64, u32)> = vec![(f64::INFINITY, u32::MAX); sums.len()];
    for (v, (&p, &c)) in mesh.positions.iter().zip(&cluster_of).enumerate() {
        let centroid = sums[c].0 / sums[c].1 as f64;
        let d = p.distance_squared(centroid);
        if d < best[c].0 {
            best[c] = (d, v as u32);
        }
    }
    // Number the clusters by their representative's original index.
    let mut order: Vec<usize> = (0..sums.len()).collect();
    order.sort_unstable_by_key(|&c| best[c].1);
    let mut rank = vec![0u32; sums.len()];
    for (r, &c) in order.iter().enumerate() {
        rank[c] = r as u32;
    }
    let vertices: Vec<u32> = order.iter().map(|&c| best[c].1).collect();
    let mut seen = std::collections::HashSet::new();
    let mut faces = Vec::new();
    for f in &mesh.faces {
        let g = f.map(|v| rank[cluster_of[v as usize]]);
        if g[0] == g[1] || g[1] == g[2] || g[0] == g[2] {
            continue;
        }
        let mut key = g;
        key.sort_unstable();
        if seen.insert(key) {
            faces.push(g);
        }
    }
    Clustered {
        vertices,
        faces,
        cell,
    }
}

/// A coarse mesh of about `target` vertices (at least 4, at most `#V`) on a subset of `mesh`'s
/// vertices (module docs). A mesh with at most `target` vertices, or without area, comes back
/// whole.
pub fn cluster_vertices(mesh: &TriMesh, target: usize) -> Clustered {
    let target = target.max(4);
    let area = mesh.area();
    if mesh.vertex_count() <= target || area.is_nan() || area <= 0.0 {
        return Clustered {
            vertices: (0..mesh.vertex_count() as u32).collect(),
            faces: mesh.faces.clone(),
            cell: 0.0,
        };
    }
    // A surface of area A meets about A / h² cells of edge h (more where it is curved).
    let mut cell = (area / target as f64).sqrt();
    let mut clustered = cluster_at(mesh, cell);
    for _ in 0..4 {
        let ratio = clustered.vertices.len() as f64 / target as f64;
        if (0.85..=1.15).contains(&ratio) {
            break;
        }
        cell *= ratio.sqrt();
        clustered = cluster_at(mesh, cell);
    }
    clustered
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::icosphere;

    #[test]
    fn keeps_a_subset_of_vertices_near_the_target_count() {
        let sphere = icosphere(DVec3::ZERO, 50.0, 5); // 10,242 vertices
        let coarse = cluster_vertices(&sphere, 1000);
        let n = coarse.vertices.len();
        assert!((700..=1300).contains(&n), "{n} vertices");
        assert!(coarse.vertices.windows(2).all(|w| w[0] < w[1]));
        assert!(coarse.faces.iter().flatten().all(|&v| (v as usize) < n));
        // Every coarse vertex lies on the sphere (it is an original vertex) and the coarse
        // surface covers it: its area is close to the sphere's.
        let mesh = TriMesh::new(
            coarse
                .vertices
                .iter()
                .map(|&v| sphere.positions[v as usize])
                .collect(),
            coarse.faces.clone(),
        );
        assert!(mesh
            .positions
            .iter()
            .all(|p| (p.length() - 50.0).abs() < 1e-9));
        let ratio = mesh.area() / sphere.area();
        assert!((0.9..=1.02).contains(&ratio), "area ratio {ratio}");
        // Orientation is kept: the normals point outwards.
        let outward = mesh
            .face_normals()
            .iter()
            .zip(0..mesh.face_count())
            .filter(|(n, f)| {
                let c = mesh.triangle(*f).iter().sum::<DVec3>() / 3.0;
                n.dot(c) > 0.0
            })
            .count();
        assert!(outward as f64 >= 0.98 * mesh.face_count() as f64);
    }

    #[test]
    fn scales_with_the_mesh_and_handles_small_meshes() {
        let sphere = icosphere(DVec3::ZERO, 30.0, 4);
        let a = cluster_vertices(&sphere, 500);
        // The grid is relative to the bounding box and the cell to the area: a scaled copy
        // (by a power of two, exact in floating point) gives the same clusters.
        let scaled = sphere.map_positions(|p| 0.125 * p);
        let b = cluster_vertices(&scaled, 500);
        assert_eq!(a.vertices, b.vertices);
        assert_eq!(a.faces, b.faces);
        assert_eq!(b.cell, 0.125 * a.cell);
        let whole = cluster_vertices(&sphere, 1_000_000);
        assert_eq!(whole.vertices.len(), sphere.vertex_count());
        assert_eq!(whole.faces, sphere.faces);
    }
}
