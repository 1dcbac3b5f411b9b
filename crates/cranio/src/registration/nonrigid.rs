//! Fine-scale nonrigid deformation of the template towards the scan (§3, §4.3): per-vertex
//! displacements `D` (`#V×3`) minimising fit + bending energy under a stiffness schedule.
//!
//! Energy, in the template frame (mm), with `X = X₀ + D` the deformed template (`#V×3`):
//!
//! `E(X) = Σ_i c_i ‖X_i − T_i‖²  +  k · ‖ē · M^{-½} L (X − X₀)‖²_F`
//!
//! - `L`: cotangent Laplacian of the undeformed template `X₀` (`#V×#V`), `M = diag(A)` its mixed
//!   Voronoi areas, `ē` its mean edge length. `M^{-½}L` is the area-normalised Laplacian, so the
//!   bending term is `∫‖ΔD‖²` times `ē²`; the `ē` factor makes `k` dimensionless (bending and fit
//!   are comparable per vertex at `k = 1` on any mesh resolution).
//! - Fit: each vertex has a displacement target `δ_i` and a confidence `W_i ∈ [0, 1]` from the
//!   correspondences of this iteration: template vertex → closest scan point (weight 1), and scan
//!   sample → closest template surface point, its offset distributed to the triangle's corners by
//!   the barycentric coordinates (weights `b_j` times the sample's area weight). `δ_i` is the
//!   weighted mean offset, `W_i = min(1, Σ weights)`.
//! - Pattern and factorisations: the diagonal coefficients `c_i` are fixed for a whole stiffness
//!   step (`c_i = max(W_i, ε)` from the step's first correspondences), so the normal matrix
//!   `diag(c) + k·AᵀA` is factored once per step (the symbolic analysis once in total, by
//!   [`crate::solve::PreparedLeastSquares`]). Within a step, later iterations only change the
//!   targets: `T_i = X_i + min(1, W_i / c_i) · δ_i` (a vertex without correspondences is held where
//!   it is and moved by the bending term only — a proximal step whose fixed point is the minimiser
//!   of the pruned energy).
//!
//! The schedule runs from stiff to soft (default `k = 20, 5, 1, 0.2`, 3 iterations each).

use super::correspondence::{find_correspondences, target_samples, CorrespondenceOptions};
use super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::{FitState, RegistrationError, Stage};
use crate::laplace::{laplacian_triplets, mixed_voronoi_areas};
use crate::mesh::TriMesh;
use crate::procrustes::Similarity;
use crate::solve::{BlockId, DiagonalId, LeastSquares, PreparedLeastSquares};
use faer::Mat;
use glam::DVec3;

/// Options of [`nonrigid_deform`].
#[derive(Clone, Debug, PartialEq)]
pub struct NonrigidOptions {
    /// Relative bending stiffness `k` per step, stiff to soft.
    pub stiffness: Vec<f64>,
    /// ICP iterations (correspondences + solve) per stiffness step.
    pub iterations_per_step: usize,
    /// Fit coefficient of vertices without correspondences in a step (`ε`).
    pub min_confidence: f64,
    pub correspondences: CorrespondenceOptions,
}

impl Default for NonrigidOptions {
    fn default() -> Self {
        Self {
            stiffness: vec![20.0, 5.0, 1.0, 0.2],
            iterations_per_step: 3,
            min_confidence: 0.05,
            // No trimming: the trimmed pairs would be the regions not yet reached, which then
            // never get pulled; outliers are dropped by the median rule instead.
            correspondences: CorrespondenceOptions {
                min_distance: 1.0,
                keep_fraction: 1.0,
                ..Default::default()
            },
        }
    }
}

/// The prepared bending + fit system of one template (see the module docs).
#[derive(Clone, Debug)]
pub struct NonrigidSolver {
    rest: Vec<DVec3>,
    system: PreparedLeastSquares,
    bending: BlockId,
    fit: DiagonalId,
    /// Number of numeric factorisations done so far.
    pub factorizations: usize,
}

