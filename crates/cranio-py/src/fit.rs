//! The fits of `cranio.Model` (`skull_from_face`, `face_from_skull`: Eq. 6–8, §5.3): their
//! keyword options, the interruptible run on the worker thread, and `cranio.Fit`, the outcome
//! with its optional Laplace posterior (`Fit.uncertainty`, decisions D21).

use crate::convert::{
    extract_landmarks, extract_mesh, json_to_py, mesh_tuple, points_array, similarity_dict,
    value_error, vector,
};
use crate::worker;
use cranio::fit::{
    fit_linear, fit_multilinear, CancelFlag, Fit as LibFit, FitOptions, FitState, FitWeights,
    ModelPart, ScaleUpdate, UNCALIBRATED_WARNING,
};
use cranio::model::CranioModel;
use cranio::registration::InitialAlignment;
use cranio::DVec3;
use numpy::ndarray::Array3;
use numpy::IntoPyArray;
use pyo3::exceptions::{PyTypeError, PyUserWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Arc;

/// `n` positions from `x[3·start..]` (f32 Eq. 5 output) as points.
pub fn vertices(x: &[f32], start: usize, count: usize) -> Vec<DVec3> {
    x[3 * start..3 * (start + count)]
        .chunks_exact(3)
        .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()))
        .collect()
}

/// Checks a σ vector (finite numbers).
pub fn check_finite(what: &str, values: &[f64]) -> PyResult<()> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(value_error(what, format!("not a finite number: {v}"))),
        None => Ok(()),
    }
}

/// Which fit a call runs: the part of the model the scan is fitted to, the name of the method
/// (in `TypeError`s) and of the scan argument (in `ValueError`s).
#[derive(Clone, Copy)]
pub enum Direction {
    /// `skull_from_face`: the scan is a face.
    SkullFromFace,
    /// `face_from_skull`: the scan is a skull.
    FaceFromSkull,
}

impl Direction {
    fn method(self) -> &'static str {
        match self {
            Direction::SkullFromFace => "skull_from_face",
            Direction::FaceFromSkull => "face_from_skull",
        }
    }

    fn scan(self) -> &'static str {
        match self {
            Direction::SkullFromFace => "face",
            Direction::FaceFromSkull => "skull",
        }
    }

    fn part(self) -> ModelPart {
        match self {
            Direction::SkullFromFace => ModelPart::Skin,
            Direction::FaceFromSkull => ModelPart::Skull,
        }
    }

    /// Which vertices the posterior draws are of: the estimate (skull or skin).
    fn estimate(self) -> &'static str {
        match self {
            Direction::SkullFromFace => "skull",
            Direction::FaceFromSkull => "skin",
        }
    }
}

/// The keyword options of a fit (`None`: the library's default).
#[derive(Default)]
struct FitArgs<'py> {
    linear: bool,
    regularization: Option<f64>,
    scale: Option<String>,
    max_iterations: Option<usize>,
    relative_tolerance: Option<f64>,
    step_tolerance_mm: Option<f64>,
    max_scan_points: Option<usize>,
    masks: Option<Vec<String>>,
    coarse: Option<bool>,
    uncertainty: bool,
    samples: usize,
    seed: u64,
    landmarks: Option<Bound<'py, PyAny>>,
    model_landmarks: Option<Bound<'py, PyAny>>,
    progress: Option<Bound<'py, PyAny>>,
}

/// `value` as `T`, or a `TypeError` naming the keyword and the expected type.
fn keyword<'py, T: pyo3::conversion::FromPyObjectOwned<'py>>(
    method: &str,
    key: &str,
    value: &Bound<'py, PyAny>,
    expected: &str,
) -> PyResult<T> {
    value
        .extract::<T>()
        .map_err(|_| PyTypeError::new_err(format!("{method}: {key}: expected {expected}")))
}

