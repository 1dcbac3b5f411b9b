//! Model building (§3, §5.1–5.2, §6): from a dataset folder to a [`CranioModel`].
//!
//! Steps ([`build_model`]):
//! 1. [`pairs`]: every CT pair of the chosen subjects is registered to the template (skull and
//!    skin, landmark-initialised when landmarks exist), brought into the template frame by the
//!    inverse *rigid* part of the skull's alignment (DESIGN.md: size stays in the model; skull and
//!    skin share the skull's transform), and its FSTT radii are estimated on the template's
//!    `skull_outer` region (§4.2, Eq. 2; radii are undefined and filled where the registered skull
//!    is > 2 mm from the pair's own skull, e.g. a missing calvaria). With `--quick` off, the
//!    dataset's separate skull scans are registered too and join the skull PCA, and its head
//!    scans join the head PCA, placed at the pairs' mean size ([`pairs::place_heads`]).
//! 2. PCA models (§3) of skull vertices, head (skin) vertices and FSTT radii on the outer region.
//! 3. [`samples`]: the training set of §5.1 — every combination of `±σ·√λ` along the first skull
//!    modes and the first FSTT modes, plus the mean/mean sample; each sample is the skull instance
//!    with the FSTT instance added as a sphere-mesh offset (§4.1, 2 mm grid) and the head model
//!    fitted to it (§4.3: similarity + head PCA, then nonrigid; nose, lips, eyes and ears — which
//!    the offset cannot represent — left out of the correspondences). Samples are computed in
//!    parallel and stored one file each as soon as they finish; a re-run skips finished samples.
//! 4. The multilinear model by HOSVD through the mode Gram matrices (Eq. 3–4, see
//!    [`crate::multilinear`]) and the linear model of Eq. 9 on the same samples with
//!    `d = d_skull + d_fstt` modes.
//!
//! Entry points: [`build_model`] with [`BuildOptions`] → [`CranioModel`] + [`BuildReport`];
//! [`BuildEvent`] reports progress.

pub mod pairs;
pub mod samples;
pub mod skin_bias;
#[cfg(test)]
mod tests;

use crate::io::dataset::{Dataset, ScanEntry};
use crate::io::IoError;
use crate::linear::LinearModel;
use crate::mesh::TriMesh;
use crate::model::CranioModel;
use crate::multilinear::{DataTensor, HosvdOptions, ModelError, MultilinearModel};
use crate::pca::{Pca, PcaError, PcaOptions};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

pub use pairs::{RegisteredHead, RegisteredPair, RegisteredSkull};
pub use samples::{Design, HeadFit, SampleOptions};

/// Why a model could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TrainingError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{id}: {source}")]
    Registration {
        id: String,
        #[source]
        source: crate::registration::RegistrationError,
    },
    #[error("{id}: FSTT radii: {source}")]
    Fstt {
        id: String,
        #[source]
        source: crate::fstt::FsttError,
    },
    #[error("sample {sample}: {message}")]
    Sample { sample: String, message: String },
    #[error("{what} PCA: {source}")]
    Pca {
        what: &'static str,
        #[source]
        source: PcaError,
    },
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{0}")]
    Data(String),
    /// [`BuildOptions::cancel`] was set.
    #[error("cancelled")]
    Cancelled,
}

/// Mask of the skull vertices the FSTT PCA is defined on (its entries, in order).
pub const FSTT_REGION: &str = "skull_fstt";

