//! Reconstruction accuracy on held-out subjects with known truth (§6.1–6.2): what `cranio demo`
//! and `cranio evaluate` report.
//!
//! For each subject: face → skull (the MLM, the LM and the mean skull fitted to the subject's face
//! scan) and skull → face (fitted to the skull scan). Each estimate (scan frame) is mapped into
//! the truth frame by the scan's known pose and measured vertex → truth surface on an evaluation
//! mask: `skull_eval` (Fig. 9) for skulls; for faces the front-facing skin outside hair, ears and
//! eyes (`face_mask`). The mean baseline is the model at its prior mean weights with only the
//! similarity fitted (λ → ∞), i.e. the mean skull/skin aligned by similarity.
//!
//! Entry points: [`evaluate_subject`] (phantom truth), [`evaluate_pair`] (a CT pair: each scan
//! against the pair's other surface), both through [`evaluate_case`] → [`SubjectResult`]; [`summarize`] → [`Summary`] (mean RMS,
//! paired 95 % intervals against the mean baseline and between MLM and LM).

use super::{surface_distances, DistanceStats, PairedInterval};
use crate::fit::{fit_linear, fit_multilinear, Fit, FitError, FitOptions, FitWeights, ModelPart};
use crate::io::dataset::{read_similarity, Dataset};
use crate::io::landmarks::Landmark;
use crate::io::{read_mesh, IoError};
use crate::mesh::TriMesh;
use crate::model::CranioModel;
use crate::procrustes::Similarity;
use crate::registration::InitialAlignment;
use glam::DVec3;
use serde::Serialize;

/// The three estimators compared.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Multilinear,
    Linear,
    Mean,
}

impl Method {
    pub const ALL: [Method; 3] = [Method::Multilinear, Method::Linear, Method::Mean];

    /// `MLM`, `LM` or `mean`.
    pub fn short(self) -> &'static str {
        match self {
            Method::Multilinear => "MLM",
            Method::Linear => "LM",
            Method::Mean => "mean",
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Method::Multilinear => "multilinear (MLM)",
            Method::Linear => "linear (LM)",
            Method::Mean => "mean, similarity only",
        }
    }
}

/// Why a subject could not be evaluated.
#[derive(Debug, thiserror::Error)]
pub enum EvaluationError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("subject {subject}: {what}")]
    Missing { subject: String, what: String },
    #[error("subject {subject}, {direction}, {method:?}: {source}")]
    Fit {
        subject: String,
        direction: &'static str,
        method: Method,
        #[source]
        source: FitError,
    },
}

/// One estimate's accuracy.
#[derive(Clone, Debug, Serialize)]
pub struct Estimate {
    pub method: Method,
    pub stats: DistanceStats,
    /// Fit residual (mm, model frame) and time.
    pub fit_rms_mm: f64,
    pub seconds: f64,
    /// The largest `|c|` of the fitted weights' user coordinates (σ units, skull and FSTT).
    pub largest_sigma: f64,
    /// The estimate in the truth frame, with per-vertex distances (not serialised).
    #[serde(skip)]
    pub mesh: TriMesh,
    #[serde(skip)]
    pub distances: Vec<f64>,
}

/// Both directions for one subject.
#[derive(Clone, Debug, Serialize)]
pub struct SubjectResult {
    pub subject: String,
    pub face_to_skull: Vec<Estimate>,
    pub skull_to_face: Vec<Estimate>,
}

/// Landmarks of the model's template (for landmark-initialised fits).
#[derive(Clone, Debug, Default)]
pub struct TemplateLandmarks {
    pub skull: Option<Vec<Landmark>>,
    pub skin: Option<Vec<Landmark>>,
}