/// `value` if it is a finite number ≥ 0, else a `ValueError` naming `what`.
fn non_negative(what: &str, value: Option<f64>) -> PyResult<Option<f64>> {
    match value {
        Some(v) if !(v >= 0.0 && v.is_finite()) => Err(value_error(
            what,
            format!("must be a non-negative number, got {v}"),
        )),
        _ => Ok(value),
    }
}

/// `value` if it is at least 1, else a `ValueError` naming `what`.
fn positive_count(what: &str, value: Option<usize>) -> PyResult<Option<usize>> {
    match value {
        Some(0) => Err(value_error(what, "must be at least 1")),
        _ => Ok(value),
    }
}

impl<'py> FitArgs<'py> {
    /// The keyword arguments of `method`; an unknown keyword is a `TypeError` naming it.
    fn parse(method: &str, kwargs: Option<&Bound<'py, PyDict>>) -> PyResult<Self> {
        let mut args = FitArgs {
            seed: 1,
            ..FitArgs::default()
        };
        let Some(kwargs) = kwargs else {
            return Ok(args);
        };
        for (key, value) in kwargs.iter() {
            let key: String = key.extract()?;
            if value.is_none() {
                continue;
            }
            let v = &value;
            let number = || keyword::<f64>(method, &key, v, "a number").map(Some);
            let count = || keyword::<usize>(method, &key, v, "an int");
            match key.as_str() {
                "linear" => args.linear = keyword(method, &key, v, "a bool")?,
                "regularization" => args.regularization = number()?,
                "scale" => args.scale = Some(keyword(method, &key, v, "a str")?),
                "max_iterations" => args.max_iterations = Some(count()?),
                "relative_tolerance" => args.relative_tolerance = number()?,
                "step_tolerance_mm" => args.step_tolerance_mm = number()?,
                "max_scan_points" => args.max_scan_points = Some(count()?),
                "masks" => args.masks = Some(keyword(method, &key, v, "a list of mask names")?),
                "coarse" => args.coarse = Some(keyword(method, &key, v, "a bool")?),
                "uncertainty" => args.uncertainty = keyword(method, &key, v, "a bool")?,
                "samples" => args.samples = count()?,
                "seed" => args.seed = keyword(method, &key, v, "an int")?,
                "landmarks" => args.landmarks = Some(value.clone()),
                "model_landmarks" => args.model_landmarks = Some(value.clone()),
                "progress" => args.progress = Some(value.clone()),
                other => {
                    return Err(PyTypeError::new_err(format!(
                        "{method}: unexpected keyword argument '{other}'"
                    )))
                }
            }
        }
        Ok(args)
    }

    /// Whether the fit computes its posterior (asked for, or needed by the draws).
    fn has_posterior(&self) -> bool {
        self.uncertainty || self.samples > 0
    }

    fn options(&self, part: ModelPart, initial: InitialAlignment) -> PyResult<FitOptions> {
        let defaults = FitOptions::default();
        Ok(FitOptions {
            part,
            initial,
            scale: match self.scale.as_deref().unwrap_or("free") {
                "free" => ScaleUpdate::Free,
                "units" => ScaleUpdate::Units,
                "initial" => ScaleUpdate::Initial,
                other => {
                    return Err(value_error(
                        "scale",
                        format!("{other:?} is not 'free', 'units' or 'initial'"),
                    ))
                }
            },
            masks: self.masks.clone(),
            regularization: non_negative("regularization", self.regularization)?
                .unwrap_or(defaults.regularization),
            max_iterations: positive_count("max_iterations", self.max_iterations)?
                .unwrap_or(defaults.max_iterations),
            relative_tolerance: non_negative("relative_tolerance", self.relative_tolerance)?
                .unwrap_or(defaults.relative_tolerance),
            step_tolerance_mm: non_negative("step_tolerance_mm", self.step_tolerance_mm)?
                .unwrap_or(defaults.step_tolerance_mm),
            max_scan_points: positive_count("max_scan_points", self.max_scan_points)?
                .unwrap_or(defaults.max_scan_points),
            coarse: if self.coarse == Some(false) {
                None
            } else {
                defaults.coarse
            },
            posterior: self.has_posterior(),
            ..defaults
        })
    }
}

