//! Module-level functions: mesh and landmark files, `compare`, `register`, `extract`, and the
//! synthetic models of `cranio.testing` (the dataset workflows are in `datasets`).

use crate::convert::{
    extract_landmarks, extract_mesh, extract_path, io_error, json_to_py, landmarks_dict,
    mesh_tuple, similarity_dict, value_error, vector,
};
use crate::model::Model;
use crate::worker;
use cranio::eval::{surface_distances, DistanceStats};
use cranio::fit::CancelFlag;
use cranio::io::landmarks::match_landmarks;
use cranio::registration::{self, FitState, InitialAlignment, NonrigidOptions, RegisterOptions};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

/// read_mesh(path) -> (vertices, faces)
///
/// Reads a `.ply`, `.obj`, `.stl` or `.off` mesh: float64 `(N, 3)` vertices and int64 `(M, 3)`
/// faces (empty for a point cloud). Raises OSError (unreadable) or ValueError (malformed),
/// naming the file.
#[pyfunction]
pub fn read_mesh<'py>(py: Python<'py>, path: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyTuple>> {
    let path = extract_path(path, "path")?;
    let mesh = py
        .detach(|| cranio::io::read_mesh(&path))
        .map_err(io_error)?;
    mesh_tuple(py, &mesh)
}

/// write_mesh(path, vertices, faces=None)
///
/// Writes a mesh atomically in the format of the extension (binary PLY with f64 coordinates,
/// binary STL, text OBJ / OFF). `vertices` may also be a `(vertices, faces)` pair or a
/// `trimesh.Trimesh`. Nothing is left at `path` on failure.
#[pyfunction]
#[pyo3(signature = (path, vertices, faces = None))]
pub fn write_mesh(
    py: Python<'_>,
    path: &Bound<'_, PyAny>,
    vertices: &Bound<'_, PyAny>,
    faces: Option<&Bound<'_, PyAny>>,
) -> PyResult<()> {
    let path = extract_path(path, "path")?;
    let mesh = extract_mesh(vertices, faces, "mesh")?;
    py.detach(|| cranio::io::write_mesh(&path, &mesh))
        .map_err(io_error)
}

/// read_landmarks(path) -> dict[str, ndarray]
///
/// Reads named landmarks (cranio JSON, 3D Slicer `.mrk.json`, MeshLab `.pp`) as
/// `{name: array([x, y, z])}` in the file's order.
#[pyfunction]
pub fn read_landmarks<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let path = extract_path(path, "path")?;
    let landmarks = cranio::io::landmarks::read_landmarks(&path).map_err(io_error)?;
    landmarks_dict(py, &landmarks)
}

/// write_landmarks(path, landmarks)
///
/// Writes `{name: (x, y, z)}` as landmarks; the format follows the name (`.mrk.json`: 3D
/// Slicer markups, else cranio JSON).
#[pyfunction]
pub fn write_landmarks(path: &Bound<'_, PyAny>, landmarks: &Bound<'_, PyAny>) -> PyResult<()> {
    let path = extract_path(path, "path")?;
    let landmarks = extract_landmarks(landmarks, "landmarks")?;
    cranio::io::landmarks::write_landmarks(&path, &landmarks).map_err(io_error)
}

/// A vertex mask argument: a boolean array of `n` flags or an array of vertex indices.
fn extract_mask(obj: &Bound<'_, PyAny>, n: usize, what: &str) -> PyResult<Vec<bool>> {
    let array = obj.py().import("numpy")?.call_method1("asarray", (obj,))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    let values: Vec<i64> = array
        .call_method1("astype", ("int64",))?
        .call_method0("ravel")?
        .call_method0("tolist")?
        .extract()?;
    if kind == "b" {
        if values.len() != n {
            return Err(value_error(
                what,
                format!("{} flags, the mesh has {n} vertices", values.len()),
            ));
        }
        return Ok(values.iter().map(|&v| v != 0).collect());
    }
    if kind != "i" && kind != "u" {
        return Err(value_error(
            what,
            "expected vertex indices (integers) or one boolean flag per vertex",
        ));
    }
    let mut mask = vec![false; n];
    for &i in &values {
        if i < 0 || i as u64 >= n as u64 {
            return Err(value_error(
                what,
                format!("vertex index {i} out of range (the mesh has {n} vertices)"),
            ));
        }
        mask[i as usize] = true;
    }
    Ok(mask)
}

