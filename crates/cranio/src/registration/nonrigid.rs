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
//!   `diag(c) + k·AᵀA` is factored numerically once per step; `G = AᵀA`, the pattern and its
//!   symbolic analysis ([`crate::solve::SparseCholesky::analyze`]) are computed once per
//!   registration ([`NonrigidSolver`]), a refactorisation only rescales `G` and adds `c` to the
//!   diagonal. Within a step, later iterations only change the
//!   targets: `T_i = X_i + min(1, W_i / c_i) · δ_i` (a vertex without correspondences is held where
//!   it is and moved by the bending term only — a proximal step whose fixed point is the minimiser
//!   of the pruned energy).
//!
//! The schedule runs from stiff to soft (default `k = 20, 5, 1, 0.2`, 3 iterations each; a step
//! may end early by [`NonrigidOptions::step_tolerance`]). The solver's assembly and symbolic
//! analysis, mostly on one thread, run beside the first correspondence search (skull, 69k v:
//! 2.52 vs 2.69 s per registration in alternating runs of both versions). After each solve the template's BVH
//! (for the scan → template queries) is refitted to the new positions
//! ([`crate::spatial::Bvh::refit`]: same tree, recomputed boxes, exact answers) instead of being
//! rebuilt.
//!
//! The numeric factorisations and solves run on one thread by default
//! ([`NonrigidOptions::parallelism`]; the results are identical for any setting): faer's
//! parallel supernodal kernels gained nothing on this 2-core machine and lost when the cores
//! were busy. Registration bench, same run, another heavy job beside it: the skull (69k v)
//! nonrigid median 4.44 s sequential vs 5.56 s with faer's global parallelism (one
//! factorisation 269 vs 285 ms, one solve 51 vs 62 ms); the skin (24.5k v) 1.16 vs 1.12 s
//! (another run: 0.94 vs 1.28 s). Entry points: [`nonrigid_deform`], [`NonrigidSolver`].

use super::correspondence::{
    backward_pairs, forward_pairs, prune_by_distance, target_samples, CorrespondenceOptions,
    Correspondences,
};
use super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::{FitState, RegistrationError, Stage};
use crate::laplace::{laplacian_triplets, mixed_voronoi_areas};
use crate::mesh::TriMesh;
use crate::procrustes::Similarity;
use crate::solve::{
    sparse_from_triplets, CholeskyOptions, Parallelism, SolveError, SparseCholesky,
};
use faer::sparse::linalg::matmul::sparse_sparse_matmul;
use faer::sparse::SparseColMat;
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
    /// A step ends before `iterations_per_step` once an iteration's solve lowers the energy of
    /// its pairs by at most this fraction (0: always run every iteration).
    pub step_tolerance: f64,
    pub correspondences: CorrespondenceOptions,
    /// Threads of the factorisations and solves (see the module docs; the results do not
    /// depend on it).
    pub parallelism: Parallelism,
}

impl Default for NonrigidOptions {
    fn default() -> Self {
        Self {
            stiffness: vec![20.0, 5.0, 1.0, 0.2],
            iterations_per_step: 3,
            min_confidence: 0.05,
            step_tolerance: 0.0,
            // No trimming: the trimmed pairs would be the regions not yet reached, which then
            // never get pulled; outliers are dropped by the median rule instead.
            correspondences: CorrespondenceOptions {
                min_distance: 1.0,
                keep_fraction: 1.0,
                ..Default::default()
            },
            parallelism: Parallelism::Sequential,
        }
    }
}

impl NonrigidOptions {
    /// Options for fitting a head template to an FSTT offset surface (§4.3) with the regions the
    /// offset cannot represent masked out: template → scan pairs up to 10 mm are kept (vertices
    /// beside the masks start far from the offset and would otherwise never be pulled; scan →
    /// template pairs keep the default 1 mm floor, so offset points in cavities do not pull the
    /// template), and a fifth, softer step (`k = 0.05`) lets the fit follow the smooth offset.
    /// On a phantom subject (true radii; nose, lips, eyes, ears masked) this lowers the RMS to the
    /// offset from 1.08 mm to 0.45 mm, at 0.73 mm (was 0.69 mm) to the true skin; on the face
    /// region an offset can represent ([`crate::fstt::face_region`]) 0.11 mm and 0.31 mm.
    pub fn offset_fit() -> Self {
        let default = Self::default();
        Self {
            stiffness: vec![20.0, 5.0, 1.0, 0.2, 0.05],
            correspondences: CorrespondenceOptions {
                forward_min_distance: Some(10.0),
                ..default.correspondences
            },
            ..default
        }
    }
}

