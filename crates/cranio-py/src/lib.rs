//! `import cranio`: the Python bindings of the cranio library (PyO3; numpy in and out).
//!
//! The package `cranio` (python/cranio/__init__.py) re-exports this extension module,
//! `cranio._cranio`: [`model::Model`] and [`model::Fit`], and the functions of [`functions`].
//! Inputs: float32 or float64 vertices, int32 / int64 / uint32 faces, any strides; outputs are
//! float64 (int64 faces). Long work runs off the Python thread with the GIL released
//! ([`worker`]); Ctrl-C cancels a fit through the library's cancel flag.

mod convert;
mod functions;
mod model;
mod worker;

use pyo3::prelude::*;

#[pymodule]
fn _cranio(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<model::Model>()?;
    m.add_class::<model::Fit>()?;
    m.add_function(wrap_pyfunction!(functions::read_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(functions::write_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(functions::read_landmarks, m)?)?;
    m.add_function(wrap_pyfunction!(functions::write_landmarks, m)?)?;
    m.add_function(wrap_pyfunction!(functions::compare, m)?)?;
    m.add_function(wrap_pyfunction!(functions::register, m)?)?;
    m.add_function(wrap_pyfunction!(functions::extract, m)?)?;
    m.add_function(wrap_pyfunction!(functions::phantom, m)?)?;
    m.add_function(wrap_pyfunction!(functions::build, m)?)?;
    m.add_function(wrap_pyfunction!(functions::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(functions::synthetic_model, m)?)?;
    m.add_function(wrap_pyfunction!(functions::random_core_model, m)?)?;
    Ok(())
}
