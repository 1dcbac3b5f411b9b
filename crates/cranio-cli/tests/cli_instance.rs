//! `cranio instance` as a user runs it, on a tiny model saved to a temp folder: σ parameters and
//! raw weight files give Eq. 5 at the right weights, params.json reports them, bad input is a
//! one-line error naming the file, and the authors' folder format works as a model too.

use cranio::io::authors_model::write_authors_model;
use cranio::model::CranioModel;
use cranio::multilinear::{DataTensor, HosvdOptions, MultilinearModel};
use cranio::rng::Rng;
use cranio::shapes::icosphere;
use cranio::DVec3;
use std::collections::BTreeMap;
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

/// `cranio instance --model MODEL --out OUT` with `params` between.
fn instance(model: &Path, out: &Path, params: &[&str]) -> Output {
    let mut args = vec!["instance", "--model", path_str(model)];
    args.extend_from_slice(params);
    args.extend(["--out", path_str(out)]);
    cranio(&args)
}

fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Asserts a failed run: non-zero exit, one stderr line `error: …` containing `needle`.
fn assert_one_line_error(out: &Output, needle: &str) {
    assert!(!out.status.success(), "expected failure");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line of error, got: {stderr}");
    assert!(lines[0].starts_with("error: "), "{}", lines[0]);
    assert!(lines[0].contains(needle), "{} lacks {needle}", lines[0]);
    assert!(!stderr.contains("panicked"));
}

/// A 4 × 4 training set on a full factorial ±2 design of 2 + 2 modes around a 42-vertex skin
/// sphere (r = 100) and a 42-vertex skull sphere (r = 80), bilinear in the coordinates.
fn tiny_model() -> CranioModel {
    let skin = icosphere(DVec3::ZERO, 100.0, 1);
    let skull = icosphere(DVec3::ZERO, 80.0, 1);
    let mean: Vec<f32> = skin
        .positions
        .iter()
        .chain(&skull.positions)
        .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let d = mean.len();
    let mut rng = Rng::new(3);
    let basis: Vec<f64> = (0..d * 5).map(|_| rng.normal()).collect();
    let design = [[-2.0, -2.0], [2.0, -2.0], [-2.0, 2.0], [2.0, 2.0]];
    let mut samples = Vec::new();
    for a in design {
        for b in design {
            for v in 0..d {
                let m = |k: usize| basis[k * d + v];
                let x = mean[v] as f64
                    + m(0) * a[0]
                    + m(1) * a[1]
                    + 0.5 * (m(2) * b[0] + m(3) * b[1])
                    + 0.1 * m(4) * a[0] * b[1];
                samples.push(x as f32);
            }
        }
    }
    let flat: Vec<f64> = design.iter().flatten().copied().collect();
    let data = DataTensor {
        n_skin: skin.vertex_count(),
        n_skull: skull.vertex_count(),
        d_skull: 4,
        d_fstt: 4,
        mean,
        samples,
        c_skull: flat.clone(),
        k_skull: 2,
        c_fstt: flat,
        k_fstt: 2,
    };
    CranioModel {
        multilinear: MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap(),
        linear: None,
        skin_faces: skin.faces,
        skull_faces: skull.faces,
        masks: BTreeMap::new(),
        pca_skull: None,
        pca_head: None,
        pca_fstt: None,
        metadata: serde_json::Map::new(),
    }
}

/// Max distance between the written meshes and Eq. 5 at the given weights.
fn max_error(model: &CranioModel, dir: &Path, w_skull: &[f64], w_fstt: &[f64]) -> f64 {
    let ml = &model.multilinear;
    let x = ml.evaluate(w_skull, w_fstt);
    let skin = cranio::io::read_mesh(&dir.join("skin.ply")).unwrap();
    let skull = cranio::io::read_mesh(&dir.join("skull.ply")).unwrap();
    assert_eq!(skin.faces, model.skin_faces);
    assert_eq!(skull.faces, model.skull_faces);
    skin.positions
        .iter()
        .chain(&skull.positions)
        .enumerate()
        .map(|(i, p)| {
            let q = DVec3::new(x[3 * i].into(), x[3 * i + 1].into(), x[3 * i + 2].into());
            p.distance(q)
        })
        .fold(0.0, f64::max)
}

fn params(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("params.json")).unwrap()).unwrap()
}

fn floats(value: &serde_json::Value) -> Vec<f64> {
    value
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect()
}

/// Equal up to serde_json's float parsing (not bit-exact without its `float_roundtrip`).
fn assert_close(a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= 1e-14 * (1.0 + y.abs()), "{a:?} vs {b:?}");
    }
}

