//! Normal-offset iterations of the nonrigid deformation (a deviation from the paper,
//! docs/decisions.md D3): the template moves along its unit normals by a smooth scalar field
//! before the stiffness schedule.

use super::super::surface::TemplateSurface;
use super::super::{FitState, RegistrationError, Stage};
use super::Correspondences;
use super::{pairs_rms, step_coefficients, vertex_offsets, NonrigidOptions, NonrigidSolver};
use crate::procrustes::Similarity;

/// The normal-offset iterations of [`nonrigid_deform`](super::nonrigid_deform) (module docs of
/// [`super`]): from the rest shape `X_r` (the template's current positions, unit normals `n_r`),
/// `X = X_r + a n_r` with the scalar field `a` minimising `Σ c_i (a_i − τ_i)² + k ‖A a‖²`
/// ([`NonrigidSolver::solve_scalar`]), `τ_i` the current `a_i` plus the normal part of the vertex's
/// mean pair offset (weighted like the schedule's targets), re-paired each iteration (`pairs`
/// first, then `pairs_of`). Stops after [`NonrigidOptions::normal_offset_iterations`] or once an
/// iteration lowers the energy of its pairs by less than 10⁻³ of it. Returns one [`FitState`] per
/// iteration (stage [`Stage::NormalOffset`]) and the last pairs' confidences; the positions of
/// `surface` are updated and the solver holds the factor of `k` and the first pairs' coefficients.
pub(super) fn normal_offset_iterations(
    surface: &mut TemplateSurface,
    solver: &mut NonrigidSolver,
    pairs: Correspondences,
    pairs_of: &mut dyn FnMut(&TemplateSurface) -> Correspondences,
    target_from_template: &Similarity,
    options: &NonrigidOptions,
) -> Result<(Vec<FitState>, Vec<f64>), RegistrationError> {
    let n = surface.mesh.vertex_count();
    let rest = surface.mesh.positions.clone();
    let normals = surface.vertex_normals.clone();
    let stiffness = options.normal_offset_stiffness;
    let mut offset = vec![0.0; n];
    let mut pairs = Some(pairs);
    let mut coefficients: Option<Vec<f64>> = None;
    let mut states = Vec::new();
    let mut confidence = Vec::new();
    for iteration in 0..options.normal_offset_iterations {
        let pairs = match pairs.take() {
            Some(pairs) => pairs,
            None => pairs_of(surface),
        };
        if pairs.len() < 3 {
            return Err(RegistrationError::NoCorrespondences {
                stage: Stage::NormalOffset,
                count: pairs.len(),
            });
        }
        let (offsets, pair_confidence) = vertex_offsets(surface, &pairs);
        confidence = pair_confidence;
        let c = match &coefficients {
            Some(c) => c,
            None => {
                let c = step_coefficients(&confidence, &vec![0.0; n], options.min_confidence);
                solver.set_weights(stiffness, &c)?;
                coefficients.insert(c)
            }
        };
        let targets: Vec<f64> = (0..n)
            .map(|i| offset[i] + confidence[i].min(c[i]) * normals[i].dot(offsets[i]) / c[i])
            .collect();
        let (solved, energy_start, energy) = solver.solve_scalar(&offset, &targets)?;
        offset = solved;
        surface.set_positions(
            rest.iter()
                .zip(&normals)
                .zip(&offset)
                .map(|((&x, &m), &a)| x + a * m)
                .collect(),
        );
        states.push(FitState {
            stage: Stage::NormalOffset,
            iteration,
            energy_start: energy_start / n as f64,
            energy: energy / n as f64,
            rms: pairs_rms(surface, &pairs),
            correspondences: pairs.len(),
            target_from_template: *target_from_template,
        });
        if energy_start - energy <= 1e-3 * energy_start {
            break;
        }
    }
    Ok((states, confidence))
}
