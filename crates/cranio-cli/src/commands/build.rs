//! `cranio build --dataset DIR --out MODEL [--skull-modes 6] [--fstt-modes 5] [--sigma 2]
//! [--jobs N] [--quick] [--head-fit pruned|offset]`: registers the dataset, builds the PCA
//! models, the §5.1 training set (resumable: finished samples are kept in `MODEL.work/`), the
//! multilinear model by HOSVD and the Eq. 9 linear model, and writes the model file.

use crate::report;
use anyhow::{bail, Context, Result};
use cranio::io::dataset::{Dataset, DatasetOptions};
use cranio::training::{build_model, BuildEvent, BuildOptions, BuildReport, SkinCorrection};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

#[derive(clap::Args, Debug)]
pub struct BuildArgs {
    /// Dataset folder (or its dataset.json).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Accept dataset files outside the dataset folder (absolute paths, `..`, symlinks out).
    #[arg(long)]
    pub allow_outside_paths: bool,
    /// Output model file (.cranio).
    #[arg(long)]
    pub out: PathBuf,
    /// Skull-PCA modes sampled at ±σ (paper: 6; --quick: 3).
    #[arg(long)]
    pub skull_modes: Option<usize>,
    /// FSTT-PCA modes sampled at ±σ (paper: 5; --quick: 2).
    #[arg(long)]
    pub fstt_modes: Option<usize>,
    /// Offset of the samples along each mode, in standard deviations.
    #[arg(long, default_value_t = 2.0)]
    pub sigma: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// 3 × 2 modes (33 samples), pairs only, faster registrations.
    #[arg(long)]
    pub quick: bool,
    /// Use only the dataset's `train` split (phantom datasets), leaving `test` out.
    #[arg(long)]
    pub train_split: bool,
    #[command(flatten)]
    pub training: TrainingArgs,
    /// Work folder for registered pairs and finished samples (default: MODEL.work).
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// How the training set's heads are made (`build`, `evaluate`, `demo`).
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct TrainingArgs {
    /// How closely training heads follow the FSTT offset: `pruned` (best skull → face) or
    /// `offset` (follows the offset as §4.3, best face → skull).
    #[arg(long, value_enum, default_value_t = HeadFitArg::Pruned)]
    pub head_fit: HeadFitArg,
    /// Training skins corrected by the CT pairs' mean residual (`pair-mean`: real skin minus the
    /// head fitted to the pair's own offset), or as §5.1 makes them (`off`).
    #[arg(long, value_enum, default_value_t = SkinCorrectionArg::PairMean)]
    pub skin_correction: SkinCorrectionArg,
    /// Leave the dataset's head scans out of the head PCA (only the pairs' skins build it).
    #[arg(long)]
    pub ignore_head_scans: bool,
}

impl TrainingArgs {
    /// Sets the training-set choices of `options`.
    pub fn apply(&self, options: &mut BuildOptions) {
        options.samples.head_fit = self.head_fit.into();
        options.skin_correction = match self.skin_correction {
            SkinCorrectionArg::PairMean => SkinCorrection::PairMean,
            SkinCorrectionArg::Off => SkinCorrection::Off,
        };
        if self.ignore_head_scans {
            options.use_head_scans = false;
        }
    }
}

/// `--skin-correction` ([`cranio::training::SkinCorrection`]).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SkinCorrectionArg {
    PairMean,
    Off,
}

/// `--head-fit` of `build` and `evaluate` ([`cranio::training::HeadFit`]).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeadFitArg {
    Pruned,
    Offset,
}

impl From<HeadFitArg> for cranio::training::HeadFit {
    fn from(arg: HeadFitArg) -> Self {
        match arg {
            HeadFitArg::Pruned => Self::Pruned,
            HeadFitArg::Offset => Self::Offset,
        }
    }
}

/// The dataset at `path`; `--allow-outside-paths` lets its files lie outside its folder.
pub fn read_dataset(path: &Path, allow_outside_paths: bool) -> Result<Dataset> {
    let options = DatasetOptions {
        allow_outside_paths,
    };
    Ok(Dataset::read_with(path, &options)?)
}

/// `MODEL.work` beside the model file.
pub fn default_work_dir(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".work");
    PathBuf::from(name)
}

/// A progress bar per build stage on stderr.
pub struct BuildProgress {
    bar: Mutex<Option<indicatif::ProgressBar>>,
    quiet: bool,
}

