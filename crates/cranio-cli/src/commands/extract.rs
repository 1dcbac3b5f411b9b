//! `cranio extract --ct PATH --out DIR`: a head CT (NIfTI file or DICOM folder) → `DIR/skin.ply`,
//! `DIR/skull.ply` and `DIR/report.json` (§3; see `cranio::ct`).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use cranio::ct::{extract_with_progress, Cut, CutPlane, ExtractOptions, Side, Stage, WorldAxis};
use serde_json::json;

use crate::report;

#[derive(clap::Args, Debug)]
pub struct ExtractArgs {
    /// The CT: a .nii / .nii.gz file or a folder holding one DICOM series.
    #[arg(long)]
    pub ct: PathBuf,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Skin iso-value in the volume's units (HU for calibrated CT; e.g. 500 for raw headsq).
    #[arg(long, default_value_t = -300.0, allow_negative_numbers = true)]
    pub skin_hu: f32,
    /// Bone iso-value in the volume's units (e.g. 1150 for raw headsq).
    #[arg(long, default_value_t = 300.0, allow_negative_numbers = true)]
    pub bone_hu: f32,
    /// Keep only world z in [Z0, Z1] mm, written `Z0:Z1` (e.g. `--crop=-80:120`).
    #[arg(long, value_name = "Z0:Z1", allow_hyphen_values = true)]
    pub crop: Option<String>,
    /// Remove bone below this world z (mm) instead of the automatic cut (same as
    /// `--cut-below z=MM`).
    #[arg(long, value_name = "MM", allow_negative_numbers = true, conflicts_with_all = ["cut_below", "cut_above"])]
    pub cut_z: Option<f64>,
    /// Remove bone whose world coordinate along AXIS (x, y or z) is below MM, instead of the
    /// automatic cut (e.g. `--cut-below z=-60`).
    #[arg(
        long,
        value_name = "AXIS=MM",
        allow_hyphen_values = true,
        conflicts_with = "cut_above"
    )]
    pub cut_below: Option<String>,
    /// Remove bone whose world coordinate along AXIS is above MM (e.g. `--cut-above z=120` for a
    /// volume stored upside down).
    #[arg(long, value_name = "AXIS=MM", allow_hyphen_values = true)]
    pub cut_above: Option<String>,
    /// Skull: only the outer surface (fill the intracranial cavity too).
    #[arg(long)]
    pub outer_only: bool,
    /// Taubin smoothing iterations on both meshes.
    #[arg(long, default_value_t = 0)]
    pub smooth: usize,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Parses `Z0:Z1` (mm, finite, Z0 ≠ Z1).
fn parse_crop(text: &str) -> Result<(f64, f64)> {
    let Some((a, b)) = text.split_once(':') else {
        bail!("--crop {text:?}: expected Z0:Z1 (world z in mm)");
    };
    let parse = |s: &str| -> Result<f64> {
        s.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .with_context(|| format!("--crop {text:?}: {s:?} is not a number"))
    };
    let (z0, z1) = (parse(a)?, parse(b)?);
    if z0 == z1 {
        bail!("--crop {text:?}: the range is empty");
    }
    Ok((z0, z1))
}

/// Parses `AXIS=MM` (axis x, y or z; MM finite) into the plane removing `removed` of it.
fn parse_cut_plane(flag: &str, text: &str, removed: Side) -> Result<CutPlane> {
    let Some((axis, mm)) = text.split_once('=') else {
        bail!("{flag} {text:?}: expected AXIS=MM (e.g. z=-60)");
    };
    let axis = match axis.trim().to_ascii_lowercase().as_str() {
        "x" => WorldAxis::X,
        "y" => WorldAxis::Y,
        "z" => WorldAxis::Z,
        other => bail!("{flag} {text:?}: axis {other:?} is not x, y or z"),
    };
    let position_mm = mm
        .trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .with_context(|| format!("{flag} {text:?}: {mm:?} is not a number"))?;
    Ok(CutPlane {
        axis,
        position_mm,
        removed,
    })
}

/// The cut the arguments ask for (`None`: automatic).
fn cut_plane(args: &ExtractArgs) -> Result<Option<CutPlane>> {
    if let Some(z) = args.cut_z {
        return Ok(Some(CutPlane::below_z(z)));
    }
    if let Some(text) = &args.cut_below {
        return parse_cut_plane("--cut-below", text, Side::Below).map(Some);
    }
    if let Some(text) = &args.cut_above {
        return parse_cut_plane("--cut-above", text, Side::Above).map(Some);
    }
    Ok(None)
}

/// One line describing the cut used.
fn describe_cut(cut: &Cut) -> String {
    let Some(plane) = cut.plane else {
        return if cut.is_automatic {
            "no cut (no spine found leaving the field of view)".to_string()
        } else {
            "no cut".to_string()
        };
    };
    let side = match plane.removed {
        Side::Below => "below",
        Side::Above => "above",
    };
    let mut text = format!(
        "cut {side} {} = {:.1} mm",
        plane.axis.name(),
        plane.position_mm
    );
    if let Some(spine) = cut.spine {
        let sign = if spine.inferior_index_sign > 0 {
            '+'
        } else {
            '−'
        };
        text += &format!(
            " (automatic: spine towards {sign}voxel axis {}, {} the header; column above the plane: \
             {} voxels in {} slices)",
            spine.voxel_axis,
            if spine.is_header_inferior { "as in" } else { "against" },
            cut.column_voxels_removed,
            cut.column_slices
        );
    }
    text
}

