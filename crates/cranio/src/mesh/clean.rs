//! Mesh cleaning: sub-meshes from a vertex mask, removal of unreferenced vertices, welding of
//! duplicate vertices, removal of degenerate faces. Each returns the new mesh and the index map
//! needed to carry per-vertex data along.

use super::TriMesh;
use glam::DVec3;
use std::collections::HashMap;

/// The sub-mesh of the vertices with `keep[v]`: faces whose three corners are all kept.
/// Returns the mesh and `old_from_new` (for each new vertex, its index in `mesh`).
///
/// # Panics
/// If `keep.len() != mesh.vertex_count()`.
#[track_caller]
pub fn submesh(mesh: &TriMesh, keep: &[bool]) -> (TriMesh, Vec<u32>) {
    assert_eq!(keep.len(), mesh.positions.len(), "mask length");
    let old_from_new: Vec<u32> = (0..mesh.positions.len() as u32)
        .filter(|&v| keep[v as usize])
        .collect();
    let faces: Vec<[u32; 3]> = mesh
        .faces
        .iter()
        .filter(|f| f.iter().all(|&v| keep[v as usize]))
        .copied()
        .collect();
    (reindex(mesh, &old_from_new, faces), old_from_new)
}

/// Drops vertices that no face references. Returns the mesh and `old_from_new`.
/// A point cloud (no faces) is returned unchanged.
pub fn remove_unreferenced(mesh: &TriMesh) -> (TriMesh, Vec<u32>) {
    if mesh.faces.is_empty() {
        return (mesh.clone(), (0..mesh.positions.len() as u32).collect());
    }
    let mut used = vec![false; mesh.positions.len()];
    mesh.faces
        .iter()
        .flatten()
        .for_each(|&v| used[v as usize] = true);
    let old_from_new: Vec<u32> = (0..mesh.positions.len() as u32)
        .filter(|&v| used[v as usize])
        .collect();
    (
        reindex(mesh, &old_from_new, mesh.faces.clone()),
        old_from_new,
    )
}

/// Merges vertices closer than `tolerance` (the first occurrence is kept), then drops faces that
/// became degenerate (two equal corners). Returns the mesh and `new_from_old`.
///
/// Uses a hash grid of cell size `tolerance`; `tolerance == 0` merges exactly equal positions.
pub fn weld(mesh: &TriMesh, tolerance: f64) -> (TriMesh, Vec<u32>) {
    let mut new_from_old = vec![0u32; mesh.positions.len()];
    let mut kept: Vec<u32> = Vec::new();
    if tolerance <= 0.0 {
        let mut exact: HashMap<[u64; 3], u32> = HashMap::new();
        for (v, p) in mesh.positions.iter().enumerate() {
            let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
            new_from_old[v] = *exact.entry(key).or_insert_with(|| {
                kept.push(v as u32);
                (kept.len() - 1) as u32
            });
        }
    } else {
        let cell = |p: DVec3| (p / tolerance).floor().as_i64vec3();
        let mut grid: HashMap<glam::I64Vec3, Vec<u32>> = HashMap::new();
        let tol2 = tolerance * tolerance;
        for (v, &p) in mesh.positions.iter().enumerate() {
            let c = cell(p);
            let mut found = None;
            'search: for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(list) = grid.get(&(c + glam::I64Vec3::new(dx, dy, dz))) {
                            for &k in list {
                                if mesh.positions[kept[k as usize] as usize].distance_squared(p)
                                    <= tol2
                                {
                                    found = Some(k);
                                    break 'search;
                                }
                            }
                        }
                    }
                }
            }
            new_from_old[v] = found.unwrap_or_else(|| {
                kept.push(v as u32);
                let k = (kept.len() - 1) as u32;
                grid.entry(c).or_default().push(k);
                k
            });
        }
    }
    let faces: Vec<[u32; 3]> = mesh
        .faces
        .iter()
        .map(|f| f.map(|v| kept[new_from_old[v as usize] as usize]))
        .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
        .collect(); // in old indices of the kept representatives
    (reindex(mesh, &kept, faces), new_from_old)
}

