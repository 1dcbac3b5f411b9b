//! `cranio evaluate --dataset DIR [--folds K] [--quick] [--head-fit pruned|offset]`: k-fold
//! cross-validation on the dataset's pairs — for each fold, a model built without the fold's
//! pairs, then face → skull (the pair's skin fitted, the estimate measured against the pair's
//! skull on `skull_eval`) and skull → face (the pair's skull fitted, the estimate measured
//! against its skin on the face) with the MLM, the LM and the mean aligned by similarity; prints
//! the table of [`cranio::eval::reconstruction`]. A pair whose fit fails is reported (a warning,
//! `"failed"` in the JSON, a line under the table) and left out; every pair failing is an error.

use super::build::{default_work_dir, BuildProgress, TrainingArgs};
use crate::report;
use anyhow::{bail, Context, Result};
use cranio::eval::reconstruction::{evaluate_pair, summarize, SubjectResult, TemplateLandmarks};
use cranio::training::{build_model, BuildOptions, Template};
use rayon::prelude::*;
use serde_json::json;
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
    let work = args
        .work_dir
        .clone()
        .unwrap_or_else(|| default_work_dir(&dataset.root.join("evaluate")));
    let template = Template::read(&dataset)?;
    let landmarks = TemplateLandmarks {
        skull: template.skull_landmarks.clone(),
        skin: template.skin_landmarks.clone(),
    };
    let started = std::time::Instant::now();
    let mut results: Vec<SubjectResult> = Vec::new();
    let mut failures: Vec<String> = Vec::new();
    for fold in 0..args.folds {
        // Pair i is in fold i mod K (a fixed, documented assignment).
        let (held, kept): (Vec<_>, Vec<_>) = dataset
            .pairs
            .iter()
            .enumerate()
            .partition(|(i, _)| i % args.folds == fold);
        eprintln!(
            "fold {}/{}: building without {} pair(s)",
            fold + 1,
            args.folds,
            held.len()
        );
        let mut options = if args.quick {
            BuildOptions::quick(work.join(format!("fold{fold}")))
        } else {
            BuildOptions::new(work.join(format!("fold{fold}")))
        };
        args.training.apply(&mut options);
        options.subjects = Some(kept.iter().map(|(_, p)| p.subject.clone()).collect());
        // Scans of held-out subjects must not leak into the skull or head PCA (a scan's
        // subject is its own id in a user's dataset, so the subject filter cannot tell).
        options.use_skull_scans = false;
        options.use_head_scans = false;
        let progress = BuildProgress::new(args.json);
        let (model, _) = build_model(&dataset, &options, &|e| progress.event(e))
            .with_context(|| format!("{}: fold {}", dataset.root.display(), fold + 1))?;
        progress.finish();
        let outcomes: Vec<_> = held
            .par_iter()
            .map(|(_, pair)| evaluate_pair(&model, pair, &landmarks))
            .collect();
        let (fold_results, fold_failures) = report::successes_and_failures(outcomes);
        results.extend(fold_results);
        failures.extend(fold_failures);
    }
    if results.is_empty() {
        bail!(
            "{}: every held-out pair failed (first: {})",
            dataset.root.display(),
            failures.first().map_or("", String::as_str)
        );
    }
    let summary = summarize(&results);
    let value = json!({
        "dataset": dataset.root.display().to_string(),
        "folds": args.folds,
        "pairs": n,
        "summary": summary,
        "pairs_detail": results,
        "failed": failures,
        "seconds": started.elapsed().as_secs_f64(),
    });
    if let Some(path) = &args.report {
        cranio::io::write_text_atomic(
            path,
            &format!("{}\n", serde_json::to_string_pretty(&value)?),
        )?;
    }
    report::emit(args.json, &value, || {
        print!("{}", summary.table());
        if !failures.is_empty() {
            println!(
                "{} of {n} held-out pairs failed and are left out of the table (\"failed\")",
                failures.len()
            );
        }
    });
    Ok(())
}
