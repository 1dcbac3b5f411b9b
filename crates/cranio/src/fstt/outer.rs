//! Which skull vertices carry an FSTT radius: the outer surface facing the skin (§4).
//!
//! A vertex is *outer* when the ray from it along its (area-weighted) vertex normal reaches the
//! skin within [`OuterRegionOptions::max_thickness`] before it meets any other bone. This leaves
//! out the inside of the vault (its rays hit the opposite wall), orbit floors (they hit the orbit
//! roof), and everything whose ray leaves the head without meeting skin. Computed on a complete
//! pair (e.g. a template skull with its skin); for a pair with missing parts pass the template's
//! mask instead (`skull_outer`), since rays into a missing skullcap reach no skin.

use crate::mesh::{Aabb, TriMesh};
use crate::sphere_mesh::{ray_triangle, SphereBvh};
use glam::DVec3;
use rayon::prelude::*;

/// Options of [`outer_region`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OuterRegionOptions {
    /// Longest tissue thickness considered, mm (rays reaching no skin within it are not outer).
    pub max_thickness: f64,
    /// The ray starts this far (mm) along the normal, so the vertex's own faces are not hit.
    pub start_offset: f64,
}

impl Default for OuterRegionOptions {
    fn default() -> Self {
        Self {
            max_thickness: 40.0,
            start_offset: 1e-3,
        }
    }
}

/// Triangles of `mesh` in a ray-castable hierarchy.
pub(crate) struct RayMesh<'a> {
    mesh: &'a TriMesh,
    bvh: SphereBvh,
}

impl<'a> RayMesh<'a> {
    pub(crate) fn new(mesh: &'a TriMesh) -> Self {
        let boxes: Vec<(Aabb, f64)> = (0..mesh.faces.len())
            .map(|f| (Aabb::from_points(&mesh.triangle(f)), 0.0))
            .collect();
        Self {
            mesh,
            bvh: SphereBvh::new(&boxes),
        }
    }

    pub(crate) fn first_hit(&self, origin: DVec3, direction: DVec3, t_max: f64) -> Option<f64> {
        self.bvh
            .ray_first(origin, direction, t_max, |f| {
                ray_triangle(origin, direction, self.mesh.triangle(f as usize))
            })
            .map(|(t, _)| t)
    }
}

/// `#V` flags: whether each `skull` vertex is outer with respect to `skin` (see the module docs).
/// Both meshes must share one frame with outward-oriented faces.
pub fn outer_region(skull: &TriMesh, skin: &TriMesh, options: &OuterRegionOptions) -> Vec<bool> {
    let bone = RayMesh::new(skull);
    let tissue = RayMesh::new(skin);
    let normals = skull.vertex_normals();
    skull
        .positions
        .par_iter()
        .zip(normals.par_iter())
        .map(|(&p, &n)| {
            let Some(n) = n.try_normalize() else {
                return false;
            };
            let origin = p + options.start_offset * n;
            let Some(t_skin) = tissue.first_hit(origin, n, options.max_thickness) else {
                return false;
            };
            bone.first_hit(origin, n, t_skin).is_none()
        })
        .collect()
}
