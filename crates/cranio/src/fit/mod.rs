//! Fitting the multilinear model (§5.3, Eq. 6–8) and the linear baseline (§6, Eq. 9) to a scan —
//! a face/skin scan or a skull, mesh or point cloud, any topology, pose, scale and units — and
//! the weight-change transfer of §6.3.
//!
//! Entry points:
//! - [`fit_multilinear`] / [`fit_linear`] ([`FitOptions`], [`ModelPart`]) → [`Fit`]: weights,
//!   `scan_from_model`, energies, RMS, seconds, and the skin and skull `X(w)` in the scan's frame;
//!   one [`FitState`] per iteration through `on_state`.
//! - [`transfer_weight_change`]: the skin displacement `X(w_s, w̃_f) − X(w_s, w_f)` carried onto a
//!   face mesh of any topology (§6.3).
//! - [`Posterior`] ([`FitOptions::posterior`]): the Laplace posterior of the fitted weights, the
//!   pose marginalised, and the per-vertex σ along the estimate's normals (`posterior.rs`).
//! - [`uniform_subsample`]: the ≈ 100k-point subsampling of the scan.
//! - [`synthetic`]: smooth synthetic models (tests, benchmarks).
//!
//! Method (§5.3). The model is initialised at its prior mean (`X(w̄_s, w̄_f)`, the mean of the
//! training samples; `X̄` for the LM) and aligned to the scan (registration's automatic
//! alignment, landmarks, or a given similarity). Each iteration finds closest-point pairs
//! `(x_i(w), y_i)` between the current model surface — the skin part, the skull part or both of
//! `X`, a vertex or a barycentric surface point — and the subsampled scan mapped into the model
//! frame by the current `scan_from_model = S` (both directions, pruned by distance, normal angle,
//! the scan's boundary and the template masks, [`crate::registration::correspondence`]), then
//! lowers, for these fixed pairs with weights `ω_i`,
//!
//! `E = Σ ω_i ‖x_i(w) − Γ y_i‖² / Σ ω_i + λ · E_reg(w)` (Eq. 6 in the model's mm frame, Eq. 8),
//!
//! `E_reg = Σ_blocks (1/r_b) Σ_k ((w_k − w̄_k) / σ_k)²` (Eq. 7),
//!
//! by block-coordinate descent: the similarity `Γ` (weighted Umeyama, scan → model; then
//! `S ← S ∘ Γ⁻¹`), then each weight block by an exact Tikhonov least-squares solve
//! ([`JointStep::Off`], [`JointStep::GaussNewton`]; by default a joint Gauss–Newton step replaces
//! the block solves, see below). Eq. 5 is linear
//! in each block: `X = X̄ + A(w_fstt) w_skull` and `X = X̄ + B(w_skull) w_fstt`; the LM is
//! `X = X̄ + U w` with `w̄ = 0`, `σ_k² =` its eigenvalues. Columns whose spread is (near) zero stay
//! at `w̄`; each block solve is the minimum-change minimiser (pseudo-inverse: without a prior the
//! bilinear model has exact null directions such as `(α w_s, w_f / α)`). Every step minimises `E`
//! over its block exactly, so `E` never increases for fixed pairs. Block descent alone crawls on
//! correlated blocks (skull size vs. similarity scale), so a joint Gauss–Newton step in all
//! parameters follows, with backtracking on the exact energy and taken only when it lowers `E`
//! (`joint.rs`); by default ([`JointStep::Only`]) it replaces the weight-block solves, which
//! reach the same energies at twice the cost. The normal equations are summed over the model's
//! vertices, not the pairs (`quadratic.rs`). Iterations stop when `E` changes by less than
//! `relative_tolerance`.
//!
//! Two deviations from §5.3 make the fit converge in a few iterations (closest-point fitting
//! with point-to-point pairs converges linearly and slowly; `docs/decisions.md`):
//! - **Point-to-plane iterations first** ([`FitOptions::point_to_plane`]): each pair's residual
//!   counts as `rᵀ P r`, `P = μ I + (1 − μ) n nᵀ` with the model's normal `n` at the pair (vertex
//!   or face normal) and `μ = 0.01`, so that sliding along the surface is nearly free and each
//!   iteration is close to a Gauss–Newton step on the squared distances to the surfaces; the
//!   pose is then the joint step's (no Umeyama step). At a converged closest-point state the
//!   residuals lie along the normals, so both kinds of pairs have the same stationary points;
//!   once the point-to-plane energy has converged (or at the last iteration) one point-to-point
//!   iteration ends the fit, and `E`, `rms` and the result are those of Eq. 6.
//! - **A coarse stage** ([`CoarseStage`], on by default for parts of 20k vertices or more): the same
//!   loop first on the model restricted to a vertex-clustered subset of the part's vertices,
//!   against fewer scan points, so the iterations that move far cost a fraction of a full one.
//!
//! Besides the energy test, a loop has converged when an iteration moved the fitted part by
//! less than [`FitOptions::step_tolerance_mm`] (0.05 mm): after the coarse stage that is usually
//! the first full-resolution iteration.
//!
//! Files: `driver.rs` (the loop, entry points), `blocks.rs` (the models as linear-per-block
//! Jacobians, exact along a step), `weights.rs` (pairs, energy, block solve), `quadratic.rs`
//! (normal equations over vertices), `joint.rs`, `posterior.rs` (the Laplace posterior),
//! `sample.rs`, `transfer.rs`, `synthetic.rs`.
//!
//! Units: every distance and energy is in the model frame (mm); a scan in metres gets the same
//! weights, and its results are mapped back into the scan's frame.

