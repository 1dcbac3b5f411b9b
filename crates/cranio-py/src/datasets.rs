//! The dataset workflows: `phantom` (write a synthetic dataset), `build` (a model from a
//! dataset, `cranio build`) and `evaluate` (its k-fold cross-validation, `cranio evaluate`).

use crate::convert::{extract_path, io_error, json_to_py, value_error};
use crate::model::Model;
use crate::worker;
use cranio::fit::CancelFlag;
use cranio::training::BuildEvent;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// phantom(out, *, subjects=40, seed=1, noise=None, coarse=False, progress=None) -> dict
///
/// Writes a synthetic dataset on the built-in template pair (a population with known truth,
/// scanner-like observations; `cranio phantom`) into the folder `out`, and returns its summary.
/// `coarse`: the coarse built-in template and 4 mm scan voxels, for quick tests. `progress` is
/// called with `(subjects done, subjects)`.
#[pyfunction]
#[pyo3(signature = (out, *, subjects = 40, seed = 1, noise = None, coarse = false, progress = None))]
pub fn phantom<'py>(
    py: Python<'py>,
    out: &Bound<'py, PyAny>,
    subjects: usize,
    seed: u64,
    noise: Option<f64>,
    coarse: bool,
    progress: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    use cranio::phantom::{DatasetOptions, PopulationPreset, TemplateOptions};
    let dir = extract_path(out, "out")?;
    if let Some(noise) = noise {
        if !(noise >= 0.0 && noise.is_finite()) {
            return Err(value_error(
                "noise",
                format!("must be a non-negative number of mm, got {noise}"),
            ));
        }
    }
    let mut options = DatasetOptions {
        subjects,
        seed,
        ..DatasetOptions::with_preset(PopulationPreset::Default)
    };
    if let Some(noise) = noise {
        options.observation.noise_sigma = noise;
    }
    let template_options = if coarse {
        options.observation.skull_voxel = 4.0;
        options.observation.skin_voxel = 4.0;
        TemplateOptions::coarse()
    } else {
        TemplateOptions::default()
    };
    let name = dir.display().to_string();
    let summary = worker::run(
        py,
        None,
        move |send: &(dyn Fn(usize) + Sync)| {
            let template = cranio::phantom::built_in_template(&template_options);
            cranio::phantom::write_dataset(&dir, &template, &options, send)
                .map_err(|e| format!("{name}: {e}"))
                .and_then(|s| serde_json::to_value(&s).map_err(|e| e.to_string()))
        },
        |done: usize| match progress {
            Some(callback) => callback.call1((done, subjects)).map(drop),
            None => Ok(()),
        },
    )?
    .map_err(PyValueError::new_err)?;
    json_to_py(py, &summary)
}

/// build(dataset, out=None, *, skull_modes=None, fstt_modes=None, sigma=2.0, quick=False,
///     train_split=False, work_dir=None, progress=None) -> (Model, dict)
///
/// Builds a model from a dataset folder (`cranio build`: registration, PCA models, the §5.1
/// training set, HOSVD, linear model) and, with `out`, saves it there. Finished samples are kept
/// in `work_dir` (default `<out>.work`, or `<dataset>/build.work`) and reused. `train_split`:
/// only the subjects of the dataset's train split. `progress` is called with `(stage, done,
/// total)`; the build's warnings are Python warnings. Ctrl-C cancels at the next pair, sample
/// or registration iteration (finished ones stay in `work_dir`) and raises KeyboardInterrupt
/// once the build has stopped.
#[pyfunction]
#[pyo3(signature = (dataset, out = None, *, skull_modes = None, fstt_modes = None,
    sigma = 2.0, quick = false, train_split = false, work_dir = None, progress = None))]
#[allow(clippy::too_many_arguments)]
pub fn build<'py>(
    py: Python<'py>,
    dataset: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyAny>>,
    skull_modes: Option<usize>,
    fstt_modes: Option<usize>,
    sigma: f64,
    quick: bool,
    train_split: bool,
    work_dir: Option<&Bound<'py, PyAny>>,
    progress: Option<&Bound<'py, PyAny>>,
) -> PyResult<(Model, Bound<'py, PyAny>)> {
    use cranio::training::{build_model, BuildOptions};
    if !(sigma > 0.0 && sigma.is_finite()) {
        return Err(value_error(
            "sigma",
            format!("must be a positive number, got {sigma}"),
        ));
    }
    let root = extract_path(dataset, "dataset")?;
    let out = out.map(|o| extract_path(o, "out")).transpose()?;
    let data = cranio::io::dataset::Dataset::read(&root).map_err(io_error)?;
    let work = match (work_dir, &out) {
        (Some(w), _) => extract_path(w, "work_dir")?,
        (None, Some(out)) => {
            let mut name = out.as_os_str().to_owned();
            name.push(".work");
            name.into()
        }
        (None, None) => data.root.join("build.work"),
    };
    let mut options = if quick {
        BuildOptions::quick(work)
    } else {
        BuildOptions::new(work)
    };
    options.sigma = sigma;
    if let Some(k) = skull_modes {
        options.skull_modes = k;
    }
    if let Some(k) = fstt_modes {
        options.fstt_modes = k;
    }
    if options.skull_modes == 0
        || options.fstt_modes == 0
        || options.skull_modes + options.fstt_modes > 16
    {
        return Err(value_error(
            "skull_modes / fstt_modes",
            "each ≥ 1, together ≤ 16 (2^(k_s+k_f) samples)",
        ));
    }
    if train_split {
        if data.train.is_empty() {
            return Err(value_error(
                "train_split",
                format!("{}: the dataset has no split", root.display()),
            ));
        }
        options.subjects = Some(data.train.clone());
    }
    let cancel = CancelFlag::default();
    options.cancel = Some(cancel.clone());
    let result = worker::run(
        py,
        Some(cancel),
        move |send: &(dyn Fn(BuildEvent) + Sync)| {
            let built = build_model(&data, &options, send)
                .map_err(|e| PyValueError::new_err(format!("{}: {e}", data.root.display())))?;
            let (mut model, report) = built;
            model
                .metadata
                .insert("dataset".into(), data.root.display().to_string().into());
            if let Some(out) = &out {
                model.save(out).map_err(io_error)?;
            }
            let report =
                serde_json::to_value(&report).map_err(|e| PyValueError::new_err(e.to_string()))?;
            Ok::<_, PyErr>((model, report))
        },
        {
            let mut count = StageCount::default();
            move |event: BuildEvent| match (count.event(py, event)?, progress) {
                (Some(stage), Some(callback)) => callback.call1(stage).map(drop),
                _ => Ok(()),
            }
        },
    )??;
    let (model, report) = result;
    Ok((Model::new(model), json_to_py(py, &report)?))
}

