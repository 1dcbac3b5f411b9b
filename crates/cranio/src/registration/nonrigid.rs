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
//! - Pattern and factorisations: the diagonal coefficients `c_i = max(W_i, ε)` are fixed for a
//!   whole stiffness step, taken from the previous iteration's confidences (the first step takes
//!   its own first pairs), so the normal matrix `diag(c) + k·AᵀA` is factored numerically once
//!   per step, on a thread of its own ([`NonrigidSolver::begin_weights`]) beside the previous
//!   step's last solve and the step's first search (docs/decisions.md D7). `G = AᵀA`, the
//!   pattern and its symbolic analysis ([`crate::solve::SparseCholesky::analyze`]) are computed
//!   once per registration ([`NonrigidSolver`]); a refactorisation only rescales `G` and adds
//!   `c` to the diagonal. Within a step, later iterations only change the targets:
//!   `T_i = X_i + min(1, W_i / c_i) · δ_i` (a vertex without correspondences is held where it is
//!   and moved by the bending term only — a proximal step whose fixed point is the minimiser of
//!   the pruned energy).
//! - Landmarks (when the registration starts from them, [`SurfaceLandmark`]): each adds
//!   `λ_k ‖Σ_j b_j X_j − P‖²` with `λ_k` = [`NonrigidOptions::landmark_weight`] × the step's `k`,
//!   distributed to the triangle's corners like a scan → template pair (added to `c_i` and
//!   `T_i`), so landmarks steer the stiff steps and fade in the soft ones.
//!
//! The schedule runs from stiff to soft (default `k = 100, 20, 5, 1, 0.2`, 3 iterations each,
//! the first step's count settable apart: [`NonrigidOptions::first_step_iterations`]; a step
//! may end early by [`NonrigidOptions::step_tolerance`]). The solver's assembly and symbolic
//! analysis run beside the affine iterations (or the first correspondence search when there
//! are none). After each solve the template's BVH is refitted to the new positions
//! ([`crate::spatial::Bvh::refit`]: same tree, exact answers), and each iteration's closest
//! points bound the next iteration's searches in both directions
//! ([`super::correspondence::find_correspondences_near`]).
//!
//! Deviations from the paper (each with its evidence in `docs/decisions.md`, its figures in
//! `docs/benchmarks.md`):
//! - **Affine iterations** (D1; [`NonrigidOptions::affine_iterations`]): before the schedule,
//!   point-to-plane affine ICP (12 unknowns) takes the template to `X = M X₀ + b` and the
//!   bending is measured from that shape, as the cotangent Laplacian does not annihilate a
//!   stretch of a curved surface. Set it to 0 for busts (`cranio register --no-affine`).
//! - **Articulated part** (D2; [`NonrigidOptions::part_weights`]): after the affine iterations,
//!   as many iterations fit a rigid motion of a part (the mandible), each vertex moved by its
//!   part weight ([`super::part`]), as the bending resists an opening jaw.
//! - **Normal offset** (D3; [`NonrigidOptions::normal_offset_iterations`]): the template moves
//!   along its unit normals by a smooth scalar field `a` (`Σ c_i (a_i − τ_i)² + k ‖A a‖²`) and
//!   the bending is measured from that offset shape, as an uneven inflation of a curved surface
//!   bends.
//! - **Capped searches** (D4; [`NonrigidOptions::search_cap`]): the searches only look for pairs
//!   within twice the previous iteration's distance bound of their direction
//!   ([`CorrespondenceHints::capped`]); queries beyond it count as infinitely far in the median
//!   rule, and a direction whose bound comes out beyond its cap is searched again in full.
//! - **Anderson acceleration** (D5; [`NonrigidOptions::acceleration`]): within a step, new pairs
//!   then a solve is a linearly converging fixed-point iteration `X ← G(X)`; from the second
//!   iteration the next start is the one-step Anderson combination of the last two solves
//!   (`anderson_step`; Zhang, Yao & Deng 2021), except for the schedule's very last solve.
//!
//! The numeric factorisations and solves run on one thread by default
//! ([`NonrigidOptions::parallelism`]; the results are identical for any setting; D6), and the
//! solves run the two halves of the factor's elimination tree side by side ([`crate::solve`]).
//!
//! Entry points: [`nonrigid_deform`], [`NonrigidSolver`].