/// Front-facing skin vertices outside hair, ears and eyes, with bone beneath (within
/// [`crate::training::samples::NO_BONE_DISTANCE`] of the mean skull, which leaves the neck out):
/// the face region the skull → face estimates are measured on.
pub fn face_mask(model: &CranioModel) -> Vec<bool> {
    let mlm = &model.multilinear;
    let n = mlm.n_skin;
    let mut excluded = vec![false; n];
    for name in ["skin_hair", "skin_ears", "skin_eyes"] {
        for &v in model.masks.get(name).into_iter().flatten() {
            excluded[v as usize] = true;
        }
    }
    let points = |x: &[f32]| -> Vec<DVec3> {
        x.chunks_exact(3)
            .map(|p| DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
            .collect()
    };
    let skin = points(&mlm.mean[..3 * n]);
    let skull = TriMesh::new(points(&mlm.mean[3 * n..]), model.skull_faces.clone());
    let to_skull = surface_distances(&skull, &skin);
    let centre_z = skin.iter().map(|p| p.z).sum::<f64>() / n.max(1) as f64;
    (0..n)
        .map(|v| {
            !excluded[v]
                && skin[v].z > centre_z
                && to_skull[v] <= crate::training::samples::NO_BONE_DISTANCE
        })
        .collect()
}

fn flags(indices: Option<&Vec<u32>>, n: usize) -> Option<Vec<bool>> {
    indices.map(|list| {
        let mut f = vec![false; n];
        list.iter().for_each(|&v| f[v as usize] = true);
        f
    })
}

/// Runs the three methods on one scan and measures the `part_out` estimates against `truth`.
#[allow(clippy::too_many_arguments)]
fn estimates(
    model: &CranioModel,
    subject: &str,
    direction: &'static str,
    scan: &TriMesh,
    part_in: ModelPart,
    initial: &InitialAlignment,
    truth_from_scan: &Similarity,
    truth: &TriMesh,
    mask: Option<&[bool]>,
    take_skull: bool,
) -> Result<Vec<Estimate>, EvaluationError> {
    Method::ALL
        .iter()
        .map(|&method| {
            let mut options = FitOptions {
                part: part_in,
                initial: initial.clone(),
                ..FitOptions::default()
            };
            let fitted: Result<Fit, FitError> = match method {
                Method::Multilinear => fit_multilinear(model, scan, &options, &mut |_| {}),
                Method::Linear => fit_linear(model, scan, &options, &mut |_| {}),
                Method::Mean => {
                    // λ → ∞: the weights stay at the prior mean, only the similarity moves.
                    options.regularization = 1e12;
                    fit_multilinear(model, scan, &options, &mut |_| {})
                }
            };
            let fit = fitted.map_err(|source| EvaluationError::Fit {
                subject: subject.to_owned(),
                direction,
                method,
                source,
            })?;
            let mut mesh = if take_skull { fit.skull } else { fit.skin };
            mesh.positions
                .iter_mut()
                .for_each(|p| *p = truth_from_scan.apply(*p));
            let distances = surface_distances(truth, &mesh.positions);
            let stats = DistanceStats::from_distances(&distances, mask).ok_or_else(|| {
                EvaluationError::Missing {
                    subject: subject.to_owned(),
                    what: "empty evaluation mask".into(),
                }
            })?;
            let coordinates: Vec<f64> = match &fit.coordinates {
                FitWeights::Multilinear { skull, fstt } => {
                    skull.iter().chain(fstt).copied().collect()
                }
                FitWeights::Linear(c) => c.clone(),
            };
            Ok(Estimate {
                method,
                stats,
                fit_rms_mm: fit.rms_mm,
                seconds: fit.seconds,
                largest_sigma: coordinates.iter().fold(0.0, |m, c| c.abs().max(m)),
                mesh,
                distances,
            })
        })
        .collect()
}

/// One evaluation case: a face scan and a skull scan of the same person, and the reference
/// surfaces (any topology) in a frame each scan maps into by a known similarity.
pub struct Case<'a> {
    pub id: &'a str,
    pub face: &'a TriMesh,
    pub face_initial: InitialAlignment,
    pub reference_from_face: Similarity,
    pub skull: &'a TriMesh,
    pub skull_initial: InitialAlignment,
    pub reference_from_skull: Similarity,
    pub reference_skull: &'a TriMesh,
    pub reference_skin: &'a TriMesh,
}

/// Both directions, three methods each.
///
/// # Errors
/// [`EvaluationError`] naming the case, direction and method that failed.
pub fn evaluate_case(
    model: &CranioModel,
    case: &Case<'_>,
) -> Result<SubjectResult, EvaluationError> {
    let eval_mask = flags(model.masks.get("skull_eval"), model.multilinear.n_skull);
    let face = face_mask(model);
    let face_to_skull = estimates(
        model,
        case.id,
        "face → skull",
        case.face,
        ModelPart::Skin,
        &case.face_initial,
        &case.reference_from_face,
        case.reference_skull,
        eval_mask.as_deref(),
        true,
    )?;
    let skull_to_face = estimates(
        model,
        case.id,
        "skull → face",
        case.skull,
        ModelPart::Skull,
        &case.skull_initial,
        &case.reference_from_skull,
        case.reference_skin,
        Some(&face),
        false,
    )?;
    Ok(SubjectResult {
        subject: case.id.to_owned(),
        face_to_skull,
        skull_to_face,
    })
}

