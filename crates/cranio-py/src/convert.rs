//! Conversions between Python objects and the library's types: meshes from numpy arrays (any
//! float32/float64 vertices, int32/int64/uint32 faces, any strides), `trimesh.Trimesh` objects or
//! mesh files; numpy outputs (always float64); JSON values to Python objects; library errors to
//! Python exceptions with the library's one-line messages.

use cranio::io::IoError;
use cranio::mesh::TriMesh;
use cranio::procrustes::Similarity;
use cranio::DVec3;
use numpy::ndarray::{Array1, Array2, ArrayView2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::{PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use std::path::PathBuf;

/// An [`IoError`] as `OSError` when the operating system refused (missing file, permissions, …),
/// else as `ValueError` (the file's content is wrong); the message is the library's one line
/// naming the file.
pub fn io_error(error: IoError) -> PyErr {
    match &error.kind {
        cranio::io::IoErrorKind::Os(_) => PyOSError::new_err(error.to_string()),
        _ => PyValueError::new_err(error.to_string()),
    }
}

/// `ValueError("<what>: <cause>")`.
pub fn value_error(what: &str, cause: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{what}: {cause}"))
}

/// The `(N, 3)` float64 array of `points`.
pub fn points_array<'py>(py: Python<'py>, points: &[DVec3]) -> Bound<'py, PyArray2<f64>> {
    let flat: Vec<f64> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    Array2::from_shape_vec((points.len(), 3), flat)
        .expect("3 numbers a point")
        .into_pyarray(py)
}

/// The `(N, 3)` float64 array of the f32 coordinates `flat` (as Eq. 5 evaluates them).
pub fn f32_points_array<'py>(py: Python<'py>, flat: &[f32]) -> Bound<'py, PyArray2<f64>> {
    let values: Vec<f64> = flat.iter().map(|&v| f64::from(v)).collect();
    Array2::from_shape_vec((flat.len() / 3, 3), values)
        .expect("3 numbers a point")
        .into_pyarray(py)
}

/// The `(M, 3)` int64 array of `faces`.
pub fn faces_array<'py>(py: Python<'py>, faces: &[[u32; 3]]) -> Bound<'py, PyArray2<i64>> {
    let flat: Vec<i64> = faces.iter().flatten().map(|&i| i64::from(i)).collect();
    Array2::from_shape_vec((faces.len(), 3), flat)
        .expect("3 indices a face")
        .into_pyarray(py)
}

/// A float64 vector.
pub fn vector<'py>(py: Python<'py>, values: &[f64]) -> Bound<'py, PyArray1<f64>> {
    Array1::from(values.to_vec()).into_pyarray(py)
}

/// `(vertices, faces)` of `mesh`.
pub fn mesh_tuple<'py>(py: Python<'py>, mesh: &TriMesh) -> PyResult<Bound<'py, PyTuple>> {
    PyTuple::new(
        py,
        [
            points_array(py, &mesh.positions).into_any(),
            faces_array(py, &mesh.faces).into_any(),
        ],
    )
}

/// `obj` as an ndarray (`numpy.asarray`), for lists and other array-likes.
fn as_ndarray<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let numpy = obj.py().import("numpy")?;
    numpy.call_method1("asarray", (obj,))
}