use super::correspondence::{
    find_correspondences_near, target_samples, CorrespondenceHints, CorrespondenceOptions,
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
use faer::sparse::{SparseColMat, SparseColMatRef, SymbolicSparseColMat};
use faer::Mat;
use glam::DVec3;
use std::sync::Arc;

/// Options of [`nonrigid_deform`].
#[derive(Clone, Debug, PartialEq)]
pub struct NonrigidOptions {
    /// Relative bending stiffness `k` per step, stiff to soft.
    pub stiffness: Vec<f64>,
    /// ICP iterations (correspondences + solve) per stiffness step.
    pub iterations_per_step: usize,
    /// Iterations of the first (stiffest) step instead (`None`: `iterations_per_step`). There
    /// the template slides along the scan as a whole, a fraction of the remaining way per
    /// iteration, and where it ends is where the vertices stay (see [`NonrigidOptions::skin`]).
    pub first_step_iterations: Option<usize>,
    /// Fit coefficient of vertices without correspondences in a step (`ε`).
    pub min_confidence: f64,
    /// A step ends before its iterations are done once an iteration's solve lowers the energy of
    /// its pairs by at most this fraction (0: always run every iteration).
    pub step_tolerance: f64,
    pub correspondences: CorrespondenceOptions,
    /// Threads of the factorisations and solves (see the module docs; the results do not
    /// depend on it).
    pub parallelism: Parallelism,
    /// Fit coefficient of each landmark pair ([`SurfaceLandmark`]) relative to the step's
    /// stiffness: a landmark weighs `landmark_weight · k` (a vertex with a full correspondence
    /// weighs 1), so it guides the stiff steps, where the template slides as a whole, and fades in
    /// the soft ones, where a single point must not dent the surface. 0 ignores landmarks.
    pub landmark_weight: f64,
    /// Affine ICP iterations before the stiffness schedule (0: none); see
    /// [`nonrigid_deform`].
    pub affine_iterations: usize,
    /// Correspondence samples per direction of the affine iterations (12 unknowns).
    pub affine_samples: usize,
    /// Per-template-vertex weights in `[0, 1]` of a part that moves rigidly relative to the
    /// rest of the template (the mandible; 1: moves with it), fitted after the affine
    /// iterations ([`nonrigid_deform`], "articulated part"); `None`: no part motion. Must have
    /// one weight per template vertex.
    pub part_weights: Option<Vec<f64>>,
    /// Normal-offset iterations after the affine (and part) iterations, before the stiffness
    /// schedule (at most; 0: none): the template moves along its normals by a smooth scalar
    /// field, and the bending is then measured from that offset shape ([`nonrigid_deform`],
    /// "normal offset"; `cranio register --normal-offset N`).
    pub normal_offset_iterations: usize,
    /// Relative stiffness `k` of the normal-offset field's bending `k ‖A a‖²` (default 1000: a
    /// smooth, nearly even offset; a softer field carries the template's features, still
    /// misplaced along the surface, into the offset; docs/decisions.md D3).
    pub normal_offset_stiffness: f64,
    /// Anderson acceleration of the iterations within each stiffness step ([`nonrigid_deform`]).
    pub acceleration: bool,
    /// The correspondence searches look for pairs within this factor of the previous search's
    /// distance bounds ([`CorrespondenceHints::capped`], module docs); `None`: exact searches.
    pub search_cap: Option<f64>,
}

impl Default for NonrigidOptions {
    fn default() -> Self {
        Self {
            stiffness: vec![100.0, 20.0, 5.0, 1.0, 0.2],
            iterations_per_step: 3,
            first_step_iterations: None,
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
            landmark_weight: 1.0,
            affine_iterations: 10,
            affine_samples: 5_000,
            part_weights: None,
            normal_offset_iterations: 0,
            normal_offset_stiffness: 1000.0,
            acceleration: true,
            search_cap: Some(2.0),
        }
    }
}

impl NonrigidOptions {
    /// The iterations of stiffness step `step`.
    pub fn step_iterations(&self, step: usize) -> usize {
        match self.first_step_iterations {
            Some(first) if step == 0 => first,
            _ => self.iterations_per_step,
        }
    }

    /// Keeps template → scan pairs up to `mm` (template frame) whatever the median rule's
    /// bound ([`CorrespondenceOptions::forward_min_distance`]): a region of the template that
    /// starts farther from the scan than the bound of the others is still pulled. Scan →
    /// template pairs keep their floor, so scan points in cavities do not pull the template.
    pub fn with_reach(mut self, mm: f64) -> Self {
        self.correspondences.forward_min_distance = Some(mm);
        self
    }

    /// Options for a skin (head) template (docs/decisions.md D8): the default with a reach of
    /// [`SKIN_REACH`] mm ([`NonrigidOptions::with_reach`]): under the chin and at the throat a
    /// subject's skin can lie 5–10 mm from the template's after the affine iterations, beyond
    /// the 1 mm floor of the median rule, and those vertices would never be pulled. Not the
    /// skull's default: there inner and outer tables, arches and teeth give pairs to the wrong
    /// sheet. `cranio build` keeps the defaults for its skins too.
    ///
    /// It also runs [`SKIN_FIRST_STEP_ITERATIONS`] iterations at the first stiffness
    /// ([`NonrigidOptions::first_step_iterations`]) instead of 3: there the stiff template
    /// slides along the scan as a whole, a fraction of the remaining way per iteration, and
    /// the smooth cheeks, cranium and neck give the later, softer steps nothing to correct the
    /// vertices' places by (the skull keeps 3: its registration time is the constraint).
    ///
    /// And up to [`SKIN_NORMAL_OFFSET_ITERATIONS`] normal-offset iterations before the schedule
    /// ([`NonrigidOptions::normal_offset_iterations`], D3): a thicker or thinner soft tissue
    /// moves the skin along its normals, and measured from the template that uneven inflation
    /// of a curved surface bends, so the vertices slid to where it bends less (the neck).
    pub fn skin() -> Self {
        Self {
            first_step_iterations: Some(SKIN_FIRST_STEP_ITERATIONS),
            normal_offset_iterations: SKIN_NORMAL_OFFSET_ITERATIONS,
            ..Self::default().with_reach(SKIN_REACH)
        }
    }

    /// Options for fitting a head template to an FSTT offset surface (§4.3) with the regions the
    /// offset cannot represent masked out: template → scan pairs up to 10 mm are kept
    /// ([`NonrigidOptions::with_reach`]; vertices beside the masks start far from the offset and
    /// would otherwise never be pulled), and a sixth, softer step (`k = 0.05`) lets the fit
    /// follow the smooth offset. Mask the skin without bone beneath as well
    /// ([`crate::fstt::bone_beneath`]), not only the neck's lower part: otherwise the skin under
    /// the chin is pulled onto the mandible's cap (docs/benchmarks.md, "Offset fit").
    pub fn offset_fit() -> Self {
        let default = Self::default().with_reach(10.0);
        Self {
            stiffness: default.stiffness.iter().copied().chain([0.05]).collect(),
            ..default
        }
    }
}

/// The reach of [`NonrigidOptions::skin`] (mm).
pub const SKIN_REACH: f64 = 10.0;

/// The first step's iterations of [`NonrigidOptions::skin`].
pub const SKIN_FIRST_STEP_ITERATIONS: usize = 10;

/// The normal-offset iterations of [`NonrigidOptions::skin`] (at most).
pub const SKIN_NORMAL_OFFSET_ITERATIONS: usize = 5;

/// The prepared bending + fit system of one template (see the module docs): the normal matrix
/// `diag(c) + k·G` with the Gram matrix `G = AᵀA` of `A = ē·M^{-½}L` assembled once (upper
/// triangle plus the full diagonal), its symbolic Cholesky analysis done once, and a numeric
/// refactorisation only when `k` or `c` change ([`NonrigidSolver::set_weights`], or
/// [`NonrigidSolver::begin_weights`] on another thread while the current factor still solves).
#[derive(Clone, Debug)]
pub struct NonrigidSolver {
    rest: Vec<DVec3>,
    /// `A` (`#V×#V`).
    bending: SparseColMat<usize, f64>,
    system: Arc<NormalSystem>,
    /// `G·X₀` (`#V×3`).
    bending_rhs: Mat<f64>,
    cholesky: SparseCholesky,
    /// The factor storage of the next [`NonrigidSolver::begin_weights`] (the previous factor).
    spare: Option<SparseCholesky>,
    stiffness: f64,
    coefficients: Vec<f64>,
    is_stale: bool,
    /// Number of numeric factorisations done so far.
    pub factorizations: usize,
}

/// The normal matrix `diag(c) + k·G` of a [`NonrigidSolver`] for any `k` and `c`: `G` on the
/// matrix's pattern (upper triangle, every diagonal entry present).
#[derive(Debug)]
struct NormalSystem {
    pattern: SymbolicSparseColMat<usize>,
    gram: Vec<f64>,
    /// Slot of diagonal entry `i` in the values.
    diagonal_slots: Vec<usize>,
}

impl NormalSystem {
    /// Factors `diag(c) + k·G` into `cholesky` (analysed for this pattern).
    fn factor(
        &self,
        cholesky: &mut SparseCholesky,
        stiffness: f64,
        coefficients: &[f64],
    ) -> Result<(), SolveError> {
        let mut values: Vec<f64> = self.gram.iter().map(|g| stiffness * g).collect();
        for (&s, &c) in self.diagonal_slots.iter().zip(coefficients) {
            values[s] += c;
        }
        cholesky.factor(SparseColMatRef::new(self.pattern.as_ref(), &values))
    }
}

/// A factorisation of [`NonrigidSolver::begin_weights`] running on its own thread.
#[derive(Debug)]
pub struct PendingWeights {
    stiffness: f64,
    coefficients: Vec<f64>,
    factoring: std::thread::JoinHandle<(SparseCholesky, Result<(), SolveError>)>,
}

impl PendingWeights {
    /// The coefficients `c` being factored.
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }
}