#[test]
fn sigma_parameters_give_eq5_at_the_design_weights() {
    let model = tiny_model();
    let ml = &model.multilinear;
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("tiny.cranio");
    model.save(&model_path).unwrap();
    let out = dir.path().join("instance");
    let run = instance(
        &model_path,
        &out,
        &["--skull-sigma", "1.5,-1", "--fstt-sigma", "-0.5", "--json"],
    );
    assert_success(&run);
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(summary["skin_vertices"], 42);
    let w_skull = ml.weights_skull(&[1.5, -1.0]).unwrap();
    let w_fstt = ml.weights_fstt(&[-0.5]).unwrap();
    assert!(max_error(&model, &out, &w_skull, &w_fstt) < 1e-9);
    let p = params(&out);
    assert_close(&floats(&p["w_skull"]), &w_skull);
    assert_close(&floats(&p["w_fstt"]), &w_fstt);
    let c = floats(&p["c_skull"]);
    assert!(
        (c[0] - 1.5).abs() < 1e-9 && (c[1] + 1.0).abs() < 1e-9,
        "{c:?}"
    );
    let c = floats(&p["c_fstt"]);
    assert!((c[0] + 0.5).abs() < 1e-9 && c[1].abs() < 1e-9, "{c:?}");
    // The ±2σ corner is training sample (a = 3, b = 0) up to the f32 core.
    let corner = dir.path().join("corner");
    assert_success(&cranio(&[
        "instance",
        "--model",
        path_str(&model_path),
        "--skull-sigma=2,2",
        "--fstt-sigma=-2,-2",
        "--out",
        path_str(&corner),
    ]));
    let w_skull: Vec<f64> = (0..ml.r_skull).map(|k| ml.u_skull[(3, k)]).collect();
    let w_fstt: Vec<f64> = (0..ml.r_fstt).map(|k| ml.u_fstt[(0, k)]).collect();
    assert!(max_error(&model, &corner, &w_skull, &w_fstt) < 1e-3);
}

#[test]
fn weight_files_are_truncated_to_the_model_and_the_authors_folder_is_a_model() {
    let model = tiny_model();
    let ml = &model.multilinear;
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("authors");
    write_authors_model(
        &folder,
        &model,
        &[4.0, 3.0, 2.0, 1.0],
        &[2.0, 1.0, 0.5, 0.2],
    )
    .unwrap();
    // Authors' style: one number per line, more values than the model has modes.
    let w_skull = [0.3, -0.2, 0.1, 0.05, 9.0, 9.0];
    let w_fstt = [0.25, 0.5, -0.5, 0.1, 7.0];
    let write = |name: &str, values: &[f64]| {
        let path = dir.path().join(name);
        let text: String = values.iter().map(|v| format!("{v}\n")).collect();
        std::fs::write(&path, text).unwrap();
        path
    };
    let (skull_file, fstt_file) = (
        write("w_skull.scalars", &w_skull),
        write("w_fstt.scalars", &w_fstt),
    );
    let out = dir.path().join("out");
    assert_success(&cranio(&[
        "instance",
        "--model",
        path_str(&folder),
        "--w-skull",
        path_str(&skull_file),
        "--w-fstt",
        path_str(&fstt_file),
        "--out",
        path_str(&out),
    ]));
    let (rs, rf) = (ml.r_skull, ml.r_fstt);
    assert!(max_error(&model, &out, &w_skull[..rs], &w_fstt[..rf]) < 1e-9);
    assert_close(&floats(&params(&out)["w_skull"]), &w_skull[..rs]);

    // Too few weights: one line naming the file, no output.
    let short = write("short.scalars", &[0.1, 0.2]);
    let bad_out = dir.path().join("bad");
    let run = cranio(&[
        "instance",
        "--model",
        path_str(&folder),
        "--w-skull",
        path_str(&short),
        "--w-fstt",
        path_str(&fstt_file),
        "--out",
        path_str(&bad_out),
    ]);
    assert_one_line_error(
        &run,
        &format!("{}: 2 weights, the model needs {rs}", short.display()),
    );
    assert!(!bad_out.exists());
}

#[test]
fn bad_parameters_and_corrupt_models_are_one_line_errors() {
    let model = tiny_model();
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("tiny.cranio");
    model.save(&model_path).unwrap();
    let out = dir.path().join("out");
    let run = cranio(&[
        "instance",
        "--model",
        path_str(&model_path),
        "--skull-sigma",
        "1,2,3",
        "--out",
        path_str(&out),
    ]);
    assert_one_line_error(
        &run,
        "--skull-sigma: skull: 3 coordinates given, the model has 2",
    );
    let mut bytes = std::fs::read(&model_path).unwrap();
    let at = bytes.len() - 5;
    bytes[at] ^= 1;
    let corrupt = dir.path().join("corrupt.cranio");
    std::fs::write(&corrupt, bytes).unwrap();
    let run = cranio(&[
        "instance",
        "--model",
        path_str(&corrupt),
        "--out",
        path_str(&out),
    ]);
    assert_one_line_error(&run, &format!("{}: checksum mismatch", corrupt.display()));
    assert!(!out.exists());
}

/// Issue #30, item 5: `--skull-sigma 1e300` made Eq. 5 overflow f32 and wrote a skull.ply that
/// cranio's own reader rejects, with exit 0. Now nothing is written.
#[test]
fn parameters_that_overflow_the_model_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("tiny.cranio");
    tiny_model().save(&model_path).unwrap();
    let out = dir.path().join("instance");
    let run = instance(&model_path, &out, &["--skull-sigma", "1e300"]);
    assert_one_line_error(&run, "has a non-finite coordinate");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.starts_with(&format!("error: {}", out.display())),
        "{stderr}"
    );
    assert!(!out.exists(), "no output folder");
    // An existing folder keeps what it holds, on failure and on success.
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let run = instance(&model_path, &out, &["--skull-sigma", "1e300"]);
    assert_one_line_error(&run, "has a non-finite coordinate");
    assert_eq!(cranio_testkit::folder_entries(&out), ["notes.txt"]);
    assert_success(&instance(&model_path, &out, &["--skull-sigma", "1"]));
    assert_eq!(
        cranio_testkit::folder_entries(&out),
        ["notes.txt", "params.json", "skin.ply", "skull.ply"]
    );
}