fn to_mat(points: &[DVec3]) -> Mat<f64> {
    Mat::from_fn(points.len(), 3, |i, j| points[i][j])
}

fn from_mat(m: &Mat<f64>) -> Vec<DVec3> {
    (0..m.nrows())
        .map(|i| DVec3::new(m[(i, 0)], m[(i, 1)], m[(i, 2)]))
        .collect()
}

impl NonrigidSolver {
    /// Assembles `ē·M^{-½}L` of `template` (its positions are `X₀`) and analyses the pattern.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] if the system cannot be factored.
    pub fn new(template: &TriMesh) -> Result<Self, RegistrationError> {
        let n = template.vertex_count();
        let areas = mixed_voronoi_areas(template);
        let mean_area = areas.iter().sum::<f64>() / n.max(1) as f64;
        let floor = 1e-3 * mean_area.max(f64::MIN_POSITIVE);
        let edge = template.mean_edge_length();
        let row_scale: Vec<f64> = areas.iter().map(|a| edge / a.max(floor).sqrt()).collect();
        let triplets: Vec<_> = laplacian_triplets(template)
            .into_iter()
            .map(|(i, j, v)| (i, j, v * row_scale[i]))
            .collect();
        let rest = template.positions.clone();
        // B = A·X₀ (`#V×3`), so that the block measures the bending of the displacement.
        let mut rhs = Mat::<f64>::zeros(n, 3);
        for &(i, j, v) in &triplets {
            for k in 0..3 {
                rhs[(i, k)] += v * rest[j][k];
            }
        }
        let a = crate::solve::sparse_from_triplets(n, n, &triplets);
        let mut problem = LeastSquares::new(n, 3);
        let bending = problem.add_block(1.0, a, rhs);
        let fit = problem.add_diagonal(1.0, vec![1.0; n], Some(to_mat(&rest)));
        let system = problem.prepare()?;
        Ok(Self {
            rest,
            system,
            bending,
            fit,
            factorizations: 1,
        })
    }

    /// The undeformed positions `X₀`.
    pub fn rest(&self) -> &[DVec3] {
        &self.rest
    }

    /// Sets stiffness `k` and coefficients `c` (`#V`), and refactors numerically.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] on a failed factorisation.
    pub fn set_weights(
        &mut self,
        stiffness: f64,
        coefficients: &[f64],
    ) -> Result<(), RegistrationError> {
        self.system.set_block_weight(self.bending, stiffness);
        self.system.set_diagonal(self.fit, 1.0, coefficients);
        self.system.refactor()?;
        self.factorizations += 1;
        Ok(())
    }

    /// Minimises the energy for targets `T` (`#V`); returns `(X, energy at current, energy at X)`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`].
    pub fn solve(
        &mut self,
        current: &[DVec3],
        targets: &[DVec3],
    ) -> Result<(Vec<DVec3>, f64, f64), RegistrationError> {
        self.system.set_diagonal_target(self.fit, to_mat(targets));
        let energy_start = self.system.problem().energy(to_mat(current).as_ref());
        let x = self.system.solve()?;
        let energy = self.system.problem().energy(x.as_ref());
        Ok((from_mat(&x), energy_start, energy))
    }
}

/// Per-vertex mean offsets `δ` and confidences `W` from one iteration's correspondences.
fn vertex_offsets(
    template: &TemplateSurface,
    pairs: &super::correspondence::Correspondences,
) -> (Vec<DVec3>, Vec<f64>) {
    let n = template.mesh.vertex_count();
    let mut sum = vec![DVec3::ZERO; n];
    let mut weight = vec![0.0; n];
    for p in &pairs.forward {
        let v = p.vertex as usize;
        sum[v] += p.target - template.mesh.positions[v];
        weight[v] += 1.0;
    }
    for p in &pairs.backward {
        let face = template.mesh.faces[p.triangle as usize];
        let offset = p.target - p.template;
        for (&v, &b) in face.iter().zip(&p.barycentric) {
            let w = p.weight * b.max(0.0);
            sum[v as usize] += w * offset;
            weight[v as usize] += w;
        }
    }
    let offsets = sum
        .iter()
        .zip(&weight)
        .map(|(s, &w)| if w > 0.0 { *s / w } else { DVec3::ZERO })
        .collect();
    let confidence = weight.iter().map(|w| w.min(1.0)).collect();
    (offsets, confidence)
}