/// compare(reference, estimate, mask=None) -> dict
///
/// Distance from each estimate vertex to the reference surface (any topology; a point cloud:
/// to its nearest point): `{"distances": (N,) float64, "vertices", "rms_mm", "mean_mm",
/// "p95_mm", "max_mm"}`, the statistics on `mask` (indices or flags of estimate vertices).
#[pyfunction]
#[pyo3(signature = (reference, estimate, mask = None))]
pub fn compare<'py>(
    py: Python<'py>,
    reference: &Bound<'py, PyAny>,
    estimate: &Bound<'py, PyAny>,
    mask: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let reference = extract_mesh(reference, None, "reference")?;
    if reference.positions.is_empty() {
        return Err(value_error("reference", "the reference has no vertices"));
    }
    let estimate = extract_mesh(estimate, None, "estimate")?;
    let mask = mask
        .map(|m| extract_mask(m, estimate.vertex_count(), "mask"))
        .transpose()?;
    let distances = py.detach(|| surface_distances(&reference, &estimate.positions));
    let Some(stats) = DistanceStats::from_distances(&distances, mask.as_deref()) else {
        return Err(value_error(
            "estimate",
            "no vertex to measure (empty estimate or empty mask)",
        ));
    };
    let summary = serde_json::json!({
        "vertices": stats.count,
        "rms_mm": stats.rms,
        "mean_mm": stats.mean,
        "p95_mm": stats.p95,
        "max_mm": stats.max,
    });
    let out = json_to_py(py, &summary)?.cast_into::<PyDict>()?;
    out.set_item("distances", vector(py, &distances))?;
    Ok(out)
}

/// register(template, scan, *, landmarks=None, template_landmarks=None, exclude=None,
///     similarity_only=False, no_affine=False, reach=None, first_step_iterations=None,
///     normal_offset=0, progress=None) -> dict
///
/// Fits the template to a scan (§3, §4.3: initial alignment, similarity ICP, affine and nonrigid
/// deformation with bending regularisation), as `cranio register`. Returns `{"vertices" (template
/// topology, the scan's frame), "faces", "target_from_template" (pose dict), "stages",
/// "distances_mm", "vertex_distances"}`. `exclude`: template vertices left out of the
/// correspondences (indices or flags). Ctrl-C cancels the registration after its current
/// similarity-ICP or nonrigid iteration (the automatic alignment runs to its end) and raises
/// KeyboardInterrupt once it has stopped.
#[pyfunction]
#[pyo3(signature = (template, scan, *, landmarks = None, template_landmarks = None,
    exclude = None, similarity_only = false, no_affine = false, reach = None,
    first_step_iterations = None, normal_offset = 0, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn register<'py>(
    py: Python<'py>,
    template: &Bound<'py, PyAny>,
    scan: &Bound<'py, PyAny>,
    landmarks: Option<&Bound<'py, PyAny>>,
    template_landmarks: Option<&Bound<'py, PyAny>>,
    exclude: Option<&Bound<'py, PyAny>>,
    similarity_only: bool,
    no_affine: bool,
    reach: Option<f64>,
    first_step_iterations: Option<usize>,
    normal_offset: usize,
    progress: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    if let Some(reach) = reach {
        if !(reach.is_finite() && reach > 0.0) {
            return Err(value_error(
                "reach",
                format!("{reach}: the reach must be a positive distance in mm"),
            ));
        }
    }
    if first_step_iterations == Some(0) {
        return Err(value_error(
            "first_step_iterations",
            "the first step needs at least one iteration",
        ));
    }
    let template = extract_mesh(template, None, "template")?;
    if template.is_point_cloud() {
        return Err(value_error("template", "the template has no triangles"));
    }
    let scan = extract_mesh(scan, None, "scan")?;
    let mask = exclude
        .map(|e| extract_mask(e, template.vertex_count(), "exclude"))
        .transpose()?;
    let initial = match (landmarks, template_landmarks) {
        (None, None) => InitialAlignment::Automatic,
        (Some(on_scan), Some(on_template)) => {
            let on_scan = extract_landmarks(on_scan, "landmarks")?;
            let on_template = extract_landmarks(on_template, "template_landmarks")?;
            let (names, template_points, target_points) = match_landmarks(&on_template, &on_scan);
            if names.len() < 3 {
                return Err(value_error(
                    "landmarks",
                    format!(
                        "only {} landmark name(s) match template_landmarks; at least 3 are needed",
                        names.len()
                    ),
                ));
            }
            InitialAlignment::Landmarks {
                template: template_points,
                target: target_points,
            }
        }
        _ => {
            return Err(PyValueError::new_err(
                "landmarks and template_landmarks: give both or neither",
            ))
        }
    };
    let cancel = CancelFlag::default();
    let options = RegisterOptions {
        initial,
        nonrigid: if similarity_only {
            None
        } else {
            RegisterOptions::default().nonrigid.map(|n| {
                let n = match reach {
                    Some(reach) => n.with_reach(reach),
                    None => n,
                };
                NonrigidOptions {
                    first_step_iterations,
                    normal_offset_iterations: normal_offset,
                    affine_iterations: if no_affine { 0 } else { n.affine_iterations },
                    ..n
                }
            })
        },
        cancel: Some(cancel.clone()),
        ..Default::default()
    };
    let result = worker::run(
        py,
        Some(cancel),
        move |send: &(dyn Fn((String, usize, f64)) + Sync)| {
            let mut on_state = |state: &FitState| {
                send((format!("{:?}", state.stage), state.iteration, state.rms));
            };
            let masked = mask.as_ref().filter(|m| m.iter().any(|&x| x));
            registration::register(
                &template,
                &scan,
                masked.map(Vec::as_slice),
                None,
                &options,
                &mut on_state,
            )
        },
        |(stage, iteration, rms): (String, usize, f64)| match progress {
            Some(callback) => {
                let state =
                    serde_json::json!({"stage": stage, "iteration": iteration, "rms_mm": rms});
                callback.call1((json_to_py(py, &state)?,)).map(drop)
            }
            None => Ok(()),
        },
    )?;
    let registration =
        result.map_err(|e| value_error("scan", format!("registration failed: {e}")))?;
    let out = PyDict::new(py);
    let (vertices, faces) =
        mesh_tuple(py, &registration.mesh)?.extract::<(Py<PyAny>, Py<PyAny>)>()?;
    out.set_item("vertices", vertices)?;
    out.set_item("faces", faces)?;
    out.set_item(
        "target_from_template",
        similarity_dict(py, &registration.target_from_template)?,
    )?;
    out.set_item(
        "stages",
        json_to_py(py, &serde_json::json!(registration.stages))?,
    )?;
    out.set_item(
        "distances_mm",
        json_to_py(py, &serde_json::json!(registration.distances))?,
    )?;
    out.set_item(
        "vertex_distances",
        vector(py, &registration.vertex_distances),
    )?;
    Ok(out)
}

