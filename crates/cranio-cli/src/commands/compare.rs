//! `cranio compare --reference R --estimate E [--mask M] [--out DIR]`: distance from each estimate
//! vertex to the reference surface (RMS, mean, 95th percentile, max) on an optional mask of estimate
//! vertices; with `--out`, `DIR/report.json`, `DIR/distance.ply` (the estimate coloured blue = 0 mm
//! → red ≥ `--max-color` mm) and `DIR/distance.png` (its front and side views).

use crate::report;
use anyhow::{bail, Result};
use cranio::eval::{distance_colors, surface_distances, DistanceStats};
use cranio::mesh::TriMesh;
use cranio::render::{render, RenderOptions};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// The reference surface (e.g. the skull extracted from CT); any topology.
    #[arg(long)]
    pub reference: PathBuf,
    /// The estimate (e.g. a reconstructed skull); its vertices are measured.
    #[arg(long)]
    pub estimate: PathBuf,
    /// Mask file: indices of the estimate's vertices to summarise (e.g. the template's
    /// `skull_eval.txt` for an estimate in template topology).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Output folder for report.json, distance.ply and distance.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Distance shown in full red, mm.
    #[arg(long, default_value_t = 3.0)]
    pub max_color: f64,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Bounding-box diagonals further apart than this factor suggest different units.
const UNIT_MISMATCH_RATIO: f64 = 10.0;

/// Warns in one line when the estimate's bounding-box diagonal is more than
/// [`UNIT_MISMATCH_RATIO`] times larger or smaller than the reference's (a scan in metres
/// against one in mm): the distances are still measured as given.
fn warn_on_unit_mismatch(args: &CompareArgs, reference: &TriMesh, estimate: &TriMesh) {
    let diagonal = |mesh: &TriMesh| {
        let b = mesh.bounding_box();
        (b.max - b.min).length()
    };
    let ratio = diagonal(estimate) / diagonal(reference);
    if !(1.0 / UNIT_MISMATCH_RATIO..=UNIT_MISMATCH_RATIO).contains(&ratio) {
        eprintln!(
            "warning: {} is {ratio:.3e} times the size of {} (bounding-box diagonal): are both \
             in mm? Distances are measured as given",
            args.estimate.display(),
            args.reference.display()
        );
    }
}

pub fn run(args: &CompareArgs) -> Result<()> {
    if !(args.max_color.is_finite() && args.max_color > 0.0) {
        bail!(
            "--max-color: must be a positive number of mm, got {}",
            args.max_color
        );
    }
    let reference = cranio::io::read_mesh(&args.reference)?;
    if reference.positions.is_empty() {
        bail!(
            "{}: the reference has no vertices",
            args.reference.display()
        );
    }
    let mut estimate = cranio::io::read_mesh(&args.estimate)?;
    warn_on_unit_mismatch(args, &reference, &estimate);
    let mask = match &args.mask {
        Some(path) => Some(cranio::io::dataset::read_mask_flags(
            path,
            estimate.vertex_count(),
        )?),
        None => None,
    };
    let distances = surface_distances(&reference, &estimate.positions);
    let Some(stats) = DistanceStats::from_distances(&distances, mask.as_deref()) else {
        bail!(
            "{}: no estimate vertex to measure (empty estimate or empty mask)",
            args.mask.as_ref().unwrap_or(&args.estimate).display()
        );
    };
    let summary = json!({
        "reference": args.reference.display().to_string(),
        "estimate": args.estimate.display().to_string(),
        "mask": args.mask.as_ref().map(|p| p.display().to_string()),
        "vertices": stats.count,
        "rms_mm": stats.rms,
        "mean_mm": stats.mean,
        "p95_mm": stats.p95,
        "max_mm": stats.max,
    });
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("{}: cannot create the folder: {e}", dir.display()))?;
        let mut colors = distance_colors(&distances, args.max_color);
        if let Some(mask) = &mask {
            // Vertices outside the mask are drawn light grey.
            colors
                .iter_mut()
                .zip(mask)
                .filter(|(_, &inside)| !inside)
                .for_each(|(c, _)| *c = [200, 200, 200]);
        }
        estimate.colors = Some(colors);
        cranio::io::write_text_atomic(
            &dir.join("report.json"),
            &format!("{}\n", serde_json::to_string_pretty(&summary)?),
        )?;
        cranio::io::write_mesh(&dir.join("distance.ply"), &estimate)?;
        let image = render(&estimate, &RenderOptions::default());
        cranio::io::write_png(&dir.join("distance.png"), &image)?;
    }
    report::emit(args.json, &summary, || {
        println!(
            "{} vs {}: {} vertices, RMS {:.3} mm, mean {:.3} mm, p95 {:.3} mm, max {:.3} mm",
            args.estimate.display(),
            args.reference.display(),
            stats.count,
            stats.rms,
            stats.mean,
            stats.p95,
            stats.max
        );
    });
    Ok(())
}