mod blocks;
mod driver;
mod joint;
mod posterior;
mod quadratic;
mod sample;
pub mod synthetic;
mod transfer;
mod trust;
mod weights;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_linear;

pub use driver::{fit_linear, fit_multilinear};
pub use posterior::{Posterior, UNCALIBRATED_WARNING};
pub use sample::uniform_subsample;
pub use transfer::transfer_weight_change;
pub use trust::{ScaleUpdate, TrustRegion};

use crate::mesh::TriMesh;
use crate::procrustes::{ProcrustesError, Similarity};
use crate::registration::{AutoAlignOptions, CorrespondenceOptions, InitialAlignment};

/// Which part of the model geometry the scan shows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelPart {
    /// A face or head scan: correspondences on the model's skin (skull from face).
    #[default]
    Skin,
    /// A skull (scan or CT surface): correspondences on the model's skull (face from skull);
    /// the MLM's `w_fstt` stays at its prior mean (the skin is the mean-FSTT face).
    Skull,
    /// Skin and skull together (e.g. a CT pair).
    Both,
}

impl ModelPart {
    /// The masks pruned by default (§5.3: teeth, inner skull, hair, ears, eyes).
    pub fn default_masks(self) -> Vec<String> {
        let skin = ["skin_hair", "skin_ears", "skin_eyes"];
        let skull = ["skull_teeth", "skull_inner"];
        let names: Vec<&str> = match self {
            ModelPart::Skin => skin.to_vec(),
            ModelPart::Skull => skull.to_vec(),
            ModelPart::Both => skin.iter().chain(&skull).copied().collect(),
        };
        names.into_iter().map(str::to_owned).collect()
    }
}

/// Default regularisation weight `λ` of Eq. 8 (`E_fit` a mean squared distance in mm², `E_reg` a
/// mean squared σ-distance per mode; the paper's unweighted sum is λ = 1), chosen by validation
/// on held-out phantom subjects (`docs/decisions.md`, "λ of Eq. 8").
pub const DEFAULT_REGULARIZATION: f64 = 0.1;

/// Default tangential weight `μ` of the point-to-plane iterations ([`FitOptions::point_to_plane`]).
/// A larger `μ` resists the sliding along the surface that the fit must do, and the iterations
/// crawl (`docs/decisions.md`, "Point-to-plane iterations").
pub const DEFAULT_TANGENTIAL_WEIGHT: f64 = 0.01;

