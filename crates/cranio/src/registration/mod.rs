//! Registration: fit a template (skull or head, template frame in mm) to a scan in any pose, scale
//! and topology (§3, §4.3 of the paper; the model fit is the machinery of §5.3).
//!
//! Pipeline of [`register`]:
//! 1. initial alignment — [`align::landmark_alignment`] from ≥ 3 named landmarks, or
//!    [`align::automatic_alignment`] (principal axes × 24 orientation hypotheses, scale from RMS
//!    radii, each refined by ICP), or a deformed start ([`InitialAlignment::Guided`]: the skin
//!    placed by the smooth extension of the same CT's skull registration, [`guide`]; it skips
//!    the similarity ICP and the affine iterations);
//! 2. [`icp::similarity_icp`]: bidirectional closest points pruned by distance, normal angle, scan
//!    boundary and template masks ([`correspondence`]), weighted Umeyama per iteration;
//! 3. optionally [`model_fit::fit_linear_model`]: similarity + Tikhonov-regularised PCA weights,
//!    alternating (shared with the model fitting of §5.3);
//! 4. [`nonrigid::nonrigid_deform`]: affine ICP iterations (a deviation from the paper, see
//!    there), then fit + bending energy (cotangent Laplacian of the displacement) under a
//!    stiff-to-soft schedule, factored once per step, with the landmark pairs (when the
//!    alignment came from landmarks) steering the stiff steps.
//!
//! Frames (DESIGN.md): every energy is computed in the template frame after mapping the scan by
//! the inverse of the current `target_from_template` similarity, so a scan in metres fits exactly
//! as the same scan in mm; [`Registration::mesh`] is mapped back into the scan's frame. Every
//! iterative stage reports a [`FitState`] per iteration through a `&mut dyn FnMut(&FitState)`.

pub mod align;
pub mod correspondence;
pub mod guide;
pub mod icp;
pub mod model_fit;
pub mod nonrigid;
pub mod part;
pub mod surface;
#[cfg(test)]
mod tests;

pub use align::{
    automatic_alignment, automatic_alignment_cancellable, landmark_alignment, AlignmentResult,
    AutoAlignOptions,
};
pub use correspondence::{CorrespondenceOptions, Directions};
pub use guide::{guided_start, GuideOptions, SmoothField};
pub use icp::{similarity_icp, similarity_icp_cancellable, IcpOptions, IcpResult};
pub use model_fit::{fit_linear_model, LinearShapeModel, ModelFit, ModelFitOptions};
pub use nonrigid::{
    nonrigid_deform, nonrigid_deform_cancellable, NonrigidOptions, NonrigidResult, NonrigidSolver,
    SurfaceLandmark, SKIN_FIRST_STEP_ITERATIONS, SKIN_NORMAL_OFFSET_ITERATIONS, SKIN_REACH,
};
pub use part::{smoothed_part_weights, transferred_part_weights, PART_SMOOTHING_PASSES};
pub use surface::{TargetSurface, TemplateSurface};

use crate::fit::CancelFlag;
use crate::mesh::TriMesh;
use crate::procrustes::{ProcrustesError, Similarity};
use crate::solve::SolveError;
use glam::DVec3;

/// Which stage a [`FitState`] belongs to.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "name", rename_all = "snake_case")]
pub enum Stage {
    /// ICP refinement of the automatic alignment's best hypotheses.
    Alignment,
    /// Similarity ICP.
    Similarity,
    /// PCA-model fit (similarity and weights alternating).
    Model,
    /// Affine fit of the template before the nonrigid stiffness schedule.
    Affine,
    /// Smooth offset of the template along its normals before the nonrigid stiffness schedule.
    NormalOffset,
    /// Nonrigid deformation at stiffness step `step` with relative stiffness `stiffness`.
    Nonrigid { step: usize, stiffness: f64 },
}

