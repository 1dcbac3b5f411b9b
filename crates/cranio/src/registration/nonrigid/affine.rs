//! Affine ICP iterations before the nonrigid stiffness schedule (a deviation from the paper,
//! docs/decisions.md D1), then, with part weights, the part's rigid motion
//! ([`crate::registration::part`], D2): point-to-plane least squares in 12 (affine) or 6 (rigid)
//! unknowns on re-paired samples.

use super::super::correspondence::AffinePair;
use super::super::correspondence::{
    find_correspondences_near, target_samples, CorrespondenceHints,
};
use super::super::part::part_fit;
use super::super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::super::{FitState, Stage};
use super::NonrigidOptions;
use crate::procrustes::Similarity;
use glam::DVec3;

/// The affine iterations of [`nonrigid_deform`](super::nonrigid_deform): `X = M X₀ + b` with
/// `(M, b)` the weighted point-to-plane least-squares fit ([`affine_fit`]) of the template points
/// (as affine images of their rest positions) to their scan points, re-paired each iteration on
/// [`NonrigidOptions::affine_samples`] samples per direction. Stops after
/// [`NonrigidOptions::affine_iterations`], once an iteration lowers the energy of its pairs by less
/// than 10⁻³ of it, or before a fit that is degenerate or would stretch the template by more than 2
/// or less than ½ in some direction (a partial scan can leave a direction unconstrained). With
/// [`NonrigidOptions::part_weights`], as many iterations of the part's rigid motion follow on the
/// affine shape ([`part_fit`], the same pairs and stopping rules; each vertex moved by its weight).
/// Returns one [`FitState`] per applied iteration (stage [`Stage::Affine`]; `energy_start` /
/// `energy`: the weighted mean point-to-plane energy of its pairs, `rms` its square root); the
/// positions of `surface` are updated. `hints`: of the searches (their closest points are left for
/// other samples, their bounds for the next search).
pub(super) fn affine_iterations(
    surface: &mut TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    options: &NonrigidOptions,
    hints: &mut CorrespondenceHints,
) -> Vec<FitState> {
    let n = surface.mesh.vertex_count();
    let count = options
        .affine_samples
        .min(options.correspondences.max_samples);
    let template_samples = strided_indices(n, count);
    let scan_samples = target_samples(target, count);
    let rest = surface.mesh.positions.clone();
    let part = options.part_weights.as_deref();
    if let Some(weights) = part {
        assert_eq!(weights.len(), n, "one part weight per template vertex");
    }
    // The affine iterations, then (with a part) as many of the part's rigid motion.
    let mut states = Vec::new();
    let phases: &[bool] = if part.is_some() {
        &[false, true]
    } else {
        &[false]
    };
    let mut iteration = 0;
    for &is_part_phase in phases {
        for _ in 0..options.affine_iterations {
            let pairs = find_correspondences_near(
                surface,
                target,
                target_from_template,
                &template_samples,
                &scan_samples,
                &options.correspondences,
                hints,
            );
            let mut points = Vec::with_capacity(pairs.len());
            // The part weight of each pair's template point (the part phase only).
            let mut point_weights = Vec::new();
            let weight_of = |v: u32| part.map_or(0.0, |w| w[v as usize]);
            for p in &pairs.forward {
                let v = p.vertex as usize;
                points.push(AffinePair {
                    rest: rest[v],
                    current: surface.mesh.positions[v],
                    target: p.target,
                    normal: surface.vertex_normals[v],
                    weight: 1.0,
                });
                if is_part_phase {
                    point_weights.push(weight_of(p.vertex));
                }
            }
            for p in &pairs.backward {
                let f = surface.mesh.faces[p.triangle as usize];
                points.push(AffinePair {
                    rest: (0..3).map(|k| p.barycentric[k] * rest[f[k] as usize]).sum(),
                    current: p.template,
                    target: p.target,
                    normal: surface.face_normals[p.triangle as usize],
                    weight: p.weight,
                });
                if is_part_phase {
                    point_weights.push((0..3).map(|k| p.barycentric[k] * weight_of(f[k])).sum());
                }
            }
            let total: f64 = points.iter().map(|q| q.weight).sum();
            let energy_of = |x: &dyn Fn(usize, &AffinePair) -> DVec3| {
                points
                    .iter()
                    .enumerate()
                    .map(|(i, q)| q.weight * q.metric_squared(x(i, q) - q.target))
                    .sum::<f64>()
                    / total
            };
            let energy_start = energy_of(&|_, q| q.current);
            let fitted = if is_part_phase {
                part_fit(&points, &point_weights).map(|motion| {
                    let energy = energy_of(&|i, q| motion.blended(q.current, point_weights[i]));
                    let weights = part.expect("the part phase has weights");
                    let positions = (surface.mesh.positions.iter().zip(weights))
                        .map(|(&x, &w)| motion.blended(x, w))
                        .collect::<Vec<_>>();
                    (positions, energy)
                })
            } else {
                affine_fit(&points).map(|(m, b)| {
                    let energy = energy_of(&|_, q| m * q.rest + b);
                    (rest.iter().map(|&x0| m * x0 + b).collect(), energy)
                })
            };
            let accepted = fitted.filter(|(_, energy)| !energy.is_nan() && *energy <= energy_start);
            let Some((positions, energy)) = accepted else {
                break;
            };
            surface.set_positions(positions);
            states.push(FitState {
                stage: Stage::Affine,
                iteration,
                energy_start,
                energy,
                rms: energy.sqrt(),
                correspondences: pairs.len(),
                target_from_template: *target_from_template,
            });
            iteration += 1;
            if energy_start - energy <= 1e-3 * energy_start {
                break;
            }
        }
    }
    states
}