/// Whether the fit refines the pose.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PoseUpdate {
    /// A similarity step (weighted Umeyama) every iteration (the default).
    #[default]
    Similarity,
    /// `scan_from_model` stays at the initial alignment (a known pose).
    Fixed,
}

/// How the weights and the pose are updated for an iteration's fixed pairs (all lower `E`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum JointStep {
    /// The §5.3 block steps (similarity, `w_skull`, `w_fstt`), then a Gauss–Newton step in all
    /// parameters at once with backtracking on the exact energy, taken only if it lowers `E`
    /// (plain block descent crawls on correlated blocks).
    GaussNewton,
    /// Block-coordinate descent only (the paper's §5.3 scheme as written).
    Off,
    /// The default: after the similarity (Umeyama) step, the joint Gauss–Newton step replaces
    /// the weight-block steps; it reaches the energies of [`JointStep::GaussNewton`] at lower
    /// cost, since the Jacobians are carried along the accepted step exactly and the MLM's core
    /// is read once per iteration instead of four times.
    #[default]
    Only,
}

/// Options of [`fit_multilinear`] and [`fit_linear`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    pub part: ModelPart,
    /// How the first `scan_from_model` is found (`template` points are in the model frame).
    pub initial: InitialAlignment,
    /// Whether the similarity is refined each iteration or kept at `initial`.
    pub pose: PoseUpdate,
    /// How the similarity's scale is found (with [`PoseUpdate::Similarity`]).
    pub scale: ScaleUpdate,
    /// Whether a joint Gauss–Newton step follows the block steps (`joint.rs`).
    pub joint: JointStep,
    /// Used when `initial` is [`InitialAlignment::Automatic`].
    pub automatic: AutoAlignOptions,
    /// `λ` of Eq. 8 (0: no prior).
    pub regularization: f64,
    pub max_iterations: usize,
    /// Stop when `E` after an iteration changes by less than this fraction (default 10⁻³; the
    /// last point-to-point iteration follows either way).
    pub relative_tolerance: f64,
    /// Or when an iteration moved the fitted part by less than this RMS distance (mm, model
    /// frame: the weights' and the pose's change together, [`FitState::step_mm`]; default
    /// 0.05 mm, a tenth of a CT voxel and below any surface scanner's noise; 0 disables). With
    /// the point-to-plane iterations the steps shrink geometrically
    /// on the Bielefeld-size benchmark), so what is left is a fraction of the last step.
    pub step_tolerance_mm: f64,
    /// The scan is uniformly subsampled to about this many points ([`uniform_subsample`]).
    pub max_scan_points: usize,
    /// Pruning; `max_samples` bounds the model vertices queried. A point cloud scan (no normals,
    /// no boundary) uses scan → model pairs only.
    pub correspondences: CorrespondenceOptions,
    /// Template masks (by name) whose vertices are left out of the correspondences; `None`: the
    /// part's [`ModelPart::default_masks`]. Masks the model lacks are skipped.
    pub masks: Option<Vec<String>>,
    /// Columns with spread `σ_k ≤ fixed_spread · max σ` are fixed at `w̄_k`.
    pub fixed_spread: f64,
    /// The coarse stage before the full-resolution iterations (`None`: off).
    pub coarse: Option<CoarseStage>,
    /// Point-to-plane iterations first, with this tangential weight `μ` (module docs; `None`:
    /// point to point throughout, as §5.3). Needs the joint step (not [`JointStep::Off`]).
    pub point_to_plane: Option<f64>,
    /// Bounds that keep a fit from diverging ([`TrustRegion`]).
    pub trust: TrustRegion,
    /// Stops the fit after the current iteration once set (a viewer whose client left).
    pub cancel: Option<CancelFlag>,
    /// Also compute the Laplace posterior of the weights at the optimum and the per-vertex
    /// σ of the estimate ([`Posterior`], `posterior.rs`; one more pass over the model).
    pub posterior: bool,
}