/// One iteration of an iterative fit (STYLE.md rule 8).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitState {
    pub stage: Stage,
    /// Iteration within the stage, from 0.
    pub iteration: usize,
    /// The iteration's energy with its (fixed) correspondences before the update.
    pub energy_start: f64,
    /// The same energy after the update (≤ `energy_start`).
    pub energy: f64,
    /// RMS distance of the iteration's kept pairs after the update (mm, template frame).
    pub rms: f64,
    /// Number of kept correspondences.
    pub correspondences: usize,
    /// The current alignment.
    pub target_from_template: Similarity,
}

/// Why a registration failed.
#[derive(Debug, thiserror::Error)]
pub enum RegistrationError {
    #[error("landmarks: {0}")]
    Landmarks(String),
    #[error("automatic alignment failed: {0}")]
    AlignmentFailed(String),
    #[error("{stage:?}: only {count} correspondence(s) survived pruning")]
    NoCorrespondences { stage: Stage, count: usize },
    #[error("similarity fit: {0}")]
    Procrustes(ProcrustesError),
    #[error("{0}")]
    Solve(#[from] SolveError),
    #[error("the template has no triangles")]
    EmptyTemplate,
    #[error("the model's weight system is not positive definite (check its standard deviations)")]
    ModelNotPositiveDefinite,
    #[error("the model has {model} vertices but the template {template}")]
    ModelMismatch { model: usize, template: usize },
    #[error("guide: {0}")]
    Guide(String),
    /// [`RegisterOptions::cancel`] was set.
    #[error("cancelled")]
    Cancelled,
}

/// `Err(Cancelled)` once `cancel` is set.
fn check_cancel(cancel: Option<&CancelFlag>) -> Result<(), RegistrationError> {
    match cancel {
        Some(flag) if flag.is_cancelled() => Err(RegistrationError::Cancelled),
        _ => Ok(()),
    }
}

/// How the first alignment is found.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum InitialAlignment {
    /// [`automatic_alignment`].
    #[default]
    Automatic,
    /// From corresponding landmarks (template frame, scan frame), matched already.
    Landmarks {
        template: Vec<DVec3>,
        target: Vec<DVec3>,
    },
    /// A given `target_from_template`.
    Given(Similarity),
    /// The template's `#V` vertices at these positions (scan frame): a deformed start, such as
    /// [`guided_start`] from the registration of the same CT's skull. The similarity is fitted
    /// to them (no similarity ICP), the template starts there, and the nonrigid stage skips
    /// its affine (and part) iterations: the start replaces them. The model fit of §5.3 takes
    /// only its pose from it (the similarity of the model's mean to it).
    Guided(Vec<DVec3>),
}

impl InitialAlignment {
    /// Landmark alignment from the landmarks `template` and `scan` share by name, when they share
    /// at least 3; `None` otherwise (callers fall back to [`InitialAlignment::Automatic`] or
    /// report the mismatch).
    pub fn from_landmarks(
        template: &[crate::io::landmarks::Landmark],
        scan: &[crate::io::landmarks::Landmark],
    ) -> Option<Self> {
        let (names, template, target) = crate::io::landmarks::match_landmarks(template, scan);
        (names.len() >= 3).then_some(InitialAlignment::Landmarks { template, target })
    }

    /// [`Self::from_landmarks`] with the scan's landmarks read from `scan` when both are given;
    /// automatic otherwise.
    ///
    /// # Errors
    /// The landmark file cannot be read.
    pub fn from_landmark_file(
        template: Option<&[crate::io::landmarks::Landmark]>,
        scan: Option<&std::path::Path>,
    ) -> Result<Self, crate::io::IoError> {
        let (Some(template), Some(path)) = (template, scan) else {
            return Ok(InitialAlignment::Automatic);
        };
        let on_scan = crate::io::landmarks::read_landmarks(path)?;
        Ok(Self::from_landmarks(template, &on_scan).unwrap_or(InitialAlignment::Automatic))
    }
}

