//! `cranio skull-from-face --model M --face F --out DIR [--linear] [--landmarks L]
//! [--cephalometry]` and
//! `cranio face-from-skull --model M --skull S --out DIR [--variants N] [--linear]`: fit the model
//! (§5.3, Eq. 6–8; the linear model of Eq. 9 with `--linear`) to a scan and write the skull, the
//! skin and `params.json` in the scan's frame (DESIGN.md "Command line").

use super::uncertainty::{self, Estimate};
use crate::report;
use anyhow::{bail, Context, Result};
use cranio::fit::{
    fit_linear, fit_multilinear, Fit, FitOptions, FitState, FitWeights, ModelPart, ScaleUpdate,
};
use cranio::io::landmarks::read_landmarks;
use cranio::io::OutputFolder;
use cranio::mesh::TriMesh;
use cranio::model::CranioModel;
use cranio::registration::InitialAlignment;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct SkullFromFaceArgs {
    /// Model file (.cranio) or a folder in the authors' format.
    #[arg(long)]
    pub model: PathBuf,
    /// Face or head scan (mesh or point cloud, any pose, units, topology).
    #[arg(long)]
    pub face: PathBuf,
    /// Output folder: skull.ply, skin.ply, params.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Fit the linear model (Eq. 9) instead of the multilinear one.
    #[arg(long)]
    pub linear: bool,
    /// Landmarks on the scan, matched by name to the model's skin landmarks (`--model-landmarks`).
    #[arg(long, requires = "model_landmarks")]
    pub landmarks: Option<PathBuf>,
    /// Landmarks on the model's mean skin (template frame).
    #[arg(long, requires = "landmarks")]
    pub model_landmarks: Option<PathBuf>,
    #[command(flatten)]
    pub fit: FitArgs,
    /// Also write the posterior σ per vertex (`sigma_mm`, colours, uncertainty.png, params.json
    /// "uncertainty"); not yet calibrated (docs/decisions.md D21).
    #[arg(long)]
    pub uncertainty: bool,
    /// Also write N draws of the skull from the fit's posterior (sample_000.ply, …; implies
    /// --uncertainty).
    #[arg(long, default_value_t = 0)]
    pub samples: usize,
    /// Seed of the posterior draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also write cephalometry.json, cephalometry.png and cephalometry.mrk.json (the model's
    /// mean skull and skin landmarks by the rules, `cranio cephalometry`).
    #[arg(long)]
    pub cephalometry: bool,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct FaceFromSkullArgs {
    /// Model file (.cranio) or a folder in the authors' format.
    #[arg(long)]
    pub model: PathBuf,
    /// Skull scan or CT surface (mesh or point cloud, any pose, units, topology).
    #[arg(long)]
    pub skull: PathBuf,
    /// Output folder: skin.ply, skin_fstt_<±x.xx>.ply, skull.ply, params.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write N faces at FSTT values evenly spaced in [−2, +2] σ along FSTT mode 1.
    #[arg(long, default_value_t = 0)]
    pub variants: usize,
    /// Fit the linear model (Eq. 9) instead of the multilinear one (no variants).
    #[arg(long)]
    pub linear: bool,
    /// Landmarks on the scan, matched by name to `--model-landmarks` (model skull).
    #[arg(long, requires = "model_landmarks")]
    pub landmarks: Option<PathBuf>,
    /// Landmarks on the model's mean skull (template frame).
    #[arg(long, requires = "landmarks")]
    pub model_landmarks: Option<PathBuf>,
    #[command(flatten)]
    pub fit: FitArgs,
    /// Also write the posterior σ per vertex (`sigma_mm`, colours, uncertainty.png, params.json
    /// "uncertainty"); not yet calibrated (docs/decisions.md D21).
    #[arg(long)]
    pub uncertainty: bool,
    /// Also write N faces drawn from the posterior of the skull fit and the FSTT prior
    /// (skin_sample_000.ply, …; implies --uncertainty).
    #[arg(long, default_value_t = 0)]
    pub posterior_variants: usize,
    /// Seed of the posterior draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Landmark initialisation when both files are given.
pub fn initial_alignment(
    scan_landmarks: Option<&Path>,
    model_landmarks: Option<&Path>,
) -> Result<InitialAlignment> {
    let (Some(scan), Some(model)) = (scan_landmarks, model_landmarks) else {
        return Ok(InitialAlignment::Automatic);
    };
    let on_scan = read_landmarks(scan)?;
    let on_model = read_landmarks(model)?;
    InitialAlignment::from_landmarks(&on_model, &on_scan).with_context(|| {
        format!(
            "{}: fewer than 3 landmark names match {}",
            scan.display(),
            model.display()
        )
    })
}

/// The fit's choices a user may change (`skull-from-face`, `face-from-skull`).
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub struct FitArgs {
    /// Regularisation weight λ of Eq. 8.
    #[arg(long)]
    pub regularization: Option<f64>,
    /// The similarity's scale: `free` (refined with the pose, §5.3, within a factor 1.25 of the
    /// alignment's), `units` (the scan's length unit — mm, cm, m or inch — when the alignment is
    /// within a factor 1.3 of one, else the alignment's scale, fixed) or `initial` (the
    /// alignment's scale, fixed).
    #[arg(long, value_enum, default_value_t = ScaleArg::Free)]
    pub scale: ScaleArg,
}

/// `--scale` ([`ScaleUpdate`]).
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ScaleArg {
    #[default]
    Free,
    Units,
    Initial,
}

/// Fit options for a scan of `part`, with the CLI's fit arguments.
pub fn fit_options(
    part: ModelPart,
    initial: InitialAlignment,
    args: &FitArgs,
) -> Result<FitOptions> {
    let mut options = FitOptions {
        part,
        initial,
        scale: match args.scale {
            ScaleArg::Units => ScaleUpdate::Units,
            ScaleArg::Initial => ScaleUpdate::Initial,
            ScaleArg::Free => ScaleUpdate::Free,
        },
        ..FitOptions::default()
    };
    if let Some(lambda) = args.regularization {
        if !(lambda >= 0.0 && lambda.is_finite()) {
            bail!("--regularization: must be a non-negative number, got {lambda}");
        }
        options.regularization = lambda;
    }
    Ok(options)
}

/// Fits the multilinear (or, with `linear`, the linear) model to a scan, with a spinner.
pub fn fit_scan(
    model: &CranioModel,
    scan: &TriMesh,
    scan_path: &Path,
    options: &FitOptions,
    linear: bool,
    quiet: bool,
) -> Result<Fit> {
    let progress = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new_spinner()
    };
    let mut on_state = |state: &FitState| {
        progress.set_message(format!(
            "fit iteration {}: {} pairs, rms {:.3} mm",
            state.iteration, state.correspondences, state.rms
        ));
        progress.tick();
    };
    let fit = if linear {
        fit_linear(model, scan, options, &mut on_state)
    } else {
        fit_multilinear(model, scan, options, &mut on_state)
    }
    .with_context(|| format!("{}: fit failed", scan_path.display()))?;
    progress.finish_and_clear();
    Ok(fit)
}

/// `params.json` (DESIGN.md): c and w of both modes (or of the LM), the pose, energies, RMS, time.
pub fn params_json(fit: &Fit) -> Value {
    let mut value = json!({
        "scan_from_model": fit.scan_from_model,
        "energies": fit.energies,
        "rms_mm": fit.rms_mm,
        "iterations": fit.iterations,
        "seconds": fit.seconds,
    });
    match (&fit.weights, &fit.coordinates) {
        (
            FitWeights::Multilinear { skull, fstt },
            FitWeights::Multilinear {
                skull: c_skull,
                fstt: c_fstt,
            },
        ) => {
            value["model"] = "multilinear".into();
            value["w_skull"] = json!(skull);
            value["w_fstt"] = json!(fstt);
            value["c_skull"] = json!(c_skull);
            value["c_fstt"] = json!(c_fstt);
        }
        (FitWeights::Linear(w), FitWeights::Linear(c)) => {
            value["model"] = "linear".into();
            value["w"] = json!(w);
            value["c"] = json!(c);
        }
        _ => {}
    }
    value
}

/// `{"<kind>": "<absolute path of the scan>"}` for `params.json` (what `cranio view
/// --reconstruction` shows as the input).
fn input_json(kind: &str, scan: &Path) -> Value {
    let path = std::path::absolute(scan).unwrap_or_else(|_| scan.to_path_buf());
    json!({ kind: path.display().to_string() })
}

/// Writes `params.json` into `folder` and commits it.
fn write_params(folder: OutputFolder, params: &Value) -> Result<()> {
    cranio::io::write_text_atomic(
        &folder.path("params.json"),
        &format!("{}\n", serde_json::to_string_pretty(params)?),
    )?;
    folder.commit()?;
    Ok(())
}

pub fn run_skull_from_face(args: &SkullFromFaceArgs) -> Result<()> {
    let model = CranioModel::load(&args.model)?;
    let scan = cranio::io::read_mesh(&args.face)?;
    let initial = initial_alignment(args.landmarks.as_deref(), args.model_landmarks.as_deref())?;
    let is_uncertain = args.uncertainty || args.samples > 0;
    let options = FitOptions {
        posterior: is_uncertain,
        ..fit_options(ModelPart::Skin, initial, &args.fit)?
    };
    let fit = fit_scan(&model, &scan, &args.face, &options, args.linear, args.json)?;
    let sigmas = is_uncertain
        .then(|| uncertainty::sigmas(&fit))
        .transpose()?;
    let samples = uncertainty::samples(&model, &fit, Estimate::Skull, args.samples, args.seed)?;
    let sample_names: Vec<String> = (0..samples.len())
        .map(|i| format!("sample_{i:03}.ply"))
        .collect();
    let folder = OutputFolder::create(&args.out)?;
    uncertainty::write_outputs(&folder, &fit, sigmas.as_ref(), Estimate::Skull)?;
    let named: Vec<(&str, &TriMesh)> = sample_names
        .iter()
        .map(String::as_str)
        .zip(&samples)
        .collect();
    cranio::io::write_meshes(&folder, &named)?;
    let mut params = params_json(&fit);
    params["input"] = input_json("face", &args.face);
    if let Some(sigmas) = &sigmas {
        params["uncertainty"] = uncertainty::summary_json(&model, &fit, sigmas, Estimate::Skull);
        params["samples"] = json!(sample_names);
    }
    if args.cephalometry {
        let template = super::cephalometry::Template::of_model(&model);
        let set = super::cephalometry::template_landmarks(Some(&template), None, args.json)?;
        let mm_per_unit = 1.0 / fit.scan_from_model.scale;
        super::cephalometry::write_cephalometry(
            &folder,
            &set,
            &fit.skull,
            Some(&fit.skin),
            mm_per_unit,
        )?;
    }
    write_params(folder, &params)?;
    report::emit(args.json, &params, || {
        println!(
            "{} → {}: skull.ply, skin.ply, params.json ({} iterations, fit RMS {:.3} mm, {:.2} s)",
            args.face.display(),
            args.out.display(),
            fit.iterations,
            fit.rms_mm,
            fit.seconds
        );
        if sigmas.is_some() {
            println!(
                "  uncertainty.png, sigma_mm: skull σ mean {:.2} / p95 {:.2} mm (posterior only)",
                params["uncertainty"]["sigma_mm"]["mean"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                params["uncertainty"]["sigma_mm"]["p95"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
            );
        }
    });
    Ok(())
}

/// `skin_fstt_<±x.xx>.ply`.
pub fn variant_name(value: f64) -> String {
    format!("skin_fstt_{value:+.2}.ply")
}

/// The `n` values evenly spaced in `[−2, 2]` (one: 0).
pub fn variant_values(n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![0.0],
        _ => (0..n)
            .map(|i| -2.0 + 4.0 * i as f64 / (n - 1) as f64)
            .collect(),
    }
}

/// The fitted skin with `c_fstt = (value, 0, …)` at the fitted skull weights, in the scan frame.
pub fn fstt_variant(model: &CranioModel, fit: &Fit, value: f64) -> Result<TriMesh> {
    let FitWeights::Multilinear { skull, .. } = &fit.weights else {
        bail!("FSTT variants need the multilinear model");
    };
    let mlm = &model.multilinear;
    let k = mlm.fstt_coordinates().max(1);
    let mut c = vec![0.0; k];
    c[0] = value;
    let w_fstt = mlm.weights_fstt(&c)?;
    let x = mlm.evaluate(skull, &w_fstt);
    let positions = x[..3 * mlm.n_skin]
        .chunks_exact(3)
        .map(|p| {
            fit.scan_from_model
                .apply(cranio::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        })
        .collect();
    Ok(TriMesh::new(positions, model.skin_faces.clone()))
}

pub fn run_face_from_skull(args: &FaceFromSkullArgs) -> Result<()> {
    if args.linear && args.variants > 0 {
        bail!("--variants: the linear model has no FSTT parameters (drop --linear)");
    }
    let model = CranioModel::load(&args.model)?;
    let scan = cranio::io::read_mesh(&args.skull)?;
    let initial = initial_alignment(args.landmarks.as_deref(), args.model_landmarks.as_deref())?;
    let is_uncertain = args.uncertainty || args.posterior_variants > 0;
    let options = FitOptions {
        posterior: is_uncertain,
        ..fit_options(ModelPart::Skull, initial, &args.fit)?
    };
    let fit = fit_scan(&model, &scan, &args.skull, &options, args.linear, args.json)?;
    let variants: Vec<(f64, TriMesh)> = variant_values(args.variants)
        .into_iter()
        .map(|v| fstt_variant(&model, &fit, v).map(|m| (v, m)))
        .collect::<Result<_>>()?;
    let names: Vec<String> = variants.iter().map(|(v, _)| variant_name(*v)).collect();
    let sigmas = is_uncertain
        .then(|| uncertainty::sigmas(&fit))
        .transpose()?;
    let draws = uncertainty::samples(
        &model,
        &fit,
        Estimate::Skin,
        args.posterior_variants,
        args.seed,
    )?;
    let draw_names: Vec<String> = (0..draws.len())
        .map(|i| format!("skin_sample_{i:03}.ply"))
        .collect();
    let mut meshes: Vec<(&str, &TriMesh)> = names
        .iter()
        .map(String::as_str)
        .zip(variants.iter().map(|(_, m)| m))
        .collect();
    meshes.extend(draw_names.iter().map(String::as_str).zip(&draws));
    let folder = OutputFolder::create(&args.out)?;
    uncertainty::write_outputs(&folder, &fit, sigmas.as_ref(), Estimate::Skin)?;
    cranio::io::write_meshes(&folder, &meshes)?;
    let mut params = params_json(&fit);
    params["variants"] = json!(names);
    params["input"] = input_json("skull", &args.skull);
    if let Some(sigmas) = &sigmas {
        params["posterior_variants"] = json!(draw_names);
        params["uncertainty"] = uncertainty::summary_json(&model, &fit, sigmas, Estimate::Skin);
    }
    write_params(folder, &params)?;
    report::emit(args.json, &params, || {
        println!(
            "{} → {}: skin.ply, skull.ply, {} variant(s), params.json ({} iterations, fit RMS \
             {:.3} mm, {:.2} s)",
            args.skull.display(),
            args.out.display(),
            names.len(),
            fit.iterations,
            fit.rms_mm,
            fit.seconds
        );
    });
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct WeightArgs {
    /// Model file (.cranio) or a folder in the authors' format.
    #[arg(long)]
    pub model: PathBuf,
    /// The user's face mesh (any topology; it keeps its own).
    #[arg(long)]
    pub face: PathBuf,
    /// Change along FSTT mode 1, in σ (negative: thinner).
    #[arg(long, allow_hyphen_values = true)]
    pub fstt_sigma: f64,
    /// Output mesh.
    #[arg(long)]
    pub out: PathBuf,
    /// Landmarks on the face, matched by name to `--model-landmarks` (model skin).
    #[arg(long, requires = "model_landmarks")]
    pub landmarks: Option<PathBuf>,
    /// Landmarks on the model's mean skin (template frame).
    #[arg(long, requires = "landmarks")]
    pub model_landmarks: Option<PathBuf>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `cranio weight` (§6.3): fit the MLM to the face, then move the face by the model's skin
/// displacement for `c_fstt[0] += D`.
pub fn run_weight(args: &WeightArgs) -> Result<()> {
    if !args.fstt_sigma.is_finite() {
        bail!("--fstt-sigma: must be a number, got {}", args.fstt_sigma);
    }
    let model = CranioModel::load(&args.model)?;
    let face = cranio::io::read_mesh(&args.face)?;
    let initial = initial_alignment(args.landmarks.as_deref(), args.model_landmarks.as_deref())?;
    let options = fit_options(ModelPart::Skin, initial, &FitArgs::default())?;
    let fit = fit_scan(&model, &face, &args.face, &options, false, args.json)?;
    let (FitWeights::Multilinear { skull, fstt }, FitWeights::Multilinear { fstt: c_fstt, .. }) =
        (&fit.weights, &fit.coordinates)
    else {
        bail!("weight change needs the multilinear model");
    };
    let mlm = &model.multilinear;
    let mut c_new = c_fstt.clone();
    if c_new.is_empty() {
        bail!(
            "{}: the model has no FSTT coordinates",
            args.model.display()
        );
    }
    c_new[0] += args.fstt_sigma;
    // The fit's weights moved along FSTT coordinate 1: 0 σ is the fit itself.
    let step = mlm.fstt_step(0)?;
    let w_new: Vec<f64> = (fstt.iter().zip(&step))
        .map(|(w, d)| w + args.fstt_sigma * d)
        .collect();
    let moved = cranio::fit::transfer_weight_change(
        &model,
        skull,
        fstt,
        &w_new,
        &fit.scan_from_model,
        &face,
    )
    .with_context(|| format!("{}", args.face.display()))?;
    cranio::io::write_mesh(&args.out, &moved)?;
    let displacement: Vec<f64> = moved
        .positions
        .iter()
        .zip(&face.positions)
        .map(|(a, b)| a.distance(*b))
        .collect();
    let mean = displacement.iter().sum::<f64>() / displacement.len().max(1) as f64;
    let max = displacement.iter().copied().fold(0.0, f64::max);
    let mut summary = params_json(&fit);
    summary["c_fstt_new"] = json!(c_new);
    summary["w_fstt_new"] = json!(w_new);
    summary["displacement_mean"] = json!(mean);
    summary["displacement_max"] = json!(max);
    report::emit(args.json, &summary, || {
        println!(
            "{} → {}: FSTT mode 1 {:+.2} σ, displacement mean {:.3} / max {:.3} (scan units)",
            args.face.display(),
            args.out.display(),
            args.fstt_sigma,
            mean,
            max
        );
    });
    Ok(())
}