/// The coarse stage of a fit — a deviation from §5.3, which iterates at full resolution
/// throughout. The same loop runs first on the model restricted to about `vertices` of the
/// part's vertices (vertex clustering of the mean shape, [`crate::mesh::cluster`]; Eq. 5 at
/// those vertices is exact, only the surface between them is coarser) against `scan_points` scan
/// points, for at most `max_iterations`; the full-resolution loop then starts from its pose and
/// weights and minimises the same energy. A coarse iteration reads `vertices / #V` of the core and
/// of the correspondences, so the slow, linearly converging first iterations of closest-point
/// fitting cost little. The finer the coarse model, the less is left for the full-resolution
/// loop. It applies when the part has at least `min_part_vertices` vertices: on smaller models
/// the full loop alone is faster (`docs/decisions.md`, "Coarse stage"; `benches/fit.rs`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoarseStage {
    pub vertices: usize,
    pub min_part_vertices: usize,
    pub scan_points: usize,
    pub max_iterations: usize,
    /// The coarse stage stops when `E` changes by less than this fraction (or by the fit's
    /// [`FitOptions::step_tolerance_mm`]).
    pub relative_tolerance: f64,
    /// Tangential weight `μ` of the coarse stage's point-to-plane iterations (when
    /// [`FitOptions::point_to_plane`] is on; the same as the full stage's default,
    /// [`DEFAULT_TANGENTIAL_WEIGHT`]). The coarse stage moves the pose far, and sliding along the
    /// surface is what it must do.
    pub tangential_weight: f64,
}

impl Default for CoarseStage {
    fn default() -> Self {
        Self {
            vertices: 6000,
            min_part_vertices: 20_000,
            scan_points: 25_000,
            max_iterations: 30,
            relative_tolerance: 1e-3,
            tangential_weight: 0.01,
        }
    }
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            part: ModelPart::Skin,
            initial: InitialAlignment::Automatic,
            pose: PoseUpdate::Similarity,
            scale: ScaleUpdate::Free,
            joint: JointStep::Only,
            automatic: AutoAlignOptions::default(),
            regularization: DEFAULT_REGULARIZATION,
            max_iterations: 20,
            relative_tolerance: 1e-3,
            step_tolerance_mm: 0.05,
            max_scan_points: 100_000,
            correspondences: CorrespondenceOptions {
                max_samples: 100_000,
                ..Default::default()
            },
            masks: None,
            fixed_spread: 1e-9,
            coarse: Some(CoarseStage::default()),
            point_to_plane: Some(DEFAULT_TANGENTIAL_WEIGHT),
            trust: TrustRegion::default(),
            cancel: None,
            posterior: false,
        }
    }
}

/// A flag that stops a fit: set from any thread ([`CancelFlag::cancel`]), the fit returns
/// [`FitError::Cancelled`] after the iteration it is in. Clones share the flag; two flags are
/// equal when they are the same flag.
#[derive(Clone, Debug, Default)]
pub struct CancelFlag(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl CancelFlag {
    pub fn cancel(&self) {
        self.0.store(true, std::sync::atomic::Ordering::Release);
    }

    pub fn is_cancelled(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Acquire)
    }
}

impl PartialEq for CancelFlag {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0)
    }
}

/// One step of an iteration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Step {
    /// New correspondences (the energy before any update of the iteration).
    Correspondences,
    Similarity,
    /// `w_skull` given `w_fstt` (MLM).
    SkullWeights,
    /// `w_fstt` given `w_skull` (MLM).
    FsttWeights,
    /// `w` (LM).
    Weights,
    /// The joint Gauss–Newton step (its energy equals the previous step's when rejected).
    Joint,
}

/// The energy `E` after one step.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StepEnergy {
    pub step: Step,
    pub energy: f64,
}