/// Options of [`register`].
#[derive(Clone, Debug, PartialEq)]
pub struct RegisterOptions {
    pub initial: InitialAlignment,
    pub automatic: AutoAlignOptions,
    pub icp: IcpOptions,
    pub model: ModelFitOptions,
    /// `None`: stop after the similarity (and model) fit.
    pub nonrigid: Option<NonrigidOptions>,
    /// Stops the registration with [`RegistrationError::Cancelled`] once set: at the next
    /// alignment hypothesis, similarity-ICP or nonrigid iteration, or stage boundary (the model
    /// fit and the affine iterations run to their end).
    pub cancel: Option<CancelFlag>,
}

impl Default for RegisterOptions {
    fn default() -> Self {
        Self {
            initial: InitialAlignment::Automatic,
            automatic: AutoAlignOptions::default(),
            icp: IcpOptions::default(),
            model: ModelFitOptions::default(),
            nonrigid: Some(NonrigidOptions::default()),
            cancel: None,
        }
    }
}

/// Summary of one stage of [`register`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StageSummary {
    pub stage: String,
    pub iterations: usize,
    /// Energy after each iteration.
    pub energies: Vec<f64>,
    /// RMS after the last iteration (mm, template frame).
    pub rms: f64,
    pub seconds: f64,
}

/// Symmetric surface distances between the registered mesh and the scan (mm, template frame).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SurfaceDistances {
    /// RMS over scan vertices of the distance to the registered surface.
    pub target_to_registered_rms: f64,
    /// RMS over registered vertices of the distance to the scan.
    pub registered_to_target_rms: f64,
}

/// The outcome of [`register`].
#[derive(Clone, Debug)]
pub struct Registration {
    /// The registered template: template topology, scan frame.
    pub mesh: TriMesh,
    /// `#V` registered positions in the template frame.
    pub template_frame_positions: Vec<DVec3>,
    pub target_from_template: Similarity,
    /// PCA weights when a model was fitted.
    pub model_weights: Option<Vec<f64>>,
    pub stages: Vec<StageSummary>,
    pub distances: SurfaceDistances,
    /// `#V`: distance of each registered vertex to the scan (mm, template frame).
    pub vertex_distances: Vec<f64>,
}