/// The initial alignment from scan and model landmarks (both or neither).
fn initial_alignment(
    landmarks: Option<&Bound<'_, PyAny>>,
    model_landmarks: Option<&Bound<'_, PyAny>>,
) -> PyResult<InitialAlignment> {
    match (landmarks, model_landmarks) {
        (None, None) => Ok(InitialAlignment::Automatic),
        (Some(scan), Some(model)) => {
            let on_scan = extract_landmarks(scan, "landmarks")?;
            let on_model = extract_landmarks(model, "model_landmarks")?;
            InitialAlignment::from_landmarks(&on_model, &on_scan).ok_or_else(|| {
                value_error(
                    "landmarks",
                    "fewer than 3 landmark names match model_landmarks",
                )
            })
        }
        _ => Err(PyValueError::new_err(
            "landmarks and model_landmarks: give both (scan landmarks, model landmarks) or neither",
        )),
    }
}

/// A fit iteration as the progress callback's dict.
fn state_dict<'py>(py: Python<'py>, state: &FitState) -> PyResult<Bound<'py, PyAny>> {
    json_to_py(
        py,
        &serde_json::json!({
            "iteration": state.iteration,
            "coarse": state.is_coarse,
            "point_to_plane": state.is_point_to_plane,
            "correspondences": state.correspondences,
            "energy": state.energy,
            "rms_mm": state.rms,
            "step_mm": state.step_mm,
        }),
    )
}

/// Runs the fit of `direction` with the keyword `options` off the Python thread (module
/// `worker`), interruptible through the fit's cancel flag.
pub fn run<'py>(
    py: Python<'py>,
    model: &Arc<CranioModel>,
    direction: Direction,
    scan: &Bound<'py, PyAny>,
    faces: Option<&Bound<'py, PyAny>>,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Fit> {
    let args = FitArgs::parse(direction.method(), options)?;
    let what = direction.scan();
    let scan = extract_mesh(scan, faces, what)?;
    let initial = initial_alignment(args.landmarks.as_ref(), args.model_landmarks.as_ref())?;
    let progress = args.progress.as_ref();
    let cancel = CancelFlag::default();
    let options = FitOptions {
        cancel: Some(cancel.clone()),
        ..args.options(direction.part(), initial)?
    };
    let shared = Arc::clone(model);
    let linear = args.linear;
    let result = worker::run(
        py,
        Some(cancel),
        move |send: &(dyn Fn(FitState) + Sync)| {
            let mut on_state = |state: &FitState| send(state.clone());
            if linear {
                fit_linear(&shared, &scan, &options, &mut on_state)
            } else {
                fit_multilinear(&shared, &scan, &options, &mut on_state)
            }
        },
        |state: FitState| match progress {
            Some(callback) => callback.call1((state_dict(py, &state)?,)).map(drop),
            None => Ok(()),
        },
    )?;
    let fit = result.map_err(|e| value_error(what, format!("fit failed: {e}")))?;
    let uncertainty = if args.has_posterior() {
        let warnings = py.import("warnings")?;
        warnings.call_method1(
            "warn",
            (UNCALIBRATED_WARNING, py.get_type::<PyUserWarning>(), 2),
        )?;
        Some(uncertainty_dict(py, model, &fit, direction, args.samples, args.seed)?.unbind())
    } else {
        None
    };
    Fit::new(py, Arc::clone(model), fit, uncertainty)
}