impl BuildProgress {
    pub fn new(quiet: bool) -> Self {
        Self {
            bar: Mutex::new(None),
            quiet,
        }
    }

    pub fn event(&self, event: BuildEvent) {
        if let BuildEvent::Warning(message) = &event {
            match self.bar.lock().ok().and_then(|bar| bar.clone()) {
                Some(bar) => bar.suspend(|| eprintln!("warning: {message}")),
                None => eprintln!("warning: {message}"),
            }
            return;
        }
        if self.quiet {
            return;
        }
        let Ok(mut bar) = self.bar.lock() else { return };
        match event {
            BuildEvent::Warning(_) => {}
            BuildEvent::Stage { name, total } => {
                if let Some(old) = bar.take() {
                    old.finish_and_clear();
                }
                let new = indicatif::ProgressBar::new(total as u64);
                new.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{msg:24} {bar:30} {pos}/{len} {elapsed} (eta {eta})",
                    )
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
                );
                new.set_message(name);
                *bar = Some(new);
            }
            BuildEvent::Item { .. } => {
                if let Some(bar) = bar.as_ref() {
                    bar.inc(1);
                }
            }
        }
    }

    pub fn finish(&self) {
        if let Ok(mut bar) = self.bar.lock() {
            if let Some(old) = bar.take() {
                old.finish_and_clear();
            }
        }
    }
}

/// Builds and saves a model; shared with `demo` and `evaluate`.
pub fn build_and_save(
    dataset: &Dataset,
    options: &BuildOptions,
    out: &Path,
    progress: &BuildProgress,
) -> Result<BuildReport> {
    let (mut model, report) = build_model(dataset, options, &|e| progress.event(e))
        .with_context(|| format!("{}", dataset.root.display()))?;
    progress.finish();
    model
        .metadata
        .insert("dataset".into(), dataset.root.display().to_string().into());
    model.save(out)?;
    Ok(report)
}

/// `--jobs N`: the global rayon pool gets `N` threads (≥ 1); `None` leaves all cores.
pub fn set_jobs(jobs: Option<usize>) -> Result<()> {
    if let Some(jobs) = jobs {
        if jobs == 0 {
            bail!("--jobs: must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(jobs)
            .build_global()
            .context("--jobs: could not start the worker threads")?;
    }
    Ok(())
}

pub fn run(args: &BuildArgs) -> Result<()> {
    if !(args.sigma > 0.0 && args.sigma.is_finite()) {
        bail!("--sigma: must be a positive number, got {}", args.sigma);
    }
    set_jobs(args.jobs)?;
    let dataset = read_dataset(&args.dataset, args.allow_outside_paths)?;
    let work_dir = args
        .work_dir
        .clone()
        .unwrap_or_else(|| default_work_dir(&args.out));
    let mut options = if args.quick {
        BuildOptions::quick(work_dir)
    } else {
        BuildOptions::new(work_dir)
    };
    options.sigma = args.sigma;
    args.training.apply(&mut options);
    if let Some(k) = args.skull_modes {
        options.skull_modes = k;
    }
    if let Some(k) = args.fstt_modes {
        options.fstt_modes = k;
    }
    if options.skull_modes == 0
        || options.fstt_modes == 0
        || options.skull_modes + options.fstt_modes > 16
    {
        bail!("--skull-modes / --fstt-modes: each ≥ 1, together ≤ 16 (2^(k_s+k_f) samples)");
    }
    if args.train_split {
        if dataset.train.is_empty() {
            bail!(
                "{}: --train-split: the dataset has no split",
                args.dataset.display()
            );
        }
        options.subjects = Some(dataset.train.clone());
    }
    let started = std::time::Instant::now();
    let progress = BuildProgress::new(false);
    let report = build_and_save(&dataset, &options, &args.out, &progress)?;
    let seconds = started.elapsed().as_secs_f64();
    let mut summary = serde_json::to_value(&report)?;
    summary["out"] = args.out.display().to_string().into();
    summary["total_seconds"] = seconds.into();
    report::emit(args.json, &summary, || {
        println!(
            "{}: {} pairs, {} samples ({} reused), MLM {}×{} modes, LM {} modes, \
             reproduction max {:.2e} mm, head fits {:.3} mm RMS, {:.1} s",
            args.out.display(),
            report.pairs,
            report.samples,
            report.samples_cached,
            report.r_skull,
            report.r_fstt,
            report.linear_modes,
            report.reconstruction_max_mm,
            report.head_fit_rms_mean_mm,
            seconds
        );
    });
    Ok(())
}
