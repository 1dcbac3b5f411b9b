//! Re-meshing a mesh to a different topology, as a scanner or CT segmentation would: a
//! narrow-band signed distance grid and marching cubes.
//!
//! The signed distance needs a closed surface; an open one (the authors' mean skin is open at the
//! neck and the eyes) is first closed by [`capped`], and the re-meshed caps are dropped again, so
//! the result is open where the input was. Without the caps the flood fill below would leak
//! through the holes into the inside, and the band's inner edge would become a second surface
//! about a voxel behind the first.
//!
//! The band is marked by rasterising each triangle's bounding box, grown by one voxel, into the
//! grid nodes; only band nodes get a BVH closest-point query, signed by the (barycentric-
//! interpolated) vertex normal at the closest point. Every other node is more than a voxel from the
//! surface, so its sign is that of its region: a flood fill from the grid border through non-band
//! nodes marks the outside, the rest is inside. Sign changes thus only occur between band nodes.

use super::meshing::{covering_grid, drop_small_components, snap_off_zero};
use crate::marching_cubes::{marching_cubes, Grid};
use crate::mesh::clean::submesh;
use crate::mesh::topology::boundary_loops;
use crate::mesh::TriMesh;
use crate::spatial::Bvh;
use glam::DVec3;
use rayon::prelude::*;

/// Node classification of a [`signed_distance_grid`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Node {
    Band,
    Outside,
    Inside,
}

/// Signed distance to the closed, outward-oriented `mesh` on a grid of `voxel` mm covering its
/// bounding box plus `margin` mm: exact (up to the sign test) within a voxel of the surface,
/// `±voxel·1.5` beyond. Values are pushed slightly off zero for clean marching cubes.
pub fn signed_distance_grid(mesh: &TriMesh, bvh: &Bvh, voxel: f64, margin: f64) -> Grid {
    let bounds = mesh.bounding_box().expanded(margin + voxel);
    let (origin, dims) = covering_grid(&bounds, voxel);
    signed_distance_on(mesh, bvh, origin, voxel, dims)
}

/// [`signed_distance_grid`] on a given grid (`origin`, cubic `voxel`, `dims`); the mesh must lie
/// inside it, at least a voxel from its border.
pub fn signed_distance_on(
    mesh: &TriMesh,
    bvh: &Bvh,
    origin: DVec3,
    voxel: f64,
    dims: [usize; 3],
) -> Grid {
    let [nx, ny, nz] = dims;
    let index = |i: usize, j: usize, k: usize| i + nx * (j + ny * k);
    let mut nodes = vec![Node::Outside; nx * ny * nz];
    let mut is_reached = vec![false; nx * ny * nz];

    // 1. Band: nodes within a voxel of a triangle's bounding box.
    let to_node =
        |x: f64, axis: usize| ((x - origin[axis]) / voxel).clamp(0.0, (dims[axis] - 1) as f64);
    for f in 0..mesh.face_count() {
        let [a, b, c] = mesh.triangle(f);
        let low = a.min(b).min(c) - DVec3::splat(voxel);
        let high = a.max(b).max(c) + DVec3::splat(voxel);
        let (i0, i1) = (
            to_node(low.x, 0).ceil() as usize,
            to_node(high.x, 0).floor() as usize,
        );
        let (j0, j1) = (
            to_node(low.y, 1).ceil() as usize,
            to_node(high.y, 1).floor() as usize,
        );
        let (k0, k1) = (
            to_node(low.z, 2).ceil() as usize,
            to_node(high.z, 2).floor() as usize,
        );
        for k in k0..=k1 {
            for j in j0..=j1 {
                for i in i0..=i1 {
                    nodes[index(i, j, k)] = Node::Band;
                }
            }
        }
    }

    // 2. Flood fill the outside from the border through non-band nodes (6-connected).
    let mut stack: Vec<usize> = Vec::new();
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let on_border =
                    i == 0 || j == 0 || k == 0 || i == nx - 1 || j == ny - 1 || k == nz - 1;
                let n = index(i, j, k);
                if on_border && nodes[n] != Node::Band {
                    is_reached[n] = true;
                    stack.push(n);
                }
            }
        }
    }
    while let Some(n) = stack.pop() {
        let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
        let mut visit = |m: usize| {
            if !is_reached[m] && nodes[m] != Node::Band {
                is_reached[m] = true;
                stack.push(m);
            }
        };
        if i > 0 {
            visit(n - 1);
        }
        if i + 1 < nx {
            visit(n + 1);
        }
        if j > 0 {
            visit(n - nx);
        }
        if j + 1 < ny {
            visit(n + nx);
        }
        if k > 0 {
            visit(n - nx * ny);
        }
        if k + 1 < nz {
            visit(n + nx * ny);
        }
    }
    for (node, &reached) in nodes.iter_mut().zip(&is_reached) {
        if *node != Node::Band && !reached {
            *node = Node::Inside;
        }
    }

    // 3. Signed distances at band nodes.
    let normals = mesh.vertex_normals();
    let far = 1.5 * voxel;
    let snap = 0.1 * voxel;
    let values: Vec<f32> = (0..nodes.len())
        .into_par_iter()
        .map(|n| match nodes[n] {
            Node::Outside => far as f32,
            Node::Inside => -far as f32,
            Node::Band => {
                let p = origin
                    + voxel
                        * DVec3::new(
                            (n % nx) as f64,
                            ((n / nx) % ny) as f64,
                            (n / (nx * ny)) as f64,
                        );
                let Some(hit) = bvh.closest_point_within(p, far) else {
                    // Farther than `far` from the surface yet in the band: only beside
                    // triangles' box corners; its region decides the sign via a neighbour-free
                    // fallback (the nearest surface is far, so inside/outside is unambiguous).
                    return far as f32 * region_sign(bvh, mesh, &normals, p) as f32;
                };
                let face = mesh.faces[hit.triangle as usize];
                let n: DVec3 = (0..3)
                    .map(|k| hit.barycentric[k] * normals[face[k] as usize])
                    .sum();
                let sign = if (p - hit.point).dot(n) >= 0.0 {
                    1.0
                } else {
                    -1.0
                };
                snap_off_zero(sign * hit.distance, snap) as f32
            }
        })
        .collect();
    Grid {
        origin,
        spacing: DVec3::splat(voxel),
        dims,
        values,
    }
}

