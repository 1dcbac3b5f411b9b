//! An articulated template part ([`super::NonrigidOptions::part_weights`]; the mandible; a
//! deviation from the paper, docs/decisions.md D2): its weights from a vertex mask, or carried
//! over from one mesh to another (a skull's mandible to the skin over it), and the fit of its
//! rigid motion that the nonrigid stage's affine iterations run (`part_fit`).
//!
//! Entry points: [`smoothed_part_weights`], [`transferred_part_weights`].

use super::correspondence::AffinePair;
use crate::mesh::topology::smooth_vertex_values;
use crate::mesh::TriMesh;
use crate::spatial::Bvh;
use glam::DVec3;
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

/// A rigid motion `x ↦ R (x − c) + c + t` of a template part, applied blended by the part
/// weights.
#[derive(Clone, Copy, Debug)]
pub(super) struct PartMotion {
    rotation: glam::DMat3,
    centre: DVec3,
    translation: DVec3,
}

impl PartMotion {
    /// `x + w (R (x − c) + c + t − x)`.
    pub(super) fn blended(&self, x: DVec3, w: f64) -> DVec3 {
        if w <= 0.0 {
            return x;
        }
        let moved = self.rotation * (x - self.centre) + self.centre + self.translation;
        x + w * (moved - x)
    }
}

/// Largest rotation of one part fit (radians, 20°): a larger one means the part's pairs do
/// not constrain it.
const MAX_PART_ROTATION: f64 = 0.35;

/// The rigid motion of the part (pair weights `part`, from its vertices' weights) that best
/// moves the pairs' current template points `x` towards their scan points under the affine fit's
/// point-to-plane metric, each point moved by its part weight: the linearised problem
/// `min Σ w_q (x + p (ω × (x − c) + t) − y)ᵀ Q (…)` (6 unknowns; `c` the part's weighted centroid),
/// then the exact rotation by `ω`. `None` when fewer than 6 pairs touch the part, the system is
/// singular, or the rotation exceeds [`MAX_PART_ROTATION`].
pub(super) fn part_fit(points: &[AffinePair], part: &[f64]) -> Option<PartMotion> {
    use faer::linalg::solvers::Solve;
    let touching = part.iter().filter(|&&p| p > 0.0).count();
    let total: f64 = points.iter().zip(part).map(|(q, &p)| q.weight * p).sum();
    if touching < 6 || total.is_nan() || total <= 0.0 {
        return None;
    }
    let centre = points
        .iter()
        .zip(part)
        .map(|(q, &p)| q.weight * p * q.current)
        .sum::<DVec3>()
        / total;
    let mut normal = faer::Mat::<f64>::zeros(6, 6);
    let mut rhs = faer::Mat::<f64>::zeros(6, 1);
    for (q, &p) in points.iter().zip(part) {
        if p <= 0.0 {
            continue;
        }
        let x = q.current;
        let d = x - centre;
        // J = p [−[d]× | I] (3×6): ω × d = −[d]× ω.
        let j = [
            [0.0, d.z, -d.y, 1.0, 0.0, 0.0],
            [-d.z, 0.0, d.x, 0.0, 1.0, 0.0],
            [d.y, -d.x, 0.0, 0.0, 0.0, 1.0],
        ]
        .map(|row| row.map(|e| p * e));
        let r = q.target - x;
        for k in 0..3 {
            for l in 0..3 {
                let qkl = q.weight * q.metric(k, l);
                for a in 0..6 {
                    rhs[(a, 0)] += j[k][a] * qkl * r[l];
                    for b in 0..6 {
                        normal[(a, b)] += j[k][a] * qkl * j[l][b];
                    }
                }
            }
        }
    }
    let theta = normal.llt(faer::Side::Lower).ok()?.solve(&rhs);
    let omega = DVec3::new(theta[(0, 0)], theta[(1, 0)], theta[(2, 0)]);
    let translation = DVec3::new(theta[(3, 0)], theta[(4, 0)], theta[(5, 0)]);
    let angle = omega.length();
    if !angle.is_finite() || !translation.is_finite() || angle > MAX_PART_ROTATION {
        return None;
    }
    let rotation = if angle > 0.0 {
        glam::DMat3::from_axis_angle(omega / angle, angle)
    } else {
        glam::DMat3::IDENTITY
    };
    Some(PartMotion {
        rotation,
        centre,
        translation,
    })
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