/// The prepared bending + fit system of one template (see the module docs): the normal matrix
/// `diag(c) + k·G` with the Gram matrix `G = AᵀA` of `A = ē·M^{-½}L` assembled once (upper
/// triangle plus the full diagonal), its symbolic Cholesky analysis done once, and a numeric
/// refactorisation only when `k` or `c` change ([`NonrigidSolver::set_weights`]).
#[derive(Clone, Debug)]
pub struct NonrigidSolver {
    rest: Vec<DVec3>,
    /// `A` (`#V×#V`).
    bending: SparseColMat<usize, f64>,
    /// `G` on the pattern of `normal`.
    gram: Vec<f64>,
    /// `diag(c) + k·G`, upper triangle (every diagonal entry present).
    normal: SparseColMat<usize, f64>,
    /// Slot of diagonal entry `i` in `normal`'s values.
    diagonal_slots: Vec<usize>,
    /// `G·X₀` (`#V×3`).
    bending_rhs: Mat<f64>,
    cholesky: SparseCholesky,
    stiffness: f64,
    coefficients: Vec<f64>,
    is_stale: bool,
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

/// `A·X` for `A` (CSC) and `X` `#V` points.
fn sparse_times_points(a: &SparseColMat<usize, f64>, x: &[DVec3]) -> Vec<DVec3> {
    let mut out = vec![DVec3::ZERO; a.nrows()];
    for (j, &xj) in x.iter().enumerate() {
        let rows = a.symbolic().row_idx_of_col_raw(j);
        for (&i, &v) in rows.iter().zip(a.val_of_col(j)) {
            out[i] += v * xj;
        }
    }
    out
}

impl NonrigidSolver {
    /// Assembles `ē·M^{-½}L` of `template` (its positions are `X₀`) and `G`, and analyses the
    /// pattern (stiffness 1 and coefficients 1 until [`NonrigidSolver::set_weights`]); the
    /// factorisations and solves run with `parallelism`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] if the pattern cannot be analysed.
    pub fn new(template: &TriMesh, parallelism: Parallelism) -> Result<Self, RegistrationError> {
        const WHAT: &str = "nonrigid normal equations";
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
        let bending = sparse_from_triplets(n, n, &triplets);
        if bending.val().iter().any(|v| !v.is_finite()) {
            return Err(SolveError::NonFinite {
                what: WHAT,
                location: "bending matrix",
            }
            .into());
        }
        let faer_error = |e: faer::sparse::FaerError| SolveError::Faer {
            what: WHAT,
            cause: format!("{e:?}"),
        };
        let transposed = bending
            .as_ref()
            .transpose()
            .to_col_major()
            .map_err(faer_error)?;
        let gram = sparse_sparse_matmul(
            transposed.as_ref(),
            bending.as_ref(),
            1.0,
            faer::get_global_parallelism(),
        )
        .map_err(faer_error)?;
        // Upper triangle of G plus the full diagonal (an isolated vertex has an empty column).
        let mut upper: Vec<(usize, usize, f64)> = Vec::with_capacity(gram.val().len() / 2 + n);
        for j in 0..n {
            let rows = gram.symbolic().row_idx_of_col_raw(j);
            for (&i, &v) in rows.iter().zip(gram.val_of_col(j)) {
                if i < j {
                    upper.push((i, j, v));
                }
            }
            upper.push((j, j, 0.0));
            let diagonal = rows.iter().position(|&i| i == j);
            if let Some(p) = diagonal {
                upper.push((j, j, gram.val_of_col(j)[p]));
            }
        }
        let normal = sparse_from_triplets(n, n, &upper);
        drop(upper);
        let col_ptr = normal.symbolic().col_ptr();
        // Rows are sorted per column and the diagonal is the last entry of the upper triangle.
        let diagonal_slots: Vec<usize> = (0..n).map(|j| col_ptr[j + 1] - 1).collect();
        let rest = template.positions.clone();
        let bending_rhs = to_mat(&{
            let ax0 = sparse_times_points(&bending, &rest);
            // Aᵀ(A X₀) = G X₀.
            sparse_times_points(&transposed, &ax0)
        });
        let options = CholeskyOptions {
            parallelism,
            ..Default::default()
        };
        let cholesky = SparseCholesky::analyze(normal.symbolic(), options, WHAT)?;
        Ok(Self {
            rest,
            bending,
            gram: normal.val().to_vec(),
            normal,
            diagonal_slots,
            bending_rhs,
            cholesky,
            stiffness: 1.0,
            coefficients: vec![1.0; n],
            is_stale: true,
            factorizations: 0,
        })
    }

    /// The undeformed positions `X₀`.
    pub fn rest(&self) -> &[DVec3] {
        &self.rest
    }

    /// Sets stiffness `k` and coefficients `c` (`#V`), and refactors numerically (the symbolic
    /// analysis is reused).
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] on a failed factorisation.
    ///
    /// # Panics
    /// If `coefficients` is not `#V` long, or a weight is negative or not finite.
    #[track_caller]
    pub fn set_weights(
        &mut self,
        stiffness: f64,
        coefficients: &[f64],
    ) -> Result<(), RegistrationError> {
        assert_eq!(
            coefficients.len(),
            self.rest.len(),
            "one coefficient per vertex"
        );
        assert!(
            stiffness.is_finite()
                && stiffness >= 0.0
                && coefficients.iter().all(|c| c.is_finite() && *c >= 0.0),
            "stiffness and coefficients must be finite and ≥ 0"
        );
        self.stiffness = stiffness;
        self.coefficients.copy_from_slice(coefficients);
        self.refactor()
    }

