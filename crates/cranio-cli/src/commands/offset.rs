//! `cranio offset --skull S --radii R --out O [--voxel 2] [--union-of-spheres]`: the FSTT offset
//! surface of a skull with radii (§4.1), as a sphere-mesh (default) or a union of spheres.

use crate::report;
use anyhow::{bail, Context, Result};
use cranio::sphere_mesh::{offset_surface, OffsetOptions, SphereMesh};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct OffsetArgs {
    /// Skull mesh (template topology of the radii).
    #[arg(long)]
    pub skull: PathBuf,
    /// Radii text file: one number per skull vertex, `nan` where undefined.
    #[arg(long)]
    pub radii: PathBuf,
    /// Output mesh (.ply, .obj, .stl, .off).
    #[arg(long)]
    pub out: PathBuf,
    /// Grid spacing in mm.
    #[arg(long, default_value_t = 2.0)]
    pub voxel: f64,
    /// One sphere per vertex (the [GBA*18] baseline) instead of the sphere-mesh.
    #[arg(long)]
    pub union_of_spheres: bool,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &OffsetArgs) -> Result<()> {
    if !(args.voxel.is_finite() && args.voxel > 0.0) {
        bail!(
            "--voxel: must be a positive number of mm, got {}",
            args.voxel
        );
    }
    let start = Instant::now();
    let skull = cranio::io::read_mesh(&args.skull)?;
    let radii = cranio::io::dataset::read_radii(&args.radii, Some(skull.vertex_count()))?;
    let build = if args.union_of_spheres {
        SphereMesh::union_of_spheres
    } else {
        SphereMesh::new
    };
    let sphere_mesh = build(&skull, &radii, &Default::default())
        .with_context(|| format!("{}", args.radii.display()))?;
    let options = OffsetOptions {
        voxel: args.voxel,
        ..Default::default()
    };
    let offset = offset_surface(&sphere_mesh, &options);
    cranio::io::write_mesh(&args.out, &offset.mesh)?;
    let summary = json!({
        "skull": args.skull.display().to_string(),
        "radii": args.radii.display().to_string(),
        "out": args.out.display().to_string(),
        "representation": if args.union_of_spheres { "union_of_spheres" } else { "sphere_mesh" },
        "primitives": sphere_mesh.len(),
        "voxel_mm": args.voxel,
        "grid": offset.dims,
        "evaluated_samples": offset.evaluated_samples,
        "vertices": offset.mesh.vertex_count(),
        "faces": offset.mesh.face_count(),
        "seconds": start.elapsed().as_secs_f64(),
    });
    report::emit(args.json, &summary, || {
        println!(
            "{}: {} vertices, {} faces ({} primitives, grid {:?}, {:.2} s)",
            args.out.display(),
            offset.mesh.vertex_count(),
            offset.mesh.face_count(),
            sphere_mesh.len(),
            offset.dims,
            start.elapsed().as_secs_f64()
        );
    });
    Ok(())
}
