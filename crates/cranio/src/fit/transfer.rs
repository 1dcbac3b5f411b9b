//! Weight change for a face scan (§6.3): the MLM skin displacement
//! `X(w_skull, w̃_fstt) − X(w_skull, w_fstt)` carried onto the user's own face mesh.
//!
//! Each face vertex `p` (scan frame) is mapped into the model frame by `scan_from_model⁻¹`, its
//! closest point on the fitted model skin `X(w_skull, w_fstt)` is found (triangle and
//! barycentrics), the per-vertex displacement is interpolated there, mapped back by the
//! similarity's linear part and added to `p`. Any topology; the face keeps its own.

use super::blocks::{affine_rows, BlockModel};
use super::driver::to_points;
use super::FitError;
use crate::mesh::TriMesh;
use crate::model::CranioModel;
use crate::procrustes::Similarity;
use crate::spatial::Bvh;

/// `face` (scan frame, any topology) moved by the skin displacement from `w_fstt` to
/// `w_fstt_new` at fixed `w_skull`, through closest points on the fitted model skin.
///
/// # Errors
/// [`FitError::NoSurface`] when the model has no skin triangles; [`FitError::NonFiniteScan`] for
/// a non-finite face vertex.
///
/// # Panics
/// If a weight vector does not match the model's ranks.
#[track_caller]
pub fn transfer_weight_change(
    model: &CranioModel,
    w_skull: &[f64],
    w_fstt: &[f64],
    w_fstt_new: &[f64],
    scan_from_model: &Similarity,
    face: &TriMesh,
) -> Result<TriMesh, FitError> {
    let mlm = &model.multilinear;
    assert_eq!(
        w_skull.len(),
        mlm.r_skull,
        "one skull weight per retained mode"
    );
    assert_eq!(
        w_fstt.len(),
        mlm.r_fstt,
        "one FSTT weight per retained mode"
    );
    assert_eq!(
        w_fstt_new.len(),
        mlm.r_fstt,
        "one FSTT weight per retained mode"
    );
    if model.skin_faces.is_empty() {
        return Err(FitError::NoSurface("skin"));
    }
    if let Some(i) = face.positions.iter().position(|p| !p.is_finite()) {
        return Err(FitError::NonFiniteScan(i));
    }
    // X = X̄ + B(w_skull) w_fstt on the skin rows, before and after.
    let rows = 0..3 * mlm.n_skin;
    let weights = [w_skull.to_vec(), w_fstt.to_vec()];
    let b = mlm.jacobian(1, &weights, rows.clone());
    let mean = mlm.mean(rows);
    let before = to_points(&affine_rows(&mean, &b, w_fstt));
    let after = to_points(&affine_rows(&mean, &b, w_fstt_new));
    let skin = TriMesh::new(before.clone(), model.skin_faces.clone());
    let bvh = Bvh::new(&skin);
    let model_from_scan = scan_from_model.inverse();
    let queries: Vec<_> = face
        .positions
        .iter()
        .map(|&p| model_from_scan.apply(p))
        .collect();
    let hits = bvh.closest_points(&queries, None);
    let positions = face
        .positions
        .iter()
        .zip(hits)
        .map(|(&p, hit)| {
            let Some(hit) = hit else { return p };
            let corners = model.skin_faces[hit.triangle as usize];
            let displacement = (0..3).fold(glam::DVec3::ZERO, |acc, c| {
                let v = corners[c] as usize;
                acc + hit.barycentric[c] * (after[v] - before[v])
            });
            p + scan_from_model.apply_vector(displacement)
        })
        .collect();
    Ok(TriMesh {
        positions,
        ..face.clone()
    })
}
