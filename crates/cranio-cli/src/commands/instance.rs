//! `cranio instance --model M [--skull-sigma a,b,…] [--fstt-sigma c,d,…] [--w-skull F --w-fstt F]
//! --out DIR`: the model at given parameters (Eq. 5 of §5.2): `DIR/skin.ply`, `DIR/skull.ply`
//! (template faces) and `DIR/params.json` (`c_skull`, `c_fstt`, `w_skull`, `w_fstt`).
//!
//! σ coordinates map to weights through the model's design (`weights_skull` / `weights_fstt`,
//! DESIGN.md "Model parameters"); raw weight files are the authors' `.scalars` (one number per
//! line), truncated to the model's column count.

use crate::report;
use anyhow::{bail, Context, Result};
use cranio::model::CranioModel;
use cranio::{DVec3, TriMesh};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct InstanceArgs {
    /// Model: a `.cranio` file or a folder in the authors' published format.
    #[arg(long)]
    pub model: PathBuf,
    /// Skull coordinates in σ units, comma-separated (missing ones are 0).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "w_skull"
    )]
    pub skull_sigma: Vec<f64>,
    /// FSTT coordinates in σ units, comma-separated (missing ones are 0).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "w_fstt"
    )]
    pub fstt_sigma: Vec<f64>,
    /// Raw skull weights (`.scalars`: one number per line), truncated to the model's modes.
    #[arg(long, requires = "w_fstt")]
    pub w_skull: Option<PathBuf>,
    /// Raw FSTT weights (`.scalars`), truncated to the model's modes.
    #[arg(long, requires = "w_skull")]
    pub w_fstt: Option<PathBuf>,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The first `count` numbers of a `.scalars` file (whitespace-separated numbers; `#` starts a
/// comment line).
pub fn read_scalars(path: &Path, count: usize) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut values = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.starts_with('#') {
            continue;
        }
        for word in line.split_whitespace() {
            let value: f64 = word
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .with_context(|| {
                    format!(
                        "{}: line {}: not a finite number: {word:?}",
                        path.display(),
                        i + 1
                    )
                })?;
            values.push(value);
        }
    }
    if values.len() < count {
        bail!(
            "{}: {} weights, the model needs {count}",
            path.display(),
            values.len()
        );
    }
    values.truncate(count);
    Ok(values)
}

/// `count` vertices from `x[3·start..]`.
fn vertices(x: &[f32], start: usize, count: usize) -> Vec<DVec3> {
    x[3 * start..3 * (start + count)]
        .chunks_exact(3)
        .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()))
        .collect()
}

fn check_sigmas(flag: &str, values: &[f64]) -> Result<()> {
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        bail!("{flag}: not a finite number: {v}");
    }
    Ok(())
}

pub fn run(args: &InstanceArgs) -> Result<()> {
    check_sigmas("--skull-sigma", &args.skull_sigma)?;
    check_sigmas("--fstt-sigma", &args.fstt_sigma)?;
    let start = Instant::now();
    let model = CranioModel::load(&args.model)?;
    let ml = &model.multilinear;
    let (w_skull, w_fstt) = match (&args.w_skull, &args.w_fstt) {
        (Some(skull), Some(fstt)) => (
            read_scalars(skull, ml.r_skull)?,
            read_scalars(fstt, ml.r_fstt)?,
        ),
        _ => (
            ml.weights_skull(&args.skull_sigma)
                .context("--skull-sigma")?,
            ml.weights_fstt(&args.fstt_sigma).context("--fstt-sigma")?,
        ),
    };
    let x = ml.evaluate(&w_skull, &w_fstt);
    let skin = TriMesh::new(vertices(&x, 0, ml.n_skin), model.skin_faces.clone());
    let skull = TriMesh::new(
        vertices(&x, ml.n_skin, ml.n_skull),
        model.skull_faces.clone(),
    );
    let (skin_path, skull_path, params_path) = (
        args.out.join("skin.ply"),
        args.out.join("skull.ply"),
        args.out.join("params.json"),
    );
    let folder = cranio::io::OutputFolder::create(&args.out)?;
    cranio::io::write_meshes(&folder, &[("skin.ply", &skin), ("skull.ply", &skull)])?;
    let params = json!({
        "model": args.model.display().to_string(),
        "c_skull": ml.coordinates_skull(&w_skull),
        "c_fstt": ml.coordinates_fstt(&w_fstt),
        "w_skull": w_skull,
        "w_fstt": w_fstt,
    });
    let text = serde_json::to_string_pretty(&params)? + "\n";
    cranio::io::write_text_atomic(&folder.path("params.json"), &text)?;
    folder.commit()?;
    let seconds = start.elapsed().as_secs_f64();
    let summary = json!({
        "model": args.model.display().to_string(),
        "skin": skin_path.display().to_string(),
        "skull": skull_path.display().to_string(),
        "params": params_path.display().to_string(),
        "skin_vertices": ml.n_skin,
        "skull_vertices": ml.n_skull,
        "r_skull": ml.r_skull,
        "r_fstt": ml.r_fstt,
        "c_skull": params["c_skull"],
        "c_fstt": params["c_fstt"],
        "w_skull": params["w_skull"],
        "w_fstt": params["w_fstt"],
        "seconds": seconds,
    });
    report::emit(args.json, &summary, || {
        println!(
            "{}: skin {} vertices, skull {} vertices ({} × {} modes, {:.2} s)",
            args.out.display(),
            ml.n_skin,
            ml.n_skull,
            ml.r_skull,
            ml.r_fstt,
            seconds
        );
    });
    Ok(())
}
