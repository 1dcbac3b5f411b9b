//! The `info` and `convert` commands as a user runs them: exit codes, one-line errors naming the
//! file, no output file left behind on failure, round trips between all formats.

use cranio::{shapes, DVec3};
use std::path::Path;
use std::process::{Command, Output};

fn cranio(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cranio"))
        .args(args)
        .output()
        .expect("the cranio binary runs")
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("temp paths are UTF-8")
}

/// Asserts a failed run: non-zero exit, exactly one stderr line `error: <file>: …`, no panic.
fn assert_one_line_error(out: &Output, file: &Path) {
    assert!(!out.status.success(), "expected failure");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line of error, got: {stderr}");
    assert!(
        lines[0].starts_with(&format!("error: {}: ", file.display())),
        "error names the file: {}",
        lines[0]
    );
    assert!(!stderr.contains("panicked"));
}

#[test]
fn convert_round_trips_all_formats_and_info_reports_counts() {
    let dir = tempfile::tempdir().unwrap();
    let mut sphere = shapes::icosphere(DVec3::new(1.0, -2.0, 3.0), 50.0, 3);
    // Coordinates exactly representable in f32 so every writer keeps them.
    for p in &mut sphere.positions {
        *p = p.as_vec3().as_dvec3();
    }
    let start = dir.path().join("start.ply");
    cranio::io::write_mesh(&start, &sphere).unwrap();
    let mut previous = start;
    for name in ["a.obj", "b.off", "c.stl", "d.ply"] {
        let next = dir.path().join(name);
        let out = cranio(&["convert", path_str(&previous), path_str(&next)]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        previous = next;
    }
    let back = cranio::io::read_mesh(&previous).unwrap();
    assert_eq!(back.face_count(), sphere.face_count());
    assert_eq!(back.vertex_count(), sphere.vertex_count());
    // STL renumbers vertices: compare faces as sets of corner positions.
    let key = |m: &cranio::TriMesh, f: usize| {
        let mut corners: Vec<[u64; 3]> = m
            .triangle(f)
            .iter()
            .map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
            .collect();
        let first = (0..3).min_by_key(|&k| corners[k]).unwrap();
        corners.rotate_left(first); // keep orientation, canonical start
        corners
    };
    let mut a: Vec<_> = (0..sphere.face_count()).map(|f| key(&sphere, f)).collect();
    let mut b: Vec<_> = (0..back.face_count()).map(|f| key(&back, f)).collect();
    a.sort();
    b.sort();
    assert_eq!(a, b);

    let out = cranio(&["info", "--json", path_str(&previous)]);
    assert!(out.status.success());
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["vertices"], 642);
    assert_eq!(summary["faces"], 1280);
    assert_eq!(summary["closed"], true);
    assert_eq!(summary["components"], 1);
}

#[test]
fn truncated_input_fails_with_one_line_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.ply");
    cranio::io::write_mesh(&good, &shapes::icosphere(DVec3::ZERO, 1.0, 2)).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let bad = dir.path().join("bad.ply");
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let target = dir.path().join("out.obj");
    let out = cranio(&["convert", path_str(&bad), path_str(&target)]);
    assert_one_line_error(&out, &bad);
    assert!(!target.exists(), "no output file after a failed read");
    let out = cranio(&["info", path_str(&bad)]);
    assert_one_line_error(&out, &bad);
}

#[test]
fn unknown_extension_and_missing_file_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.off");
    cranio::io::write_mesh(&good, &shapes::icosphere(DVec3::ZERO, 1.0, 1)).unwrap();
    let target = dir.path().join("out.xyz");
    let out = cranio(&["convert", path_str(&good), path_str(&target)]);
    assert_one_line_error(&out, &target);
    assert!(!target.exists());
    let missing = dir.path().join("missing.stl");
    assert_one_line_error(&cranio(&["info", path_str(&missing)]), &missing);
}

#[test]
fn real_meshes_report_their_counts() {
    for (file, vertices, faces) in [
        ("bielefeld-mean/skull.off", 69122, 138496),
        ("bielefeld-mean/skin.off", 24574, 48808),
        ("yahoo-skull/skull.obj", 49999, 100002),
        ("lee-perry-smith/LeePerrySmith.obj", 8838, 17672),
    ] {
        let Some(path) = cranio_testkit::shared_data(file) else {
            continue;
        };
        let out = cranio(&["info", "--json", path_str(&path)]);
        assert!(out.status.success());
        let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(summary["vertices"], vertices, "{file}");
        assert_eq!(summary["faces"], faces, "{file}");
    }
}
