//! `cranio dataset --ct-dir DIR --out DATASET [--template-skull F --template-skin F]
//! [--options CSV] [--qc-faces] [--jobs N] [--json]`: a folder of head CTs → a dataset folder
//! (DESIGN.md layout) with one pair per usable CT.
//!
//! Finds the CTs and picks one series per patient ([`cranio::archive`]), extracts skin and skull
//! with `cranio extract`'s code (per-CT thresholds and cuts from the options CSV), runs the
//! quality checks ([`cranio::archive::qc`]) and writes `DATASET/pairs/<id>/{skull,skin}.ply` and
//! `qc.json`, `DATASET/qc.csv` (one row per series found: `ok`, `failed` or `skipped`, reasons,
//! vertex counts, timings), `DATASET/dataset.json` (the `ok` pairs, `subject` = the patient, so
//! that folds never split one), `DATASET/skulls.png` (a contact sheet of every extracted skull,
//! failures on a red ground) and with `--qc-faces` `DATASET/faces.png` (skins are identifiable,
//! so they are drawn only when asked). A CT whose `qc.json` matches its files and options is not
//! extracted again.

use crate::commands::phantom::TemplatePairArgs;
use crate::report;
use anyhow::{bail, Context, Result};
use cranio::archive::qc::{self, Qc};
use cranio::archive::{discover, safe_id, select, Choice, Series};
use cranio::ct::{CutPlane, ExtractOptions, Side};
use cranio::render::{render, Image, RenderOptions, View};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct DatasetArgs {
    /// Folder of head CTs (NIfTI files and DICOM series, searched recursively).
    #[arg(long)]
    pub ct_dir: PathBuf,
    /// Dataset folder to write (created; a re-run reuses finished CTs).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub template: TemplatePairArgs,
    /// Per-CT options: CSV with header `id,path,skin_hu,bone_hu,cut_below,cut_above` (empty
    /// cells: the defaults; `path` relative to --ct-dir; cuts as `AXIS=MM`).
    #[arg(long)]
    pub options: Option<PathBuf>,
    /// Also write a contact sheet of the skins (faces are identifiable).
    #[arg(long)]
    pub qc_faces: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Per-CT option overrides (one CSV row).
#[derive(Clone, Debug, Default, PartialEq)]
struct Overrides {
    skin_hu: Option<f32>,
    bone_hu: Option<f32>,
    cut: Option<CutPlane>,
}

/// One CSV row: what it matches (id and/or path) and its overrides, with its line number.
struct OptionRow {
    line: usize,
    id: Option<String>,
    path: Option<String>,
    overrides: Overrides,
}

fn parse_axis_mm(file: &Path, line: usize, text: &str, removed: Side) -> Result<CutPlane> {
    let plane = || -> Option<CutPlane> {
        let (axis, mm) = text.split_once('=')?;
        let axis = match axis.trim().to_ascii_lowercase().as_str() {
            "x" => cranio::ct::WorldAxis::X,
            "y" => cranio::ct::WorldAxis::Y,
            "z" => cranio::ct::WorldAxis::Z,
            _ => return None,
        };
        let position_mm = mm.trim().parse::<f64>().ok().filter(|v| v.is_finite())?;
        Some(CutPlane {
            axis,
            position_mm,
            removed,
        })
    };
    plane().with_context(|| {
        format!(
            "{}:{line}: cut {text:?}: expected AXIS=MM (e.g. z=-60)",
            file.display()
        )
    })
}

/// Reads the options CSV (header required; columns in any order; `#` lines and blank lines
/// skipped).
fn read_options(file: &Path) -> Result<Vec<OptionRow>> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("{}: cannot read the options CSV", file.display()))?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((_, header)) = lines.next() else {
        bail!(
            "{}: empty options CSV (expected a header row)",
            file.display()
        );
    };
    let columns: Vec<String> = header
        .split(',')
        .map(|c| c.trim().to_ascii_lowercase())
        .collect();
    const KNOWN: [&str; 6] = ["id", "path", "skin_hu", "bone_hu", "cut_below", "cut_above"];
    for c in &columns {
        if !KNOWN.contains(&c.as_str()) {
            bail!(
                "{}:1: unknown column {c:?} (expected {})",
                file.display(),
                KNOWN.join(", ")
            );
        }
    }
    if !columns.iter().any(|c| c == "id" || c == "path") {
        bail!("{}:1: needs an id or a path column", file.display());
    }
    let mut rows = Vec::new();
    for (line, text) in lines {
        let cells: Vec<&str> = text.split(',').map(str::trim).collect();
        if cells.len() != columns.len() {
            bail!(
                "{}:{line}: {} cells, the header has {}",
                file.display(),
                cells.len(),
                columns.len()
            );
        }
        let mut row = OptionRow {
            line,
            id: None,
            path: None,
            overrides: Overrides::default(),
        };
        for (column, cell) in columns.iter().zip(cells) {
            if cell.is_empty() {
                continue;
            }
            let number = || -> Result<f32> {
                cell.parse::<f32>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .with_context(|| {
                        format!(
                            "{}:{line}: {column} {cell:?} is not a number",
                            file.display()
                        )
                    })
            };
            match column.as_str() {
                "id" => row.id = Some(cell.to_owned()),
                "path" => row.path = Some(cell.to_owned()),
                "skin_hu" => row.overrides.skin_hu = Some(number()?),
                "bone_hu" => row.overrides.bone_hu = Some(number()?),
                "cut_below" | "cut_above" => {
                    if row.overrides.cut.is_some() {
                        bail!(
                            "{}:{line}: both cut_below and cut_above given",
                            file.display()
                        );
                    }
                    let side = if column == "cut_below" {
                        Side::Below
                    } else {
                        Side::Above
                    };
                    row.overrides.cut = Some(parse_axis_mm(file, line, cell, side)?);
                }
                _ => unreachable!("columns were checked against KNOWN"),
            }
        }
        if row.id.is_none() && row.path.is_none() {
            bail!("{}:{line}: neither id nor path given", file.display());
        }
        rows.push(row);
    }
    Ok(rows)
}