/// The affine map `x ↦ M x + b` minimising `Σ w (M x₀ + b − y)ᵀ Q (M x₀ + b − y)` with the
/// point-to-plane metric `Q` of each pair ([`AffinePair::metric_squared`]; linear least squares
/// in the 12 entries, solved in coordinates centred on the rest points); `None` when the system
/// is singular (too few or coplanar points) or `M` is reflecting or stretches outside `[½, 2]`.
fn affine_fit(points: &[AffinePair]) -> Option<(glam::DMat3, DVec3)> {
    use faer::linalg::solvers::Solve;
    let total: f64 = points.iter().map(|q| q.weight).sum();
    if points.len() < 12 || total.is_nan() || total <= 0.0 {
        return None;
    }
    let centre = points.iter().map(|q| q.weight * q.rest).sum::<DVec3>() / total;
    let mut normal = faer::Mat::<f64>::zeros(12, 12);
    let mut rhs = faer::Mat::<f64>::zeros(12, 1);
    for q in points {
        let d = q.rest - centre;
        // Residual component k is row k of J θ − y, J (3×12): d in columns 3k..3k+3, 1 in 9+k.
        let mut j = [[0.0; 12]; 3];
        for k in 0..3 {
            for c in 0..3 {
                j[k][3 * k + c] = d[c];
            }
            j[k][9 + k] = 1.0;
        }
        // Q J and Q y.
        let mut qj = [[0.0; 12]; 3];
        for (k, row) in qj.iter_mut().enumerate() {
            for (l, jl) in j.iter().enumerate() {
                let qkl = q.metric(k, l);
                for a in 0..12 {
                    row[a] += qkl * jl[a];
                }
            }
        }
        let qy: Vec<f64> = (0..3)
            .map(|k| (0..3).map(|l| q.metric(k, l) * q.target[l]).sum())
            .collect();
        for k in 0..3 {
            for a in 0..12 {
                if j[k][a] == 0.0 {
                    continue;
                }
                rhs[(a, 0)] += q.weight * j[k][a] * qy[k];
                for b in 0..12 {
                    normal[(a, b)] += q.weight * j[k][a] * qj[k][b];
                }
            }
        }
    }
    let theta = normal.llt(faer::Side::Lower).ok()?.solve(&rhs);
    let t = |i: usize| theta[(i, 0)];
    let m = glam::DMat3::from_cols(
        DVec3::new(t(0), t(3), t(6)),
        DVec3::new(t(1), t(4), t(7)),
        DVec3::new(t(2), t(5), t(8)),
    );
    let c = DVec3::new(t(9), t(10), t(11));
    // Singular values of M from the eigenvalues of MᵀM.
    let (eigenvalues, _) =
        super::super::align::symmetric_eigen((m.transpose() * m).to_cols_array_2d());
    let is_plausible = m.determinant() > 0.0
        && eigenvalues
            .iter()
            .all(|&e| e.is_finite() && (0.25..=4.0).contains(&e));
    is_plausible.then(|| (m, c - m * centre))
}