/// Options of [`build_model`].
#[derive(Clone, Debug, PartialEq)]
pub struct BuildOptions {
    /// Skull-PCA modes sampled (paper: 6).
    pub skull_modes: usize,
    /// FSTT-PCA modes sampled (paper: 5).
    pub fstt_modes: usize,
    /// The sampled offset along each mode, in standard deviations (paper: ±2).
    pub sigma: f64,
    /// Subjects whose pairs are used (`None`: every pair of the dataset).
    pub subjects: Option<Vec<String>>,
    /// Also register the dataset's skull scans for the skull PCA.
    pub use_skull_scans: bool,
    /// Also register the dataset's head scans for the head PCA (§3: CT skins and surface scans).
    pub use_head_scans: bool,
    /// Where registered pairs and finished samples are stored (resumable).
    pub work_dir: PathBuf,
    pub samples: SampleOptions,
    pub hosvd: HosvdOptions,
    /// Faster, coarser registrations (fewer iterations): what `--quick` and the demo use.
    pub is_fast: bool,
    pub skin_correction: SkinCorrection,
    /// Stops the build with [`TrainingError::Cancelled`] once set: at the next pair, sample or
    /// registration iteration ([`crate::registration::RegisterOptions::cancel`]).
    pub cancel: Option<crate::fit::CancelFlag>,
}

/// Whether the training skins are corrected by the pairs' mean residual ([`skin_bias`]; a
/// deviation from §5.1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SkinCorrection {
    /// Every training skin `+ D`, the pairs' mean of real skin minus the head fitted to their own
    /// offset.
    #[default]
    PairMean,
    /// The head fits to the offsets as they come (§5.1 as written).
    Off,
}

impl BuildOptions {
    /// The paper's configuration (6 × 5 modes at ±2σ) with work files under `work_dir`.
    pub fn new(work_dir: PathBuf) -> Self {
        Self {
            skull_modes: 6,
            fstt_modes: 5,
            sigma: 2.0,
            subjects: None,
            use_skull_scans: true,
            use_head_scans: true,
            work_dir,
            samples: SampleOptions::default(),
            hosvd: HosvdOptions::default(),
            is_fast: false,
            skin_correction: SkinCorrection::default(),
            cancel: None,
        }
    }

    /// `--quick`: 3 × 2 modes (33 samples), pairs only, fast registrations.
    pub fn quick(work_dir: PathBuf) -> Self {
        Self {
            skull_modes: 3,
            fstt_modes: 2,
            use_skull_scans: false,
            use_head_scans: false,
            is_fast: true,
            ..Self::new(work_dir)
        }
    }
}

/// Progress of [`build_model`].
#[derive(Clone, Debug, PartialEq)]
pub enum BuildEvent {
    /// A stage starts with `total` items.
    Stage { name: &'static str, total: usize },
    /// One item of the current stage is done (`cached`: it was read from the work folder).
    Item { id: String, cached: bool },
    /// Something the user should know that does not stop the build (one line).
    Warning(String),
}

/// What [`build_model`] did, for `--json` and the closing notes.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BuildReport {
    pub pairs: usize,
    pub skull_scans: usize,
    pub head_scans: usize,
    pub skull_pca_modes: usize,
    pub head_pca_modes: usize,
    pub fstt_pca_modes: usize,
    /// Fraction of each PCA's variance covered by the sampled modes.
    pub skull_variance_sampled: f64,
    pub fstt_variance_sampled: f64,
    pub samples: usize,
    pub samples_cached: usize,
    pub r_skull: usize,
    pub r_fstt: usize,
    /// Eq. 5 at each sample's weights vs the sample (mm, before f32 rounding of the core).
    pub reconstruction_max_mm: f64,
    pub reconstruction_rms_mm: f64,
    pub linear_modes: usize,
    /// Mean over samples of the RMS distance from the fitted head to its offset surface, on the
    /// head vertices the fit uses (mm; §4.3, the paper reports 0.51 mm).
    pub head_fit_rms_mean_mm: f64,
    /// Wall-clock seconds per stage.
    pub seconds: BTreeMap<String, f64>,
}

/// The template of a dataset, read and checked.
#[derive(Clone, Debug)]
pub struct Template {
    pub skull: TriMesh,
    pub skin: TriMesh,
    pub masks: BTreeMap<String, Vec<u32>>,
    pub skull_landmarks: Option<Vec<crate::io::landmarks::Landmark>>,
    pub skin_landmarks: Option<Vec<crate::io::landmarks::Landmark>>,
    /// The masks the dataset lacked, derived from the pair's geometry
    /// ([`crate::template_masks::derive_missing`]).
    pub derived_masks: Vec<String>,
}

