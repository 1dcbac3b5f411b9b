//! `cranio.Model`: a loaded model bundle — Eq. 5 instances, fits (module `fit`: options, run
//! and `cranio.Fit`), cephalometry.

use crate::convert::{
    extract_mesh, extract_path, f32_points_array, faces_array, io_error, json_to_py, value_error,
    vector,
};
use crate::fit::{self, check_finite, vertices, Direction, Fit};
use cranio::mesh::TriMesh;
use cranio::model::CranioModel;
use cranio::multilinear::MultilinearModel;
use numpy::ndarray::Array2;
use numpy::IntoPyArray;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use std::sync::Arc;

/// A model bundle: the multilinear model (Eq. 5), the linear model (Eq. 9) when the bundle has
/// one, the template faces and masks.
#[pyclass(name = "Model", module = "cranio", frozen)]
pub struct Model {
    pub inner: Arc<CranioModel>,
    /// Skin vertex count of the template.
    #[pyo3(get)]
    n_skin: usize,
    /// Skull vertex count of the template.
    #[pyo3(get)]
    n_skull: usize,
    /// Retained skull modes of the multilinear model (length of `w_skull`).
    #[pyo3(get)]
    r_skull: usize,
    /// Retained FSTT modes of the multilinear model (length of `w_fstt`).
    #[pyo3(get)]
    r_fstt: usize,
    /// Number of skull coordinates in σ units (the longest `skull_sigma`).
    #[pyo3(get)]
    skull_coordinates: usize,
    /// Number of FSTT coordinates in σ units (the longest `fstt_sigma`).
    #[pyo3(get)]
    fstt_coordinates: usize,
    /// Whether the bundle has the linear model of Eq. 9 (`linear=True` fits).
    #[pyo3(get)]
    has_linear: bool,
}

impl Model {
    /// The Python object of `model`.
    pub fn new(model: CranioModel) -> Self {
        let ml = &model.multilinear;
        Self {
            n_skin: ml.n_skin,
            n_skull: ml.n_skull,
            r_skull: ml.r_skull,
            r_fstt: ml.r_fstt,
            skull_coordinates: ml.skull_coordinates(),
            fstt_coordinates: ml.fstt_coordinates(),
            has_linear: model.linear.is_some(),
            inner: Arc::new(model),
        }
    }

    /// Raw weights of the σ coordinates `sigma` (the argument `what`) by the design map `map`.
    fn weights<'py, E: std::fmt::Display>(
        &self,
        py: Python<'py>,
        what: &str,
        sigma: &[f64],
        map: impl Fn(&MultilinearModel, &[f64]) -> Result<Vec<f64>, E>,
    ) -> PyResult<Bound<'py, PyAny>> {
        check_finite(what, sigma)?;
        let w = map(&self.inner.multilinear, sigma).map_err(|e| value_error(what, e))?;
        Ok(vector(py, &w).into_any())
    }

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
        Ok(Self::new(model))
    }

    /// save(path): writes the model as a `.cranio` file, atomically.
    fn save(&self, py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<()> {
        let path = extract_path(path, "path")?;
        py.detach(|| self.inner.save(&path)).map_err(io_error)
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
        self.weights(
            py,
            "skull_sigma",
            &skull_sigma,
            MultilinearModel::weights_skull,
        )
    }

    /// weights_fstt(fstt_sigma) -> w_fstt: σ coordinates (missing ones 0) to raw weights.
    fn weights_fstt<'py>(
        &self,
        py: Python<'py>,
        fstt_sigma: Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.weights(
            py,
            "fstt_sigma",
            &fstt_sigma,
            MultilinearModel::weights_fstt,
        )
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
    ///     step_tolerance_mm=None, max_scan_points=None, masks=None, coarse=True,
    ///     uncertainty=False, samples=0, seed=1, progress=None) -> Fit
    ///
    /// Fits the multilinear model (Eq. 6–8, §5.3; `linear=True`: the linear model, Eq. 9) to a
    /// face or head scan in any pose, units and topology, and returns the estimated skull and
    /// the fitted skin in the scan's frame. `scan`: `(N, 3)` vertices (with `faces`, or a point
    /// cloud), a `(vertices, faces)` pair, a `trimesh.Trimesh` or a mesh file path. Options left
    /// at `None` take the library's defaults: `regularization` (λ of Eq. 8), `scale` ("free",
    /// "units" or "initial"), the iteration limits and tolerances, `max_scan_points`, `masks`
    /// (template masks left out of the correspondences), `coarse` (the coarse stage).
    /// `landmarks` / `model_landmarks` (files or dicts name → xyz, together) start the fit from
    /// the landmarks' similarity. `uncertainty=True` also computes the fit's Laplace posterior
    /// (`Fit.uncertainty`: per-vertex σ along the normal, as `cranio skull-from-face
    /// --uncertainty` writes it); `samples=N` (implies it) adds N draws of the estimate from the
    /// posterior, seeded by `seed`. The σ is NOT calibrated (docs/decisions.md D21): it is the
    /// fit's posterior alone, far narrower than the error — do not read it as a confidence
    /// band; a UserWarning says so. `progress` is called with a dict per iteration. Ctrl-C
    /// cancels the fit (KeyboardInterrupt, once the fit has stopped). Raises ValueError naming
    /// the argument and the cause.
    #[pyo3(signature = (scan, faces = None, **options))]
    fn skull_from_face<'py>(
        &self,
        py: Python<'py>,
        scan: &Bound<'py, PyAny>,
        faces: Option<&Bound<'py, PyAny>>,
        options: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Fit> {
        fit::run(
            py,
            &self.inner,
            Direction::SkullFromFace,
            scan,
            faces,
            options,
        )
    }

    /// face_from_skull(scan, faces=None, **options) -> Fit
    ///
    /// Fits the model to a skull scan or CT surface (correspondences on the model's skull; the
    /// FSTT weights stay at their prior mean, so the skin is the mean-FSTT face); the options
    /// are those of `skull_from_face` (with `uncertainty` / `samples`: σ and draws of the face,
    /// the FSTT from the model's prior; not calibrated, D21). `Fit.skin_at(fstt_sigma)` gives
    /// other plausible faces on the fitted skull.
    #[pyo3(signature = (scan, faces = None, **options))]
    fn face_from_skull<'py>(
        &self,
        py: Python<'py>,
        scan: &Bound<'py, PyAny>,
        faces: Option<&Bound<'py, PyAny>>,
        options: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Fit> {
        fit::run(
            py,
            &self.inner,
            Direction::FaceFromSkull,
            scan,
            faces,
            options,
        )
    }

    /// cephalometry(skull, skin=None, *, mm_per_unit=1.0) -> dict
    ///
    /// Lateral-cephalogram landmarks and measurements on an estimate in the template's topology
    /// (e.g. `fit.skull`, `fit.skin`): the landmarks are placed on the model's mean skull and
    /// skin by the geometric rules, carried to the estimate as barycentric points, and measured
    /// (lengths in mm: `mm_per_unit` is the estimate's unit, `1 / fit.pose["scale"]` for a fit).
    /// Returns `{"landmarks": {name: xyz}, "measurements": [{name, value, sigma, units}],
    /// "skeletal_class", "missing": [(name, reason)]}`; every `sigma` is None (the fit's posterior,
    /// not carried into the measurements yet).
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