/// One row of `qc.csv` (also each CT's `qc.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Row {
    id: String,
    /// The CT (NIfTI file or DICOM folder) relative to --ct-dir.
    source: String,
    patient: String,
    series: String,
    /// DICOM files of the series, or the NIfTI volume's third dimension.
    slices: usize,
    /// `ok`, `failed` or `skipped`.
    status: String,
    reasons: Vec<String>,
    skin_vertices: usize,
    skull_vertices: usize,
    skull_components: usize,
    calvaria: String,
    orientation: String,
    seconds_read: f64,
    seconds_extract: f64,
    seconds_qc: f64,
    /// The files' sizes and modification times and the options (a re-run reuses a match).
    key: String,
}

/// The re-run key of `series` with `options`.
fn ct_key(series: &Series, options: &ExtractOptions) -> String {
    let mut key = format!("v2 {options:?}");
    for f in series.files() {
        key.push(' ');
        key.push_str(&cranio::training::pairs::file_stamp(f));
    }
    key
}

fn relative(path: &Path, root: &Path) -> String {
    path.strip_prefix(root)
        .unwrap_or(path)
        .display()
        .to_string()
}

/// Extracts and checks one CT, writing `pairs/<id>/`; the row says what happened.
fn process(
    series: &Series,
    id: &str,
    options: &ExtractOptions,
    out: &Path,
    base: Row,
) -> (Row, Option<(cranio::mesh::TriMesh, cranio::mesh::TriMesh)>) {
    let dir = out.join("pairs").join(id);
    let mut row = base;
    let fail = |mut row: Row, reason: String| {
        // No meshes of an earlier run stay beside a failure.
        for name in ["skull.ply", "skin.ply"] {
            let _ = std::fs::remove_file(dir.join(name));
        }
        row.status = "failed".into();
        row.reasons = vec![reason];
        row
    };
    let started = Instant::now();
    let volume = match series.read() {
        Ok(v) => v,
        Err(e) => return (fail(row, e.to_string()), None),
    };
    row.seconds_read = started.elapsed().as_secs_f64();
    if row.slices == 0 {
        row.slices = volume.dims[2];
    }
    let started = Instant::now();
    let extraction = match cranio::ct::extract(&volume, options) {
        Ok(x) => x,
        Err(e) => {
            row.seconds_extract = started.elapsed().as_secs_f64();
            return (
                fail(row, format!("{}: extraction: {e}", series.path.display())),
                None,
            );
        }
    };
    row.seconds_extract = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let qc: Qc = qc::check(&extraction, &volume);
    row.seconds_qc = started.elapsed().as_secs_f64();
    row.skin_vertices = extraction.skin.vertex_count();
    row.skull_vertices = extraction.skull.vertex_count();
    row.skull_components = qc.skull_components;
    row.calvaria = qc.calvaria.name().into();
    row.orientation = qc.orientation_from.into();
    row.status = if qc.is_ok() { "ok" } else { "failed" }.into();
    row.reasons = qc.reasons.clone();
    let written = (|| -> Result<()> {
        std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
        cranio::io::write_mesh(&dir.join("skull.ply"), &extraction.skull)?;
        cranio::io::write_mesh(&dir.join("skin.ply"), &extraction.skin)?;
        let report = serde_json::json!({
            "extraction": serde_json::to_value(&extraction.report)?,
            "qc": serde_json::to_value(&qc)?,
        });
        cranio::io::write_text_atomic(
            &dir.join("report.json"),
            &serde_json::to_string_pretty(&report)?,
        )?;
        Ok(())
    })();
    if let Err(e) = written {
        return (fail(row, format!("{e:#}")), None);
    }
    (
        row,
        Some((
            qc::upright(&extraction.skull, qc.up),
            qc::upright(&extraction.skin, qc.up),
        )),
    )
}

