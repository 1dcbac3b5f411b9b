//! `cranio info MESH`: what a mesh file holds.

use crate::report;
use anyhow::Result;
use cranio::mesh::topology;
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct InfoArgs {
    /// Mesh file (.ply, .obj, .stl, .off).
    pub mesh: PathBuf,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &InfoArgs) -> Result<()> {
    let mesh = cranio::io::read_mesh(&args.mesh)?;
    let bbox = mesh.bounding_box();
    let (_, components) = topology::connected_components(&mesh);
    let loops = topology::boundary_loops(&mesh);
    let report = topology::edge_manifold_report(&mesh);
    let summary = json!({
        "file": args.mesh.display().to_string(),
        "vertices": mesh.vertex_count(),
        "faces": mesh.face_count(),
        "has_colors": mesh.colors.is_some(),
        "bbox_min": bbox.min.to_array(),
        "bbox_max": bbox.max.to_array(),
        "bbox_extent": bbox.extent().to_array(),
        "components": components,
        "boundary_loops": loops.len(),
        "edges": report.edges,
        "boundary_edges": report.boundary_edges,
        "non_manifold_edges": report.non_manifold_edges,
        "inconsistently_oriented_edges": report.inconsistently_oriented_edges,
        "edge_manifold": report.is_edge_manifold(),
        "closed": report.is_closed(),
        "area": mesh.area(),
        "signed_volume": mesh.signed_volume(),
    });
    report::emit(args.json, &summary, || {
        let e = bbox.extent();
        println!("{}", args.mesh.display());
        if mesh.is_point_cloud() {
            println!("  point cloud: {} points", mesh.vertex_count());
        } else {
            println!(
                "  vertices {}  faces {}{}",
                mesh.vertex_count(),
                mesh.face_count(),
                if mesh.colors.is_some() { "  (vertex colours)" } else { "" }
            );
        }
        println!(
            "  bbox min ({:.3}, {:.3}, {:.3})  max ({:.3}, {:.3}, {:.3})  extent {:.3} × {:.3} × {:.3}",
            bbox.min.x, bbox.min.y, bbox.min.z, bbox.max.x, bbox.max.y, bbox.max.z, e.x, e.y, e.z
        );
        if !mesh.is_point_cloud() {
            println!(
                "  components {}  boundary loops {} ({} boundary edges)",
                components,
                loops.len(),
                report.boundary_edges
            );
            let manifold = if report.is_closed() {
                "closed edge-manifold".to_string()
            } else if report.is_edge_manifold() {
                "edge-manifold with boundary".to_string()
            } else {
                format!(
                    "not edge-manifold ({} non-manifold edges, {} inconsistently oriented)",
                    report.non_manifold_edges, report.inconsistently_oriented_edges
                )
            };
            println!("  {manifold}");
            println!(
                "  area {:.3}  signed volume {:.3}",
                mesh.area(),
                mesh.signed_volume()
            );
        }
    });
    Ok(())
}
