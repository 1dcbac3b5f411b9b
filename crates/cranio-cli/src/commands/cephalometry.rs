//! `cranio cephalometry --reconstruction DIR | --skull MESH [--skin MESH]` with the template's
//! landmarks from `--model`, `--template-skull [--template-skin]` (placed by the rules of
//! `cranio::cephalometry::rules`) or `--landmarks FILE` (an edited `cephalometry.json`, the
//! project's landmark JSON or Slicer markups, on the template): writes `cephalometry.json`,
//! `cephalometry.png` and `cephalometry.mrk.json` (the positions as Slicer markups).
//!
//! Lengths are in mm: a reconstruction's `params.json` gives the scan's unit (the scale of
//! `scan_from_model`); a `--skull` mesh is in mm unless `--mm-per-unit` says otherwise. Every σ
//! is `null`: posterior samples (issue #32) do not exist yet.

use crate::report;
use anyhow::{bail, Context, Result};
use cranio::cephalometry::figure::{lateral_figure, FigureOptions};
use cranio::cephalometry::{measure, place_landmarks, LandmarkSet, Location, Measurements};
use cranio::io::cephalometry::{landmark_json, read_cephalometric_landmarks, write_slicer_markups};
use cranio::io::OutputFolder;
use cranio::mesh::TriMesh;
use cranio::model::CranioModel;
use cranio::DVec3;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// What every σ field says until posterior samples exist.
pub const SIGMA_NOTE: &str = "sigma is null: it is to come from posterior samples of the \
     reconstruction (uncertainty, issue #32), which cranio does not produce yet";