/// Edge of one view of a contact-sheet tile (pixels).
const VIEW: u32 = 128;

/// A contact-sheet tile: `mesh` rendered front and right, on a red ground when its CT failed.
fn tile(mesh: &cranio::mesh::TriMesh, is_ok: bool) -> Image {
    render(
        mesh,
        &RenderOptions {
            view_size: VIEW,
            views: vec![View::Front, View::Right],
            background: if is_ok {
                [255, 255, 255]
            } else {
                [255, 200, 200]
            },
            ..RenderOptions::default()
        },
    )
}

/// The tiles side by side, about as many columns as rows.
fn contact_sheet(tiles: &[Image]) -> Image {
    let columns = (tiles.len() as f64).sqrt().ceil().max(1.0) as u32;
    let rows = (tiles.len() as u32).div_ceil(columns).max(1);
    let (tile_w, tile_h) = (2 * VIEW, VIEW);
    let width = columns * tile_w;
    let height = rows * tile_h;
    let mut sheet = Image {
        width,
        height,
        pixels: vec![[255, 255, 255]; (width * height) as usize],
    };
    for (t, image) in tiles.iter().enumerate() {
        let (x0, y0) = ((t as u32 % columns) * tile_w, (t as u32 / columns) * tile_h);
        for y in 0..image.height.min(tile_h) {
            for x in 0..image.width.min(tile_w) {
                sheet.pixels[((y0 + y) * width + x0 + x) as usize] = image.pixel(x, y);
            }
        }
    }
    sheet
}