/// Evaluates one phantom subject against its truth: its face scan (front only, any pose and
/// scale) and its skull scan, mapped into the truth frame by their known poses.
///
/// # Errors
/// [`EvaluationError`] naming the subject and what is missing or failed.
pub fn evaluate_subject(
    model: &CranioModel,
    dataset: &Dataset,
    subject: &str,
    landmarks: &TemplateLandmarks,
) -> Result<SubjectResult, EvaluationError> {
    let missing = |what: &str| EvaluationError::Missing {
        subject: subject.to_owned(),
        what: what.to_owned(),
    };
    let truth = dataset
        .truth_of(subject)
        .ok_or_else(|| missing("no truth entry"))?;
    let head = dataset
        .head_of(subject)
        .ok_or_else(|| missing("no head scan"))?;
    let skull_scan = dataset
        .skull_of(subject)
        .ok_or_else(|| missing("no skull scan"))?;
    let head_pose = truth
        .head_pose
        .as_deref()
        .ok_or_else(|| missing("no head_pose"))?;
    let skull_pose = truth
        .skull_pose
        .as_deref()
        .ok_or_else(|| missing("no skull_pose"))?;
    let face = read_mesh(&head.mesh)?;
    let skull = read_mesh(&skull_scan.mesh)?;
    let case = Case {
        id: subject,
        face: &face,
        face_initial: InitialAlignment::from_landmark_file(
            landmarks.skin.as_deref(),
            head.landmarks.as_deref(),
        )?,
        reference_from_face: read_similarity(head_pose)?.inverse(),
        skull: &skull,
        skull_initial: InitialAlignment::from_landmark_file(
            landmarks.skull.as_deref(),
            skull_scan.landmarks.as_deref(),
        )?,
        reference_from_skull: read_similarity(skull_pose)?.inverse(),
        reference_skull: &read_mesh(&truth.skull)?,
        reference_skin: &read_mesh(&truth.skin)?,
    };
    evaluate_case(model, &case)
}

/// Evaluates a CT pair (no truth needed): the pair's skin is the face scan, its skull the skull
/// scan, and each estimate is measured against the pair's other surface, in the pair's frame.
/// A missing calvaria shows as distance on the calvaria; `skull_eval` leaves most of it out.
///
/// # Errors
/// [`EvaluationError`] naming the pair.
pub fn evaluate_pair(
    model: &CranioModel,
    pair: &crate::io::dataset::PairEntry,
    landmarks: &TemplateLandmarks,
) -> Result<SubjectResult, EvaluationError> {
    let skin = read_mesh(&pair.skin)?;
    let skull = read_mesh(&pair.skull)?;
    let case = Case {
        id: &pair.id,
        face: &skin,
        face_initial: InitialAlignment::from_landmark_file(
            landmarks.skin.as_deref(),
            pair.skin_landmarks.as_deref(),
        )?,
        reference_from_face: Similarity::identity(),
        skull: &skull,
        skull_initial: InitialAlignment::from_landmark_file(
            landmarks.skull.as_deref(),
            pair.skull_landmarks.as_deref(),
        )?,
        reference_from_skull: Similarity::identity(),
        reference_skull: &skull,
        reference_skin: &skin,
    };
    evaluate_case(model, &case)
}

/// One method's row of the table.
#[derive(Clone, Debug, Serialize)]
pub struct MethodSummary {
    pub method: Method,
    pub subjects: usize,
    /// Mean over subjects of the per-subject RMS (mm).
    pub rms_mean_mm: f64,
    pub rms_sd_mm: f64,
    /// Paired 95 % interval of `RMS(method) − RMS(mean baseline)` (mm).
    pub versus_mean: Option<PairedInterval>,
    /// `rms_mean / rms_mean(mean baseline)`.
    pub ratio_to_mean: f64,
    pub seconds_mean: f64,
    /// Subjects whose fitted weights end beyond [`SIGMA_LIMIT`] σ in some coordinate.
    pub beyond_sigma_limit: usize,
}

/// Fitted weights beyond this many prior σ are counted in [`MethodSummary::beyond_sigma_limit`]
/// (issue #28: how many held-out fits end at extreme weights).
pub const SIGMA_LIMIT: f64 = 3.0;

/// Both directions' tables plus the MLM − LM comparison.
#[derive(Clone, Debug, Serialize)]
pub struct DirectionSummary {
    pub direction: &'static str,
    pub methods: Vec<MethodSummary>,
    /// Paired 95 % interval of `RMS(MLM) − RMS(LM)` (mm).
    pub multilinear_versus_linear: Option<PairedInterval>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub face_to_skull: DirectionSummary,
    pub skull_to_face: DirectionSummary,
}

