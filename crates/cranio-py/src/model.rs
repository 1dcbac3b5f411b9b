//! `cranio.Model` (a loaded model bundle: Eq. 5 instances, fits, cephalometry) and `cranio.Fit`
//! (the outcome of a fit, §5.3).

use crate::convert::{
    extract_landmarks, extract_mesh, extract_path, f32_points_array, faces_array, io_error,
    json_to_py, mesh_tuple, points_array, similarity_dict, value_error, vector,
};
use crate::worker;
use cranio::fit::{
    fit_linear, fit_multilinear, CancelFlag, Fit as LibFit, FitOptions, FitState, FitWeights,
    ModelPart, ScaleUpdate,
};
use cranio::mesh::TriMesh;
use cranio::model::CranioModel;
use cranio::registration::InitialAlignment;
use cranio::DVec3;
use numpy::ndarray::Array2;
use numpy::IntoPyArray;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use std::sync::Arc;

/// A model bundle: the multilinear model (Eq. 5), the linear model (Eq. 9) when the bundle has
/// one, the template faces and masks.
#[pyclass(name = "Model", module = "cranio", frozen)]
pub struct Model {
    pub inner: Arc<CranioModel>,
}

/// `n` positions from `x[3·start..]` (f32 Eq. 5 output) as points.
fn vertices(x: &[f32], start: usize, count: usize) -> Vec<DVec3> {
    x[3 * start..3 * (start + count)]
        .chunks_exact(3)
        .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()))
        .collect()
}

/// Checks a σ vector (finite numbers).
fn check_finite(what: &str, values: &[f64]) -> PyResult<()> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(value_error(what, format!("not a finite number: {v}"))),
        None => Ok(()),
    }
}

/// The keyword options of `skull_from_face` / `face_from_skull` (`None`: the library's default).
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