fn csv_cell(text: &str) -> String {
    if text.contains([',', '"', '\n']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

fn write_qc_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut text = String::from(
        "id,source,patient,series,slices,status,reasons,skin_vertices,skull_vertices,\
         skull_components,calvaria,orientation,seconds_read,seconds_extract,seconds_qc\n",
    );
    for r in rows {
        let cells = [
            csv_cell(&r.id),
            csv_cell(&r.source),
            csv_cell(&r.patient),
            csv_cell(&r.series),
            r.slices.to_string(),
            r.status.clone(),
            csv_cell(&r.reasons.join("; ")),
            r.skin_vertices.to_string(),
            r.skull_vertices.to_string(),
            r.skull_components.to_string(),
            r.calvaria.clone(),
            r.orientation.clone(),
            format!("{:.3}", r.seconds_read),
            format!("{:.3}", r.seconds_extract),
            format!("{:.3}", r.seconds_qc),
        ];
        text.push_str(&cells.join(","));
        text.push('\n');
    }
    cranio::io::write_text_atomic(path, &text)?;
    Ok(())
}

pub fn run(args: &DatasetArgs) -> Result<()> {
    if !args.ct_dir.is_dir() {
        bail!("{}: --ct-dir is not a folder", args.ct_dir.display());
    }
    crate::commands::build::set_jobs(args.jobs)?;
    let option_rows = args.options.as_deref().map(read_options).transpose()?;
    let discovery = discover(&args.ct_dir)?;
    if discovery.series.is_empty() {
        bail!(
            "{}: no CT in the folder (no DICOM series and no .nii/.nii.gz file; {} other files)",
            args.ct_dir.display(),
            discovery.ignored_files
        );
    }
    if args.template.template_skull.is_none() {
        eprintln!(
            "warning: no --template-skull/--template-skin: the dataset uses the built-in \
             phantom template pair"
        );
    }
    let template = args.template.read()?;
    let choices = select(&discovery.series);

    // Ids: the patient (PatientID, or a NIfTI file's stem), made unique; chosen series first, so
    // that a patient's pair is named after the patient whatever else it had.
    let mut used = BTreeSet::new();
    let mut ids = vec![String::new(); discovery.series.len()];
    let order = (0..ids.len())
        .filter(|&i| choices[i] == Choice::Chosen)
        .chain((0..ids.len()).filter(|&i| choices[i] != Choice::Chosen));
    for i in order {
        let base = safe_id(&discovery.series[i].patient);
        let mut id = base.clone();
        let mut n = 2;
        while !used.insert(id.clone()) {
            id = format!("{base}-{n}");
            n += 1;
        }
        ids[i] = id;
    }
    // Options per CT.
    let mut per_ct: Vec<ExtractOptions> = vec![ExtractOptions::default(); ids.len()];
    if let (Some(rows), Some(file)) = (&option_rows, &args.options) {
        for row in rows {
            let matches: Vec<usize> = (0..ids.len())
                .filter(|&i| {
                    let s = &discovery.series[i];
                    row.id.as_deref().is_none_or(|id| id == ids[i])
                        && row.path.as_deref().is_none_or(|p| {
                            let given = args.ct_dir.join(p);
                            given == s.path || s.files().iter().any(|f| *f == given)
                        })
                })
                .collect();
            if matches.is_empty() {
                bail!(
                    "{}:{}: no CT under {} has id {:?} / path {:?}",
                    file.display(),
                    row.line,
                    args.ct_dir.display(),
                    row.id.as_deref().unwrap_or("-"),
                    row.path.as_deref().unwrap_or("-")
                );
            }
            for i in matches {
                let o = &mut per_ct[i];
                if let Some(v) = row.overrides.skin_hu {
                    o.skin_threshold = v;
                }
                if let Some(v) = row.overrides.bone_hu {
                    o.bone_threshold = v;
                }
                if row.overrides.cut.is_some() {
                    o.cut = row.overrides.cut;
                }
            }
        }
    }

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create the dataset folder", args.out.display()))?;
    let template_json = cranio::phantom::dataset::write_template(&args.out, &template)
        .with_context(|| format!("{}: writing the template", args.out.display()))?;

    let chosen: Vec<usize> = (0..ids.len())
        .filter(|&i| choices[i] == Choice::Chosen)
        .collect();
    let bar = indicatif::ProgressBar::new(chosen.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "dataset {bar:40} {pos}/{len} CTs {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let base_row = |i: usize| {
        let s = &discovery.series[i];
        Row {
            id: ids[i].clone(),
            source: relative(&s.path, &args.ct_dir),
            patient: s.patient.clone(),
            series: s.name(),
            slices: s.slices,
            status: String::new(),
            reasons: Vec::new(),
            skin_vertices: 0,
            skull_vertices: 0,
            skull_components: 0,
            calvaria: String::new(),
            orientation: String::new(),
            seconds_read: 0.0,
            seconds_extract: 0.0,
            seconds_qc: 0.0,
            key: ct_key(s, &per_ct[i]),
        }
    };
    // Tiles are rendered as each CT finishes: an archive's meshes are not all kept in memory.
    type Meshes = Option<(Image, Option<Image>)>;
    let tiles = |meshes: Option<(cranio::mesh::TriMesh, cranio::mesh::TriMesh)>, row: &Row| {
        meshes.map(|(skull, skin)| {
            let is_ok = row.status == "ok";
            (
                tile(&skull, is_ok),
                args.qc_faces.then(|| tile(&skin, is_ok)),
            )
        })
    };
    let processed: Vec<(usize, Row, Meshes, bool)> = chosen
        .par_iter()
        .map(|&i| {
            let base = base_row(i);
            let qc_json = args.out.join("pairs").join(&ids[i]).join("qc.json");
            let cached: Option<Row> = std::fs::read_to_string(&qc_json)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .filter(|r: &Row| r.key == base.key)
                .filter(|r| {
                    let dir = args.out.join("pairs").join(&ids[i]);
                    r.status != "ok"
                        || (dir.join("skull.ply").is_file() && dir.join("skin.ply").is_file())
                });
            let result = match cached {
                Some(row) => {
                    let dir = args.out.join("pairs").join(&ids[i]);
                    let meshes = (|| {
                        let skull = cranio::io::read_mesh(&dir.join("skull.ply")).ok()?;
                        let skin = cranio::io::read_mesh(&dir.join("skin.ply")).ok()?;
                        Some((skull, skin))
                    })();
                    let report: Option<serde_json::Value> =
                        std::fs::read_to_string(dir.join("report.json"))
                            .ok()
                            .and_then(|t| serde_json::from_str(&t).ok());
                    let up = report.and_then(|r| {
                        serde_json::from_value::<[f64; 3]>(r["qc"]["up"].clone()).ok()
                    });
                    let meshes = meshes
                        .map(|(skull, skin)| (qc::upright(&skull, up), qc::upright(&skin, up)));
                    let meshes = tiles(meshes, &row);
                    (i, row, meshes, true)
                }
                None => {
                    let (row, meshes) =
                        process(&discovery.series[i], &ids[i], &per_ct[i], &args.out, base);
                    let written = std::fs::create_dir_all(qc_json.parent().unwrap_or(&args.out))
                        .map_err(anyhow::Error::from)
                        .and_then(|()| {
                            cranio::io::write_text_atomic(
                                &qc_json,
                                &serde_json::to_string_pretty(&row)?,
                            )
                            .map_err(anyhow::Error::from)
                        });
                    if let Err(e) = written {
                        bar.suspend(|| eprintln!("warning: {}: {e:#}", qc_json.display()));
                    }
                    let meshes = tiles(meshes, &row);
                    (i, row, meshes, false)
                }
            };
            bar.inc(1);
            result
        })
        .collect();
    bar.finish_and_clear();

    let mut by_index: BTreeMap<usize, (Row, Meshes, bool)> = processed
        .into_iter()
        .map(|(i, row, meshes, cached)| (i, (row, meshes, cached)))
        .collect();
    let mut rows = Vec::new();
    let mut sheet_tiles = Vec::new();
    let mut reused = 0;
    for (i, choice) in choices.iter().enumerate() {
        if let Some((row, m, cached)) = by_index.remove(&i) {
            reused += usize::from(cached);
            if let Some(m) = m {
                sheet_tiles.push(m);
            }
            rows.push(row);
        } else if let Choice::Skipped(reason) = choice {
            let mut row = base_row(i);
            row.status = "skipped".into();
            row.reasons = vec![reason.clone()];
            rows.push(row);
        }
    }

    let pairs: Vec<serde_json::Value> = rows
        .iter()
        .filter(|r| r.status == "ok")
        .map(|r| {
            serde_json::json!({
                "id": r.id,
                "skull": format!("pairs/{}/skull.ply", r.id),
                "skin": format!("pairs/{}/skin.ply", r.id),
                "subject": safe_id(&r.patient),
                "has_calvaria": r.calvaria == "present",
            })
        })
        .collect();
    let ok = pairs.len();
    let dataset = serde_json::json!({
        "units": "mm",
        "template": template_json,
        "skulls": [],
        "heads": [],
        "pairs": pairs,
    });
    cranio::io::write_text_atomic(
        &args.out.join("dataset.json"),
        &serde_json::to_string_pretty(&dataset)?,
    )?;
    write_qc_csv(&args.out.join("qc.csv"), &rows)?;
    let skulls: Vec<Image> = sheet_tiles.iter().map(|(skull, _)| skull.clone()).collect();
    cranio::io::write_png(&args.out.join("skulls.png"), &contact_sheet(&skulls))?;
    if args.qc_faces {
        let skins: Vec<Image> = sheet_tiles
            .iter()
            .filter_map(|(_, skin)| skin.clone())
            .collect();
        cranio::io::write_png(&args.out.join("faces.png"), &contact_sheet(&skins))?;
    }
    let failed: Vec<&Row> = rows.iter().filter(|r| r.status == "failed").collect();
    let skipped = rows.iter().filter(|r| r.status == "skipped").count();
    let seconds = started.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "out": args.out.display().to_string(),
        "series_found": discovery.series.len(),
        "ignored_files": discovery.ignored_files,
        "ok": ok,
        "failed": failed.iter().map(|r| serde_json::json!({"id": r.id, "source": r.source, "reasons": r.reasons})).collect::<Vec<_>>(),
        "skipped": skipped,
        "reused": reused,
        "seconds": seconds,
    });
    report::emit(args.json, &summary, || {
        for r in &failed {
            eprintln!("failed: {} ({}): {}", r.id, r.source, r.reasons.join("; "));
        }
        println!(
            "{}: {} series found, {ok} pairs ok, {} failed, {skipped} skipped, {reused} reused; \
             qc.csv, skulls.png{} ({seconds:.1} s)",
            args.out.display(),
            discovery.series.len(),
            failed.len(),
            if args.qc_faces { ", faces.png" } else { "" },
        );
    });
    if ok == 0 {
        bail!(
            "{}: no CT passed the quality checks (see {})",
            args.ct_dir.display(),
            args.out.join("qc.csv").display()
        );
    }
    Ok(())
}