impl Template {
    /// Reads the template meshes, masks (checked against the vertex counts) and landmarks;
    /// `skull_outer` and `skull_eval` are derived from geometry when the dataset has none.
    ///
    /// # Errors
    /// [`IoError`] naming the file.
    pub fn read(dataset: &Dataset) -> Result<Self, IoError> {
        let t = &dataset.template;
        let skull = crate::io::read_mesh(&t.skull)?;
        let skin = crate::io::read_mesh(&t.skin)?;
        let mut masks = BTreeMap::new();
        for (name, path) in &t.masks {
            let count = if name.starts_with("skin") {
                skin.vertex_count()
            } else {
                skull.vertex_count()
            };
            masks.insert(name.clone(), crate::io::dataset::read_mask(path, count)?);
        }
        let landmarks = |p: &Option<PathBuf>| {
            p.as_deref()
                .map(crate::io::landmarks::read_landmarks)
                .transpose()
        };
        let derived = crate::template_masks::derive_missing(&skull, &skin, &masks);
        let derived_masks = derived.keys().cloned().collect();
        masks.extend(derived);
        Ok(Self {
            skull_landmarks: landmarks(&t.skull_landmarks)?,
            skin_landmarks: landmarks(&t.skin_landmarks)?,
            skull,
            skin,
            masks,
            derived_masks,
        })
    }

    /// Flags (`count` long) of the union of the named masks; missing masks are empty.
    pub fn flags(&self, names: &[&str], count: usize) -> Vec<bool> {
        let mut flags = vec![false; count];
        for name in names {
            for &v in self.masks.get(*name).into_iter().flatten() {
                flags[v as usize] = true;
            }
        }
        flags
    }
}

fn flatten(points: &[glam::DVec3]) -> Vec<f64> {
    points.iter().flat_map(|p| p.to_array()).collect()
}

/// The scans of the chosen subjects (all with `None`).
fn selected_scans<'a>(scans: &'a [ScanEntry], subjects: Option<&[String]>) -> Vec<&'a ScanEntry> {
    let is_selected = |s: &ScanEntry| subjects.is_none_or(|chosen| chosen.contains(&s.subject));
    scans.iter().filter(|s| is_selected(s)).collect()
}

/// Fraction of the PCA variance held by the first `k` modes.
fn variance_fraction(pca: &Pca, k: usize) -> f64 {
    let total: f64 = pca.variances.iter().sum();
    if total > 0.0 {
        pca.variances.iter().take(k).sum::<f64>() / total
    } else {
        0.0
    }
}