#[derive(clap::Args, Debug)]
pub struct CephalometryArgs {
    /// A reconstruction folder (skull.ply, skin.ply, params.json of `skull-from-face`).
    #[arg(long, conflicts_with = "skull")]
    pub reconstruction: Option<PathBuf>,
    /// A skull mesh in the template's topology (instead of --reconstruction).
    #[arg(long)]
    pub skull: Option<PathBuf>,
    /// The skin mesh in the template's topology that goes with --skull.
    #[arg(long, requires = "skull")]
    pub skin: Option<PathBuf>,
    /// The --skull mesh's length unit in mm (1000 for metres).
    #[arg(long, requires = "skull", default_value_t = 1.0)]
    pub mm_per_unit: f64,
    /// Model whose mean skull and skin are the template (landmarks by the rules).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Template skull (mm, +y up, +z anterior; landmarks by the rules).
    #[arg(long, conflicts_with = "model")]
    pub template_skull: Option<PathBuf>,
    /// Template skin that goes with --template-skull.
    #[arg(long, requires = "template_skull")]
    pub template_skin: Option<PathBuf>,
    /// The template's landmarks (edited cephalometry.json, landmark JSON or .mrk.json) instead
    /// of the rules.
    #[arg(long)]
    pub landmarks: Option<PathBuf>,
    /// Output folder (default: the reconstruction folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The template pair (mean meshes of a model or given meshes), skin optional.
pub struct Template {
    pub skull: TriMesh,
    pub skin: Option<TriMesh>,
}

impl Template {
    /// The model's mean skull and skin (the template topology).
    pub fn of_model(model: &CranioModel) -> Template {
        let ml = &model.multilinear;
        let vertices = |start: usize, count: usize| -> Vec<DVec3> {
            ml.mean[3 * start..3 * (start + count)]
                .chunks_exact(3)
                .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                .collect()
        };
        Template {
            skin: Some(TriMesh::new(
                vertices(0, ml.n_skin),
                model.skin_faces.clone(),
            )),
            skull: TriMesh::new(vertices(ml.n_skin, ml.n_skull), model.skull_faces.clone()),
        }
    }
}

/// The template's landmark set: from `landmarks` (a file) if given, else by the rules on the
/// template; the rules' missing landmarks are warned about on stderr.
pub fn template_landmarks(
    template: Option<&Template>,
    landmarks: Option<&Path>,
    quiet: bool,
) -> Result<LandmarkSet> {
    if let Some(path) = landmarks {
        let entries = read_cephalometric_landmarks(path)?;
        let needs_template = entries.iter().any(|e| e.location.is_none());
        return match template {
            Some(t) => LandmarkSet::from_entries(entries, &t.skull, t.skin.as_ref())
                .with_context(|| path.display().to_string()),
            None if needs_template => bail!(
                "{}: position-only landmarks need the template (--model or --template-skull)",
                path.display()
            ),
            None => LandmarkSet::from_entries(entries, &TriMesh::default(), None)
                .with_context(|| path.display().to_string()),
        };
    }
    let Some(t) = template else {
        bail!("give the template's landmarks: --model, --template-skull or --landmarks");
    };
    let placement = place_landmarks(&t.skull, t.skin.as_ref());
    if !quiet {
        for (name, reason) in &placement.missing {
            eprintln!("warning: landmark {name:?} not placed: {reason}");
        }
    }
    Ok(placement.landmarks)
}

/// Measures `skull` / `skin` (template topology) with `set` and writes the three files into
/// `folder` (not committed); returns the `cephalometry.json` value.
pub fn write_cephalometry(
    folder: &OutputFolder,
    set: &LandmarkSet,
    skull: &TriMesh,
    skin: Option<&TriMesh>,
    mm_per_unit: f64,
) -> Result<(Value, Measurements)> {
    let located = set.positions(skull, skin, true)?;
    let measurements = measure(&located, mm_per_unit);
    let landmarks: Vec<Value> = located
        .iter()
        .filter_map(|l| {
            let definition = set.get(&l.name)?;
            Some(landmark_json(
                &l.name,
                l.surface,
                &definition.location,
                l.position,
            ))
        })
        .collect();
    let items: Vec<Value> = measurements
        .items
        .iter()
        .map(|m| json!({"name": m.name, "value": m.value, "sigma": m.sigma, "units": m.units}))
        .collect();
    let plane = measurements.plane.map(|(point, normal)| {
        json!({"point": [point.x, point.y, point.z], "normal": [normal.x, normal.y, normal.z]})
    });
    let combined: Vec<&str> = set
        .landmarks
        .iter()
        .filter(|l| matches!(l.location, Location::Combination(_)))
        .map(|l| l.name.as_str())
        .collect();
    let value = json!({
        "landmarks": landmarks,
        "measurements": items,
        "skeletal_class": measurements.skeletal_class.map(|c| c.name()),
        "midsagittal_plane": plane,
        "mm_per_unit": mm_per_unit,
        "combined_landmarks": combined,
        "sigma_note": SIGMA_NOTE,
    });
    cranio::io::write_text_atomic(
        &folder.path("cephalometry.json"),
        &format!("{}\n", serde_json::to_string_pretty(&value)?),
    )?;
    write_slicer_markups(&folder.path("cephalometry.mrk.json"), &located)?;
    if let Some(image) = lateral_figure(skull, &located, &measurements, &FigureOptions::default()) {
        cranio::io::write_png(&folder.path("cephalometry.png"), &image)?;
    }
    Ok((value, measurements))
}

/// `1 / scale` of `params.json`'s `scan_from_model` (the scan's unit in mm).
fn mm_per_unit_of(params: &Path) -> Result<f64> {
    let text = std::fs::read_to_string(params)
        .with_context(|| format!("{}: cannot read", params.display()))?;
    let value: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", params.display()))?;
    let scale = value["scan_from_model"]["scale"]
        .as_f64()
        .filter(|s| s.is_finite() && *s > 0.0)
        .with_context(|| format!("{}: no positive scan_from_model.scale", params.display()))?;
    Ok(1.0 / scale)
}

pub fn run(args: &CephalometryArgs) -> Result<()> {
    if !(args.mm_per_unit.is_finite() && args.mm_per_unit > 0.0) {
        bail!(
            "--mm-per-unit: must be a positive number, got {}",
            args.mm_per_unit
        );
    }
    let (skull_path, skin_path, mm_per_unit, out) = match (&args.reconstruction, &args.skull) {
        (Some(dir), _) => {
            let skin = dir.join("skin.ply");
            (
                dir.join("skull.ply"),
                skin.exists().then_some(skin),
                mm_per_unit_of(&dir.join("params.json"))?,
                args.out.clone().unwrap_or_else(|| dir.clone()),
            )
        }
        (None, Some(skull)) => (
            skull.clone(),
            args.skin.clone(),
            args.mm_per_unit,
            args.out
                .clone()
                .context("--out: needed with --skull (where to write cephalometry.json)")?,
        ),
        (None, None) => bail!("give --reconstruction DIR or --skull MESH"),
    };
    let template = match (&args.model, &args.template_skull) {
        (Some(model), _) => Some(Template::of_model(&CranioModel::load(model)?)),
        (None, Some(skull)) => Some(Template {
            skull: cranio::io::read_mesh(skull)?,
            skin: args
                .template_skin
                .as_deref()
                .map(cranio::io::read_mesh)
                .transpose()?,
        }),
        (None, None) => None,
    };
    let skull = cranio::io::read_mesh(&skull_path)?;
    let skin = skin_path
        .as_deref()
        .map(cranio::io::read_mesh)
        .transpose()?;
    if let Some(t) = &template {
        check_topology(&skull_path, &skull, &t.skull)?;
        if let (Some(path), Some(skin), Some(t_skin)) = (&skin_path, &skin, &t.skin) {
            check_topology(path, skin, t_skin)?;
        }
    }
    let set = template_landmarks(template.as_ref(), args.landmarks.as_deref(), args.json)?;
    let folder = OutputFolder::create(&out)?;
    let (value, measurements) =
        write_cephalometry(&folder, &set, &skull, skin.as_ref(), mm_per_unit)
            .with_context(|| skull_path.display().to_string())?;
    folder.commit()?;
    report::emit(args.json, &value, || {
        println!(
            "{} → {}: cephalometry.json, cephalometry.png, cephalometry.mrk.json",
            skull_path.display(),
            out.display()
        );
        print_table(&measurements);
    });
    Ok(())
}

/// Prints the measurements, one a line.
pub fn print_table(measurements: &Measurements) {
    for m in &measurements.items {
        match m.value {
            Some(v) => println!("  {:<12} {v:8.2} {}", m.name, m.units),
            None => println!("  {:<12}        – (a landmark is missing)", m.name),
        }
    }
    if let Some(class) = measurements.skeletal_class {
        println!("  skeletal class {} (by ANB)", class.name());
    }
    println!("  σ: not yet (no posterior samples, issue #32)");
}

/// The estimate must have the template's vertex and face counts.
fn check_topology(path: &Path, mesh: &TriMesh, template: &TriMesh) -> Result<()> {
    if mesh.vertex_count() != template.vertex_count() || mesh.face_count() != template.face_count()
    {
        bail!(
            "{}: not in the template's topology ({} vertices, {} faces; the template has {} and {})",
            path.display(),
            mesh.vertex_count(),
            mesh.face_count(),
            template.vertex_count(),
            template.face_count()
        );
    }
    Ok(())
}
