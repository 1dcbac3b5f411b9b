//! Weights of an articulated template part ([`super::NonrigidOptions::part_weights`]; the
//! mandible): from a vertex mask, or carried over from one mesh to another (a skull's mandible
//! to the skin over it).
//!
//! Entry points: [`smoothed_part_weights`], [`transferred_part_weights`].

use crate::mesh::topology::smooth_vertex_values;
use crate::mesh::TriMesh;
use crate::spatial::Bvh;
use rayon::prelude::*;

/// Neighbour-averaging passes that soften part weights.
pub const PART_SMOOTHING_PASSES: usize = 15;

/// Part weights from a vertex mask of `mesh`: 1 on the mask, 0 elsewhere, smoothed by
/// [`PART_SMOOTHING_PASSES`] neighbour-averaging passes (a separate component, such as a
/// mandible of its own, stays rigid; a connected one blends into the rest).
pub fn smoothed_part_weights(mesh: &TriMesh, mask: &[bool]) -> Vec<f64> {
    let flags: Vec<f64> = mask.iter().map(|&m| f64::from(u8::from(m))).collect();
    smooth_vertex_values(mesh, &flags, PART_SMOOTHING_PASSES)
}

/// Per vertex of `to`, the weight of its closest point on `from` (the barycentric blend of the
/// triangle corners' `weights`), smoothed over `to` by [`PART_SMOOTHING_PASSES`] passes: how
/// much a skin moves with the skull's part beneath it.
pub fn transferred_part_weights(from: &TriMesh, weights: &[f64], to: &TriMesh) -> Vec<f64> {
    assert_eq!(weights.len(), from.vertex_count(), "one weight per vertex");
    let bvh = Bvh::new(from);
    let nearest: Vec<f64> = to
        .positions
        .par_iter()
        .map(|&p| {
            bvh.closest_point(p).map_or(0.0, |h| {
                let face = from.faces[h.triangle as usize];
                (0..3)
                    .map(|k| h.barycentric[k] * weights[face[k] as usize])
                    .sum()
            })
        })
        .collect();
    smooth_vertex_values(to, &nearest, PART_SMOOTHING_PASSES)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    /// Onto the mesh itself the transfer is the smoothing alone; onto a larger concentric sphere
    /// a cap's weights land on the cap above it, and a mask smoothed on two separate spheres
    /// stays 1 on one and 0 on the other.
    #[test]
    fn weights_transfer_to_the_surface_above() {
        let inner = crate::shapes::icosphere(DVec3::ZERO, 50.0, 3);
        let mask: Vec<bool> = inner.positions.iter().map(|p| p.z > 20.0).collect();
        let weights = smoothed_part_weights(&inner, &mask);
        assert!(weights.iter().all(|w| (0.0..=1.0).contains(w)));
        assert_eq!(
            transferred_part_weights(&inner, &weights, &inner),
            smooth_vertex_values(&inner, &weights, PART_SMOOTHING_PASSES)
        );
        let outer = crate::shapes::icosphere(DVec3::ZERO, 60.0, 4);
        let moved = transferred_part_weights(&inner, &weights, &outer);
        for (p, w) in outer.positions.iter().zip(&moved) {
            if p.z > 55.0 {
                assert!(*w > 0.9, "{p:?}: {w}");
            }
            if p.z < -20.0 {
                assert!(*w < 0.1, "{p:?}: {w}");
            }
        }
        let other = crate::shapes::icosphere(DVec3::new(200.0, 0.0, 0.0), 50.0, 3);
        let offset = inner.vertex_count();
        let both = inner.disjoint_union(&other);
        let component: Vec<bool> = (0..both.vertex_count()).map(|v| v >= offset).collect();
        let rigid = smoothed_part_weights(&both, &component);
        assert!(rigid
            .iter()
            .zip(&component)
            .all(|(&w, &c)| w == f64::from(u8::from(c))));
    }
}