/// Drops faces with repeated corners or with an area below `min_area`; vertices are kept.
/// Returns the mesh and the indices of the kept faces.
pub fn remove_degenerate_faces(mesh: &TriMesh, min_area: f64) -> (TriMesh, Vec<u32>) {
    let kept: Vec<u32> = (0..mesh.faces.len())
        .filter(|&f| {
            let [a, b, c] = mesh.faces[f];
            if a == b || b == c || a == c {
                return false;
            }
            let [p, q, r] = mesh.triangle(f);
            0.5 * (q - p).cross(r - p).length() >= min_area
        })
        .map(|f| f as u32)
        .collect();
    let mut out = mesh.clone();
    out.faces = kept.iter().map(|&f| mesh.faces[f as usize]).collect();
    (out, kept)
}

/// The mesh on vertices `old_from_new` with `faces` given in old indices.
fn reindex(mesh: &TriMesh, old_from_new: &[u32], faces: Vec<[u32; 3]>) -> TriMesh {
    let mut new_from_old = vec![u32::MAX; mesh.positions.len()];
    for (new, &old) in old_from_new.iter().enumerate() {
        new_from_old[old as usize] = new as u32;
    }
    TriMesh {
        positions: old_from_new
            .iter()
            .map(|&v| mesh.positions[v as usize])
            .collect(),
        faces: faces
            .into_iter()
            .map(|f| f.map(|v| new_from_old[v as usize]))
            .collect(),
        colors: mesh
            .colors
            .as_ref()
            .map(|c| old_from_new.iter().map(|&v| c[v as usize]).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::topology::edge_manifold_report;
    use crate::shapes;

    /// A triangle soup: every face with its own three vertices.
    fn soup(mesh: &TriMesh) -> TriMesh {
        let positions: Vec<DVec3> = (0..mesh.faces.len())
            .flat_map(|f| mesh.triangle(f))
            .collect();
        let faces = (0..mesh.faces.len() as u32)
            .map(|f| [3 * f, 3 * f + 1, 3 * f + 2])
            .collect();
        TriMesh::new(positions, faces)
    }

    #[test]
    fn welding_a_soup_restores_the_sphere() {
        let sphere = shapes::icosphere(DVec3::ZERO, 1.0, 2);
        for tol in [0.0, 1e-6] {
            let (welded, map) = weld(&soup(&sphere), tol);
            assert_eq!(welded.vertex_count(), sphere.vertex_count());
            assert_eq!(welded.face_count(), sphere.face_count());
            assert_eq!(map.len(), 3 * sphere.face_count());
            assert!(edge_manifold_report(&welded).is_closed());
        }
    }

    #[test]
    fn weld_with_tolerance_collapses_near_duplicates_and_drops_degenerate_faces() {
        let mut m = shapes::grid(1, 1, 1.0);
        m.positions[1] = m.positions[0] + DVec3::splat(1e-9);
        let (welded, _) = weld(&m, 1e-6);
        assert_eq!(welded.vertex_count(), 3);
        assert_eq!(welded.face_count(), 1);
    }

    #[test]
    fn submesh_keeps_faces_inside_mask_and_maps_back() {
        let g = shapes::grid(4, 4, 1.0);
        let keep: Vec<bool> = g.positions.iter().map(|p| p.x <= 2.0).collect();
        let (sub, old_from_new) = submesh(&g, &keep);
        assert_eq!(sub.face_count(), 2 * 2 * 4);
        for (new, &old) in old_from_new.iter().enumerate() {
            assert_eq!(sub.positions[new], g.positions[old as usize]);
        }
    }

    #[test]
    fn unreferenced_and_degenerate_removed() {
        let mut g = shapes::grid(2, 1, 1.0);
        g.positions.push(DVec3::splat(9.0));
        g.colors = Some((0..g.positions.len()).map(|i| [i as u8, 0, 0]).collect());
        let (clean, map) = remove_unreferenced(&g);
        assert_eq!(clean.vertex_count(), g.vertex_count() - 1);
        assert_eq!(clean.colors.as_ref().unwrap()[2], [map[2] as u8, 0, 0]);
        let mut d = g.clone();
        d.faces.push([0, 0, 1]);
        d.faces.push([0, 1, 2]); // collinear corners on the grid's first row
        let (nondeg, kept) = remove_degenerate_faces(&d, 1e-12);
        assert_eq!(nondeg.face_count(), g.face_count());
        assert_eq!(kept.len(), g.face_count());
    }
}