fn stage_message(stage: Stage) -> &'static str {
    match stage {
        Stage::SkinMask => "skin: threshold, outside air, table",
        Stage::SkinSurface => "skin: marching cubes",
        Stage::SkullMask => "skull: threshold, cut, cavities",
        Stage::SkullSurface => "skull: marching cubes",
    }
}

pub fn run(args: &ExtractArgs) -> Result<()> {
    let crop_z = args.crop.as_deref().map(parse_crop).transpose()?;
    let options = ExtractOptions {
        skin_threshold: args.skin_hu,
        bone_threshold: args.bone_hu,
        crop_z,
        cut: cut_plane(args)?,
        is_outer_only: args.outer_only,
        smoothing_iterations: args.smooth,
        ..ExtractOptions::default()
    };
    let progress = indicatif::ProgressBar::new(Stage::ALL.len() as u64 + 2);
    progress.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} ({elapsed})")
            .expect("a valid progress template"),
    );
    progress.enable_steady_tick(Duration::from_millis(200));
    progress.set_message("reading the volume");

    let start = Instant::now();
    let volume = cranio::io::volume::read_volume(&args.ct)?;
    let seconds_read = start.elapsed().as_secs_f64();
    progress.inc(1);
    let ct_name = args.ct.display().to_string();
    let result = extract_with_progress(&volume, &options, &mut |stage| {
        if stage != Stage::SkinMask {
            progress.inc(1);
        }
        progress.set_message(stage_message(stage));
    })
    .with_context(|| ct_name.clone())?;
    progress.inc(1);
    progress.set_message("writing");

    let skin_path = args.out.join("skin.ply");
    let skull_path = args.out.join("skull.ply");
    let report_path = args.out.join("report.json");
    let folder = cranio::io::OutputFolder::create(&args.out)?;
    cranio::io::write_meshes(
        &folder,
        &[("skin.ply", &result.skin), ("skull.ply", &result.skull)],
    )?;
    let summary = json!({
        "ct": ct_name,
        "skin": skin_path.display().to_string(),
        "skull": skull_path.display().to_string(),
        "seconds_read": seconds_read,
        "extraction": serde_json::to_value(&result.report)?,
    });
    cranio::io::write_text_atomic(
        &folder.path("report.json"),
        &serde_json::to_string_pretty(&summary)?,
    )?;
    folder.commit()?;
    progress.inc(1);
    progress.finish_and_clear();

    let r = &result.report;
    report::emit(args.json, &summary, || {
        let size = r.voxel_size_mm;
        println!(
            "{ct_name}: {}×{}×{} voxels of {:.3}×{:.3}×{:.3} mm",
            r.dims[0], r.dims[1], r.dims[2], size[0], size[1], size[2]
        );
        let cut = describe_cut(&r.cut);
        for (name, tissue, path) in [
            ("skin", &r.skin, &skin_path),
            ("skull", &r.skull, &skull_path),
        ] {
            println!(
                "{name}: threshold {}, {} vertices, {} faces, {} components removed → {}",
                tissue.threshold,
                tissue.vertices,
                tissue.faces,
                tissue.components_removed,
                path.display()
            );
        }
        println!(
            "skull {cut}; {:.2} s; report → {}",
            r.seconds_total,
            report_path.display()
        );
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{parse_crop, parse_cut_plane};
    use cranio::ct::{Side, WorldAxis};
    use cranio::DVec3;

    #[test]
    fn crop_ranges_parse_with_negative_numbers_and_reject_garbage() {
        assert_eq!(parse_crop("-80:120").unwrap(), (-80.0, 120.0));
        assert_eq!(parse_crop(" 5.5 : -2 ").unwrap(), (5.5, -2.0));
        for bad in ["80", "a:3", "3:3", "1:inf"] {
            let message = format!("{:#}", parse_crop(bad).unwrap_err());
            assert!(message.starts_with("--crop"), "{message}");
        }
    }

    #[test]
    fn cut_planes_parse_and_remove_the_named_side() {
        let plane = parse_cut_plane("--cut-above", "z=120.5", Side::Above).unwrap();
        assert_eq!(plane.axis, WorldAxis::Z);
        assert_eq!(plane.position_mm, 120.5);
        assert!(plane.removes(DVec3::new(0.0, 0.0, 121.0)));
        assert!(!plane.removes(DVec3::new(0.0, 0.0, 120.0)));
        let plane = parse_cut_plane("--cut-below", " Y = -60 ", Side::Below).unwrap();
        assert_eq!(plane.axis, WorldAxis::Y);
        assert!(plane.removes(DVec3::new(0.0, -61.0, 500.0)));
        assert!(!plane.removes(DVec3::new(0.0, -59.0, -500.0)));
        for bad in ["z", "w=3", "z=abc", "z=nan", "=4"] {
            let message = format!(
                "{:#}",
                parse_cut_plane("--cut-below", bad, Side::Below).unwrap_err()
            );
            assert!(message.starts_with("--cut-below"), "{message}");
        }
    }
}