impl<'py> FitArgs<'py> {
    /// The keyword arguments of `method`; an unknown keyword is a `TypeError` naming it.
    fn parse(method: &str, kwargs: Option<&Bound<'py, PyDict>>) -> PyResult<Self> {
        let mut args = FitArgs::default();
        let Some(kwargs) = kwargs else {
            return Ok(args);
        };
        for (key, value) in kwargs.iter() {
            let key: String = key.extract()?;
            if value.is_none() {
                continue;
            }
            let v = &value;
            match key.as_str() {
                "linear" => args.linear = keyword(method, &key, v, "a bool")?,
                "regularization" => {
                    args.regularization = Some(keyword(method, &key, v, "a number")?)
                }
                "scale" => args.scale = Some(keyword(method, &key, v, "a str")?),
                "max_iterations" => args.max_iterations = Some(keyword(method, &key, v, "an int")?),
                "relative_tolerance" => {
                    args.relative_tolerance = Some(keyword(method, &key, v, "a number")?)
                }
                "step_tolerance_mm" => {
                    args.step_tolerance_mm = Some(keyword(method, &key, v, "a number")?)
                }
                "max_scan_points" => {
                    args.max_scan_points = Some(keyword(method, &key, v, "an int")?)
                }
                "masks" => args.masks = Some(keyword(method, &key, v, "a list of mask names")?),
                "coarse" => args.coarse = Some(keyword(method, &key, v, "a bool")?),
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

    fn options(&self, part: ModelPart, initial: InitialAlignment) -> PyResult<FitOptions> {
        let mut options = FitOptions {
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
            ..FitOptions::default()
        };
        if let Some(lambda) = self.regularization {
            if !(lambda >= 0.0 && lambda.is_finite()) {
                return Err(value_error(
                    "regularization",
                    format!("must be a non-negative number, got {lambda}"),
                ));
            }
            options.regularization = lambda;
        }
        if let Some(n) = self.max_iterations {
            if n == 0 {
                return Err(value_error("max_iterations", "must be at least 1"));
            }
            options.max_iterations = n;
        }
        if let Some(t) = self.relative_tolerance {
            if !(t >= 0.0 && t.is_finite()) {
                return Err(value_error(
                    "relative_tolerance",
                    format!("must be a non-negative number, got {t}"),
                ));
            }
            options.relative_tolerance = t;
        }
        if let Some(t) = self.step_tolerance_mm {
            if !(t >= 0.0 && t.is_finite()) {
                return Err(value_error(
                    "step_tolerance_mm",
                    format!("must be a non-negative number, got {t}"),
                ));
            }
            options.step_tolerance_mm = t;
        }
        if let Some(n) = self.max_scan_points {
            if n == 0 {
                return Err(value_error("max_scan_points", "must be at least 1"));
            }
            options.max_scan_points = n;
        }
        if self.coarse == Some(false) {
            options.coarse = None;
        }
        Ok(options)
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
fn state_dict<'py>(py: Python<'py>, state: &FitState) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    dict.set_item("iteration", state.iteration)?;
    dict.set_item("coarse", state.is_coarse)?;
    dict.set_item("point_to_plane", state.is_point_to_plane)?;
    dict.set_item("correspondences", state.correspondences)?;
    dict.set_item("energy", state.energy)?;
    dict.set_item("rms_mm", state.rms)?;
    dict.set_item("step_mm", state.step_mm)?;
    Ok(dict)
}

impl Model {
    fn mean_meshes(&self) -> (TriMesh, TriMesh) {
        let ml = &self.inner.multilinear;
        (
            TriMesh::new(
                vertices(&ml.mean, 0, ml.n_skin),
                self.inner.skin_faces.clone(),
            ),
            TriMesh::new(
                vertices(&ml.mean, ml.n_skin, ml.n_skull),
                self.inner.skull_faces.clone(),
            ),
        )
    }

    /// Runs a fit of `part` off the Python thread (module `worker`), interruptible; `what` names
    /// the scan in errors.
    fn fit<'py>(
        &self,
        py: Python<'py>,
        part: ModelPart,
        what: &str,
        scan: &Bound<'py, PyAny>,
        faces: Option<&Bound<'py, PyAny>>,
        args: FitArgs<'py>,
    ) -> PyResult<Fit> {
        let scan = extract_mesh(scan, faces, what)?;
        let initial = initial_alignment(args.landmarks.as_ref(), args.model_landmarks.as_ref())?;
        let progress = args.progress.as_ref();
        let mut options = args.options(part, initial)?;
        let cancel = CancelFlag::default();
        options.cancel = Some(cancel.clone());
        let model = Arc::clone(&self.inner);
        let linear = args.linear;
        let result = worker::run(
            py,
            Some(cancel),
            move |send: &(dyn Fn(FitState) + Sync)| {
                let mut on_state = |state: &FitState| send(state.clone());
                if linear {
                    fit_linear(&model, &scan, &options, &mut on_state)
                } else {
                    fit_multilinear(&model, &scan, &options, &mut on_state)
                }
            },
            |state: FitState| match progress {
                Some(callback) => callback.call1((state_dict(py, &state)?,)).map(drop),
                None => Ok(()),
            },
        )?;
        let fit = result.map_err(|e| value_error(what, format!("fit failed: {e}")))?;
        Fit::new(py, Arc::clone(&self.inner), fit)
    }
}

#[pymethods]
impl Model {
    /// Model.load(path) -> Model
    ///
    /// Reads a model: a `.cranio` file (`cranio build` output) or a folder in the authors'
    /// published format. Raises OSError (unreadable) or ValueError (corrupt, inconsistent),
    /// naming the file.
    #[staticmethod]
    fn load(py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<Self> {
        let path = extract_path(path, "path")?;
        let model = py.detach(|| CranioModel::load(&path)).map_err(io_error)?;
        Ok(Self {
            inner: Arc::new(model),
        })
    }

    /// save(path): writes the model as a `.cranio` file, atomically.
    fn save(&self, py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<()> {
        let path = extract_path(path, "path")?;
        py.detach(|| self.inner.save(&path)).map_err(io_error)
    }

    /// Skin vertex count of the template.
    #[getter]
    fn n_skin(&self) -> usize {
        self.inner.multilinear.n_skin
    }

    /// Skull vertex count of the template.
    #[getter]
    fn n_skull(&self) -> usize {
        self.inner.multilinear.n_skull
    }

    /// Retained skull modes of the multilinear model (length of `w_skull`).
    #[getter]
    fn r_skull(&self) -> usize {
        self.inner.multilinear.r_skull
    }

    /// Retained FSTT modes of the multilinear model (length of `w_fstt`).
    #[getter]
    fn r_fstt(&self) -> usize {
        self.inner.multilinear.r_fstt
    }

    /// Number of skull coordinates in σ units (the longest `skull_sigma`).
    #[getter]
    fn skull_coordinates(&self) -> usize {
        self.inner.multilinear.skull_coordinates()
    }

    /// Number of FSTT coordinates in σ units (the longest `fstt_sigma`).
    #[getter]
    fn fstt_coordinates(&self) -> usize {
        self.inner.multilinear.fstt_coordinates()
    }

    /// Whether the bundle has the linear model of Eq. 9 (`linear=True` fits).
    #[getter]
    fn has_linear(&self) -> bool {
        self.inner.linear.is_some()
    }

    /// Template skin triangles, `(M, 3)` int64.
    #[getter]
    fn skin_faces<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        faces_array(py, &self.inner.skin_faces).into_any()
    }

    /// Template skull triangles, `(M, 3)` int64.
    #[getter]
    fn skull_faces<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        faces_array(py, &self.inner.skull_faces).into_any()
    }

    /// Template masks by name (`skull_eval`, `skin_eyes`, …) as int64 vertex-index arrays.
    #[getter]
    fn masks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        for (name, indices) in &self.inner.masks {
            let values: Vec<i64> = indices.iter().map(|&i| i64::from(i)).collect();
            dict.set_item(name, numpy::ndarray::Array1::from(values).into_pyarray(py))?;
        }
        Ok(dict)
    }

    /// Provenance of the bundle (build command, inputs, licence, …) as a dict.
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_to_py(py, &serde_json::Value::Object(self.inner.metadata.clone()))
    }