    fn refactor(&mut self) -> Result<(), RegistrationError> {
        let k = self.stiffness;
        let values = self.normal.val_mut();
        for (v, g) in values.iter_mut().zip(&self.gram) {
            *v = k * g;
        }
        for (&s, &c) in self.diagonal_slots.iter().zip(&self.coefficients) {
            values[s] += c;
        }
        self.is_stale = true;
        self.factorizations += 1;
        self.cholesky.factor(self.normal.as_ref())?;
        self.is_stale = false;
        Ok(())
    }

    /// The energy `Σ c_i ‖X_i − T_i‖² + k ‖A (X − X₀)‖²` at `x`.
    fn energy(&self, x: &[DVec3], targets: &[DVec3]) -> f64 {
        let displacement: Vec<DVec3> = x.iter().zip(&self.rest).map(|(a, b)| *a - *b).collect();
        let bending: f64 = sparse_times_points(&self.bending, &displacement)
            .iter()
            .map(|v| v.length_squared())
            .sum();
        let fit: f64 = x
            .iter()
            .zip(targets)
            .zip(&self.coefficients)
            .map(|((a, t), c)| c * a.distance_squared(*t))
            .sum();
        fit + self.stiffness * bending
    }

    /// Minimises the energy for targets `T` (`#V`); returns `(X, energy at current, energy at X)`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`].
    ///
    /// # Panics
    /// If `current` or `targets` is not `#V` long.
    #[track_caller]
    pub fn solve(
        &mut self,
        current: &[DVec3],
        targets: &[DVec3],
    ) -> Result<(Vec<DVec3>, f64, f64), RegistrationError> {
        let n = self.rest.len();
        assert!(
            current.len() == n && targets.len() == n,
            "#V points expected"
        );
        if self.is_stale {
            self.refactor()?;
        }
        let k = self.stiffness;
        let mut rhs = Mat::from_fn(n, 3, |i, j| {
            k * self.bending_rhs[(i, j)] + self.coefficients[i] * targets[i][j]
        });
        if !(0..3).all(|j| (0..n).all(|i| rhs[(i, j)].is_finite())) {
            return Err(SolveError::NonFinite {
                what: "nonrigid normal equations",
                location: "right-hand side",
            }
            .into());
        }
        self.cholesky.solve_in_place(rhs.as_mut());
        let x = from_mat(&rhs);
        let energy_start = self.energy(current, targets);
        let energy = self.energy(&x, targets);
        Ok((x, energy_start, energy))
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
    let mut surface = template.clone();
    let n = surface.mesh.vertex_count();
    let template_samples = strided_indices(n, options.correspondences.max_samples);
    let scan_samples = target_samples(target, options.correspondences.max_samples);
    let correspondences = &options.correspondences;
    // One iteration's pruned pairs; the previous closest scan points (`hints`) bound the
    // template → scan searches.
    let pairs_of = |surface: &TemplateSurface, hints: &mut Vec<Option<DVec3>>| {
        let forward = forward_pairs(
            surface,
            target,
            target_from_template,
            &template_samples,
            correspondences,
            Some(hints),
        );
        let mut pairs = Correspondences {
            forward,
            backward: backward_pairs(
                surface,
                target,
                target_from_template,
                &scan_samples,
                correspondences,
            ),
        };
        prune_by_distance(&mut pairs, correspondences);
        pairs
    };
    let mut hints = Vec::new();
    // The solver's assembly and symbolic analysis (mostly one thread) overlap the first
    // correspondence search.
    let (solver, first_pairs) = rayon::join(
        || NonrigidSolver::new(&template.mesh, options.parallelism),
        || pairs_of(&surface, &mut hints),
    );
    let mut solver = solver?;
    let mut first_pairs = Some(first_pairs);
    let mut rms = f64::NAN;
    let mut iteration = 0;
    for (step, &stiffness) in options.stiffness.iter().enumerate() {
        let mut coefficients: Option<Vec<f64>> = None;
        for inner in 0..options.iterations_per_step {
            let pairs = match first_pairs.take() {
                Some(pairs) => pairs,
                None => pairs_of(&surface, &mut hints),
            };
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
            let current = &surface.mesh.positions;
            let targets: Vec<DVec3> = (0..n)
                .map(|i| current[i] + (confidence[i] / c[i]).min(1.0) * offsets[i])
                .collect();
            let (positions, energy_start, energy) = solver.solve(current, &targets)?;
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
            // Later iterations of a step only refresh the pairs: once a solve barely lowers the
            // energy of its pairs, they have settled and the next stiffness follows.
            if inner > 0 && energy_start - energy <= options.step_tolerance * energy_start {
                break;
            }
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
