//! Analytic fixture meshes for tests, benchmarks and the phantom: an icosphere, a torus and a flat
//! grid. All are deterministic, outward-oriented (grid: normal +z) and shared-vertex.

use crate::mesh::TriMesh;
use glam::DVec3;
use std::collections::HashMap;

/// An icosphere: the icosahedron subdivided `subdivisions` times and projected onto the sphere.
/// `10·4^k + 2` vertices, `20·4^k` faces.
pub fn icosphere(center: DVec3, radius: f64, subdivisions: u32) -> TriMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut positions: Vec<DVec3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| DVec3::new(x, y, z).normalize())
    .collect();
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut midpoint: HashMap<(u32, u32), u32> = HashMap::new();
        let mut mid = |a: u32, b: u32, positions: &mut Vec<DVec3>| -> u32 {
            *midpoint.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let p = (positions[a as usize] + positions[b as usize]).normalize();
                positions.push(p);
                (positions.len() - 1) as u32
            })
        };
        let mut next = Vec::with_capacity(faces.len() * 4);
        for &[a, b, c] in &faces {
            let ab = mid(a, b, &mut positions);
            let bc = mid(b, c, &mut positions);
            let ca = mid(c, a, &mut positions);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        faces = next;
    }
    let positions = positions.iter().map(|&p| center + radius * p).collect();
    TriMesh::new(positions, faces)
}

/// A torus around the z axis: tube centre radius `major`, tube radius `minor`, `segments` around
/// the axis and `sides` around the tube.
///
/// # Panics
/// If `segments < 3` or `sides < 3`.
#[track_caller]
pub fn torus(center: DVec3, major: f64, minor: f64, segments: u32, sides: u32) -> TriMesh {
    assert!(
        segments >= 3 && sides >= 3,
        "torus needs at least 3×3 cells"
    );
    let tau = std::f64::consts::TAU;
    let mut positions = Vec::with_capacity((segments * sides) as usize);
    for i in 0..segments {
        let u = tau * i as f64 / segments as f64;
        for j in 0..sides {
            let v = tau * j as f64 / sides as f64;
            let r = major + minor * v.cos();
            positions.push(center + DVec3::new(r * u.cos(), r * u.sin(), minor * v.sin()));
        }
    }
    let index = |i: u32, j: u32| (i % segments) * sides + (j % sides);
    let faces = quad_faces(segments, sides, index);
    TriMesh::new(positions, faces)
}

/// A flat `nx × ny` grid of squares of side `spacing` in the z = 0 plane, normal +z.
/// Vertex `(i, j)` has index `j·(nx+1) + i` and position `(i·spacing, j·spacing, 0)`.
pub fn grid(nx: u32, ny: u32, spacing: f64) -> TriMesh {
    let mut positions = Vec::with_capacity(((nx + 1) * (ny + 1)) as usize);
    for j in 0..=ny {
        for i in 0..=nx {
            positions.push(DVec3::new(i as f64 * spacing, j as f64 * spacing, 0.0));
        }
    }
    let faces = quad_faces(nx, ny, |i, j| j * (nx + 1) + i);
    TriMesh::new(positions, faces)
}

/// Two counter-clockwise triangles per cell `(i, j)` of an `nu × nv` lattice of quads whose corner
/// `(i, j)` has vertex index `index(i, j)`.
fn quad_faces(nu: u32, nv: u32, index: impl Fn(u32, u32) -> u32) -> Vec<[u32; 3]> {
    let mut faces = Vec::with_capacity((2 * nu * nv) as usize);
    for i in 0..nu {
        for j in 0..nv {
            let (a, b, c, d) = (
                index(i, j),
                index(i + 1, j),
                index(i + 1, j + 1),
                index(i, j + 1),
            );
            faces.push([a, b, c]);
            faces.push([a, c, d]);
        }
    }
    faces
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_orientation() {
        let s = icosphere(DVec3::ONE, 2.0, 2);
        assert_eq!(s.vertex_count(), 162);
        assert_eq!(s.face_count(), 320);
        assert!(s.signed_volume() > 0.0);
        let t = torus(DVec3::ZERO, 3.0, 1.0, 16, 8);
        assert!(t.signed_volume() > 0.0);
        let g = grid(3, 2, 0.5);
        assert_eq!(g.vertex_count(), 12);
        assert!(g.face_normals().iter().all(|n| (n.z - 1.0).abs() < 1e-12));
    }
}