    /// The mean shape `X̄`: `(skin_vertices, skull_vertices)`, float64.
    #[getter]
    fn mean<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let ml = &self.inner.multilinear;
        PyTuple::new(
            py,
            [
                f32_points_array(py, &ml.mean[..3 * ml.n_skin]),
                f32_points_array(py, &ml.mean[3 * ml.n_skin..]),
            ],
        )
    }

    /// weights_skull(skull_sigma) -> w_skull: σ coordinates (missing ones 0) to raw weights.
    fn weights_skull<'py>(
        &self,
        py: Python<'py>,
        skull_sigma: Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        check_finite("skull_sigma", &skull_sigma)?;
        let w = self
            .inner
            .multilinear
            .weights_skull(&skull_sigma)
            .map_err(|e| value_error("skull_sigma", e))?;
        Ok(vector(py, &w).into_any())
    }

    /// weights_fstt(fstt_sigma) -> w_fstt: σ coordinates (missing ones 0) to raw weights.
    fn weights_fstt<'py>(
        &self,
        py: Python<'py>,
        fstt_sigma: Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        check_finite("fstt_sigma", &fstt_sigma)?;
        let w = self
            .inner
            .multilinear
            .weights_fstt(&fstt_sigma)
            .map_err(|e| value_error("fstt_sigma", e))?;
        Ok(vector(py, &w).into_any())
    }

    /// instance(skull_sigma=(), fstt_sigma=(), *, w_skull=None, w_fstt=None)
    ///     -> (skin_vertices, skull_vertices)
    ///
    /// Eq. 5 at σ coordinates (missing ones 0; DESIGN.md "Model parameters") or at raw weights
    /// (`w_skull` with `r_skull` values and `w_fstt` with `r_fstt`, together). Returns float64
    /// `(n_skin, 3)` and `(n_skull, 3)` arrays in the template frame (mm); the faces are
    /// `skin_faces` / `skull_faces`. Raises ValueError naming the argument.
    #[pyo3(signature = (skull_sigma = Vec::new(), fstt_sigma = Vec::new(), *, w_skull = None, w_fstt = None))]
    fn instance<'py>(
        &self,
        py: Python<'py>,
        skull_sigma: Vec<f64>,
        fstt_sigma: Vec<f64>,
        w_skull: Option<Vec<f64>>,
        w_fstt: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let ml = &self.inner.multilinear;
        let (w_skull, w_fstt) = match (w_skull, w_fstt) {
            (Some(ws), Some(wf)) => {
                if !skull_sigma.is_empty() || !fstt_sigma.is_empty() {
                    return Err(PyValueError::new_err(
                        "w_skull / w_fstt: give raw weights or σ coordinates, not both",
                    ));
                }
                for (what, w, r) in [("w_skull", &ws, ml.r_skull), ("w_fstt", &wf, ml.r_fstt)] {
                    check_finite(what, w)?;
                    if w.len() != r {
                        return Err(value_error(
                            what,
                            format!("{} weights, the model has {r} modes", w.len()),
                        ));
                    }
                }
                (ws, wf)
            }
            (None, None) => {
                check_finite("skull_sigma", &skull_sigma)?;
                check_finite("fstt_sigma", &fstt_sigma)?;
                (
                    ml.weights_skull(&skull_sigma)
                        .map_err(|e| value_error("skull_sigma", e))?,
                    ml.weights_fstt(&fstt_sigma)
                        .map_err(|e| value_error("fstt_sigma", e))?,
                )
            }
            _ => {
                return Err(PyValueError::new_err(
                    "w_skull / w_fstt: give both raw weight vectors or neither",
                ))
            }
        };
        let n_skin = ml.n_skin;
        let (skin, skull) = py.detach(|| {
            let x = ml.evaluate(&w_skull, &w_fstt);
            let to_f64 = |part: &[f32]| -> Array2<f64> {
                let values: Vec<f64> = part.iter().map(|&v| f64::from(v)).collect();
                Array2::from_shape_vec((part.len() / 3, 3), values).expect("3 numbers a point")
            };
            (to_f64(&x[..3 * n_skin]), to_f64(&x[3 * n_skin..]))
        });
        PyTuple::new(py, [skin.into_pyarray(py), skull.into_pyarray(py)])
    }

    /// skull_from_face(scan, faces=None, *, linear=False, regularization=None, scale="free",
    ///     landmarks=None, model_landmarks=None, max_iterations=None, relative_tolerance=None,
    ///     step_tolerance_mm=None, max_scan_points=None, masks=None, coarse=True, progress=None)
    ///     -> Fit
    ///
    /// Fits the multilinear model (Eq. 6–8, §5.3; `linear=True`: the linear model, Eq. 9) to a
    /// face or head scan in any pose, units and topology, and returns the estimated skull and
    /// the fitted skin in the scan's frame. `scan`: `(N, 3)` vertices (with `faces`, or a point
    /// cloud), a `(vertices, faces)` pair, a `trimesh.Trimesh` or a mesh file path. Options left
    /// at `None` take the library's defaults: `regularization` (λ of Eq. 8), `scale` ("free",
    /// "units" or "initial"), the iteration limits and tolerances, `max_scan_points`, `masks`
    /// (template masks left out of the correspondences), `coarse` (the coarse stage).
    /// `landmarks` / `model_landmarks` (files or dicts name → xyz, together) start the fit from
    /// the landmarks' similarity. `progress` is called with a dict per iteration. Ctrl-C cancels
    /// the fit (KeyboardInterrupt). Raises ValueError naming the argument and the cause.
    #[pyo3(signature = (scan, faces = None, **options))]
    fn skull_from_face<'py>(
        &self,
        py: Python<'py>,
        scan: &Bound<'py, PyAny>,
        faces: Option<&Bound<'py, PyAny>>,
        options: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Fit> {
        let args = FitArgs::parse("skull_from_face", options)?;
        self.fit(py, ModelPart::Skin, "face", scan, faces, args)
    }

    /// face_from_skull(scan, faces=None, **options) -> Fit
    ///
    /// Fits the model to a skull scan or CT surface (correspondences on the model's skull; the
    /// FSTT weights stay at their prior mean, so the skin is the mean-FSTT face); the options
    /// are those of `skull_from_face`. `Fit.skin_at(fstt_sigma)` gives other plausible faces on
    /// the fitted skull.
    #[pyo3(signature = (scan, faces = None, **options))]
    fn face_from_skull<'py>(
        &self,
        py: Python<'py>,
        scan: &Bound<'py, PyAny>,
        faces: Option<&Bound<'py, PyAny>>,
        options: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Fit> {
        let args = FitArgs::parse("face_from_skull", options)?;
        self.fit(py, ModelPart::Skull, "skull", scan, faces, args)
    }

    /// cephalometry(skull, skin=None, *, mm_per_unit=1.0) -> dict
    ///
    /// Lateral-cephalogram landmarks and measurements on an estimate in the template's topology
    /// (e.g. `fit.skull`, `fit.skin`): the landmarks are placed on the model's mean skull and
    /// skin by the geometric rules, carried to the estimate as barycentric points, and measured
    /// (lengths in mm: `mm_per_unit` is the estimate's unit, `1 / fit.pose["scale"]` for a fit).
    /// Returns `{"landmarks": {name: xyz}, "measurements": [{name, value, sigma, units}],
    /// "skeletal_class", "missing": [(name, reason)]}`; every `sigma` is None (posterior samples,
    /// issue #32, do not exist yet).
    #[pyo3(signature = (skull, skin = None, *, mm_per_unit = 1.0))]
    fn cephalometry<'py>(
        &self,
        py: Python<'py>,
        skull: &Bound<'py, PyAny>,
        skin: Option<&Bound<'py, PyAny>>,
        mm_per_unit: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        if !(mm_per_unit.is_finite() && mm_per_unit > 0.0) {
            return Err(value_error(
                "mm_per_unit",
                format!("must be a positive number, got {mm_per_unit}"),
            ));
        }
        let with_faces = |obj: &Bound<'py, PyAny>, faces: &[[u32; 3]], n: usize, what: &str| {
            let mesh = match obj.cast::<PyTuple>() {
                Ok(_) => extract_mesh(obj, None, what)?,
                Err(_) => {
                    let points = crate::convert::extract_points(obj, what)?;
                    TriMesh::point_cloud(points)
                }
            };
            if mesh.vertex_count() != n {
                return Err(value_error(
                    what,
                    format!(
                        "{} vertices, the model's template has {n}",
                        mesh.vertex_count()
                    ),
                ));
            }
            Ok(TriMesh::new(mesh.positions, faces.to_vec()))
        };
        let skull = with_faces(
            skull,
            &self.inner.skull_faces,
            self.inner.multilinear.n_skull,
            "skull",
        )?;
        let skin = skin
            .map(|s| {
                with_faces(
                    s,
                    &self.inner.skin_faces,
                    self.inner.multilinear.n_skin,
                    "skin",
                )
            })
            .transpose()?;
        let (mean_skin, mean_skull) = self.mean_meshes();
        let (placement, located) = py.detach(|| {
            let placement = cranio::cephalometry::place_landmarks(&mean_skull, Some(&mean_skin));
            let located = placement.landmarks.positions(&skull, skin.as_ref(), true);
            (placement, located)
        });
        let located = located.map_err(|e| value_error("skull", e))?;
        let measurements = cranio::cephalometry::measure(&located, mm_per_unit);
        let out = PyDict::new(py);
        let landmarks = PyDict::new(py);
        for l in &located {
            let p = l.position;
            landmarks.set_item(&l.name, vector(py, &[p.x, p.y, p.z]))?;
        }
        out.set_item("landmarks", landmarks)?;
        let items = PyList::empty(py);
        for m in &measurements.items {
            let item = PyDict::new(py);
            item.set_item("name", m.name)?;
            item.set_item("value", m.value)?;
            item.set_item("sigma", m.sigma)?;
            item.set_item("units", m.units)?;
            items.append(item)?;
        }
        out.set_item("measurements", items)?;
        out.set_item(
            "skeletal_class",
            measurements.skeletal_class.map(|c| c.name()),
        )?;
        out.set_item("missing", placement.missing)?;
        out.set_item("mm_per_unit", mm_per_unit)?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        let ml = &self.inner.multilinear;
        format!(
            "cranio.Model(skin {} vertices, skull {} vertices, {} × {} modes, linear: {})",
            ml.n_skin,
            ml.n_skull,
            ml.r_skull,
            ml.r_fstt,
            self.inner.linear.is_some()
        )
    }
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
    /// Posterior uncertainty of the estimate: None — posterior sampling (issue #32) is not in the
    /// library yet.
    #[pyo3(get)]
    uncertainty: Option<Py<PyAny>>,
}

impl Fit {
    fn new(py: Python<'_>, model: Arc<CranioModel>, fit: LibFit) -> PyResult<Self> {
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
            uncertainty: None,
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