fn to_mat(points: &[DVec3]) -> Mat<f64> {
    Mat::from_fn(points.len(), 3, |i, j| points[i][j])
}

fn from_mat(m: &Mat<f64>) -> Vec<DVec3> {
    (0..m.nrows())
        .map(|i| DVec3::new(m[(i, 0)], m[(i, 1)], m[(i, 2)]))
        .collect()
}

/// `A·X` for `A` (CSC) and `X` `#V` points (or scalars).
fn sparse_times_points<T>(a: &SparseColMat<usize, f64>, x: &[T]) -> Vec<T>
where
    T: Copy + Default + std::ops::AddAssign + std::ops::Mul<f64, Output = T>,
{
    let mut out = vec![T::default(); a.nrows()];
    for (j, &xj) in x.iter().enumerate() {
        let rows = a.symbolic().row_idx_of_col_raw(j);
        for (&i, &v) in rows.iter().zip(a.val_of_col(j)) {
            out[i] += xj * v;
        }
    }
    out
}

/// `Aᵀ·Y` for `A` (CSC) and `Y` `#rows` points.
fn transpose_times_points(a: &SparseColMat<usize, f64>, y: &[DVec3]) -> Vec<DVec3> {
    (0..a.ncols())
        .map(|j| {
            let rows = a.symbolic().row_idx_of_col_raw(j);
            rows.iter()
                .zip(a.val_of_col(j))
                .map(|(&i, &v)| v * y[i])
                .sum()
        })
        .collect()
}