/// Builds the model of `dataset` (see the module docs). `progress` is called from worker threads.
///
/// # Errors
/// [`TrainingError`] naming the pair or sample that failed, or a file that could not be read or
/// written.
pub fn build_model(
    dataset: &Dataset,
    options: &BuildOptions,
    progress: &(dyn Fn(BuildEvent) + Sync),
) -> Result<(CranioModel, BuildReport), TrainingError> {
    let mut seconds = BTreeMap::new();
    let mut clock = Instant::now();
    let mut lap = |name: &str, clock: &mut Instant| {
        seconds.insert(name.to_owned(), clock.elapsed().as_secs_f64());
        *clock = Instant::now();
    };
    let template = Template::read(dataset)?;
    let dataset_json = dataset.root.join("dataset.json");
    if !template.derived_masks.is_empty() {
        progress(BuildEvent::Warning(format!(
            "{}: the template has no {} mask; derived from its geometry",
            dataset_json.display(),
            template.derived_masks.join(" / "),
        )));
    }
    let missing = crate::template_masks::missing_pruning_masks(&template.masks);
    if !missing.is_empty() {
        progress(BuildEvent::Warning(format!(
            "{}: the template has no {} mask; nothing is pruned there",
            dataset_json.display(),
            missing.join(" / "),
        )));
    }
    std::fs::create_dir_all(&options.work_dir).map_err(|e| {
        IoError::new(
            options.work_dir.display().to_string(),
            crate::io::IoErrorKind::Os(e),
        )
    })?;

    // 1. Registration and FSTT radii of the pairs (and the skull and head scans).
    let is_selected = |subject: &String| {
        options
            .subjects
            .as_ref()
            .is_none_or(|s| s.contains(subject))
    };
    let pair_entries: Vec<_> = dataset
        .pairs
        .iter()
        .filter(|p| is_selected(&p.subject))
        .collect();
    if pair_entries.len() < 2 {
        return Err(TrainingError::Data(format!(
            "{}: {} pair(s) selected; a model needs at least 2",
            dataset.root.join("dataset.json").display(),
            pair_entries.len()
        )));
    }
    let registered = pairs::register_pairs(&template, &pair_entries, options, progress)?;
    let scans_of = |scans, is_used: bool| {
        if is_used {
            selected_scans(scans, options.subjects.as_deref())
        } else {
            Vec::new()
        }
    };
    let skull_entries = scans_of(&dataset.skulls, options.use_skull_scans);
    let skull_scans = pairs::register_skull_scans(&template, &skull_entries, options, progress)?;
    let head_entries = scans_of(&dataset.heads, options.use_head_scans);
    let head_scans = pairs::register_head_scans(&template, &head_entries, options, progress)?;
    lap("registration", &mut clock);

    // 2. PCA models.
    let pca_options = PcaOptions::default();
    let skull_samples: Vec<Vec<f64>> = registered
        .iter()
        .map(|p| flatten(&p.skull))
        .chain(skull_scans.iter().map(|s| flatten(&s.skull)))
        .collect();
    let pca_skull =
        Pca::fit(&skull_samples, &pca_options).map_err(|source| TrainingError::Pca {
            what: "skull",
            source,
        })?;
    let pair_skins: Vec<&[glam::DVec3]> = registered.iter().map(|p| p.skin.as_slice()).collect();
    let hair_and_ears = template.flags(&["skin_hair", "skin_ears"], template.skin.vertex_count());
    let heads = pairs::place_heads(&head_scans, &pair_skins, &hair_and_ears)?;
    let head_samples: Vec<Vec<f64>> = (pair_skins.iter().copied())
        .chain(heads.iter().map(Vec::as_slice))
        .map(flatten)
        .collect();
    let pca_head = Pca::fit(&head_samples, &pca_options).map_err(|source| TrainingError::Pca {
        what: "head",
        source,
    })?;
    // The FSTT region: outer vertices with a radius in every pair (an outer vertex in no
    // all-outer triangle has none).
    let outer: Vec<u32> = template.masks["skull_outer"]
        .iter()
        .copied()
        .filter(|&v| registered.iter().all(|p| p.radii[v as usize].is_finite()))
        .collect();
    if outer.is_empty() {
        return Err(TrainingError::Data(
            "no outer skull vertex has a radius in every pair".into(),
        ));
    }
    let fstt_samples: Vec<Vec<f64>> = registered
        .iter()
        .map(|p| outer.iter().map(|&v| p.radii[v as usize]).collect())
        .collect();
    let pca_fstt = Pca::fit(&fstt_samples, &pca_options).map_err(|source| TrainingError::Pca {
        what: "FSTT",
        source,
    })?;
    lap("pca", &mut clock);

    // 3. Training samples.
    let skull_modes = options.skull_modes.min(pca_skull.modes());
    let fstt_modes = options.fstt_modes.min(pca_fstt.modes());
    if skull_modes == 0 || fstt_modes == 0 {
        return Err(TrainingError::Data(
            "the skull or FSTT PCA has no mode of non-zero variance".into(),
        ));
    }
    let design = Design::factorial(skull_modes, fstt_modes, options.sigma);
    let generator = samples::Generator::new(
        &template,
        &pca_skull,
        &pca_head,
        &pca_fstt,
        &outer,
        &options.samples,
        options.is_fast,
    )?
    .with_cancel(options.cancel.clone());
    let mut generated = samples::generate(&generator, &design, &options.work_dir, progress)?;
    lap("samples", &mut clock);
    if options.skin_correction == SkinCorrection::PairMean {
        let bias = skin_bias::pair_skin_bias(
            &generator,
            &registered,
            &template.skull.faces,
            &options.work_dir,
            progress,
        )?;
        let d_vert = 3 * (template.skin.vertex_count() + template.skull.vertex_count());
        skin_bias::add_to_skins(&mut generated.mean, d_vert, &bias);
        skin_bias::add_to_skins(&mut generated.samples, d_vert, &bias);
        lap("skin correction", &mut clock);
    }

    // 4. Multilinear and linear models.
    let data = DataTensor {
        n_skin: template.skin.vertex_count(),
        n_skull: template.skull.vertex_count(),
        d_skull: design.skull.len(),
        d_fstt: design.fstt.len(),
        mean: generated.mean,
        samples: generated.samples,
        c_skull: design.skull.iter().flatten().copied().collect(),
        k_skull: skull_modes,
        c_fstt: design.fstt.iter().flatten().copied().collect(),
        k_fstt: fstt_modes,
    };
    let (multilinear, hosvd) = MultilinearModel::from_data_with_report(&data, &options.hosvd)?;
    lap("hosvd", &mut clock);
    let linear = LinearModel::from_data(&data, data.d_skull + data.d_fstt)?;
    lap("linear", &mut clock);

    let mut metadata = serde_json::Map::new();
    metadata.insert("units".into(), "mm".into());
    metadata.insert(
        "pairs".into(),
        registered
            .iter()
            .map(|p| p.id.clone())
            .collect::<Vec<_>>()
            .into(),
    );
    metadata.insert("skull_modes".into(), skull_modes.into());
    metadata.insert("fstt_modes".into(), fstt_modes.into());
    metadata.insert("sigma".into(), options.sigma.into());
    metadata.insert(
        "template".into(),
        serde_json::json!({
            "skull": dataset.template.skull.display().to_string(),
            "skin": dataset.template.skin.display().to_string(),
        }),
    );
    let report = BuildReport {
        pairs: registered.len(),
        skull_scans: skull_scans.len(),
        head_scans: head_scans.len(),
        skull_pca_modes: pca_skull.modes(),
        head_pca_modes: pca_head.modes(),
        fstt_pca_modes: pca_fstt.modes(),
        skull_variance_sampled: variance_fraction(&pca_skull, skull_modes),
        fstt_variance_sampled: variance_fraction(&pca_fstt, fstt_modes),
        samples: design.len(),
        samples_cached: generated.cached,
        r_skull: hosvd.r_skull,
        r_fstt: hosvd.r_fstt,
        reconstruction_max_mm: hosvd.max_error_mm,
        reconstruction_rms_mm: hosvd.rms_error_mm,
        linear_modes: linear.variances.len(),
        head_fit_rms_mean_mm: generated.head_fit_rms_mean,
        seconds,
    };
    let mut masks = template.masks.clone();
    masks.insert(FSTT_REGION.to_owned(), outer);
    let model = CranioModel {
        multilinear,
        linear: Some(linear),
        skin_faces: template.skin.faces.clone(),
        skull_faces: template.skull.faces.clone(),
        masks,
        pca_skull: Some(pca_skull),
        pca_head: Some(pca_head),
        // On the FSTT_REGION vertices only, in mask order.
        pca_fstt: Some(pca_fstt),
        metadata,
    };
    Ok((model, report))
}
