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
//! Entry points: [`nonrigid_deform`], [`NonrigidSolver`]. Files: `mod.rs` the options, the
//! schedule loop and the per-vertex targets; `solver.rs` the prepared system; `affine.rs` the
//! affine iterations (and the part's, fitted by [`super::part`]); `normal_offset.rs`;
//! `anderson.rs`; `landmarks.rs`.

mod affine;
mod anderson;
mod landmarks;
mod normal_offset;
mod solver;

pub use landmarks::SurfaceLandmark;
pub use solver::{NonrigidSolver, PendingWeights};

use super::correspondence::{
    find_correspondences_near, target_samples, CorrespondenceHints, CorrespondenceOptions,
    Correspondences,
};
use super::surface::{strided_indices, TargetSurface, TemplateSurface};
use super::{FitState, RegistrationError, Stage};
use crate::fit::CancelFlag;
use crate::procrustes::Similarity;
use crate::solve::Parallelism;
use affine::affine_iterations;
use anderson::anderson_step;
use glam::DVec3;
use landmarks::landmark_offsets;
use normal_offset::normal_offset_iterations;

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
fn vertex_offsets(template: &TemplateSurface, pairs: &Correspondences) -> (Vec<DVec3>, Vec<f64>) {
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
    nonrigid_deform_cancellable(
        template,
        target,
        target_from_template,
        landmarks,
        options,
        None,
        on_state,
    )
}

/// [`nonrigid_deform`] that stops with [`RegistrationError::Cancelled`] after the iteration in
/// which `cancel` is set (the affine and normal-offset iterations run as one block).
///
/// # Errors
/// Those of [`nonrigid_deform`], and [`RegistrationError::Cancelled`].
pub fn nonrigid_deform_cancellable(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    landmarks: &[SurfaceLandmark],
    options: &NonrigidOptions,
    cancel: Option<&CancelFlag>,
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
    let mut hints = match options.search_cap {
        Some(factor) => CorrespondenceHints::capped(factor),
        None => CorrespondenceHints::default(),
    };
    let Prepared {
        mut solver,
        mut first_pairs,
        mut previous_confidence,
    } = before_schedule(
        &mut surface,
        target,
        target_from_template,
        options,
        &mut hints,
        &pairs_of,
        on_state,
    )?;
    super::check_cancel(cancel)?;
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
                    pending = Some(solver.begin_weights(
                        next,
                        step_coefficients(&confidence, &next_landmarks, options.min_confidence),
                    ));
                }
            }
            let current = &surface.mesh.positions;
            let targets = proximal_targets(
                current,
                &offsets,
                &confidence,
                (&landmark_coefficients, &landmark_deltas),
                c,
            );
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
            super::check_cancel(cancel)?;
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

/// One iteration's pruned pairs at a surface, with the search bounds of the previous one.
type PairsOf<'a> =
    dyn Fn(&TemplateSurface, &mut CorrespondenceHints) -> Correspondences + Sync + 'a;

/// What [`before_schedule`] leaves to the stiffness schedule.
struct Prepared {
    /// Its rest shape is where the affine and normal-offset iterations left the surface.
    solver: NonrigidSolver,
    /// The schedule's first pairs, unless the normal offset used them.
    first_pairs: Option<Correspondences>,
    /// The normal offset's last confidences `W`.
    previous_confidence: Option<Vec<f64>>,
}

/// What comes before the stiffness schedule: the affine iterations (their searches capped by
/// `hints`, whose last bounds cap the schedule's first search) beside the solver's assembly,
/// then the normal-offset iterations; their states go to `on_state`.
fn before_schedule(
    surface: &mut TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    options: &NonrigidOptions,
    hints: &mut CorrespondenceHints,
    pairs_of: &PairsOf,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<Prepared, RegistrationError> {
    let rest = surface.mesh.clone();
    // The solver's assembly and symbolic analysis (mostly one thread) overlap the affine
    // iterations and the first correspondence search.
    let (solver, (affine_states, first_pairs)) = rayon::join(
        || NonrigidSolver::new(&rest, options.parallelism),
        || {
            let states = affine_iterations(surface, target, target_from_template, options, hints);
            let first = pairs_of(surface, hints);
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
            surface,
            &mut solver,
            pairs,
            &mut |surface: &TemplateSurface| pairs_of(surface, hints),
            target_from_template,
            options,
        )?;
        for state in &states {
            on_state(state);
        }
        solver.set_rest(surface.mesh.positions.clone());
        previous_confidence = Some(confidence);
    }
    Ok(Prepared {
        solver,
        first_pairs,
        previous_confidence,
    })
}

/// The solve's targets: fit weight `min(W_i, c_i − L_i)` on the offset `δ_i`, `L_i` on the
/// landmark offset `δᴸ_i`, the rest of `c_i` on the current position (the proximal term).
fn proximal_targets(
    current: &[DVec3],
    offsets: &[DVec3],
    confidence: &[f64],
    (landmark_coefficients, landmark_deltas): (&[f64], &[DVec3]),
    c: &[f64],
) -> Vec<DVec3> {
    (0..current.len())
        .map(|i| {
            let l = landmark_coefficients[i];
            let fit = confidence[i].min(c[i] - l).max(0.0);
            current[i] + (fit * offsets[i] + l * landmark_deltas[i]) / c[i]
        })
        .collect()
}

/// RMS of fixed pairs at the surface's current positions.
fn pairs_rms(surface: &TemplateSurface, pairs: &Correspondences) -> f64 {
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