/// `Fit.uncertainty`: the per-vertex σ in the scan's frame (the model-frame σ times the pose's
/// scale, as the command line's `sigma_mm`), the noise scale, the weights' covariance and the
/// posterior draws of the estimate.
fn uncertainty_dict<'py>(
    py: Python<'py>,
    model: &CranioModel,
    fit: &LibFit,
    direction: Direction,
    samples: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let posterior = fit
        .posterior
        .as_ref()
        .ok_or_else(|| value_error(direction.scan(), "the fit returned no posterior"))?;
    let scale = fit.scan_from_model.scale;
    let scaled = |sigma: &[f64]| -> Vec<f64> { sigma.iter().map(|s| scale * s).collect() };
    let dict = PyDict::new(py);
    dict.set_item(
        "skull_sigma_mm",
        vector(py, &scaled(&posterior.skull_sigma_mm)),
    )?;
    dict.set_item(
        "skin_sigma_mm",
        vector(py, &scaled(&posterior.skin_sigma_mm)),
    )?;
    dict.set_item("noise_sigma_mm", scale * posterior.noise_sigma_mm)?;
    dict.set_item("calibrated", false)?;
    dict.set_item("fstt_from_prior", posterior.is_fstt_prior)?;
    dict.set_item("pairs", posterior.pairs)?;
    dict.set_item("columns", posterior.columns.clone())?;
    let k = posterior.columns.len();
    dict.set_item(
        "covariance",
        numpy::ndarray::Array2::from_shape_vec((k, k), posterior.covariance.clone())
            .map_err(|e| value_error("covariance", e))?
            .into_pyarray(py),
    )?;
    let draws = if samples == 0 {
        None
    } else {
        let ml = &model.multilinear;
        let draws = py
            .detach(|| fit.posterior_draws(model, samples, seed))
            .map_err(|e| value_error("samples", e))?;
        let (start, count) = match direction {
            Direction::SkullFromFace => (ml.n_skin, ml.n_skull),
            Direction::FaceFromSkull => (0, ml.n_skin),
        };
        let flat: Vec<f64> = draws
            .iter()
            .flat_map(|points| &points[start..start + count])
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        Some(
            Array3::from_shape_vec((samples, count, 3), flat)
                .expect("3 numbers a point")
                .into_pyarray(py),
        )
    };
    dict.set_item("samples", draws)?;
    dict.set_item("samples_of", direction.estimate())?;
    Ok(dict)
}

/// The outcome of a fit: the estimate (skull and skin, template faces, the scan's frame), the
/// weights as raw `w` and as σ coordinates `c`, the pose, the energies.
#[pyclass(name = "Fit", module = "cranio", frozen)]
pub struct Fit {
    model: Arc<CranioModel>,
    fit: LibFit,
    /// `(skull_vertices, skull_faces)`, float64 / int64, the scan's frame.
    #[pyo3(get)]
    skull: Py<PyAny>,
    /// `(skin_vertices, skin_faces)`, float64 / int64, the scan's frame.
    #[pyo3(get)]
    skin: Py<PyAny>,
    /// "multilinear" or "linear".
    #[pyo3(get)]
    kind: &'static str,
    /// Raw weights: `{"skull": w_skull, "fstt": w_fstt}` (multilinear) or `{"w": w}` (linear).
    #[pyo3(get)]
    weights: Py<PyAny>,
    /// The same in σ coordinates (`c_skull`, `c_fstt`, or `c`).
    #[pyo3(get)]
    coordinates: Py<PyAny>,
    /// `scan_from_model`: `{"scale", "rotation", "translation", "matrix"}` (`x' = s·R·x + t`).
    #[pyo3(get)]
    pose: Py<PyAny>,
    /// `E` after each full-resolution iteration (Eq. 6).
    #[pyo3(get)]
    energies: Py<PyAny>,
    /// `sqrt(E_fit)` of the last iteration (mm, model frame).
    #[pyo3(get)]
    rms_mm: f64,
    #[pyo3(get)]
    iterations: usize,
    #[pyo3(get)]
    coarse_iterations: usize,
    #[pyo3(get)]
    seconds: f64,
    /// The Laplace posterior of the fit (`uncertainty=True` or `samples=N`; else None):
    /// `{"skull_sigma_mm" (n_skull,), "skin_sigma_mm" (n_skin,)` — σ along the normal per
    /// vertex, the scan's frame — `"noise_sigma_mm", "calibrated" (False), "fstt_from_prior",
    /// "pairs", "columns" [(block, column)], "covariance" (k, k) of those weights, "samples"
    /// (N, n, 3) draws of the estimate or None, "samples_of" ("skull" or "skin")}`. Not
    /// calibrated (docs/decisions.md D21): it is far narrower than the error; do not read it as
    /// a confidence band.
    #[pyo3(get)]
    uncertainty: Option<Py<PyAny>>,
}