/// `warnings.warn(message)`.
pub fn warn(py: Python<'_>, message: &str) -> PyResult<()> {
    py.import("warnings")?
        .call_method1("warn", (message,))
        .map(drop)
}

/// A build's current stage and how many of its items are done.
#[derive(Default)]
struct StageCount {
    stage: (&'static str, usize, usize),
}

impl StageCount {
    /// `(stage, done, total)` after a stage or item event; a warning is raised as a Python
    /// warning instead (`None`).
    fn event(
        &mut self,
        py: Python<'_>,
        event: BuildEvent,
    ) -> PyResult<Option<(&'static str, usize, usize)>> {
        match event {
            BuildEvent::Stage { name, total } => self.stage = (name, 0, total),
            BuildEvent::Item { .. } => self.stage.1 += 1,
            BuildEvent::Warning(message) => {
                warn(py, &message)?;
                return Ok(None);
            }
        }
        Ok(Some(self.stage))
    }
}

/// The message of `error` and of each error it wraps, joined by ": " (as the command line
/// prints them).
fn error_chain(error: &dyn std::error::Error) -> String {
    let mut message = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        message.push_str(&format!(": {cause}"));
        source = cause.source();
    }
    message
}

/// evaluate(dataset, *, folds=5, quick=False, work_dir=None, progress=None) -> dict
///
/// K-fold cross-validation on the dataset's pairs, as `cranio evaluate`
/// (`cranio::eval::cross_validation`): pair i is held out in fold i mod K; for each fold a model
/// is built from the other pairs (no skull scans; `quick`: 3 × 2 modes), and every held-out pair
/// is reconstructed face → skull and skull → face with the MLM, the LM and the mean, each
/// measured against the pair's other surface. Returns the dict of `cranio evaluate --json`:
/// `{"dataset", "folds", "pairs", "summary", "pairs_detail", "failed", "seconds"}`. Fold models'
/// work files go to `work_dir` (default `<dataset>/evaluate.work`) and are reused by a re-run.
/// `progress` is called with `(fold, folds, stage, done, total)` (`fold` from 0); build warnings and failed
/// pairs are Python warnings. Ctrl-C cancels at the next pair, sample or iteration. Raises
/// ValueError (folds out of range, a fold that cannot be built, every pair failing) or OSError
/// naming the file.
#[pyfunction]
#[pyo3(signature = (dataset, *, folds = 5, quick = false, work_dir = None, progress = None))]
pub fn evaluate<'py>(
    py: Python<'py>,
    dataset: &Bound<'py, PyAny>,
    folds: usize,
    quick: bool,
    work_dir: Option<&Bound<'py, PyAny>>,
    progress: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    use cranio::eval::cross_validation::{
        cross_validate, CrossValidationError, CrossValidationEvent, CrossValidationOptions,
    };
    use cranio::training::BuildOptions;
    let root = extract_path(dataset, "dataset")?;
    let data = cranio::io::dataset::Dataset::read(&root).map_err(io_error)?;
    let work_dir = match work_dir {
        Some(w) => extract_path(w, "work_dir")?,
        None => data.root.join("evaluate.work"),
    };
    let mut build = if quick {
        BuildOptions::quick(work_dir.clone())
    } else {
        BuildOptions::new(work_dir.clone())
    };
    let cancel = CancelFlag::default();
    build.cancel = Some(cancel.clone());
    let options = CrossValidationOptions {
        folds,
        build,
        work_dir,
    };
    let value = worker::run(
        py,
        Some(cancel),
        move |send: &(dyn Fn(CrossValidationEvent) + Sync)| {
            let evaluation = cross_validate(&data, &options, send).map_err(|e| match e {
                CrossValidationError::Io(e) => io_error(e),
                e => PyValueError::new_err(error_chain(&e)),
            })?;
            serde_json::to_value(&evaluation).map_err(|e| PyValueError::new_err(e.to_string()))
        },
        {
            let mut count = StageCount::default();
            let mut fold = (0usize, 0usize);
            move |event: CrossValidationEvent| match event {
                CrossValidationEvent::Fold { fold: k, folds, .. } => {
                    fold = (k, folds);
                    Ok(())
                }
                CrossValidationEvent::Build(e) => match (count.event(py, e)?, progress) {
                    (Some((stage, done, total)), Some(callback)) => callback
                        .call1((fold.0, fold.1, stage, done, total))
                        .map(drop),
                    _ => Ok(()),
                },
                CrossValidationEvent::Built => Ok(()),
                CrossValidationEvent::PairFailed(message) => warn(py, &message),
            }
        },
    )??;
    json_to_py(py, &value)
}