/// Registers `template` (template frame, mm) to `target` (any frame, units, topology; a mesh or a
/// point cloud). `is_excluded` (`#V`) masks template vertices out of the correspondences; `model`
/// (a PCA model of the template) adds the model-fit stage. Every iteration is reported to
/// `on_state`.
///
/// # Errors
/// [`RegistrationError`] for too few landmarks, failed alignment, a mismatched model, or a
/// numerical failure.
///
/// # Panics
/// If `is_excluded` is not `#V` long.
pub fn register(
    template: &TriMesh,
    target: &TriMesh,
    is_excluded: Option<&[bool]>,
    model: Option<&LinearShapeModel>,
    options: &RegisterOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<Registration, RegistrationError> {
    if template.is_point_cloud() {
        return Err(RegistrationError::EmptyTemplate);
    }
    let mut surface = TemplateSurface::new(template.clone(), is_excluded);
    let target = TargetSurface::new(target.clone());
    // Landmarks also guide the nonrigid stage (placed on the rest template).
    let landmarks = match &options.initial {
        InitialAlignment::Landmarks {
            template: lt,
            target: ls,
        } => {
            let pairs: Vec<(DVec3, DVec3)> = lt.iter().copied().zip(ls.iter().copied()).collect();
            SurfaceLandmark::on_template(&surface, &pairs)
        }
        _ => Vec::new(),
    };
    let mut stages = Vec::new();
    let mut recorder = StageRecorder::default();
    let cancel = options.cancel.as_ref();

    check_cancel(cancel)?;
    let initial = initial_alignment(
        template,
        &surface,
        &target,
        model,
        options,
        &mut stages,
        on_state,
    )?;

    let mut similarity = initial;
    let mut nonrigid_options = options.nonrigid.clone();
    if let InitialAlignment::Guided(start) = &options.initial {
        let template_from_target = initial.inverse();
        surface.set_positions(
            start
                .iter()
                .map(|&p| template_from_target.apply(p))
                .collect(),
        );
        if let Some(nonrigid) = nonrigid_options.as_mut() {
            nonrigid.affine_iterations = 0;
        }
    } else {
        recorder.start("similarity");
        let mut icp_options = options.icp;
        if icp_options.tangential_weight.is_none() && options.initial != InitialAlignment::Automatic
        {
            icp_options.tangential_weight = Some(1.0);
        }
        check_cancel(cancel)?;
        let icp = similarity_icp_cancellable(
            &surface,
            &target,
            initial,
            &icp_options,
            cancel,
            &mut |s| {
                recorder.record(s);
                on_state(s)
            },
        )?;
        stages.push(recorder.finish());
        similarity = icp.target_from_template;
    }

    let mut model_weights = None;
    if let Some(model) = model {
        recorder.start("model");
        let fit = fit_linear_model(
            model,
            &surface,
            &target,
            similarity,
            &options.model,
            &mut |s| {
                recorder.record(s);
                on_state(s)
            },
        )?;
        stages.push(recorder.finish());
        similarity = fit.target_from_template;
        surface.set_positions(fit.positions);
        model_weights = Some(fit.weights);
    }

    if let Some(nonrigid) = &nonrigid_options {
        check_cancel(cancel)?;
        let (positions, nonrigid_stages) = nonrigid_stage(
            &surface,
            &target,
            &similarity,
            &landmarks,
            nonrigid,
            cancel,
            on_state,
        )?;
        stages.extend(nonrigid_stages);
        surface.set_positions(positions);
    }
    check_cancel(cancel)?;

    let (distances, vertex_distances) = surface_distances(&surface, &target, &similarity);
    let template_frame_positions = surface.mesh.positions.clone();
    let mut mesh = surface.mesh;
    mesh.positions = template_frame_positions
        .iter()
        .map(|&p| similarity.apply(p))
        .collect();
    Ok(Registration {
        mesh,
        template_frame_positions,
        target_from_template: similarity,
        model_weights,
        stages,
        distances,
        vertex_distances,
    })
}

/// The registration's start (`target_from_template`) by `options.initial`; the automatic
/// alignment is recorded as a stage.
fn initial_alignment(
    template: &TriMesh,
    surface: &TemplateSurface,
    target: &TargetSurface,
    model: Option<&LinearShapeModel>,
    options: &RegisterOptions,
    stages: &mut Vec<StageSummary>,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<Similarity, RegistrationError> {
    let mut recorder = StageRecorder::default();
    Ok(match &options.initial {
        InitialAlignment::Automatic => {
            recorder.start("alignment");
            let result = automatic_alignment_cancellable(
                surface,
                target,
                &options.automatic,
                options.cancel.as_ref(),
                &mut |s| {
                    recorder.record(s);
                    on_state(s)
                },
            )?;
            stages.push(recorder.finish());
            result.target_from_template
        }
        InitialAlignment::Landmarks {
            template: lt,
            target: ls,
        } => landmark_alignment(lt, ls)?,
        InitialAlignment::Given(s) => *s,
        InitialAlignment::Guided(start) => {
            if start.len() != template.vertex_count() {
                return Err(RegistrationError::Guide(format!(
                    "the start has {} vertices but the template {}",
                    start.len(),
                    template.vertex_count()
                )));
            }
            if model.is_some() {
                return Err(RegistrationError::Guide(
                    "a guided start replaces the model fit; give one of them".to_owned(),
                ));
            }
            crate::procrustes::fit_similarity(&template.positions, start, None)
                .map_err(RegistrationError::Procrustes)?
        }
    })
}

/// The nonrigid deformation from `similarity`; returns the deformed positions (template frame)
/// and the stages, its affine and normal-offset iterations summarised as stages of their own.
fn nonrigid_stage(
    surface: &TemplateSurface,
    target: &TargetSurface,
    similarity: &Similarity,
    landmarks: &[SurfaceLandmark],
    nonrigid: &NonrigidOptions,
    cancel: Option<&CancelFlag>,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<(Vec<DVec3>, Vec<StageSummary>), RegistrationError> {
    let mut recorder = StageRecorder::default();
    // The affine and the normal-offset iterations come first and are summarised as
    // stages of their own (the normal offset's clock starts at the last affine iteration).
    let mut affine = StageRecorder::default();
    let mut offset = StageRecorder::default();
    let mut before: Vec<StageSummary> = Vec::new();
    affine.start("affine");
    offset.start("normal offset");
    recorder.start("nonrigid");
    let finish = |r: &mut StageRecorder, before: &mut Vec<StageSummary>| {
        if !r.energies.is_empty() {
            before.push(r.finish());
        }
    };
    let record = &mut |s: &FitState| {
        match s.stage {
            Stage::Affine => {
                affine.record(s);
                offset.start("normal offset");
            }
            Stage::NormalOffset => {
                finish(&mut affine, &mut before);
                offset.record(s);
            }
            _ => {
                finish(&mut affine, &mut before);
                finish(&mut offset, &mut before);
                recorder.record(s);
            }
        }
        on_state(s)
    };
    let result = nonrigid_deform_cancellable(
        surface, target, similarity, landmarks, nonrigid, cancel, record,
    )?;
    finish(&mut affine, &mut before);
    finish(&mut offset, &mut before);
    before.push(recorder.finish());
    Ok((result.positions, before))
}

/// [`SurfaceDistances`] of the template surface (template frame) and the scan, and the `#V`
/// distances of the template vertices to the scan (mm, template frame).
pub fn surface_distances(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
) -> (SurfaceDistances, Vec<f64>) {
    let template_from_target = target_from_template.inverse();
    let scan: Vec<DVec3> = target
        .mesh
        .positions
        .iter()
        .map(|&p| template_from_target.apply(p))
        .collect();
    let rms = |d: &[f64]| (d.iter().map(|x| x * x).sum::<f64>() / d.len().max(1) as f64).sqrt();
    let to_registered: Vec<f64> = template
        .bvh
        .closest_points(&scan, None)
        .into_iter()
        .map(|h| h.map_or(0.0, |h| h.distance))
        .collect();
    let queries: Vec<DVec3> = template
        .mesh
        .positions
        .iter()
        .map(|&p| target_from_template.apply(p))
        .collect();
    let to_target: Vec<f64> = target
        .closest_points(&queries, None)
        .into_iter()
        .zip(&queries)
        .map(|(h, q)| h.map_or(0.0, |h| h.point.distance(*q) / target_from_template.scale))
        .collect();
    let distances = SurfaceDistances {
        target_to_registered_rms: rms(&to_registered),
        registered_to_target_rms: rms(&to_target),
    };
    (distances, to_target)
}

/// Collects the states of one stage into a [`StageSummary`].
#[derive(Default)]
struct StageRecorder {
    name: &'static str,
    energies: Vec<f64>,
    rms: f64,
    started: Option<std::time::Instant>,
}

impl StageRecorder {
    fn start(&mut self, name: &'static str) {
        self.name = name;
        self.energies.clear();
        self.rms = f64::NAN;
        self.started = Some(std::time::Instant::now());
    }

    fn record(&mut self, state: &FitState) {
        self.energies.push(state.energy);
        self.rms = state.rms;
    }

    fn finish(&mut self) -> StageSummary {
        StageSummary {
            stage: self.name.to_owned(),
            iterations: self.energies.len(),
            energies: std::mem::take(&mut self.energies),
            rms: self.rms,
            seconds: self.started.map_or(0.0, |t| t.elapsed().as_secs_f64()),
        }
    }
}