/// extract(ct_path, *, skin_hu=-300.0, bone_hu=300.0, crop_z=None, outer_only=False, smooth=0,
///     progress=None) -> dict
///
/// A head CT (NIfTI file or DICOM folder) → `{"skin": (V, F), "skull": (V, F), "report": dict}`
/// (§3, `cranio extract`; the automatic cut below the skull). `crop_z`: keep only world z in
/// `(z0, z1)` mm. `progress` is called with each stage's name. Ctrl-C cancels at the next stage
/// (KeyboardInterrupt once the extraction has stopped; reading the volume runs to its end).
/// Raises OSError (unreadable) or ValueError (not a CT, no bone, …) naming the file.
#[pyfunction]
#[pyo3(signature = (ct_path, *, skin_hu = -300.0, bone_hu = 300.0, crop_z = None,
    outer_only = false, smooth = 0, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn extract<'py>(
    py: Python<'py>,
    ct_path: &Bound<'py, PyAny>,
    skin_hu: f32,
    bone_hu: f32,
    crop_z: Option<(f64, f64)>,
    outer_only: bool,
    smooth: usize,
    progress: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let path = extract_path(ct_path, "ct_path")?;
    if let Some((z0, z1)) = crop_z {
        if !(z0.is_finite() && z1.is_finite()) || z0 == z1 {
            return Err(value_error(
                "crop_z",
                format!("({z0}, {z1}): expected two different finite world z values in mm"),
            ));
        }
    }
    for (what, value) in [("skin_hu", skin_hu), ("bone_hu", bone_hu)] {
        if !value.is_finite() {
            return Err(value_error(what, format!("not a finite number: {value}")));
        }
    }
    let cancel = CancelFlag::default();
    let options = cranio::ct::ExtractOptions {
        skin_threshold: skin_hu,
        bone_threshold: bone_hu,
        crop_z,
        is_outer_only: outer_only,
        smoothing_iterations: smooth,
        cancel: Some(cancel.clone()),
        ..cranio::ct::ExtractOptions::default()
    };
    let name = path.display().to_string();
    let result = worker::run(
        py,
        Some(cancel),
        move |send: &(dyn Fn(String) + Sync)| {
            send("reading the volume".into());
            let volume = cranio::io::volume::read_volume(&path).map_err(|e| match e {
                cranio::io::volume::VolumeError::Io { .. } => PyOSError::new_err(e.to_string()),
                _ => PyValueError::new_err(e.to_string()),
            })?;
            cranio::ct::extract_with_progress(&volume, &options, &mut |stage| {
                send(format!("{stage:?}"))
            })
            .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
        },
        |stage: String| match progress {
            Some(callback) => callback.call1((stage,)).map(drop),
            None => Ok(()),
        },
    )??;
    let out = PyDict::new(py);
    out.set_item("skin", mesh_tuple(py, &result.skin)?)?;
    out.set_item("skull", mesh_tuple(py, &result.skull)?)?;
    out.set_item(
        "report",
        json_to_py(
            py,
            &serde_json::to_value(&result.report)
                .map_err(|e| PyValueError::new_err(e.to_string()))?,
        )?,
    )?;
    Ok(out)
}

