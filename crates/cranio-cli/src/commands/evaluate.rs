//! `cranio evaluate --dataset DIR [--folds K] [--quick] [--head-fit pruned|offset]`: k-fold
//! cross-validation on the dataset's pairs — for each fold, a model built without the fold's
//! pairs, then face → skull (the pair's skin fitted, the estimate measured against the pair's
//! skull on `skull_eval`) and skull → face (the pair's skull fitted, the estimate measured
//! against its skin on the face) with the MLM, the LM and the mean aligned by similarity; prints
//! the table of [`cranio::eval::reconstruction`] ([`cranio::eval::cross_validation`] runs it). A pair whose fit fails is reported (a warning,
//! `"failed"` in the JSON, a line under the table) and left out; every pair failing is an error.

use super::build::{default_work_dir, BuildProgress, TrainingArgs};
use crate::report;
use anyhow::{bail, Result};
use cranio::eval::cross_validation::{
    cross_validate, CrossValidationEvent, CrossValidationOptions,
};
use cranio::training::BuildOptions;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct EvaluateArgs {
    /// Dataset folder (or its dataset.json).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Accept dataset files outside the dataset folder (absolute paths, `..`, symlinks out).
    #[arg(long)]
    pub allow_outside_paths: bool,
    /// Number of folds (each pair is held out once).
    #[arg(long, default_value_t = 5)]
    pub folds: usize,
    /// Build each fold's model with --quick settings (3 × 2 modes).
    #[arg(long)]
    pub quick: bool,
    #[command(flatten)]
    pub training: TrainingArgs,
    /// Work folder (fold models and their caches; default: DATASET/evaluate.work).
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Also write the summary to this JSON file.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &EvaluateArgs) -> Result<()> {
    let dataset = super::build::read_dataset(&args.dataset, args.allow_outside_paths)?;
    let n = dataset.pairs.len();
    if args.folds < 2 || args.folds > n {
        bail!(
            "--folds: between 2 and the number of pairs ({n}), got {}",
            args.folds
        );
    }
    let work_dir = args
        .work_dir
        .clone()
        .unwrap_or_else(|| default_work_dir(&dataset.root.join("evaluate")));
    // The fold's work folder replaces this one (`cross_validate`).
    let mut build = if args.quick {
        BuildOptions::quick(work_dir.clone())
    } else {
        BuildOptions::new(work_dir.clone())
    };
    args.training.apply(&mut build);
    let options = CrossValidationOptions {
        folds: args.folds,
        build,
        work_dir,
    };
    let progress = BuildProgress::new(args.json);
    let evaluation = cross_validate(&dataset, &options, &|event| match event {
        CrossValidationEvent::Fold {
            fold,
            folds,
            held_out,
        } => eprintln!(
            "fold {}/{folds}: building without {held_out} pair(s)",
            fold + 1
        ),
        CrossValidationEvent::Build(e) => progress.event(e),
        CrossValidationEvent::Built => progress.finish(),
        CrossValidationEvent::PairFailed(message) => eprintln!("warning: {message}"),
    })?;
    let value = serde_json::to_value(&evaluation)?;
    if let Some(path) = &args.report {
        cranio::io::write_text_atomic(
            path,
            &format!("{}\n", serde_json::to_string_pretty(&value)?),
        )?;
    }
    report::emit(args.json, &value, || {
        print!("{}", evaluation.summary.table());
        if !evaluation.failed.is_empty() {
            println!(
                "{} of {n} held-out pairs failed and are left out of the table (\"failed\")",
                evaluation.failed.len()
            );
        }
    });
    Ok(())
}