impl NonrigidSolver {
    /// Assembles `ē·M^{-½}L` of `template` (its positions are `X₀`) and `G`, and analyses the
    /// pattern (stiffness 1 and coefficients 1 until [`NonrigidSolver::set_weights`]); the
    /// factorisations and solves run with `parallelism`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] if the pattern cannot be analysed.
    pub fn new(template: &TriMesh, parallelism: Parallelism) -> Result<Self, RegistrationError> {
        let options = CholeskyOptions {
            parallelism,
            ..Default::default()
        };
        Self::with_options(template, options)
    }

    /// [`NonrigidSolver::new`] with all the options of its sparse Cholesky factor.
    ///
    /// # Errors
    /// As [`NonrigidSolver::new`].
    pub fn with_options(
        template: &TriMesh,
        options: CholeskyOptions,
    ) -> Result<Self, RegistrationError> {
        const WHAT: &str = "nonrigid normal equations";
        let n = template.vertex_count();
        let areas = mixed_voronoi_areas(template);
        let mean_area = areas.iter().sum::<f64>() / n.max(1) as f64;
        let floor = 1e-3 * mean_area.max(f64::MIN_POSITIVE);
        let edge = template.mean_edge_length();
        let row_scale: Vec<f64> = areas.iter().map(|a| edge / a.max(floor).sqrt()).collect();
        let mut triplets = laplacian_triplets(template);
        for (i, _, v) in &mut triplets {
            *v *= row_scale[*i];
        }
        let bending = sparse_from_triplets(n, n, &triplets);
        drop(triplets);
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
        // Upper triangle of G plus the full diagonal (an isolated vertex has an empty column),
        // read off G's sorted columns; the diagonal is each column's last entry.
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::with_capacity(gram.val().len() / 2 + n);
        let mut values = Vec::with_capacity(gram.val().len() / 2 + n);
        col_ptr.push(0);
        for j in 0..n {
            let rows = gram.symbolic().row_idx_of_col_raw(j);
            let mut diagonal = 0.0;
            for (&i, &v) in rows.iter().zip(gram.val_of_col(j)) {
                if i < j {
                    row_idx.push(i);
                    values.push(v);
                } else if i == j {
                    diagonal = v;
                }
            }
            row_idx.push(j);
            values.push(diagonal);
            col_ptr.push(row_idx.len());
        }
        let diagonal_slots: Vec<usize> = col_ptr[1..].iter().map(|&end| end - 1).collect();
        let normal = SparseColMat::new(
            SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx),
            values,
        );
        let rest = template.positions.clone();
        let bending_rhs = to_mat(&{
            let ax0 = sparse_times_points(&bending, &rest);
            // Aᵀ(A X₀) = G X₀.
            sparse_times_points(&transposed, &ax0)
        });
        let cholesky = SparseCholesky::analyze(normal.symbolic(), options, WHAT)?;
        let (pattern, gram) = normal.into_parts();
        Ok(Self {
            rest,
            bending,
            system: Arc::new(NormalSystem {
                pattern,
                gram,
                diagonal_slots,
            }),
            bending_rhs,
            cholesky,
            spare: None,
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

    /// Measures the bending from `rest` (`#V`; e.g. the template after an affine fit) instead:
    /// the energy becomes `k ‖A (X − rest)‖²` with the operator `A` of the original template.
    ///
    /// # Panics
    /// If `rest` is not `#V` long.
    #[track_caller]
    pub fn set_rest(&mut self, rest: Vec<DVec3>) {
        assert_eq!(rest.len(), self.rest.len(), "#V points expected");
        let a_rest = sparse_times_points(&self.bending, &rest);
        self.bending_rhs = to_mat(&transpose_times_points(&self.bending, &a_rest));
        self.rest = rest;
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
        self.check_weights(stiffness, coefficients);
        self.stiffness = stiffness;
        self.coefficients.copy_from_slice(coefficients);
        self.refactor()
    }

    /// [`NonrigidSolver::set_weights`] in two halves: the factorisation for `k` and `c` starts
    /// on a thread of its own, into a second factor, while [`NonrigidSolver::solve`] goes on
    /// with the current weights; [`NonrigidSolver::finish_weights`] waits for it and makes the
    /// new weights current. The same factor as `set_weights`, bit for bit.
    ///
    /// # Panics
    /// As [`NonrigidSolver::set_weights`].
    #[track_caller]
    pub fn begin_weights(&mut self, stiffness: f64, coefficients: Vec<f64>) -> PendingWeights {
        self.check_weights(stiffness, &coefficients);
        let mut cholesky = self.spare.take().unwrap_or_else(|| self.cholesky.sibling());
        let system = Arc::clone(&self.system);
        let c = coefficients.clone();
        let factoring = std::thread::spawn(move || {
            let result = system.factor(&mut cholesky, stiffness, &c);
            (cholesky, result)
        });
        PendingWeights {
            stiffness,
            coefficients,
            factoring,
        }
    }

    /// Waits for the factorisation of [`NonrigidSolver::begin_weights`] and makes its weights
    /// current (the previous factor becomes the next one's storage).
    ///
    /// # Errors
    /// [`RegistrationError::Solve`] on a failed factorisation (the solver then holds no factor
    /// until the next success).
    pub fn finish_weights(&mut self, pending: PendingWeights) -> Result<(), RegistrationError> {
        let (cholesky, result) = match pending.factoring.join() {
            Ok(done) => done,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        self.stiffness = pending.stiffness;
        self.coefficients = pending.coefficients;
        self.factorizations += 1;
        self.spare = Some(std::mem::replace(&mut self.cholesky, cholesky));
        self.is_stale = result.is_err();
        Ok(result?)
    }

    #[track_caller]
    fn check_weights(&self, stiffness: f64, coefficients: &[f64]) {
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
    }

    fn refactor(&mut self) -> Result<(), RegistrationError> {
        self.is_stale = true;
        self.factorizations += 1;
        self.system
            .factor(&mut self.cholesky, self.stiffness, &self.coefficients)?;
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
        let k = self.stiffness;
        let rhs = Mat::from_fn(n, 3, |i, j| {
            k * self.bending_rhs[(i, j)] + self.coefficients[i] * targets[i][j]
        });
        let x = from_mat(&self.solve_normal_equations(rhs, "nonrigid normal equations")?);
        let energy_start = self.energy(current, targets);
        let energy = self.energy(&x, targets);
        Ok((x, energy_start, energy))
    }

    /// Minimises `Σ c_i (a_i − τ_i)² + k ‖A a‖²` over a scalar field `a` (`#V`) with the current
    /// factor (the bending of `a` is measured from 0); returns `(a, energy at current, energy at
    /// a)`.
    ///
    /// # Errors
    /// [`RegistrationError::Solve`].
    ///
    /// # Panics
    /// If `current` or `targets` is not `#V` long.
    #[track_caller]
    pub fn solve_scalar(
        &mut self,
        current: &[f64],
        targets: &[f64],
    ) -> Result<(Vec<f64>, f64, f64), RegistrationError> {
        let n = self.rest.len();
        assert!(
            current.len() == n && targets.len() == n,
            "#V values expected"
        );
        let rhs = Mat::from_fn(n, 1, |i, _| self.coefficients[i] * targets[i]);
        let x = self.solve_normal_equations(rhs, "normal-offset normal equations")?;
        let a: Vec<f64> = (0..n).map(|i| x[(i, 0)]).collect();
        let energy = |a: &[f64]| {
            let fit: f64 = (a.iter().zip(targets))
                .zip(&self.coefficients)
                .map(|((a, t), c)| c * (a - t) * (a - t))
                .sum();
            let bending: f64 = (sparse_times_points(&self.bending, a).iter())
                .map(|b| b * b)
                .sum();
            fit + self.stiffness * bending
        };
        let (energy_start, energy_end) = (energy(current), energy(&a));
        Ok((a, energy_start, energy_end))
    }

    /// `rhs` (`#V×k`) solved with the normal matrix, refactored first if stale; `what` names
    /// the system when `rhs` is not finite.
    fn solve_normal_equations(
        &mut self,
        mut rhs: Mat<f64>,
        what: &'static str,
    ) -> Result<Mat<f64>, RegistrationError> {
        if self.is_stale {
            self.refactor()?;
        }
        if !(0..rhs.ncols()).all(|j| (0..rhs.nrows()).all(|i| rhs[(i, j)].is_finite())) {
            return Err(SolveError::NonFinite {
                what,
                location: "right-hand side",
            }
            .into());
        }
        self.cholesky.solve_in_place(rhs.as_mut());
        Ok(rhs)
    }
}

/// A step's coefficients `c_i = max(W_i, ε) + L_i` from confidences `W` and landmark
/// coefficients `L`.
fn step_coefficients(confidence: &[f64], landmarks: &[f64], min_confidence: f64) -> Vec<f64> {
    confidence
        .iter()
        .zip(landmarks)
        .map(|(w, l)| w.max(min_confidence) + l)
        .collect()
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
fn landmark_offsets(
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
/// energy, per vertex, before and after the solve with fixed correspondences). `landmarks` add
/// the pairs `λ_k ‖Σ_j b_j X_j − P‖²` (`λ_k` = [`NonrigidOptions::landmark_weight`] × the step's
/// stiffness), distributed to the triangle corners like the scan → template pairs.
///
/// # Errors
/// [`RegistrationError::NoCorrespondences`] or [`RegistrationError::Solve`].
pub fn nonrigid_deform(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    landmarks: &[SurfaceLandmark],
    options: &NonrigidOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<NonrigidResult, RegistrationError> {
    let mut surface = template.clone();
    let n = surface.mesh.vertex_count();
    let correspondences = &options.correspondences;
    let template_samples = strided_indices(n, correspondences.max_samples);
    let scan_samples = target_samples(target, correspondences.max_samples);
    // One iteration's pruned pairs; the previous iteration's closest points bound the searches.
    let pairs_of = |surface: &TemplateSurface, hints: &mut CorrespondenceHints| {
        find_correspondences_near(
            surface,
            target,
            target_from_template,
            &template_samples,
            &scan_samples,
            correspondences,
            hints,
        )
    };
    // The affine iterations' searches are capped too, and their last bounds cap the first
    // search of the schedule.
    let mut hints = match options.search_cap {
        Some(factor) => CorrespondenceHints::capped(factor),
        None => CorrespondenceHints::default(),
    };
    // The solver's assembly and symbolic analysis (mostly one thread) overlap the affine
    // iterations and the first correspondence search.
    let (solver, (affine_states, first_pairs)) = rayon::join(
        || NonrigidSolver::new(&template.mesh, options.parallelism),
        || {
            let states = affine_iterations(
                &mut surface,
                target,
                target_from_template,
                options,
                &mut hints,
            );
            let first = pairs_of(&surface, &mut hints);
            (states, first)
        },
    );
    let mut solver = solver?;
    for state in &affine_states {
        on_state(state);
    }
    if !affine_states.is_empty() {
        solver.set_rest(surface.mesh.positions.clone());
    }
    let mut first_pairs = Some(first_pairs);
    // The confidences `W` of the previous iteration's pairs: a step's coefficients come from
    // them (the last iteration of the previous step), so its factorisation runs beside that
    // iteration's solve and the step's first correspondence search.
    let mut previous_confidence: Option<Vec<f64>> = None;
    if options.normal_offset_iterations > 0 {
        let pairs = first_pairs
            .take()
            .expect("the first pairs are not used yet");
        let (states, confidence) = normal_offset_iterations(
            &mut surface,
            &mut solver,
            pairs,
            &mut |surface: &TemplateSurface| pairs_of(surface, &mut hints),
            target_from_template,
            options,
        )?;
        for state in &states {
            on_state(state);
        }
        solver.set_rest(surface.mesh.positions.clone());
        previous_confidence = Some(confidence);
    }
    let mut rms = f64::NAN;
    let mut iteration = 0;
    let template_from_target = target_from_template.inverse();
    let mut pending: Option<PendingWeights> = None;
    for (step, &stiffness) in options.stiffness.iter().enumerate() {
        let landmark_weight = options.landmark_weight * stiffness;
        let mut coefficients: Option<Vec<f64>> = None;
        // The step's previous solve and its change (Anderson acceleration, module docs).
        let mut previous: Option<(Vec<DVec3>, Vec<DVec3>)> = None;
        let iterations = options.step_iterations(step);
        for inner in 0..iterations {
            let (landmark_coefficients, landmark_deltas) =
                landmark_offsets(&surface, landmarks, &template_from_target, landmark_weight);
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
            if coefficients.is_none() {
                let c = match pending.take() {
                    Some(pending) => {
                        let c = pending.coefficients().to_vec();
                        solver.finish_weights(pending)?;
                        c
                    }
                    None => {
                        let c = step_coefficients(
                            previous_confidence.as_deref().unwrap_or(&confidence),
                            &landmark_coefficients,
                            options.min_confidence,
                        );
                        solver.set_weights(stiffness, &c)?;
                        c
                    }
                };
                coefficients = Some(c);
            }
            let c = coefficients
                .as_deref()
                .expect("the step's coefficients are set");
            // The next step's factorisation, from these confidences, beside this solve and the
            // next search (a step that ends early factors its successor after its search).
            if let Some(&next) = options.stiffness.get(step + 1) {
                if inner + 1 == iterations {
                    let (next_landmarks, _) = landmark_offsets(
                        &surface,
                        landmarks,
                        &template_from_target,
                        options.landmark_weight * next,
                    );
                    let next_coefficients =
                        step_coefficients(&confidence, &next_landmarks, options.min_confidence);
                    pending = Some(solver.begin_weights(next, next_coefficients));
                }
            }
            // Fit weight `min(W_i, c_i − L_i)` on `δ_i`, `L_i` on `δᴸ_i`, the rest of `c_i` on
            // the current position (the proximal term).
            let current = &surface.mesh.positions;
            let targets: Vec<DVec3> = (0..n)
                .map(|i| {
                    let l = landmark_coefficients[i];
                    let fit = confidence[i].min(c[i] - l).max(0.0);
                    current[i] + (fit * offsets[i] + l * landmark_deltas[i]) / c[i]
                })
                .collect();
            let (solved, energy_start, energy) = solver.solve(current, &targets)?;
            let change: Vec<DVec3> = solved.iter().zip(current).map(|(g, x)| *g - *x).collect();
            let is_last = inner + 1 == iterations && step + 1 == options.stiffness.len();
            let positions = match &previous {
                Some(previous) if options.acceleration && !is_last => {
                    anderson_step(&solved, &change, previous)
                }
                _ => solved.clone(),
            };
            previous = Some((solved, change));
            previous_confidence = Some(confidence);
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

/// The normal-offset iterations of [`nonrigid_deform`] (module docs): from the rest shape `X_r`
/// (the template's current positions, unit normals `n_r`), `X = X_r + a n_r` with the scalar
/// field `a` minimising `Σ c_i (a_i − τ_i)² + k ‖A a‖²` ([`NonrigidSolver::solve_scalar`]),
/// `τ_i` the current `a_i` plus the normal part of the vertex's mean pair offset (weighted like
/// the schedule's targets), re-paired each iteration (`pairs` first, then `pairs_of`). Stops
/// after [`NonrigidOptions::normal_offset_iterations`] or once an iteration lowers the energy
/// of its pairs by less than 10⁻³ of it. Returns one [`FitState`] per iteration (stage
/// [`Stage::NormalOffset`]) and the last pairs' confidences; the positions of `surface` are
/// updated and the solver holds the factor of `k` and the first pairs' coefficients.
fn normal_offset_iterations(
    surface: &mut TemplateSurface,
    solver: &mut NonrigidSolver,
    pairs: super::correspondence::Correspondences,
    pairs_of: &mut dyn FnMut(&TemplateSurface) -> super::correspondence::Correspondences,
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

/// The lower clamp of the Anderson coefficient `γ` ([`anderson_step`]): at −1 the next start
/// moves on by at most the last change again (an iteration that converges at a rate `ρ ≤ ½`
/// is extrapolated to its limit). The stiff step's slide along the scan converges slowly
/// (`ρ > ⅓`, where a clamp of −½ bound it), and the slide is where the phantom skins'
/// correspondences were lost (docs/decisions.md D5).
const ANDERSON_MIN_GAMMA: f64 = -1.0;

/// Anderson acceleration with one step of memory of the fixed-point iteration `X ← G(X)` (new
/// pairs, then the solve) within a stiffness step: from `g = G(X)`, `f = g − X` and the step's
/// previous `(g', f')`, `X_next = g − γ (g − g')` with `γ = ⟨f − f', f⟩ / ‖f − f'‖²` (the
/// combination of the last two residuals of least norm), clamped to `[γ_min, ½]`
/// ([`ANDERSON_MIN_GAMMA`]). For a linearly converging iteration (`f ≈ ρ f'`)
/// `γ = ρ / (ρ − 1) < 0`: the next start moves on along the last change.
fn anderson_step(
    solved: &[DVec3],
    change: &[DVec3],
    previous: &(Vec<DVec3>, Vec<DVec3>),
) -> Vec<DVec3> {
    let (previous_solved, previous_change) = previous;
    let (mut numerator, mut denominator) = (0.0, 0.0);
    for (f, f_previous) in change.iter().zip(previous_change) {
        let difference = *f - *f_previous;
        numerator += difference.dot(*f);
        denominator += difference.length_squared();
    }
    let gamma = if denominator > 0.0 {
        (numerator / denominator).clamp(ANDERSON_MIN_GAMMA, 0.5)
    } else {
        0.0
    };
    solved
        .iter()
        .zip(previous_solved)
        .map(|(g, g_previous)| *g - gamma * (*g - *g_previous))
        .collect()
}

/// The affine iterations of [`nonrigid_deform`]: `X = M X₀ + b` with `(M, b)` the weighted
/// point-to-plane least-squares fit ([`affine_fit`]) of the template points (as affine images of
/// their rest positions) to their scan points, re-paired each iteration on
/// [`NonrigidOptions::affine_samples`] samples per direction. Stops after
/// [`NonrigidOptions::affine_iterations`], once an iteration lowers the energy of its pairs by
/// less than 10⁻³ of it, or before a fit that is degenerate or would stretch the template by more
/// than 2 or less than ½ in some direction (a partial scan can leave a direction unconstrained).
/// With [`NonrigidOptions::part_weights`], as many iterations of the part's rigid motion follow
/// on the affine shape ([`part_fit`], the same pairs and stopping rules; each vertex moved by its
/// weight). Returns one [`FitState`] per applied iteration (stage [`Stage::Affine`]; `energy_start` /
/// `energy`: the weighted mean point-to-plane energy of its pairs, `rms` its square root); the
/// positions of `surface` are updated. `hints`: of the searches (their closest points are left
/// for other samples, their bounds for the next search).
fn affine_iterations(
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

/// A rigid motion `x ↦ R (x − c) + c + t` of a template part, applied blended by the part
/// weights.
#[derive(Clone, Copy, Debug)]
struct PartMotion {
    rotation: glam::DMat3,
    centre: DVec3,
    translation: DVec3,
}

impl PartMotion {
    /// `x + w (R (x − c) + c + t − x)`.
    fn blended(&self, x: DVec3, w: f64) -> DVec3 {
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
fn part_fit(points: &[AffinePair], part: &[f64]) -> Option<PartMotion> {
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

/// Tangential weight `μ` of the affine fit's point-to-plane metric `n nᵀ + μ (I − n nᵀ)`.
const AFFINE_TANGENTIAL_WEIGHT: f64 = 0.1;

/// One pair of the affine fit: a template point (its rest position, its current position and
/// normal) and its scan point (template frame).
struct AffinePair {
    rest: DVec3,
    current: DVec3,
    target: DVec3,
    normal: DVec3,
    weight: f64,
}

impl AffinePair {
    /// Entry `(k, l)` of the metric `Q = (1 − μ) n nᵀ + μ I`.
    fn metric(&self, k: usize, l: usize) -> f64 {
        let (n, mu) = (self.normal, AFFINE_TANGENTIAL_WEIGHT);
        (1.0 - mu) * n[k] * n[l] + if k == l { mu } else { 0.0 }
    }

    /// `rᵀ (n nᵀ + μ (I − n nᵀ)) r`.
    fn metric_squared(&self, r: DVec3) -> f64 {
        let normal = r.dot(self.normal);
        AFFINE_TANGENTIAL_WEIGHT * r.length_squared()
            + (1.0 - AFFINE_TANGENTIAL_WEIGHT) * normal * normal
    }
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
    let (eigenvalues, _) = super::align::symmetric_eigen((m.transpose() * m).to_cols_array_2d());
    let is_plausible = m.determinant() > 0.0
        && eigenvalues
            .iter()
            .all(|&e| e.is_finite() && (0.25..=4.0).contains(&e));
    is_plausible.then(|| (m, c - m * centre))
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