fn summarize_direction(direction: &'static str, results: &[&[Estimate]]) -> DirectionSummary {
    let rms = |m: Method| -> Vec<f64> {
        results
            .iter()
            .filter_map(|r| r.iter().find(|e| e.method == m).map(|e| e.stats.rms))
            .collect()
    };
    let seconds = |m: Method| -> f64 {
        let s: Vec<f64> = results
            .iter()
            .filter_map(|r| r.iter().find(|e| e.method == m).map(|e| e.seconds))
            .collect();
        s.iter().sum::<f64>() / s.len().max(1) as f64
    };
    let mean_rms = rms(Method::Mean);
    let mean_of = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let baseline = mean_of(&mean_rms);
    let methods = Method::ALL
        .iter()
        .map(|&m| {
            let values = rms(m);
            let mean = mean_of(&values);
            let sd = if values.len() > 1 {
                (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (values.len() - 1) as f64)
                    .sqrt()
            } else {
                0.0
            };
            MethodSummary {
                method: m,
                subjects: values.len(),
                rms_mean_mm: mean,
                rms_sd_mm: sd,
                versus_mean: (m != Method::Mean && values.len() == mean_rms.len())
                    .then(|| PairedInterval::of(&values, &mean_rms))
                    .flatten(),
                ratio_to_mean: mean / baseline,
                seconds_mean: seconds(m),
                beyond_sigma_limit: results
                    .iter()
                    .filter_map(|r| r.iter().find(|e| e.method == m))
                    .filter(|e| e.largest_sigma > SIGMA_LIMIT)
                    .count(),
            }
        })
        .collect();
    let (mlm, lm) = (rms(Method::Multilinear), rms(Method::Linear));
    DirectionSummary {
        direction,
        methods,
        multilinear_versus_linear: (mlm.len() == lm.len())
            .then(|| PairedInterval::of(&mlm, &lm))
            .flatten(),
    }
}

/// The table over subjects.
pub fn summarize(results: &[SubjectResult]) -> Summary {
    let f2s: Vec<&[Estimate]> = results.iter().map(|r| r.face_to_skull.as_slice()).collect();
    let s2f: Vec<&[Estimate]> = results.iter().map(|r| r.skull_to_face.as_slice()).collect();
    Summary {
        face_to_skull: summarize_direction("face → skull", &f2s),
        skull_to_face: summarize_direction("skull → face", &s2f),
    }
}

impl Summary {
    /// The table as text (what `cranio demo` and `cranio evaluate` print).
    pub fn table(&self) -> String {
        let mut out = String::new();
        for d in [&self.face_to_skull, &self.skull_to_face] {
            out.push_str(&format!(
                "{} ({} subjects; RMS on the evaluation mask, mm)\n",
                d.direction,
                d.methods.first().map_or(0, |m| m.subjects)
            ));
            out.push_str(&format!(
                "  {:<24} {:>13} {:>28} {:>8} {:>8}\n",
                "method", "RMS mean±sd", "Δ vs mean [95 % CI]", "ratio", "fit s"
            ));
            for m in &d.methods {
                let interval = m.versus_mean.map_or_else(
                    || "—".to_owned(),
                    |i| format!("{:+.3} [{:+.3}, {:+.3}]", i.mean_difference, i.low, i.high),
                );
                out.push_str(&format!(
                    "  {:<24} {:>6.3}±{:<6.3} {:>28} {:>8.3} {:>8.2}\n",
                    m.method.label(),
                    m.rms_mean_mm,
                    m.rms_sd_mm,
                    interval,
                    m.ratio_to_mean,
                    m.seconds_mean
                ));
            }
            if let Some(i) = d.multilinear_versus_linear {
                out.push_str(&format!(
                    "  MLM − LM: {:+.3} mm [{:+.3}, {:+.3}]\n",
                    i.mean_difference, i.low, i.high
                ));
            }
            let beyond: Vec<String> = d
                .methods
                .iter()
                .filter(|m| m.method != Method::Mean)
                .map(|m| {
                    format!(
                        "{} {}/{}",
                        m.method.short(),
                        m.beyond_sigma_limit,
                        m.subjects
                    )
                })
                .collect();
            out.push_str(&format!(
                "  fits ending beyond {SIGMA_LIMIT} σ: {}\n",
                beyond.join(", ")
            ));
        }
        out
    }
}
