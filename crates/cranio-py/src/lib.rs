//! `import cranio`: the Python bindings of the cranio library (PyO3; numpy in and out).
//!
//! The package `cranio` (python/cranio/__init__.py) re-exports this extension module,
//! `cranio._cranio`: [`model::Model`] and [`fit::Fit`], and the functions of [`functions`] and [`datasets`].
//! Inputs: float32 or float64 vertices, int32 / int64 / uint32 faces, any strides; outputs are
//! float64 (int64 faces). Long work runs off the Python thread with the GIL released
//! ([`worker`]); Ctrl-C cancels fits, registrations, extractions, builds and evaluations through
//! the library's cancel flags and returns once the work has stopped.

mod convert;
mod datasets;
mod fit;
mod functions;
mod model;
mod worker;

use pyo3::prelude::*;

#[pymodule]
fn _cranio(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // The library's parallel loops run on rayon's global pool. Started lazily from a worker
    // thread, its threads would inherit that thread's name; named here, a worker thread is one
    // that runs a call (the tests count them). Someone else may have built the pool already.
    let _ = rayon::ThreadPoolBuilder::new()
        .thread_name(|i| format!("cranio-rayon-{i}"))
        .build_global();
    m.add_class::<model::Model>()?;
    m.add_class::<fit::Fit>()?;
    for function in [
        wrap_pyfunction!(functions::read_mesh, m)?,
        wrap_pyfunction!(functions::write_mesh, m)?,
        wrap_pyfunction!(functions::read_landmarks, m)?,
        wrap_pyfunction!(functions::write_landmarks, m)?,
        wrap_pyfunction!(functions::compare, m)?,
        wrap_pyfunction!(functions::register, m)?,
        wrap_pyfunction!(functions::extract, m)?,
        wrap_pyfunction!(datasets::phantom, m)?,
        wrap_pyfunction!(datasets::build, m)?,
        wrap_pyfunction!(datasets::evaluate, m)?,
        wrap_pyfunction!(functions::synthetic_model, m)?,
        wrap_pyfunction!(functions::random_core_model, m)?,
    ] {
        m.add_function(function)?;
    }
    Ok(())
}
