//! K-fold cross-validation on a dataset's CT pairs (§6: reconstruction of subjects the model
//! was not built from) — what `cranio evaluate` and the Python `cranio.evaluate` run.
//!
//! Pair `i` (in the dataset's order) is held out in fold `i mod K`. For each fold a model is built
//! ([`build_model`]) from the other pairs only (no skull scans: those of held-out subjects would
//! leak into the skull PCA), in `work_dir/fold<k>`, and every held-out pair is evaluated both
//! ways with the MLM, the LM and the mean ([`evaluate_pair`]). A pair whose fit fails is
//! reported ([`CrossValidationEvent::PairFailed`], [`CrossValidation::failed`]) and left out;
//! every pair failing is an error.
//!
//! Entry point: [`cross_validate`] with [`CrossValidationOptions`] → [`CrossValidation`].

use super::reconstruction::{evaluate_pair, summarize, SubjectResult, Summary, TemplateLandmarks};
use crate::io::dataset::Dataset;
use crate::io::IoError;
use crate::training::{build_model, BuildEvent, BuildOptions, Template, TrainingError};
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;

/// Options of [`cross_validate`].
#[derive(Clone, Debug)]
pub struct CrossValidationOptions {
    /// Number of folds `K` (2 ≤ K ≤ the number of pairs).
    pub folds: usize,
    /// The build of every fold's model; its `subjects`, `use_skull_scans` and `use_head_scans`
    /// are set per fold,
    /// its `work_dir` is replaced by `work_dir/fold<k>`, and its `cancel` flag also stops the
    /// evaluation between held-out pairs.
    pub build: BuildOptions,
    /// Folder of the fold models' work files (registered pairs, samples; reused by a re-run).
    pub work_dir: PathBuf,
}

/// Progress of [`cross_validate`] (called from worker threads).
#[derive(Clone, Debug, PartialEq)]
pub enum CrossValidationEvent {
    /// Fold `fold` (from 0) of `folds` starts: its model is built without `held_out` pairs.
    Fold {
        fold: usize,
        folds: usize,
        held_out: usize,
    },
    /// Progress of the fold's build.
    Build(BuildEvent),
    /// The fold's model is built.
    Built,
    /// A held-out pair could not be evaluated (its message, naming it).
    PairFailed(String),
}

/// Why [`cross_validate`] failed.
#[derive(Debug, thiserror::Error)]
pub enum CrossValidationError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("folds: between 2 and the number of pairs ({pairs}), got {folds}")]
    Folds { folds: usize, pairs: usize },
    /// The fold's model could not be built (the cause is the source).
    #[error("{root}: fold {fold}")]
    Build {
        root: String,
        /// From 1.
        fold: usize,
        #[source]
        source: TrainingError,
    },
    #[error("{root}: every held-out pair failed (first: {first})")]
    AllFailed { root: String, first: String },
    /// [`BuildOptions::cancel`] was set.
    #[error("cancelled")]
    Cancelled,
}

/// The outcome of [`cross_validate`] (the fields in the order of `cranio evaluate --json`).
#[derive(Clone, Debug, Serialize)]
pub struct CrossValidation {
    /// The dataset folder.
    pub dataset: String,
    pub folds: usize,
    /// Pairs in the dataset.
    pub pairs: usize,
    pub summary: Summary,
    /// Every evaluated pair, fold after fold.
    pub pairs_detail: Vec<SubjectResult>,
    /// The message of each pair that failed.
    pub failed: Vec<String>,
    /// Wall-clock time of the whole evaluation.
    pub seconds: f64,
}

/// Runs the K-fold cross-validation of `dataset` (module docs).
///
/// # Errors
/// [`CrossValidationError`]: folds out of range, an unreadable template, a fold whose model
/// cannot be built, every held-out pair failing, or cancellation.
pub fn cross_validate(
    dataset: &Dataset,
    options: &CrossValidationOptions,
    progress: &(dyn Fn(CrossValidationEvent) + Sync),
) -> Result<CrossValidation, CrossValidationError> {
    let n = dataset.pairs.len();
    let folds = options.folds;
    if folds < 2 || folds > n {
        return Err(CrossValidationError::Folds { folds, pairs: n });
    }
    let template = Template::read(dataset)?;
    let landmarks = TemplateLandmarks {
        skull: template.skull_landmarks.clone(),
        skin: template.skin_landmarks.clone(),
    };
    let cancel = options.build.cancel.as_ref();
    let is_cancelled = || cancel.is_some_and(crate::fit::CancelFlag::is_cancelled);
    let started = std::time::Instant::now();
    let mut results: Vec<SubjectResult> = Vec::new();
    let mut failures: Vec<String> = Vec::new();
    for fold in 0..folds {
        let (held, kept): (Vec<_>, Vec<_>) = dataset
            .pairs
            .iter()
            .enumerate()
            .partition(|(i, _)| i % folds == fold);
        progress(CrossValidationEvent::Fold {
            fold,
            folds,
            held_out: held.len(),
        });
        let build = BuildOptions {
            work_dir: options.work_dir.join(format!("fold{fold}")),
            subjects: Some(kept.iter().map(|(_, p)| p.subject.clone()).collect()),
            // Scans of held-out subjects must not leak into the skull or head PCA (a scan's
            // subject is its own id in a user's dataset, so the subject filter cannot tell).
            use_skull_scans: false,
            use_head_scans: false,
            ..options.build.clone()
        };
        let (model, _) = build_model(dataset, &build, &|e| {
            progress(CrossValidationEvent::Build(e));
        })
        .map_err(|source| match source {
            TrainingError::Cancelled => CrossValidationError::Cancelled,
            source => CrossValidationError::Build {
                root: dataset.root.display().to_string(),
                fold: fold + 1,
                source,
            },
        })?;
        progress(CrossValidationEvent::Built);
        let outcomes: Vec<_> = held
            .par_iter()
            .map(|(_, pair)| (!is_cancelled()).then(|| evaluate_pair(&model, pair, &landmarks)))
            .collect();
        if is_cancelled() {
            return Err(CrossValidationError::Cancelled);
        }
        for outcome in outcomes.into_iter().flatten() {
            match outcome {
                Ok(result) => results.push(result),
                Err(error) => {
                    progress(CrossValidationEvent::PairFailed(error.to_string()));
                    failures.push(error.to_string());
                }
            }
        }
    }
    if results.is_empty() {
        return Err(CrossValidationError::AllFailed {
            root: dataset.root.display().to_string(),
            first: failures.first().cloned().unwrap_or_default(),
        });
    }
    Ok(CrossValidation {
        dataset: dataset.root.display().to_string(),
        folds,
        pairs: n,
        summary: summarize(&results),
        pairs_detail: results,
        failed: failures,
        seconds: started.elapsed().as_secs_f64(),
    })
}
