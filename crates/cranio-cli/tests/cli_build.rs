//! `cranio build` as a user runs it: a build killed with SIGKILL half way and restarted finishes
//! with a byte-identical model and recomputes no finished sample; bad input gives one clear line.

use cranio::phantom::{built_in_template, write_dataset, DatasetOptions, TemplateOptions};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

fn coarse_dataset(dir: &Path) {
    let template = built_in_template(&TemplateOptions::coarse());
    let mut options = DatasetOptions {
        subjects: 4,
        seed: 9,
        test_fraction: 0.0,
        ..DatasetOptions::default()
    };
    options.observation.skull_voxel = 4.0;
    options.observation.skin_voxel = 4.0;
    write_dataset(dir, &template, &options, |_| {}).unwrap();
}

fn build_command(dataset: &Path, out: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_cranio"));
    command.args([
        "build",
        "--dataset",
        dataset.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quick",
        "--skull-modes",
        "2",
        "--fstt-modes",
        "2",
        "--json",
    ]);
    command
}

/// Finished sample files under `work` with their modification times.
fn finished_samples(work: &Path) -> Vec<(PathBuf, SystemTime)> {
    let Ok(entries) = std::fs::read_dir(work) else {
        return Vec::new();
    };
    let mut files = Vec::new();
    for dir in entries.filter_map(Result::ok) {
        if !dir.file_name().to_string_lossy().starts_with("samples-") {
            continue;
        }
        for f in std::fs::read_dir(dir.path())
            .into_iter()
            .flatten()
            .filter_map(Result::ok)
        {
            let path = f.path();
            if path.extension().is_some_and(|e| e == "bin") {
                let modified = f.metadata().and_then(|m| m.modified()).unwrap();
                files.push((path, modified));
            }
        }
    }
    files.sort();
    files
}

#[test]
fn a_killed_build_resumes_to_identical_output_without_recomputing_samples() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("data");
    coarse_dataset(&dataset);

    // Reference: one uninterrupted build.
    let reference = dir.path().join("reference.cranio");
    let out = build_command(&dataset, &reference).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let total = summary["samples"].as_u64().unwrap() as usize;
    assert_eq!(total, 4 * 4 + 1);

    // The same build, killed (SIGKILL) once a few samples are stored.
    let model = dir.path().join("model.cranio");
    let work = dir.path().join("model.cranio.work");
    let mut child = build_command(&dataset, &model)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while finished_samples(&work).len() < 4 {
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "no samples appeared"
        );
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on unix
    child.wait().unwrap();
    let before = finished_samples(&work);
    assert!(!before.is_empty());
    assert!(!model.exists(), "a killed build leaves no model file");

    // Restart: finishes, reuses every stored sample, same bytes as the reference.
    let out = build_command(&dataset, &model).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        summary["samples_cached"].as_u64().unwrap() as usize,
        before.len(),
        "every sample finished before the kill is reused"
    );
    let after = finished_samples(&work);
    assert_eq!(after.len(), total);
    for (path, modified) in &before {
        let now = after.iter().find(|(p, _)| p == path).unwrap().1;
        assert_eq!(now, *modified, "{} was recomputed", path.display());
    }
    assert_eq!(
        std::fs::read(&model).unwrap(),
        std::fs::read(&reference).unwrap(),
        "the resumed build's model is byte-identical"
    );
}

