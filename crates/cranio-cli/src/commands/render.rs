//! `cranio render MESH --out PNG`: front and side views side by side, colours from the mesh.

use crate::report;
use anyhow::{bail, Result};
use cranio::render::{render, RenderOptions, View};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// Mesh or point cloud (.ply, .obj, .stl, .off).
    pub mesh: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Size of each view in pixels.
    #[arg(long, default_value_t = 512)]
    pub size: u32,
    /// Views, left to right: front, right, left, top.
    #[arg(long, value_delimiter = ',', default_value = "front,right")]
    pub views: Vec<String>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &RenderArgs) -> Result<()> {
    if !(16..=4096).contains(&args.size) {
        bail!(
            "--size: must be between 16 and 4096 pixels, got {}",
            args.size
        );
    }
    let views = args
        .views
        .iter()
        .map(|name| match name.trim() {
            "front" => Ok(View::Front),
            "right" => Ok(View::Right),
            "left" => Ok(View::Left),
            "top" => Ok(View::Top),
            other => bail!("--views: unknown view '{other}' (front, right, left, top)"),
        })
        .collect::<Result<Vec<_>>>()?;
    if views.is_empty() {
        bail!("--views: give at least one view");
    }
    let mesh = cranio::io::read_mesh(&args.mesh)?;
    let image = render(
        &mesh,
        &RenderOptions {
            view_size: args.size,
            views,
            ..RenderOptions::default()
        },
    );
    cranio::io::write_png(&args.out, &image)?;
    let summary = json!({
        "mesh": args.mesh.display().to_string(),
        "out": args.out.display().to_string(),
        "width": image.width,
        "height": image.height,
    });
    report::emit(args.json, &summary, || {
        println!(
            "{} → {} ({}×{})",
            args.mesh.display(),
            args.out.display(),
            image.width,
            image.height
        );
    });
    Ok(())
}
