//! The uncertainty outputs of `skull-from-face` and `face-from-skull` (issue #32): the per-vertex
//! standard deviation along the normal of the fit's Laplace posterior
//! ([`cranio::fit::Posterior`]), written as the float vertex property `sigma_mm` and as colours
//! (blue 0 → red ≥ 3 mm, the colour map of the distance renderings) in `skull.ply` /
//! `skin.ply`, a picture of the estimate (`uncertainty.png`), a summary for `params.json`
//! (mean, p95, per template mask) and posterior draws of the estimate.
//!
//! The σ are in the scan's frame: the model-frame σ times the fitted similarity's scale (mm
//! for a scan in mm). The model files of this version carry no calibrated residual variance,
//! so σ is the posterior alone and the summary says so (`"calibrated": false`).

use anyhow::{Context, Result};
use cranio::eval::distance_colors;
use cranio::fit::Fit;
use cranio::io::OutputFolder;
use cranio::io::WriteOptions;
use cranio::mesh::TriMesh;
use cranio::model::CranioModel;
use cranio::render::{render, RenderOptions};
use serde_json::{json, Value};

/// σ at which the colour map saturates (red), mm.
const COLOR_MAX_MM: f64 = 3.0;

/// Which surface of the model a fit estimates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Estimate {
    /// Skull from face.
    Skull,
    /// Face from skull.
    Skin,
}

impl Estimate {
    fn name(self) -> &'static str {
        match self {
            Estimate::Skull => "skull",
            Estimate::Skin => "skin",
        }
    }
}

/// Per-vertex σ of a fit's skin and skull in the scan's frame.
pub struct Sigmas {
    pub skin: Vec<f64>,
    pub skull: Vec<f64>,
    /// Robust residual scale of the pairs, scan frame.
    pub noise: f64,
}

/// The σ of `fit` (which must have been run with `FitOptions::posterior`).
pub fn sigmas(fit: &Fit) -> Result<Sigmas> {
    let posterior = fit
        .posterior
        .as_ref()
        .context("the fit has no posterior (internal: FitOptions::posterior off)")?;
    let scale = fit.scan_from_model.scale;
    let map = |v: &[f64]| v.iter().map(|s| scale * s).collect::<Vec<_>>();
    Ok(Sigmas {
        skin: map(&posterior.skin_sigma_mm),
        skull: map(&posterior.skull_sigma_mm),
        noise: scale * posterior.noise_sigma_mm,
    })
}

/// `mesh` with the σ colours.
fn coloured(mesh: &TriMesh, sigma: &[f64]) -> TriMesh {
    let mut out = mesh.clone();
    out.colors = Some(distance_colors(sigma, COLOR_MAX_MM));
    out
}

/// Writes `name` into `folder` as PLY with the σ colours and the `sigma_mm` property.
pub fn write_sigma_mesh(
    folder: &OutputFolder,
    name: &str,
    mesh: &TriMesh,
    sigma: &[f64],
) -> Result<()> {
    let mesh = coloured(mesh, sigma);
    cranio::io::write_atomic(&folder.path(name), |w| {
        cranio::io::ply::write_with_scalars(
            w,
            &mesh,
            &WriteOptions::default(),
            &[("sigma_mm", sigma)],
        )
    })
    .with_context(|| format!("{}", folder.target().join(name).display()))?;
    Ok(())
}

/// `skull.ply` and `skin.ply` with σ (and a one-line warning that it is not calibrated), and
/// `uncertainty.png` of the estimate; without `sigmas` the plain meshes.
pub fn write_outputs(
    folder: &OutputFolder,
    fit: &Fit,
    sigmas: Option<&Sigmas>,
    estimate: Estimate,
) -> Result<()> {
    let Some(sigmas) = sigmas else {
        cranio::io::write_meshes(
            folder,
            &[("skull.ply", &fit.skull), ("skin.ply", &fit.skin)],
        )?;
        return Ok(());
    };
    eprintln!("warning: {}", cranio::fit::UNCALIBRATED_WARNING);
    write_sigma_mesh(folder, "skull.ply", &fit.skull, &sigmas.skull)?;
    write_sigma_mesh(folder, "skin.ply", &fit.skin, &sigmas.skin)?;
    let (mesh, sigma) = match estimate {
        Estimate::Skull => (&fit.skull, &sigmas.skull),
        Estimate::Skin => (&fit.skin, &sigmas.skin),
    };
    let image = render(&coloured(mesh, sigma), &RenderOptions::default());
    cranio::io::write_png(&folder.path("uncertainty.png"), &image)?;
    Ok(())
}

/// Mean and 95th percentile (nearest rank) of `values`.
fn mean_p95(values: &[f64]) -> Value {
    if values.is_empty() {
        return Value::Null;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = ((0.95 * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    json!({
        "mean": values.iter().sum::<f64>() / values.len() as f64,
        "p95": sorted[rank - 1],
    })
}

/// `params.json`'s `"uncertainty"`: σ of the estimate (mean, p95, per mask of its part), the
/// noise scale, and whether a calibrated residual variance is included.
pub fn summary_json(model: &CranioModel, fit: &Fit, sigmas: &Sigmas, estimate: Estimate) -> Value {
    let sigma = match estimate {
        Estimate::Skull => &sigmas.skull,
        Estimate::Skin => &sigmas.skin,
    };
    let prefix = format!("{}_", estimate.name());
    let regions: serde_json::Map<String, Value> = model
        .masks
        .iter()
        .filter(|(name, _)| name.starts_with(&prefix))
        .map(|(name, vertices)| {
            let values: Vec<f64> = vertices
                .iter()
                .filter_map(|&v| sigma.get(v as usize).copied())
                .collect();
            (name.clone(), mean_p95(&values))
        })
        .collect();
    let mut value = json!({
        "estimate": estimate.name(),
        "sigma_mm": mean_p95(sigma),
        "regions": regions,
        "noise_sigma_mm": sigmas.noise,
        "calibrated": false,
        "note": "posterior only: the model has no calibrated residual variance, so σ is the \
                 fit's Laplace posterior alone and understates the error the model cannot express",
    });
    if let Some(posterior) = &fit.posterior {
        value["pairs"] = json!(posterior.pairs);
        value["fstt_from_prior"] = json!(posterior.is_fstt_prior);
        value["seconds"] = json!(posterior.seconds);
    }
    value
}

/// `count` posterior draws of the estimated surface in the scan's frame (seed `seed`); none
/// (and no posterior needed) for `count` 0.
pub fn samples(
    model: &CranioModel,
    fit: &Fit,
    estimate: Estimate,
    count: usize,
    seed: u64,
) -> Result<Vec<TriMesh>> {
    if count == 0 {
        return Ok(Vec::new());
    }
    let n_skin = model.multilinear.n_skin;
    let draws = fit.posterior_draws(model, count, seed)?;
    Ok(draws
        .into_iter()
        .map(|mut points| match estimate {
            Estimate::Skull => TriMesh::new(points.split_off(n_skin), model.skull_faces.clone()),
            Estimate::Skin => {
                points.truncate(n_skin);
                TriMesh::new(points, model.skin_faces.clone())
            }
        })
        .collect())
}
