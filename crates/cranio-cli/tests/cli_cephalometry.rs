//! `cranio cephalometry` as a user runs it: the files and the JSON layout of issue #33, σ null
//! (no posterior samples yet), a reconstruction in metres giving the lengths in mm, the edited
//! landmark file read back, and one-line errors naming the file.

use cranio::phantom::{built_in_template, TemplateOptions};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn cranio(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cranio"))
        .args(args)
        .output()
        .expect("the cranio binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("temp paths are UTF-8")
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn measurement(doc: &Value, name: &str) -> Option<f64> {
    doc["measurements"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
        .and_then(|m| m["value"].as_f64())
}

#[test]
fn cephalometry_of_a_skull_and_of_a_reconstruction_in_metres() {
    let dir = tempfile::tempdir().unwrap();
    let template = built_in_template(&TemplateOptions::coarse());
    let skull = dir.path().join("skull.ply");
    let skin = dir.path().join("skin.ply");
    cranio::io::write_mesh(&skull, &template.skull).unwrap();
    cranio::io::write_mesh(&skin, &template.skin).unwrap();
    let out = dir.path().join("out");
    let run = cranio(&[
        "cephalometry",
        "--skull",
        s(&skull),
        "--skin",
        s(&skin),
        "--template-skull",
        s(&skull),
        "--template-skin",
        s(&skin),
        "--out",
        s(&out),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for name in [
        "cephalometry.json",
        "cephalometry.png",
        "cephalometry.mrk.json",
    ] {
        assert!(out.join(name).exists(), "{name}");
    }
    let doc = read_json(&out.join("cephalometry.json"));
    let landmarks = doc["landmarks"].as_array().unwrap();
    assert!(!landmarks.is_empty());
    let faces = template.skull.face_count() as u64;
    for l in landmarks {
        assert!(l["sigma_mm"].is_null());
        let b: Vec<f64> = match l["barycentric"].as_array() {
            Some(b) => b.iter().map(|x| x.as_f64().unwrap()).collect(),
            None => continue,
        };
        assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        if l["surface"] == "skull" {
            assert!(l["triangle"].as_u64().unwrap() < faces);
        }
        assert_eq!(l["position"].as_array().unwrap().len(), 3);
    }
    for m in doc["measurements"].as_array().unwrap() {
        assert!(m["sigma"].is_null());
        assert!(m["units"].is_string());
    }
    let n_me = measurement(&doc, "N-Me").expect("the phantom has Nasion and Menton");

    // The same skull in metres as a reconstruction (params.json's scale 0.001): N-Me in mm.
    let recon = dir.path().join("recon");
    std::fs::create_dir(&recon).unwrap();
    let metres = template.skull.map_positions(|p| p * 0.001);
    cranio::io::write_mesh(&recon.join("skull.ply"), &metres).unwrap();
    std::fs::write(
        recon.join("params.json"),
        r#"{"scan_from_model":{"scale":0.001,"rotation":[[1,0,0],[0,1,0],[0,0,1]],"translation":[0,0,0]}}"#,
    )
    .unwrap();
    let edited = out.join("cephalometry.json");
    let run = cranio(&[
        "cephalometry",
        "--reconstruction",
        s(&recon),
        "--landmarks",
        s(&edited),
        "--template-skull",
        s(&skull),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let doc_m = read_json(&recon.join("cephalometry.json"));
    let n_me_m = measurement(&doc_m, "N-Me").unwrap();
    // f32 PLY coordinates: relative error of a float's rounding.
    assert!((n_me_m - n_me).abs() < 1e-5 * n_me, "{n_me_m} vs {n_me}");
}

#[test]
fn bad_inputs_fail_in_one_line_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let template = built_in_template(&TemplateOptions::coarse());
    let skull = dir.path().join("skull.ply");
    cranio::io::write_mesh(&skull, &template.skull).unwrap();
    let other = dir.path().join("other.ply");
    cranio::io::write_mesh(
        &other,
        &cranio::shapes::icosphere(cranio::DVec3::ZERO, 50.0, 2),
    )
    .unwrap();
    let bad_landmarks = dir.path().join("bad.json");
    std::fs::write(
        &bad_landmarks,
        r#"{"landmarks":[{"name":"Nasion","triangle":1}]}"#,
    )
    .unwrap();
    let out = dir.path().join("out");
    for (args, file) in [
        (
            vec!["--skull", s(&other), "--template-skull", s(&skull)],
            &other,
        ),
        (
            vec!["--skull", s(&skull), "--landmarks", s(&bad_landmarks)],
            &bad_landmarks,
        ),
    ] {
        let mut all = vec!["cephalometry", "--out", s(&out)];
        all.extend(args);
        let run = cranio(&all);
        assert!(!run.status.success());
        let stderr = String::from_utf8_lossy(&run.stderr);
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{stderr}");
        assert!(
            lines[0].starts_with(&format!("error: {}: ", file.display())),
            "{}",
            lines[0]
        );
        assert!(!out.exists(), "nothing is written on failure");
    }
}
