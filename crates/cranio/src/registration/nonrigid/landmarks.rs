//! Landmark pairs of the nonrigid deformation ([`SurfaceLandmark`]): a point of the template
//! surface and its scan point, each adding `λ_k ‖Σ_j b_j X_j − P‖²` to the energy, distributed
//! to the triangle's corners like a scan → template pair.

use super::super::surface::TemplateSurface;
use crate::procrustes::Similarity;
use glam::DVec3;

/// A landmark pair of the nonrigid fit: a point of the template surface (a triangle and its
/// barycentric coordinates, so it moves with the template) and where it belongs on the scan (scan
/// frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceLandmark {
    pub triangle: u32,
    pub barycentric: [f64; 3],
    pub target: DVec3,
}

impl SurfaceLandmark {
    /// Pairs each template-frame landmark with its scan-frame counterpart, placing it at the
    /// closest point of `template` (its rest shape).
    pub fn on_template(template: &TemplateSurface, pairs: &[(DVec3, DVec3)]) -> Vec<Self> {
        pairs
            .iter()
            .filter_map(|&(on_template, target)| {
                let hit = template.bvh.closest_point(on_template)?;
                Some(Self {
                    triangle: hit.triangle,
                    barycentric: hit.barycentric,
                    target,
                })
            })
            .collect()
    }
}

/// Per-vertex landmark coefficients `L_i = λ Σ_l b_li` and mean offsets `δᴸ_i` (template frame)
/// at the current positions, for a landmark weight `λ`.
pub(super) fn landmark_offsets(
    surface: &TemplateSurface,
    landmarks: &[SurfaceLandmark],
    template_from_target: &Similarity,
    weight: f64,
) -> (Vec<f64>, Vec<DVec3>) {
    let n = surface.mesh.vertex_count();
    let mut coefficient = vec![0.0; n];
    let mut sum = vec![DVec3::ZERO; n];
    if weight <= 0.0 {
        return (coefficient, sum);
    }
    let x = &surface.mesh.positions;
    for l in landmarks {
        let face = surface.mesh.faces[l.triangle as usize];
        let point = face
            .iter()
            .zip(&l.barycentric)
            .map(|(&v, &b)| b * x[v as usize])
            .sum::<DVec3>();
        let offset = template_from_target.apply(l.target) - point;
        for (&v, &b) in face.iter().zip(&l.barycentric) {
            let w = weight * b.max(0.0);
            coefficient[v as usize] += w;
            sum[v as usize] += w * offset;
        }
    }
    let offsets = sum
        .iter()
        .zip(&coefficient)
        .map(|(s, &w)| if w > 0.0 { *s / w } else { DVec3::ZERO })
        .collect();
    (coefficient, offsets)
}