impl Fit {
    fn new(
        py: Python<'_>,
        model: Arc<CranioModel>,
        fit: LibFit,
        uncertainty: Option<Py<PyDict>>,
    ) -> PyResult<Self> {
        let blocks = |w: &FitWeights, names: [&str; 2]| -> PyResult<Py<PyAny>> {
            let dict = PyDict::new(py);
            match w {
                FitWeights::Multilinear { skull, fstt } => {
                    dict.set_item(names[0], vector(py, skull))?;
                    dict.set_item(names[1], vector(py, fstt))?;
                }
                FitWeights::Linear(w) => dict.set_item("w", vector(py, w))?,
            }
            Ok(dict.into_any().unbind())
        };
        Ok(Self {
            skull: mesh_tuple(py, &fit.skull)?.into_any().unbind(),
            skin: mesh_tuple(py, &fit.skin)?.into_any().unbind(),
            kind: match fit.weights {
                FitWeights::Multilinear { .. } => "multilinear",
                FitWeights::Linear(_) => "linear",
            },
            weights: blocks(&fit.weights, ["w_skull", "w_fstt"])?,
            coordinates: blocks(&fit.coordinates, ["c_skull", "c_fstt"])?,
            pose: similarity_dict(py, &fit.scan_from_model)?
                .into_any()
                .unbind(),
            energies: vector(py, &fit.energies).into_any().unbind(),
            rms_mm: fit.rms_mm,
            iterations: fit.iterations,
            coarse_iterations: fit.coarse_iterations,
            seconds: fit.seconds,
            uncertainty: uncertainty.map(Py::into_any),
            model,
            fit,
        })
    }
}

#[pymethods]
impl Fit {
    /// skin_at(fstt_sigma) -> skin_vertices
    ///
    /// The skin of the multilinear model at the fitted skull weights and the FSTT σ coordinates
    /// `fstt_sigma` (missing ones 0), in the scan's frame (§6.2: several plausible faces on one
    /// skull; `cranio face-from-skull --variants`). Raises ValueError for a linear fit.
    fn skin_at<'py>(&self, py: Python<'py>, fstt_sigma: Vec<f64>) -> PyResult<Bound<'py, PyAny>> {
        check_finite("fstt_sigma", &fstt_sigma)?;
        let FitWeights::Multilinear { skull, .. } = &self.fit.weights else {
            return Err(value_error(
                "fstt_sigma",
                "the linear model has no FSTT parameters",
            ));
        };
        let ml = &self.model.multilinear;
        let w_fstt = ml
            .weights_fstt(&fstt_sigma)
            .map_err(|e| value_error("fstt_sigma", e))?;
        let pose = self.fit.scan_from_model;
        let positions = py.detach(|| {
            let x = ml.evaluate_rows(0..3 * ml.n_skin, skull, &w_fstt);
            vertices(&x, 0, ml.n_skin)
                .into_iter()
                .map(|p| pose.apply(p))
                .collect::<Vec<_>>()
        });
        Ok(points_array(py, &positions).into_any())
    }

    fn __repr__(&self) -> String {
        format!(
            "cranio.Fit({}, {} iterations, rms {:.3} mm, {:.2} s)",
            self.kind, self.fit.iterations, self.fit.rms_mm, self.fit.seconds
        )
    }
}
