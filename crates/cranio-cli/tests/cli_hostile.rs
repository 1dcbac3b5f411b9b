//! The reproductions of issue #30 as a user runs them: each ends with a one-line error naming
//! the file and the cause (or a correct result), never a panic or a hang, and leaves nothing at
//! the output path — no temp file either.

use cranio_testkit::folder_entries as entries;
use cranio_testkit::hostile_dicom::{declared_length, deflate, nested_sequences};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs `cranio` with `args` (and `env`), killing it after a minute (a hang fails the test).
fn cranio_with(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cranio"))
        .args(args)
        .envs(env.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the cranio binary runs");
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            panic!("cranio {args:?} did not finish within a minute");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn cranio(args: &[&str]) -> Output {
    cranio_with(args, &[])
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("temp paths are UTF-8")
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../cranio/tests/fixtures/hostile")
        .join(name)
}

/// Writes each `(name, bytes)` into `dir`; returns the paths.
fn write_files(dir: &Path, files: &[(&str, &[u8])]) -> Vec<PathBuf> {
    (files.iter())
        .map(|(name, bytes)| {
            let path = dir.join(name);
            std::fs::write(&path, bytes).unwrap();
            path
        })
        .collect()
}

/// The one stderr line of a failed run (exit code 1, no Rust panic message).
fn error_line(out: &Output) -> String {
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one line of error, got: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    lines[0].to_owned()
}

#[test]
fn two_vertex_elements_convert_to_an_error_and_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("d.ply");
    std::fs::copy(fixture("two_vertex_elements.ply"), &input).unwrap();
    let output = dir.path().join("o.ply");
    let line = error_line(&cranio(&["convert", path_str(&input), path_str(&output)]));
    assert_eq!(
        line,
        format!(
            "error: {}: bad header: line 7: a second \"vertex\" element",
            input.display()
        )
    );
    assert_eq!(entries(dir.path()), ["d.ply"]);
}

#[test]
fn an_endless_element_is_read_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("h.ply");
    std::fs::copy(fixture("endless_element.ply"), &input).unwrap();
    let out = cranio(&["info", path_str(&input), "--json"]);
    assert!(out.status.success(), "{out:?}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["vertices"], 3);
    assert_eq!(summary["faces"], 0);
}

#[test]
fn coordinates_beyond_f32_do_not_become_inf_in_stl() {
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("o.stl");
    let input = fixture("huge_coordinates.obj");
    let line = error_line(&cranio(&["convert", path_str(&input), path_str(&output)]));
    assert_eq!(
        line,
        format!(
            "error: {}: vertex 0: coordinate 1e308 is beyond the range of 32-bit floats",
            output.display()
        )
    );
    assert!(entries(dir.path()).is_empty());
}

#[test]
fn dicom_nesting_and_lengths_are_refused_by_extract() {
    for (bytes, cause) in [
        (nested_sequences(30_000), "sequences nested deeper than 64"),
        (
            deflate(&nested_sequences(30_000)),
            "sequences nested deeper than 64",
        ),
        (
            declared_length(0xFFFF_FFF0, 1024),
            "declares a length of 4294967280 bytes",
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let series = dir.path().join("series");
        std::fs::create_dir(&series).unwrap();
        let slice = series.join("IM0001.dcm");
        std::fs::write(&slice, bytes).unwrap();
        let out = dir.path().join("out");
        let line = error_line(&cranio(&[
            "extract",
            "--ct",
            path_str(&series),
            "--out",
            path_str(&out),
        ]));
        assert!(line.contains(&format!("{}: ", slice.display())), "{line}");
        assert!(line.contains(cause), "{line}");
        assert!(!out.exists());
    }
}

#[test]
fn a_dataset_id_that_climbs_out_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("data/set");
    std::fs::create_dir_all(&dataset).unwrap();
    for name in ["skull.ply", "skin.ply", "pair_skull.ply", "pair_skin.ply"] {
        std::fs::write(dataset.join(name), "ply").unwrap();
    }
    let json = serde_json::json!({
        "template": {"skull": "skull.ply", "skin": "skin.ply"},
        "pairs": [{"id": "../../../escape_zone/evil", "skull": "pair_skull.ply",
                   "skin": "pair_skin.ply"}],
    });
    std::fs::write(dataset.join("dataset.json"), json.to_string()).unwrap();
    let model = dir.path().join("work/m.cranio");
    let line = error_line(&cranio(&[
        "build",
        "--dataset",
        path_str(&dataset),
        "--out",
        path_str(&model),
    ]));
    assert!(
        line.starts_with(&format!(
            "error: {}: pairs[0]: id \"../../../escape_zone/evil\" is not a plain name",
            dataset.join("dataset.json").display()
        )),
        "{line}"
    );
    assert_eq!(entries(dir.path()), ["data"]);
}

#[test]
fn stale_temp_files_are_removed_and_fresh_ones_kept() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.obj");
    std::fs::write(&input, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    // What a SIGKILLed run leaves: its temp file, here two hours old.
    let stale = dir.path().join(".o.ply.999999.0.tmp");
    let fresh = dir.path().join(".o.ply.999999.1.tmp");
    for path in [&stale, &fresh] {
        std::fs::write(path, [0u8; 1000]).unwrap();
    }
    let two_hours_ago = std::time::SystemTime::now() - Duration::from_secs(7200);
    std::fs::File::options()
        .write(true)
        .open(&stale)
        .unwrap()
        .set_modified(two_hours_ago)
        .unwrap();
    let output = dir.path().join("o.ply");
    let out = cranio(&["convert", path_str(&input), path_str(&output)]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(
        entries(dir.path()),
        [".o.ply.999999.1.tmp", "in.obj", "o.ply"]
    );
}

#[cfg(debug_assertions)]
#[test]
fn a_panic_is_one_line_and_exit_code_70() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.obj");
    std::fs::write(&input, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let out = cranio_with(&["info", path_str(&input)], &[("CRANIO_TEST_PANIC", "1")]);
    assert_eq!(out.status.code(), Some(70), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(
        lines[0].starts_with("error: internal error in info: CRANIO_TEST_PANIC is set at ")
            && lines[0].ends_with(" (please report)"),
        "{}",
        lines[0]
    );
}

/// Bad mesh inputs for every command that reads a mesh: each run fails with one line naming
/// the bad file, and writes nothing.
#[test]
fn bad_mesh_inputs_fail_in_one_line_for_every_mesh_command() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.ply");
    cranio::io::write_mesh(
        &good,
        &cranio::shapes::icosphere(cranio::DVec3::ZERO, 50.0, 2),
    )
    .unwrap();
    let radii = dir.path().join("radii.txt");
    std::fs::write(&radii, "1\n").unwrap();
    let bad_inputs: [(&str, &[u8]); 4] = [
        ("empty.ply", b""),
        ("obj_text.ply", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        ("nan.obj", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        (
            "one_vertex_element_twice.ply",
            include_bytes!("../../cranio/tests/fixtures/hostile/two_vertex_elements.ply"),
        ),
    ];
    let mut bad_paths = write_files(dir.path(), &bad_inputs);
    let folder = dir.path().join("folder.ply");
    std::fs::create_dir(&folder).unwrap();
    bad_paths.extend([folder, dir.path().join("missing.ply")]);
    let out = dir.path().join("out");
    let converted = dir.path().join("converted.ply");
    let (good, out_s, radii) = (path_str(&good), path_str(&out), path_str(&radii));
    for bad in &bad_paths {
        let b = path_str(bad);
        let runs: [Vec<&str>; 8] = [
            vec!["info", b],
            vec!["convert", b, path_str(&converted)],
            vec!["render", b, "--out", out_s],
            vec![
                "register",
                "--template",
                b,
                "--target",
                good,
                "--out",
                out_s,
            ],
            vec![
                "register",
                "--template",
                good,
                "--target",
                b,
                "--out",
                out_s,
            ],
            vec![
                "compare",
                "--reference",
                b,
                "--estimate",
                good,
                "--out",
                out_s,
            ],
            vec!["offset", "--skull", b, "--radii", radii, "--out", out_s],
            vec!["fstt", "--skull", good, "--skin", b, "--out", out_s],
        ];
        for args in runs {
            let output = cranio(&args);
            let line = error_line(&output);
            assert!(line.starts_with(&format!("error: {b}")), "{args:?}: {line}");
            assert!(!out.exists() && !converted.exists(), "{args:?}");
        }
    }
}

#[path = "view_support/mod.rs"]
mod view_support;

/// The meshes of `model`'s mean (Eq. 5 at `w = 0`): its skin and its skull.
fn mean_meshes(
    model: &cranio::model::CranioModel,
) -> (cranio::mesh::TriMesh, cranio::mesh::TriMesh) {
    let ml = &model.multilinear;
    let points = |x: &[f32]| -> Vec<cranio::DVec3> {
        x.chunks_exact(3)
            .map(|p| cranio::DVec3::new(p[0].into(), p[1].into(), p[2].into()))
            .collect()
    };
    (
        cranio::mesh::TriMesh::new(points(&ml.mean[..3 * ml.n_skin]), model.skin_faces.clone()),
        cranio::mesh::TriMesh::new(points(&ml.mean[3 * ml.n_skin..]), model.skull_faces.clone()),
    )
}

/// The bad-input matrix of issue #30 for every command that reads a model: a bad model file
/// (empty, another format, non-finite, a mesh, a folder that is no authors' model, missing) or a
/// bad scan beside a good model (the same, plus a single triangle and a skull in another
/// topology): each run fails in one line naming the bad file, and writes nothing.
#[test]
fn bad_models_and_scans_fail_in_one_line_for_every_model_command() {
    let dir = tempfile::tempdir().unwrap();
    let model = view_support::phantom_model();
    let model_path = dir.path().join("model.cranio");
    model.save(&model_path).unwrap();
    let (skin, skull) = mean_meshes(&model);
    let (face, good_skull) = (dir.path().join("face.ply"), dir.path().join("skull.ply"));
    cranio::io::write_mesh(&face, &skin).unwrap();
    cranio::io::write_mesh(&good_skull, &skull).unwrap();
    let other_topology = dir.path().join("other_topology.ply");
    cranio::io::write_mesh(
        &other_topology,
        &cranio::shapes::icosphere(cranio::DVec3::ZERO, 80.0, 2),
    )
    .unwrap();
    let bad_files: [(&str, &[u8]); 4] = [
        ("empty.ply", b""),
        ("obj_text.ply", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        ("nan.obj", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        (
            "one_triangle.obj",
            b"v 0 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n",
        ),
    ];
    let mut bad = write_files(dir.path(), &bad_files);
    let folder = dir.path().join("not_a_model");
    std::fs::create_dir(&folder).unwrap();
    std::fs::write(folder.join("notes.txt"), "").unwrap();
    bad.extend([folder, dir.path().join("missing.cranio")]);
    let out = dir.path().join("out");
    let (m, f, s, o) = (
        path_str(&model_path),
        path_str(&face),
        path_str(&good_skull),
        path_str(&out),
    );
    let check = |args: &[&str], culprit: &str| {
        let line = error_line(&cranio(args));
        assert!(
            line.starts_with(&format!("error: {culprit}")),
            "{args:?}: {line}"
        );
        assert!(!out.exists(), "{args:?} wrote {o}");
    };
    for b in bad.iter().map(|p| path_str(p)) {
        // A bad model beside good scans, then a bad scan beside a good model.
        for (model, face, skull) in [(b, f, s), (m, b, b)] {
            check(
                &[
                    "skull-from-face",
                    "--model",
                    model,
                    "--face",
                    face,
                    "--out",
                    o,
                ],
                b,
            );
            check(
                &[
                    "face-from-skull",
                    "--model",
                    model,
                    "--skull",
                    skull,
                    "--out",
                    o,
                ],
                b,
            );
            let weight = [
                "weight",
                "--model",
                model,
                "--face",
                face,
                "--fstt-sigma",
                "1",
            ];
            check(&[&weight[..], &["--out", o]].concat(), b);
            check(
                &[
                    "cephalometry",
                    "--model",
                    model,
                    "--skull",
                    skull,
                    "--out",
                    o,
                ],
                b,
            );
        }
        check(&["instance", "--model", b, "--out", o], b);
        check(&["view", "--model", b, "--port", "0"], b);
    }
    let t = path_str(&other_topology);
    check(&["cephalometry", "--model", m, "--skull", t, "--out", o], t);
    // A model whose template does not match the registration's template.
    let register = ["register", "--template", t, "--target", f, "--model", m];
    check(&[&register[..], &["--out", o]].concat(), m);
}

/// A NIfTI-1 header (int16, 4 × 4 × 4, 1 mm) with a NaN `scl_slope`, then its voxels.
fn nifti_with_nan_scaling() -> Vec<u8> {
    let volume = cranio::ct::Volume::new([4, 4, 4], vec![0.0; 64], glam::DAffine3::IDENTITY);
    let mut bytes = cranio::io::volume::nifti::encode_nifti(&volume);
    bytes[112..116].copy_from_slice(&f32::NAN.to_le_bytes());
    bytes
}

/// The bad-input matrix of issue #30 for the commands that read datasets, CTs, CT folders and
/// templates (build, evaluate, extract, dataset, phantom): empty file, another format, NaN/inf,
/// a folder, a missing path, a single triangle, a template in metres. Each run fails in one line
/// naming the bad file, and nothing appears at the output path.
#[test]
fn bad_datasets_cts_and_templates_fail_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let sphere = cranio::shapes::icosphere(cranio::DVec3::ZERO, 80.0, 2);
    let metres = sphere.transformed(&glam::DAffine3::from_scale(cranio::DVec3::splat(1e-3)));
    for (name, mesh) in [
        ("skull.ply", &sphere),
        ("skin.ply", &sphere),
        ("metres.ply", &metres),
    ] {
        cranio::io::write_mesh(&d.join(name), mesh).unwrap();
    }
    let files: [(&str, &[u8]); 6] = [
        ("empty.json", b""),
        ("text.json", b"not json at all"),
        ("inf.obj", b"v inf 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        ("triangle.obj", b"v 0 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n"),
        ("empty.nii", b""),
        ("junk.dcm", b"v 0 0 0\n"),
    ];
    write_files(d, &files);
    std::fs::write(d.join("nan.nii"), nifti_with_nan_scaling()).unwrap();
    for folder in ["empty_folder", "junk_folder"] {
        std::fs::create_dir(d.join(folder)).unwrap();
    }
    std::fs::copy(d.join("junk.dcm"), d.join("junk_folder/IM1.dcm")).unwrap();
    // A dataset whose template skull is non-finite (two pairs, so that evaluate reads it).
    let dataset = d.join("bad_template");
    std::fs::create_dir(&dataset).unwrap();
    std::fs::copy(d.join("inf.obj"), dataset.join("inf.obj")).unwrap();
    std::fs::copy(d.join("skin.ply"), dataset.join("skin.ply")).unwrap();
    let pair = |id: &str| serde_json::json!({"id": id, "skull": "skin.ply", "skin": "skin.ply"});
    let json = serde_json::json!({"template": {"skull": "inf.obj", "skin": "skin.ply"},
                                  "pairs": [pair("a"), pair("b")]});
    std::fs::write(dataset.join("dataset.json"), json.to_string()).unwrap();

    let p = |name: &str| d.join(name).display().to_string();
    let out = d.join("out");
    let o = path_str(&out);
    let check = |args: &[&str], culprit: &str| {
        let line = error_line(&cranio(args));
        assert!(
            line.starts_with("error: ") && line.contains(culprit),
            "{args:?}: {line}"
        );
        assert!(!out.exists(), "{args:?} wrote {o}");
    };
    let not_datasets = [
        "empty.json",
        "text.json",
        "skull.ply",
        "empty_folder",
        "missing.json",
    ];
    for bad in not_datasets.map(p) {
        check(&["build", "--dataset", &bad, "--out", o], &bad);
        check(&["evaluate", "--dataset", &bad, "--report", o], &bad);
    }
    let inf = dataset.join("inf.obj").display().to_string();
    check(
        &[
            "build",
            "--dataset",
            path_str(&dataset),
            "--out",
            o,
            "--quick",
        ],
        &inf,
    );
    let evaluate = ["evaluate", "--dataset", path_str(&dataset), "--folds", "2"];
    check(&[&evaluate[..], &["--quick", "--report", o]].concat(), &inf);

    let not_cts = [
        "empty.nii",
        "skull.ply",
        "nan.nii",
        "empty_folder",
        "junk_folder",
        "missing.nii",
    ];
    for bad in not_cts.map(p) {
        check(&["extract", "--ct", &bad, "--out", o], &bad);
    }
    check(
        &["extract", "--ct", &p("junk_folder"), "--out", o],
        &p("junk_folder/IM1.dcm"),
    );
    for bad in ["skull.ply", "empty_folder", "junk_folder", "missing"].map(p) {
        check(&["dataset", "--ct-dir", &bad, "--out", o], &bad);
    }

    let not_templates = [
        "empty.json",
        "text.json",
        "inf.obj",
        "triangle.obj",
        "metres.ply",
    ];
    for bad in not_templates
        .into_iter()
        .chain(["empty_folder", "missing.ply"])
        .map(p)
    {
        let (skull, skin) = (p("skull.ply"), p("skin.ply"));
        for (skull, skin) in [(&bad, &skin), (&skull, &bad)] {
            check(
                &[
                    "phantom",
                    "--out",
                    o,
                    "--subjects",
                    "1",
                    "--template-skull",
                    skull,
                    "--template-skin",
                    skin,
                ],
                &bad,
            );
        }
    }
}

/// The smallest inputs the mesh commands accept give correct results: a single triangle reads,
/// converts and renders; a scan in metres registers onto itself in its own frame, and `compare`
/// warns about a pair in different units but measures them as given.
#[test]
fn a_triangle_and_a_scan_in_metres_give_correct_results_or_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let triangle = d.join("triangle.obj");
    std::fs::write(&triangle, "v 0 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n").unwrap();
    let converted = d.join("triangle.ply");
    let out = cranio(&["convert", path_str(&triangle), path_str(&converted)]);
    assert!(out.status.success(), "{out:?}");
    let back = cranio::io::read_mesh(&converted).unwrap();
    assert_eq!(back.faces, [[0, 1, 2]]);
    assert_eq!(
        back.positions,
        [
            cranio::DVec3::ZERO,
            cranio::DVec3::X * 10.0,
            cranio::DVec3::Y * 10.0
        ]
    );
    let png = d.join("triangle.png");
    let out = cranio(&["render", path_str(&triangle), "--out", path_str(&png)]);
    assert!(out.status.success(), "{out:?}");
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));

    let sphere = cranio::shapes::icosphere(cranio::DVec3::ZERO, 80.0, 2);
    let template = cranio::shapes::icosphere(cranio::DVec3::new(3.0, -2.0, 1.0), 70.0, 2);
    let metres = sphere.transformed(&glam::DAffine3::from_scale(cranio::DVec3::splat(1e-3)));
    let names = ["sphere_mm.ply", "template.ply", "sphere_m.ply"];
    for (name, mesh) in names.iter().zip([&sphere, &template, &metres]) {
        cranio::io::write_mesh(&d.join(name), mesh).unwrap();
    }
    let register = |target: &str, out: &str| {
        let (t, s, o) = (d.join("template.ply"), d.join(target), d.join(out));
        let run = cranio(&[
            "register",
            "--template",
            path_str(&t),
            "--target",
            path_str(&s),
            "--out",
            path_str(&o),
        ]);
        assert!(run.status.success(), "{run:?}");
        cranio::io::read_mesh(&o).unwrap()
    };
    // The fit lies on the target in the target's frame: every vertex within 1 % of the target's
    // size of its surface, in mm and in metres alike (a result in the wrong unit would be off by
    // about the whole size).
    for (target, mesh, out) in [
        ("sphere_mm.ply", &sphere, "reg_mm.ply"),
        ("sphere_m.ply", &metres, "reg_m.ply"),
    ] {
        let fitted = register(target, out);
        let b = mesh.bounding_box();
        let size = (b.max - b.min).length();
        let worst = cranio::eval::surface_distances(mesh, &fitted.positions)
            .into_iter()
            .fold(0.0, f64::max);
        assert!(
            worst <= 0.01 * size,
            "{target}: a vertex {worst} from the target of size {size}"
        );
    }

    let (reference, estimate) = (d.join("sphere_mm.ply"), d.join("sphere_m.ply"));
    let out = cranio(&[
        "compare",
        "--reference",
        path_str(&reference),
        "--estimate",
        path_str(&estimate),
        "--json",
    ]);
    assert!(out.status.success(), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("warning: ") && stderr.contains("are both in mm?"),
        "{stderr}"
    );
    // Each estimate vertex lies 0.08 mm from the centre: its distance to the 80 mm sphere mesh
    // is between the mesh's inradius and its circumradius (80), less 0.08.
    let inradius = (sphere.faces.iter())
        .map(|f| {
            let [a, b, c] = f.map(|i| sphere.positions[i as usize]);
            (b - a).cross(c - a).normalize().dot(a).abs()
        })
        .fold(f64::INFINITY, f64::min);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rms = report["rms_mm"].as_f64().unwrap();
    assert!(
        (inradius - 0.08..=80.0 - 0.08).contains(&rms),
        "rms {rms}, inradius {inradius}"
    );
}