#[test]
fn bad_datasets_give_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nothing");
    let out = build_command(&missing, &dir.path().join("m.cranio"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("error: ") && stderr.contains("nothing"),
        "{stderr}"
    );

    std::fs::create_dir_all(&missing).unwrap();
    std::fs::write(
        missing.join("dataset.json"),
        "{\"template\": {\"skull\": \"t.ply\"}}",
    )
    .unwrap();
    let out = build_command(&missing, &dir.path().join("m.cranio"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("dataset.json") && stderr.contains("t.ply"),
        "{stderr}"
    );
    assert!(!dir.path().join("m.cranio").exists());
}

/// The `&str`s of owned arguments.
fn as_strs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

fn run_ok(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_cranio"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cranio {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null)
}

/// The stage names of a `cranio register --json` summary, in order.
fn stage_names(summary: &serde_json::Value) -> Vec<&str> {
    (summary["stages"].as_array().unwrap().iter())
        .map(|stage| stage["stage"].as_str().unwrap())
        .collect()
}

/// The registered → scan RMS of a `cranio register --json` summary (mm).
fn registered_to_scan_rms(summary: &serde_json::Value) -> f64 {
    summary["distances_mm"]["registered_to_target_rms"]
        .as_f64()
        .unwrap()
}

#[test]
fn reconstruction_commands_write_their_files_in_the_scan_frame() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    coarse_dataset(&data);
    let model = dir.path().join("model.cranio");
    let out = build_command(&data, &model).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let (m, d) = (s(&model), data.clone());

    // Skull from the pair's skin (landmark initialised), compared with the pair's own skull.
    let est = dir.path().join("s2f");
    let params = run_ok(&[
        "skull-from-face",
        "--model",
        &m,
        "--face",
        &s(&d.join("pairs/p001/skin.ply")),
        "--landmarks",
        &s(&d.join("pairs/p001/skin.landmarks.json")),
        "--model-landmarks",
        &s(&d.join("template/skin.landmarks.json")),
        "--out",
        &s(&est),
        "--samples",
        "2",
        "--json",
    ]);
    // The posterior's σ (issue #32): a summary, a picture and two draws of the skull.
    let sigma = &params["uncertainty"]["sigma_mm"];
    assert!(sigma["mean"].as_f64().unwrap() > 0.0, "{sigma}");
    assert!(sigma["p95"].as_f64().unwrap() >= sigma["mean"].as_f64().unwrap());
    assert_eq!(params["uncertainty"]["calibrated"], false);
    for name in ["uncertainty.png", "sample_000.ply", "sample_001.ply"] {
        assert!(est.join(name).exists(), "skull-from-face wrote {name}");
    }
    for key in [
        "c_skull",
        "c_fstt",
        "w_skull",
        "w_fstt",
        "scan_from_model",
        "energies",
        "rms_mm",
        "seconds",
    ] {
        assert!(!params[key].is_null(), "params.json has {key}");
    }
    assert!(
        params["rms_mm"].as_f64().unwrap() < 2.0,
        "{}",
        params["rms_mm"]
    );
    assert!(est.join("skull.ply").exists() && est.join("skin.ply").exists());
    assert!(est.join("params.json").exists());
    let cmp = run_ok(&[
        "compare",
        "--reference",
        &s(&d.join("pairs/p001/skull.ply")),
        "--estimate",
        &s(&est.join("skull.ply")),
        "--mask",
        &s(&d.join("template/masks/skull_eval.txt")),
        "--out",
        &s(&dir.path().join("cmp")),
        "--json",
    ]);
    let rms = cmp["rms_mm"].as_f64().unwrap();
    assert!(
        rms < 4.0,
        "skull from face: {rms} mm RMS on skull_eval (a training pair)"
    );
    assert!(dir.path().join("cmp/distance.png").exists());

    // Face from skull with FSTT variants, by the file names of DESIGN.md.
    let est = dir.path().join("f2s");
    run_ok(&[
        "face-from-skull",
        "--model",
        &m,
        "--skull",
        &s(&d.join("pairs/p002/skull.ply")),
        "--landmarks",
        &s(&d.join("pairs/p002/skull.landmarks.json")),
        "--model-landmarks",
        &s(&d.join("template/skull.landmarks.json")),
        "--out",
        &s(&est),
        "--variants",
        "3",
        "--posterior-variants",
        "2",
        "--json",
    ]);
    for name in [
        "skin.ply",
        "skull.ply",
        "params.json",
        "skin_fstt_-2.00.ply",
        "skin_fstt_+0.00.ply",
        "skin_fstt_+2.00.ply",
        "skin_sample_000.ply",
        "skin_sample_001.ply",
        "uncertainty.png",
    ] {
        assert!(est.join(name).exists(), "face-from-skull wrote {name}");
    }
    let thin = cranio::io::read_mesh(&est.join("skin_fstt_-2.00.ply")).unwrap();
    let thick = cranio::io::read_mesh(&est.join("skin_fstt_+2.00.ply")).unwrap();
    let moved = thin
        .positions
        .iter()
        .zip(&thick.positions)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f64::max);
    assert!(moved > 0.1, "FSTT variants differ ({moved} mm)");

    // Weight change on the user's own mesh keeps its topology.
    let face = d.join("pairs/p003/skin.ply");
    let moved_path = dir.path().join("thinner.ply");
    let weight = |sigma: &str, out: &Path| {
        run_ok(&[
            "weight",
            "--model",
            &m,
            "--face",
            &s(&face),
            "--fstt-sigma",
            sigma,
            "--landmarks",
            &s(&d.join("pairs/p003/skin.landmarks.json")),
            "--model-landmarks",
            &s(&d.join("template/skin.landmarks.json")),
            "--out",
            &s(out),
            "--json",
        ])
    };
    let summary = weight("-1", &moved_path);
    let original = cranio::io::read_mesh(&face).unwrap();
    let moved = cranio::io::read_mesh(&moved_path).unwrap();
    assert_eq!(
        moved.faces, original.faces,
        "the face keeps its own topology"
    );
    assert!(summary["displacement_max"].as_f64().unwrap() > 0.0);
    // 0 σ is the fit itself: the face does not move.
    let unmoved = weight("0", &dir.path().join("same.ply"));
    let still = unmoved["displacement_max"].as_f64().unwrap();
    assert!(still < 1e-9, "0 σ moved the face by {still}");

    // Registration of the template skull with the model's skull PCA, from landmarks: the model
    // fit and the affine iterations appear as stages of their own.
    let registered = dir.path().join("registered.ply");
    let (template_skull, scan_skull) = (
        s(&d.join("template/skull.ply")),
        s(&d.join("pairs/p001/skull.ply")),
    );
    let from_landmarks = [
        "register",
        "--template",
        &template_skull,
        "--target",
        &scan_skull,
        "--landmarks",
        &s(&d.join("pairs/p001/skull.landmarks.json")),
        "--template-landmarks",
        &s(&d.join("template/skull.landmarks.json")),
    ]
    .map(str::to_owned);
    let register_args = |extra: &[&str]| -> Vec<String> {
        (from_landmarks.iter().cloned())
            .chain(extra.iter().map(|a| a.to_string()))
            .collect()
    };
    let summary = run_ok(&as_strs(&register_args(&[
        "--model",
        &m,
        "--out",
        &s(&registered),
        "--json",
    ])));
    let stages = stage_names(&summary);
    assert_eq!(stages, ["similarity", "model", "affine", "nonrigid"]);
    let rms = registered_to_scan_rms(&summary);
    assert!(rms < 1.0, "registered → scan RMS {rms} mm");
    assert!(registered.exists() && dir.path().join("registered.ply.transform.json").exists());
    // A template none of the model's PCAs fits (another vertex count): one line, no output.
    let never = dir.path().join("never.ply");
    fails_in_one_line(
        &[
            "register",
            "--template",
            &s(&d.join("pairs/p001/skull.ply")),
            "--target",
            &s(&d.join("template/skull.ply")),
            "--model",
            &m,
            "--out",
            &s(&never),
        ],
        "model.cranio",
        &never,
    );

    // The template's mandible as an articulated part (its weights ≥ ½ as the mask): the part's
    // iterations follow the affine ones (stage "affine"), and the fit ends on the scan.
    let template = built_in_template(&TemplateOptions::coarse());
    let mandible: String = (template.mandible.as_ref().unwrap().skull_weights.iter())
        .enumerate()
        .filter(|(_, &w)| w >= 0.5)
        .map(|(v, _)| format!("{v}\n"))
        .collect();
    let part = dir.path().join("mandible.txt");
    std::fs::write(&part, mandible).unwrap();
    let with_part = dir.path().join("with_part.ply");
    let summary = run_ok(&as_strs(&register_args(&[
        "--part",
        &s(&part),
        "--out",
        &s(&with_part),
        "--json",
    ])));
    let part_rms = registered_to_scan_rms(&summary);
    assert!(
        part_rms < 1.0,
        "with the part: registered → scan RMS {part_rms} mm"
    );
    // The normal offset: its iterations are a stage of their own between the affine and the
    // nonrigid ones, and the fit ends on the scan.
    let with_offset = dir.path().join("with_offset.ply");
    let summary = run_ok(&as_strs(&register_args(&[
        "--normal-offset",
        "3",
        "--out",
        &s(&with_offset),
        "--json",
    ])));
    let names = stage_names(&summary);
    let at = |name: &str| names.iter().position(|n| *n == name);
    assert!(
        at("affine").is_some()
            && at("affine") < at("normal offset")
            && at("normal offset") < at("nonrigid"),
        "stages {names:?}"
    );
    let offset_iterations = summary["stages"][at("normal offset").unwrap()]["iterations"]
        .as_u64()
        .unwrap();
    assert!((1..=3).contains(&offset_iterations), "{offset_iterations}");
    let offset_rms = registered_to_scan_rms(&summary);
    assert!(
        offset_rms < 1.0,
        "with the normal offset: registered → scan RMS {offset_rms} mm"
    );
    // The pair's skin guided by its skull's registration: no similarity or affine stage, the
    // normal offset before the nonrigid one, and the fit ends on the scan.
    let guided = dir.path().join("guided.ply");
    let guide_args = |template_skull: &str, extra: &[&str]| -> Vec<String> {
        [
            "register",
            "--template",
            &s(&d.join("template/skin.ply")),
            "--target",
            &s(&d.join("pairs/p001/skin.ply")),
            "--guide-template",
            template_skull,
            "--guide",
            &s(&with_part),
        ]
        .iter()
        .chain(extra)
        .map(|a| a.to_string())
        .collect()
    };
    let summary = run_ok(&as_strs(&guide_args(
        &template_skull,
        &["--normal-offset", "3", "--out", &s(&guided), "--json"],
    )));
    let names = stage_names(&summary);
    assert_eq!(names, ["normal offset", "nonrigid"]);
    let guided_rms = registered_to_scan_rms(&summary);
    assert!(
        guided_rms < 1.0,
        "guided: registered → scan RMS {guided_rms} mm"
    );
    // Bad input: a guide that is not a registration of its template is one line naming it.
    fails_in_one_line(
        &as_strs(&guide_args(
            &s(&d.join("template/skin.ply")),
            &["--out", &s(&never)],
        )),
        "with_part.ply",
        &never,
    );

    // Bad input: an empty part mask is one line naming it, and nothing is written.
    let empty = dir.path().join("empty.txt");
    std::fs::write(&empty, "").unwrap();
    fails_in_one_line(
        &as_strs(&register_args(&["--part", &s(&empty), "--out", &s(&never)])),
        "empty.txt",
        &never,
    );

    // Bad input: a reach that is not a positive distance is one line, and nothing is written.
    fails_in_one_line(
        &as_strs(&register_args(&["--reach", "0", "--out", &s(&never)])),
        "--reach",
        &never,
    );
    fails_in_one_line(
        &as_strs(&register_args(&[
            "--first-step-iterations",
            "0",
            "--out",
            &s(&never),
        ])),
        "--first-step-iterations",
        &never,
    );

    // Bad input: a corrupt model is one line naming it, and nothing is written.
    let bad = dir.path().join("bad.cranio");
    std::fs::write(&bad, b"not a model").unwrap();
    let never = dir.path().join("never");
    fails_in_one_line(
        &[
            "skull-from-face",
            "--model",
            &s(&bad),
            "--face",
            &s(&face),
            "--out",
            &s(&never),
        ],
        "bad.cranio",
        &never,
    );
}

/// `cranio args` exits non-zero with one line on stderr that contains `names` and writes nothing
/// at `output`.
fn fails_in_one_line(args: &[&str], names: &str, output: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_cranio"))
        .args(args)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains(names), "{stderr}");
    assert!(!output.exists());
}