/// The template skin and skull of a test model, and its two mode counts `(names, skull, fstt)`
/// checked to be at least 1.
fn template_pair(
    skin: &Bound<'_, PyAny>,
    skull: &Bound<'_, PyAny>,
    (names, skull_modes, fstt_modes): (&str, usize, usize),
) -> PyResult<(cranio::mesh::TriMesh, cranio::mesh::TriMesh)> {
    if skull_modes == 0 || fstt_modes == 0 {
        return Err(value_error(names, "each must be at least 1"));
    }
    Ok((
        extract_mesh(skin, None, "skin")?,
        extract_mesh(skull, None, "skull")?,
    ))
}

/// synthetic_model(skin, skull, *, k_skull=3, k_fstt=2, seed=1) -> Model
///
/// A trained model on the given template skin and skull (`cranio::fit::synthetic`): the real
/// HOSVD of a data tensor made from smooth random displacement fields, with a linear model —
/// for tests and examples.
#[pyfunction]
#[pyo3(signature = (skin, skull, *, k_skull = 3, k_fstt = 2, seed = 1))]
pub fn synthetic_model(
    py: Python<'_>,
    skin: &Bound<'_, PyAny>,
    skull: &Bound<'_, PyAny>,
    k_skull: usize,
    k_fstt: usize,
    seed: u64,
) -> PyResult<Model> {
    use cranio::fit::synthetic::{synthetic_model, SyntheticModelOptions};
    let (skin, skull) = template_pair(skin, skull, ("k_skull / k_fstt", k_skull, k_fstt))?;
    let options = SyntheticModelOptions {
        k_skull,
        k_fstt,
        d_skull: k_skull + 5,
        d_fstt: k_fstt + 4,
        seed,
        ..SyntheticModelOptions::default()
    };
    let model = py
        .detach(|| synthetic_model(&skin, &skull, &options))
        .map_err(|e| value_error("synthetic_model", e))?;
    Ok(Model::new(model))
}

/// random_core_model(skin, skull, r_skull, r_fstt, *, seed=1) -> Model
///
/// A model of ranks `r_skull × r_fstt` with a random core in the Eq. 5 layout (its shapes are
/// not meaningful): for timing `Model.instance` at any size.
#[pyfunction]
#[pyo3(signature = (skin, skull, r_skull, r_fstt, *, seed = 1))]
pub fn random_core_model(
    py: Python<'_>,
    skin: &Bound<'_, PyAny>,
    skull: &Bound<'_, PyAny>,
    r_skull: usize,
    r_fstt: usize,
    seed: u64,
) -> PyResult<Model> {
    let (skin, skull) = template_pair(skin, skull, ("r_skull / r_fstt", r_skull, r_fstt))?;
    let model = py.detach(|| {
        cranio::fit::synthetic::random_core_model(&skin, &skull, r_skull, r_fstt, 0, 1.0, seed)
    });
    Ok(Model::new(model))
}
