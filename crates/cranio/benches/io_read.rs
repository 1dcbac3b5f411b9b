//! Mesh reading speed. Baselines in the same run: `std::fs::read` of the same file (the I/O
//! floor) and, for text, a naive OBJ reader (`BufRead::lines` + `split_whitespace` + `parse`).
//!
//! `cargo bench -p cranio --bench io_read`

use cranio::io::{self, Format, WriteOptions};
use cranio::{shapes, DVec3, TriMesh};
use cranio_testkit::{median_seconds, shared_data};
use std::io::BufRead;
use std::path::Path;

const RUNS: usize = 15;

/// The naive baseline: one `String` per line, `split_whitespace`, `str::parse`.
fn naive_obj(path: &Path) -> TriMesh {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut mesh = TriMesh::default();
    for line in file.lines() {
        let line = line.unwrap();
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let v: Vec<f64> = words.take(3).map(|w| w.parse().unwrap()).collect();
                mesh.positions.push(DVec3::new(v[0], v[1], v[2]));
            }
            Some("f") => {
                let f: Vec<u32> = words
                    .map(|w| w.split('/').next().unwrap().parse::<u32>().unwrap() - 1)
                    .collect();
                for i in 1..f.len() - 1 {
                    mesh.faces.push([f[0], f[i], f[i + 1]]);
                }
            }
            _ => {}
        }
    }
    mesh
}

/// CPU time of this thread so far (Linux `schedstat`), if available: on a loaded 2-core
/// machine wall-clock medians include time spent waiting for a core.
fn cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let nanos: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(nanos * 1e-9)
}

fn report(label: &str, path: &Path) {
    let cpu_before = cpu_seconds();
    let ours = median_seconds(RUNS, || io::read_mesh(path).unwrap());
    let cpu = cpu_before
        .zip(cpu_seconds())
        .map(|(a, b)| format!(", mean CPU {:.2} ms", (b - a) * 1e3 / (RUNS + 1) as f64))
        .unwrap_or_default();
    let floor = median_seconds(RUNS, || std::fs::read(path).unwrap());
    println!("{label:<34} read_mesh {ours}{cpu}");
    println!("{:<34} fs::read  {floor}", "");
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let mut skull = None;
    for file in ["bielefeld-mean/skull.off", "bielefeld-mean/skin.off"] {
        if let Some(path) = shared_data(file) {
            report(file, &path);
            skull.get_or_insert_with(|| io::read_mesh(&path).unwrap());
        }
    }
    let mesh = skull.unwrap_or_else(|| {
        println!("(Bielefeld skull absent: using a 163,842-vertex icosphere)");
        shapes::icosphere(DVec3::ZERO, 90.0, 7)
    });
    let cases = [
        ("skull.ply", WriteOptions::default(), "binary PLY (double)"),
        ("skull_ascii.ply", WriteOptions::ascii(), "ascii PLY"),
        ("skull.stl", WriteOptions::default(), "binary STL (welded)"),
        ("skull.off", WriteOptions::default(), "ascii OFF"),
        ("skull.obj", WriteOptions::default(), "OBJ"),
    ];
    for (name, options, label) in cases {
        let path = dir.path().join(name);
        io::write_mesh_with(&path, &mesh, &options).unwrap();
        let format = Format::from_path(&path).unwrap();
        assert_eq!(
            format
                .parse(&std::fs::read(&path).unwrap(), name)
                .unwrap()
                .face_count(),
            mesh.face_count()
        );
        report(label, &path);
    }
    let obj = dir.path().join("skull.obj");
    assert_eq!(naive_obj(&obj), io::read_mesh(&obj).unwrap());
    let naive = median_seconds(RUNS, || naive_obj(&obj));
    println!("{:<34} naive     {naive}", "");
    let write = median_seconds(RUNS, || {
        io::write_mesh(&dir.path().join("w.ply"), &mesh).unwrap()
    });
    println!("{:<34} write_mesh {write}", "binary PLY write");
}