/// The dtype name of an ndarray (for error messages).
fn dtype_name(array: &Bound<'_, PyAny>) -> String {
    array
        .getattr("dtype")
        .and_then(|d| d.str())
        .map(|s| s.to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// `Ok` when `view` has 3 columns, else a `ValueError` naming `what` and the `expected` shape.
fn three_columns<T>(view: &ArrayView2<'_, T>, what: &str, expected: &str) -> PyResult<()> {
    if view.ncols() == 3 {
        return Ok(());
    }
    let (rows, columns) = (view.nrows(), view.ncols());
    Err(value_error(
        what,
        format!("expected shape {expected}, got ({rows}, {columns})"),
    ))
}

/// `Ok` when the numpy `array` is 2-D, else a `ValueError` naming `what`, the `expected` shape
/// and the one it has.
fn two_dimensional(array: &Bound<'_, PyAny>, what: &str, expected: &str) -> PyResult<()> {
    if array.getattr("ndim")?.extract::<usize>()? == 2 {
        return Ok(());
    }
    let shape = array.getattr("shape")?.str()?.to_string();
    Err(value_error(
        what,
        format!("expected shape {expected}, got {shape}"),
    ))
}

/// Points from a view of shape `(N, 3)`, checked finite; `what` names the argument in errors.
fn points_of<T: Copy + Into<f64>>(view: ArrayView2<'_, T>, what: &str) -> PyResult<Vec<DVec3>> {
    three_columns(&view, what, "(N, 3)")?;
    let mut points = Vec::with_capacity(view.nrows());
    for (i, row) in view.rows().into_iter().enumerate() {
        let p = DVec3::new(row[0].into(), row[1].into(), row[2].into());
        if !p.is_finite() {
            return Err(value_error(
                what,
                format!("vertex {i} has a non-finite coordinate"),
            ));
        }
        points.push(p);
    }
    Ok(points)
}

/// `(N, 3)` float32 or float64 vertices (any strides) as points; a list or other array-like that
/// is not an ndarray is read as float64.
pub fn extract_points(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<DVec3>> {
    let numpy = obj.py().import("numpy")?;
    let array = if obj.is_instance(&numpy.getattr("ndarray")?)? {
        obj.clone()
    } else {
        numpy
            .call_method1("asarray", (obj, "float64"))
            .map_err(|e| value_error(what, format!("not an array of numbers ({e})")))?
    };
    two_dimensional(&array, what, "(N, 3)")?;
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, f64>>() {
        return points_of(a.as_array(), what);
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, f32>>() {
        return points_of(a.as_array(), what);
    }
    Err(value_error(
        what,
        format!(
            "dtype {} is not supported (float32 or float64)",
            dtype_name(&array)
        ),
    ))
}

/// Faces from a view of shape `(M, 3)`, each index checked against `vertex_count`.
fn faces_of<T: Copy + TryInto<i64>>(
    view: ArrayView2<'_, T>,
    vertex_count: usize,
    what: &str,
) -> PyResult<Vec<[u32; 3]>> {
    three_columns(&view, what, "(M, 3) of triangles")?;
    let mut faces = Vec::with_capacity(view.nrows());
    for (f, row) in view.rows().into_iter().enumerate() {
        let mut face = [0u32; 3];
        for (slot, &value) in face.iter_mut().zip(row.iter()) {
            let index: i64 = value.try_into().unwrap_or(-1);
            if index < 0 || index as u64 >= vertex_count as u64 {
                return Err(value_error(
                    what,
                    format!(
                        "face {f}: vertex index {index} out of range (the mesh has {vertex_count} \
                         vertices)"
                    ),
                ));
            }
            *slot = index as u32;
        }
        faces.push(face);
    }
    Ok(faces)
}

/// `(M, 3)` int32, int64 or uint32 faces (any strides), checked against `vertex_count`.
pub fn extract_faces(
    obj: &Bound<'_, PyAny>,
    vertex_count: usize,
    what: &str,
) -> PyResult<Vec<[u32; 3]>> {
    let array = as_ndarray(obj)?;
    // An empty list is a point cloud, whatever dtype numpy gives it.
    if array.getattr("size")?.extract::<usize>()? == 0 {
        return Ok(Vec::new());
    }
    two_dimensional(&array, what, "(M, 3) of triangles")?;
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, i64>>() {
        return faces_of(a.as_array(), vertex_count, what);
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, i32>>() {
        return faces_of(a.as_array(), vertex_count, what);
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, u32>>() {
        return faces_of(a.as_array(), vertex_count, what);
    }
    Err(value_error(
        what,
        format!(
            "dtype {} is not supported (int32, int64 or uint32)",
            dtype_name(&array)
        ),
    ))
}

/// Whether `obj` is a path (`str` or `os.PathLike`).
fn is_path(obj: &Bound<'_, PyAny>) -> bool {
    obj.is_instance_of::<pyo3::types::PyString>() || obj.hasattr("__fspath__").unwrap_or(false)
}

/// A mesh argument: a mesh file path, a `(vertices, faces)` pair, an object with `vertices` and
/// `faces` attributes (`trimesh.Trimesh`), or `(N, 3)` vertices with `faces` given separately
/// (`None`: a point cloud). `what` names the argument in errors.
pub fn extract_mesh(
    obj: &Bound<'_, PyAny>,
    faces: Option<&Bound<'_, PyAny>>,
    what: &str,
) -> PyResult<TriMesh> {
    if is_path(obj) {
        if faces.is_some() {
            return Err(PyTypeError::new_err(format!(
                "{what}: faces are given, but the mesh is a file path"
            )));
        }
        let path: PathBuf = obj.extract()?;
        return cranio::io::read_mesh(&path).map_err(io_error);
    }
    let (vertices, faces) = if let Some(faces) = faces {
        (obj.clone(), Some(faces.clone()))
    } else if let Ok(tuple) = obj.cast::<PyTuple>() {
        if tuple.len() != 2 {
            return Err(PyTypeError::new_err(format!(
                "{what}: expected a (vertices, faces) pair, got a tuple of {}",
                tuple.len()
            )));
        }
        (tuple.get_item(0)?, Some(tuple.get_item(1)?))
    } else if obj.hasattr("vertices")? && obj.hasattr("faces")? {
        (obj.getattr("vertices")?, Some(obj.getattr("faces")?))
    } else {
        (obj.clone(), None)
    };
    let points = extract_points(&vertices, &format!("{what} vertices"))?;
    let faces = match faces {
        Some(f) if !f.is_none() => extract_faces(&f, points.len(), &format!("{what} faces"))?,
        _ => Vec::new(),
    };
    Ok(TriMesh::new(points, faces))
}

/// A landmark argument: a landmark file path (`.json`, `.mrk.json`, `.pp`) or a mapping
/// `name → (x, y, z)`.
pub fn extract_landmarks(
    obj: &Bound<'_, PyAny>,
    what: &str,
) -> PyResult<Vec<cranio::io::landmarks::Landmark>> {
    if is_path(obj) {
        let path: PathBuf = obj.extract()?;
        return cranio::io::landmarks::read_landmarks(&path).map_err(io_error);
    }
    let Ok(mapping) = obj.cast::<PyDict>() else {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a landmark file path or a dict name → (x, y, z)"
        )));
    };
    let mut landmarks = Vec::with_capacity(mapping.len());
    for (key, value) in mapping.iter() {
        let name: String = key
            .extract()
            .map_err(|_| value_error(what, "landmark names must be strings"))?;
        let xyz: Vec<f64> = as_ndarray(&value)?
            .call_method1("astype", ("float64",))?
            .call_method0("tolist")?
            .extract()
            .map_err(|_| value_error(what, format!("{name:?}: expected (x, y, z)")))?;
        let [x, y, z] = xyz[..] else {
            return Err(value_error(
                what,
                format!("{name:?}: expected 3 coordinates, got {}", xyz.len()),
            ));
        };
        let position = DVec3::new(x, y, z);
        if !position.is_finite() {
            return Err(value_error(
                what,
                format!("{name:?}: non-finite coordinate"),
            ));
        }
        landmarks.push(cranio::io::landmarks::Landmark { name, position });
    }
    Ok(landmarks)
}

/// `{name: array([x, y, z])}` (insertion order = the file's order).
pub fn landmarks_dict<'py>(
    py: Python<'py>,
    landmarks: &[cranio::io::landmarks::Landmark],
) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    for l in landmarks {
        let p = l.position;
        dict.set_item(&l.name, vector(py, &[p.x, p.y, p.z]))?;
    }
    Ok(dict)
}

/// A similarity as `{"scale", "rotation" (3×3), "translation" (3), "matrix" (4×4 homogeneous,
/// `x' = s·R·x + t`)}`.
pub fn similarity_dict<'py>(py: Python<'py>, s: &Similarity) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    let r = s.rotation;
    let rows = [r.row(0), r.row(1), r.row(2)];
    let rotation: Vec<f64> = rows.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
    let t = s.translation;
    let mut matrix = vec![0.0; 16];
    for i in 0..3 {
        for j in 0..3 {
            matrix[4 * i + j] = s.scale * rotation[3 * i + j];
        }
    }
    matrix[3] = t.x;
    matrix[7] = t.y;
    matrix[11] = t.z;
    matrix[15] = 1.0;
    dict.set_item("scale", s.scale)?;
    dict.set_item(
        "rotation",
        Array2::from_shape_vec((3, 3), rotation)
            .expect("3 × 3")
            .into_pyarray(py),
    )?;
    dict.set_item("translation", vector(py, &[t.x, t.y, t.z]))?;
    dict.set_item(
        "matrix",
        Array2::from_shape_vec((4, 4), matrix)
            .expect("4 × 4")
            .into_pyarray(py),
    )?;
    Ok(dict)
}

/// A JSON value as Python objects (`dict`, `list`, `str`, `int`, `float`, `bool`, `None`).
pub fn json_to_py<'py>(py: Python<'py>, value: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match value {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => match (n.as_i64(), n.as_f64()) {
            (Some(i), _) => i.into_pyobject(py)?.into_any(),
            (None, Some(f)) => f.into_pyobject(py)?.into_any(),
            _ => py.None().into_bound(py),
        },
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(json_to_py(py, item)?)?;
            }
            list.into_any()
        }
        Value::Object(map) => {
            let dict = PyDict::new(py);
            for (k, v) in map {
                dict.set_item(k, json_to_py(py, v)?)?;
            }
            dict.into_any()
        }
    })
}

/// A path argument (`str` or `os.PathLike`), or a `TypeError` naming it.
pub fn extract_path(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<PathBuf> {
    obj.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected a path (str or os.PathLike), got {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })
}
