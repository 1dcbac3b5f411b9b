//! `cranio convert IN OUT`: mesh format conversion (formats from the extensions).

use crate::report;
use anyhow::Result;
use cranio::io::{Encoding, WriteOptions};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct ConvertArgs {
    /// Input mesh (.ply, .obj, .stl, .off).
    pub input: PathBuf,
    /// Output mesh (.ply, .obj, .stl, .off).
    pub output: PathBuf,
    /// Write ASCII instead of binary where the format has both (PLY; STL).
    #[arg(long)]
    pub ascii: bool,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &ConvertArgs) -> Result<()> {
    let mesh = cranio::io::read_mesh(&args.input)?;
    let options = WriteOptions {
        encoding: if args.ascii {
            Encoding::Ascii
        } else {
            Encoding::Binary
        },
        ..WriteOptions::default()
    };
    cranio::io::write_mesh_with(&args.output, &mesh, &options)?;
    let summary = json!({
        "input": args.input.display().to_string(),
        "output": args.output.display().to_string(),
        "vertices": mesh.vertex_count(),
        "faces": mesh.face_count(),
    });
    report::emit(args.json, &summary, || {
        println!(
            "{} → {}: {} vertices, {} faces",
            args.input.display(),
            args.output.display(),
            mesh.vertex_count(),
            mesh.face_count()
        );
    });
    Ok(())
}