/// The outcome of [`nonrigid_deform`].
#[derive(Clone, Debug)]
pub struct NonrigidResult {
    /// `#V` deformed template positions (template frame).
    pub positions: Vec<DVec3>,
    /// RMS of the last iteration's pairs after its solve (mm, template frame).
    pub rms: f64,
    pub factorizations: usize,
}

/// Deforms `template` (template frame; its positions are the rest shape `X₀`) towards `target`
/// (scan frame, related by the fixed `target_from_template`). Reports one [`FitState`] per
/// iteration with stage [`Stage::Nonrigid`] (`energy_start` / `energy`: the step's quadratic
/// energy, per vertex, before and after the solve with fixed correspondences).
///
/// # Errors
/// [`RegistrationError::NoCorrespondences`] or [`RegistrationError::Solve`].
pub fn nonrigid_deform(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    options: &NonrigidOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<NonrigidResult, RegistrationError> {
    let mut solver = NonrigidSolver::new(&template.mesh)?;
    let mut surface = template.clone();
    let n = surface.mesh.vertex_count();
    let template_samples = strided_indices(n, options.correspondences.max_samples);
    let scan_samples = target_samples(target, options.correspondences.max_samples);
    let mut rms = f64::NAN;
    let mut iteration = 0;
    for (step, &stiffness) in options.stiffness.iter().enumerate() {
        let mut coefficients: Option<Vec<f64>> = None;
        for _ in 0..options.iterations_per_step {
            let pairs = find_correspondences(
                &surface,
                target,
                target_from_template,
                &template_samples,
                &scan_samples,
                &options.correspondences,
            );
            if pairs.len() < 3 {
                return Err(RegistrationError::NoCorrespondences {
                    stage: Stage::Nonrigid { step, stiffness },
                    count: pairs.len(),
                });
            }
            let (offsets, confidence) = vertex_offsets(&surface, &pairs);
            let c = match &coefficients {
                Some(c) => c,
                None => {
                    let c: Vec<f64> = confidence
                        .iter()
                        .map(|w| w.max(options.min_confidence))
                        .collect();
                    solver.set_weights(stiffness, &c)?;
                    coefficients.insert(c)
                }
            };
            let current = surface.mesh.positions.clone();
            let targets: Vec<DVec3> = (0..n)
                .map(|i| current[i] + (confidence[i] / c[i]).min(1.0) * offsets[i])
                .collect();
            let (positions, energy_start, energy) = solver.solve(&current, &targets)?;
            surface.set_positions(positions);
            rms = pairs_rms(&surface, &pairs);
            on_state(&FitState {
                stage: Stage::Nonrigid { step, stiffness },
                iteration,
                energy_start: energy_start / n as f64,
                energy: energy / n as f64,
                rms,
                correspondences: pairs.len(),
                target_from_template: *target_from_template,
            });
            iteration += 1;
        }
    }
    Ok(NonrigidResult {
        positions: surface.mesh.positions,
        rms,
        factorizations: solver.factorizations,
    })
}

/// RMS of fixed pairs at the surface's current positions.
fn pairs_rms(surface: &TemplateSurface, pairs: &super::correspondence::Correspondences) -> f64 {
    let x = &surface.mesh.positions;
    let mut sum = 0.0;
    for p in &pairs.forward {
        sum += x[p.vertex as usize].distance_squared(p.target);
    }
    for p in &pairs.backward {
        let f = surface.mesh.faces[p.triangle as usize];
        let q = p.barycentric[0] * x[f[0] as usize]
            + p.barycentric[1] * x[f[1] as usize]
            + p.barycentric[2] * x[f[2] as usize];
        sum += q.distance_squared(p.target);
    }
    (sum / pairs.len().max(1) as f64).sqrt()
}
