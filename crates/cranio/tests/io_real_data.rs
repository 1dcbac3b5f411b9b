//! The real meshes in `../shared/data` (skipped with a printed reason when absent): the authors'
//! `OFF BINARY` mean meshes, and two OBJ scans.

use cranio::io::{self, WriteOptions};
use cranio::TriMesh;
use cranio_testkit::shared_data;
use std::time::Instant;

fn read_timed(relative: &str) -> Option<TriMesh> {
    let path = shared_data(relative)?;
    let start = Instant::now();
    let mesh = io::read_mesh(&path).unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "{relative}: {} v, {} f, read in {:.1} ms (this profile)",
        mesh.vertex_count(),
        mesh.face_count(),
        start.elapsed().as_secs_f64() * 1e3
    );
    Some(mesh)
}

/// Faces in range is guaranteed by the reader; these properties check the data is meaningful.
fn assert_plausible(mesh: &TriMesh, min_extent: f64, max_extent: f64) {
    let n = mesh.vertex_count() as u32;
    assert!(mesh.faces.iter().flatten().all(|&i| i < n));
    let extent = mesh.bounding_box().extent().max_element();
    assert!(
        (min_extent..max_extent).contains(&extent),
        "bounding box extent {extent}"
    );
    // A closed-ish, consistently oriented surface has a clearly non-zero volume.
    assert!(mesh.signed_volume().abs() > 1e-3 * extent.powi(3));
}

#[test]
fn bielefeld_mean_meshes() {
    for (file, vertices, faces) in [
        ("bielefeld-mean/skull.off", 69_122, 138_496),
        ("bielefeld-mean/skin.off", 24_574, 48_808),
    ] {
        let Some(mesh) = read_timed(file) else {
            continue;
        };
        assert_eq!((mesh.vertex_count(), mesh.face_count()), (vertices, faces));
        // A human head in millimetres.
        assert_plausible(&mesh, 120.0, 300.0);
    }
}

#[test]
fn bielefeld_skull_round_trips_through_binary_ply() {
    let Some(mesh) = read_timed("bielefeld-mean/skull.off") else {
        return;
    };
    let mut bytes = Vec::new();
    io::ply::write(&mut bytes, &mesh, &WriteOptions::default()).unwrap();
    assert_eq!(io::ply::parse(&bytes, "skull.ply").unwrap(), mesh);
}

#[test]
fn obj_scans() {
    if let Some(skull) = read_timed("yahoo-skull/skull.obj") {
        assert_eq!(skull.vertex_count(), 49_999);
        assert_eq!(skull.face_count(), 100_002);
        // Watertight and consistently oriented, as published: the faces were read intact.
        let report = cranio::mesh::topology::edge_manifold_report(&skull);
        assert_eq!(report.boundary_edges, 0);
        assert_eq!(report.non_manifold_edges, 0);
        assert_eq!(report.inconsistently_oriented_edges, 0);
        assert_plausible(&skull, 5.0, 30.0);
    }
    if let Some(head) = read_timed("lee-perry-smith/LeePerrySmith.obj") {
        assert_eq!(head.vertex_count(), 8_838);
        assert_eq!(head.face_count(), 17_672);
        assert_plausible(&head, 0.1, 100.0);
    }
}