/// Sign of `p` from the nearest surface point's interpolated normal (any distance).
fn region_sign(bvh: &Bvh, mesh: &TriMesh, normals: &[DVec3], p: DVec3) -> f64 {
    match bvh.closest_point(p) {
        Some(hit) => {
            let face = mesh.faces[hit.triangle as usize];
            let n: DVec3 = (0..3)
                .map(|k| hit.barycentric[k] * normals[face[k] as usize])
                .sum();
            if (p - hit.point).dot(n) >= 0.0 {
                1.0
            } else {
                -1.0
            }
        }
        None => 1.0,
    }
}

/// `mesh` with each boundary loop closed by a fan around the loop's centroid (one new vertex per
/// loop, appended), the fan oriented like the faces beside the loop: an open surface becomes the
/// boundary of a solid. A closed mesh is returned unchanged.
pub fn capped(mesh: &TriMesh) -> TriMesh {
    let loops = boundary_loops(mesh);
    let mut closed = TriMesh::new(mesh.positions.clone(), mesh.faces.clone());
    for cycle in loops.iter().filter(|c| c.len() >= 3) {
        let centroid = cycle
            .iter()
            .map(|&v| mesh.positions[v as usize])
            .sum::<DVec3>()
            / cycle.len() as f64;
        let c = closed.positions.len() as u32;
        closed.positions.push(centroid);
        // The loop runs along its faces' half-edges a → b; the cap takes the twins b → a.
        for (k, &a) in cycle.iter().enumerate() {
            let b = cycle[(k + 1) % cycle.len()];
            closed.faces.push([b, a, c]);
        }
    }
    closed
}

/// `mesh` re-meshed by marching cubes at `voxel` mm (new topology; components with less than 1 %
/// of the vertices dropped): closed if `mesh` is, else open where `mesh` is (the module docs).
pub fn remesh(mesh: &TriMesh, voxel: f64) -> TriMesh {
    let closed = capped(mesh);
    let bvh = Bvh::new(&closed);
    let surface = marching_cubes(&signed_distance_grid(&closed, &bvh, voxel, voxel), 0.0);
    if closed.faces.len() == mesh.faces.len() {
        return drop_small_components(&surface, 0.01);
    }
    // The caps' surface: farther than a voxel from the open input.
    let open = Bvh::new(mesh);
    let keep: Vec<bool> = surface
        .positions
        .par_iter()
        .map(|&p| open.closest_point_within(p, voxel).is_some())
        .collect();
    drop_small_components(&submesh(&surface, &keep).0, 0.01)
}
