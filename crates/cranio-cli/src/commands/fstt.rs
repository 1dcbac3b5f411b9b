//! `cranio fstt --skull S --skin K --out radii.txt [--raw-skull RS] [--no-optimize]`: FSTT radii
//! of a registered skull against its pair's skin (§4.2).

use crate::report;
use anyhow::{Context, Result};
use cranio::fstt::{estimate_radii, FsttOptions};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct FsttArgs {
    /// Registered skull (template topology).
    #[arg(long)]
    pub skull: PathBuf,
    /// The pair's skin surface (any topology).
    #[arg(long)]
    pub skin: PathBuf,
    /// Output radii text file (one per skull vertex, `nan` off the FSTT region).
    #[arg(long)]
    pub out: PathBuf,
    /// The raw extracted skull: radii are undefined (and filled) where the skull is > 2 mm from it.
    #[arg(long)]
    pub raw_skull: Option<PathBuf>,
    /// `skull_outer` mask file (vertex indices, one per line) instead of the computed region.
    #[arg(long)]
    pub outer_mask: Option<PathBuf>,
    /// Stop after the initial radii (min distance + harmonic fill).
    #[arg(long)]
    pub no_optimize: bool,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &FsttArgs) -> Result<()> {
    let start = Instant::now();
    let skull = cranio::io::read_mesh(&args.skull)?;
    let skin = cranio::io::read_mesh(&args.skin)?;
    let raw = args
        .raw_skull
        .as_deref()
        .map(cranio::io::read_mesh)
        .transpose()?;
    let mask = args
        .outer_mask
        .as_deref()
        .map(|p| cranio::io::dataset::read_mask_flags(p, skull.vertex_count()))
        .transpose()?;
    let options = FsttOptions {
        is_initial_only: args.no_optimize,
        ..Default::default()
    };
    let result = estimate_radii(&skull, &skin, raw.as_ref(), mask.as_deref(), &options)
        .with_context(|| format!("{}", args.skull.display()))?;
    let mut text = String::with_capacity(8 * result.radii.len());
    for r in &result.radii {
        if r.is_finite() {
            text.push_str(&format!("{r:.6}\n"));
        } else {
            text.push_str("nan\n");
        }
    }
    cranio::io::write_text_atomic(&args.out, &text)?;
    let region: Vec<f64> = result
        .radii
        .iter()
        .copied()
        .filter(|r| r.is_finite())
        .collect();
    let energies: Vec<_> = result
        .states
        .iter()
        .map(|s| {
            json!({"stage": s.stage, "lambda": s.lambda, "iteration": s.iteration,
                   "correspondences": s.correspondences, "energy_before": s.energy_before,
                   "energy": s.energy, "fit_rms_mm": s.fit_rms})
        })
        .collect();
    let mean = region.iter().sum::<f64>() / region.len().max(1) as f64;
    let summary = json!({
        "skull": args.skull.display().to_string(),
        "skin": args.skin.display().to_string(),
        "out": args.out.display().to_string(),
        "outer_vertices": result.is_outer.iter().filter(|&&b| b).count(),
        "radii": region.len(),
        "measured": result.is_measured.iter().filter(|&&b| b).count(),
        "mean_radius_mm": mean,
        "energies": energies,
        "seconds": start.elapsed().as_secs_f64(),
    });
    report::emit(args.json, &summary, || {
        for s in &result.states {
            eprintln!(
                "stage {} (λ = {}) round {}: {} correspondences, E {:.5} → {:.5}",
                s.stage, s.lambda, s.iteration, s.correspondences, s.energy_before, s.energy
            );
        }
        println!(
            "{}: {} radii (mean {mean:.2} mm), {} measured, {:.2} s",
            args.out.display(),
            region.len(),
            result.is_measured.iter().filter(|&&b| b).count(),
            start.elapsed().as_secs_f64()
        );
    });
    Ok(())
}