/// One iteration of a fit (STYLE.md rule 8).
#[derive(Clone, Debug, PartialEq)]
pub struct FitState {
    /// Counted from 0 in each stage.
    pub iteration: usize,
    /// Whether the iteration's pairs were point to plane ([`FitOptions::point_to_plane`]).
    pub is_point_to_plane: bool,
    /// Whether the iteration is one of the coarse stage ([`CoarseStage`]).
    pub is_coarse: bool,
    /// Kept correspondences of the iteration.
    pub correspondences: usize,
    /// `E` for this iteration's fixed pairs: before the updates, then after each step.
    pub steps: Vec<StepEnergy>,
    /// `E` after the last step.
    pub energy: f64,
    /// `sqrt(E_fit)` after the last step (mm, model frame).
    pub rms: f64,
    /// RMS over the fitted part's vertices of how far the iteration moved them relative to the
    /// scan (mm, model frame): the weights' and the pose's change together.
    pub step_mm: f64,
    pub scan_from_model: Similarity,
    /// The weight blocks after the iteration (`[w_skull, w_fstt]` or `[w]`).
    pub weights: Vec<Vec<f64>>,
}

/// The fitted weights, or their user-facing coordinates `c` (σ units, DESIGN.md "Model
/// parameters": `coordinates_skull` / `coordinates_fstt` of the MLM; `w_k / √λ_k` for the LM).
#[derive(Clone, Debug, PartialEq)]
pub enum FitWeights {
    Multilinear { skull: Vec<f64>, fstt: Vec<f64> },
    Linear(Vec<f64>),
}

/// The outcome of a fit.
#[derive(Clone, Debug)]
pub struct Fit {
    pub weights: FitWeights,
    /// `c` of `weights` (same variant).
    pub coordinates: FitWeights,
    pub scan_from_model: Similarity,
    /// `E` after each iteration.
    pub energies: Vec<f64>,
    /// `sqrt(E_fit)` of the last iteration (mm, model frame).
    pub rms_mm: f64,
    /// Full-resolution iterations (`energies.len()`).
    pub iterations: usize,
    /// Iterations of the coarse stage before them (0 when it did not apply).
    pub coarse_iterations: usize,
    pub seconds: f64,
    /// `X(w)` in the model frame (`#V_skin + #V_skull` positions, skin first).
    pub model_positions: Vec<glam::DVec3>,
    /// Skin and skull of `X(w)` with the template faces, in the scan's frame.
    pub skin: TriMesh,
    pub skull: TriMesh,
    /// The weights' posterior and the per-vertex σ ([`FitOptions::posterior`]).
    pub posterior: Option<Posterior>,
}

/// Why a fit failed.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error("the scan has no points")]
    EmptyScan,
    #[error("cancelled")]
    Cancelled,
    #[error("the fit has no posterior (FitOptions::posterior was off)")]
    NoPosterior,
    #[error("the scan has non-finite coordinates (vertex {0})")]
    NonFiniteScan(usize),
    #[error("the model has no {0} triangles")]
    NoSurface(&'static str),
    #[error("the model is inconsistent: {0}")]
    BadModel(String),
    #[error("the model has no linear (Eq. 9) part")]
    NoLinearModel,
    #[error("alignment: {0}")]
    Alignment(String),
    #[error("iteration {iteration}: only {count} correspondence(s) survived pruning")]
    NoCorrespondences { iteration: usize, count: usize },
    #[error("similarity fit: {0}")]
    Procrustes(ProcrustesError),
    #[error("the weight system is singular (too few correspondences or no prior)")]
    Singular,
    #[error("the fit diverged at iteration {iteration}: {what}")]
    Diverged { iteration: usize, what: String },
    #[error(
        "the model cannot explain the scan: the fit ends {rms_mm:.2} mm from it (more than \
         {limit_mm:.1} mm; is it a {part} scan, in one piece, in plausible units?)"
    )]
    Unexplained {
        rms_mm: f64,
        limit_mm: f64,
        part: &'static str,
    },
}
