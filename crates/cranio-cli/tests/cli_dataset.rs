//! `cranio dataset` as a user runs it: phantom CTs (and the real headsq CT when present) give one
//! `qc.csv` row each with the expected status, a broken CT is listed as failed (not dropped), a
//! re-run extracts nothing again, and a bad options CSV is one clear line.

use cranio::phantom::{
    built_in_template, write_dataset, CtOptions, DatasetOptions, TemplateOptions,
};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

fn cranio() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cranio"))
}

/// `qc.csv` as id → (status, calvaria, reasons).
fn qc_rows(dataset: &Path) -> BTreeMap<String, (String, String, String)> {
    let text = std::fs::read_to_string(dataset.join("qc.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (id, status, calvaria, reasons) = (
        column("id"),
        column("status"),
        column("calvaria"),
        column("reasons"),
    );
    lines
        .map(|line| {
            // Reasons may be quoted and hold commas: split around them from both ends.
            let cells: Vec<&str> = line.split(',').collect();
            let tail = header.len() - 1 - reasons;
            let reasons_text = cells[reasons..cells.len() - tail].join(",");
            let from_end = |c: usize| cells[cells.len() - (header.len() - c)].to_owned();
            (
                cells[id].to_owned(),
                (cells[status].to_owned(), from_end(calvaria), reasons_text),
            )
        })
        .collect()
}

fn run_dataset(ct_dir: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let output = cranio()
        .args(["dataset", "--ct-dir"])
        .arg(ct_dir)
        .arg("--out")
        .arg(out)
        .args(["--json", "--jobs", "2"])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

#[test]
fn phantom_cts_give_one_row_each_failures_are_listed_and_reruns_reuse() {
    let dir = tempfile::tempdir().unwrap();
    let phantom = dir.path().join("phantom");
    let template = built_in_template(&TemplateOptions::coarse());
    let options = DatasetOptions {
        subjects: 2,
        seed: 3,
        test_fraction: 0.0,
        ct: Some(CtOptions {
            voxel: 1.5,
            ..CtOptions::default()
        }),
        ..DatasetOptions::default()
    };
    write_dataset(&phantom, &template, &options, |_| {}).unwrap();
    let cts = dir.path().join("cts");
    std::fs::create_dir_all(cts.join("nested")).unwrap();
    std::fs::copy(phantom.join("ct/p001.nii.gz"), cts.join("p001.nii.gz")).unwrap();
    std::fs::copy(
        phantom.join("ct/p002.nii.gz"),
        cts.join("nested/p002.nii.gz"),
    )
    .unwrap();
    std::fs::write(cts.join("broken.nii"), b"not a NIfTI file").unwrap();
    std::fs::write(cts.join("notes.txt"), b"ignored").unwrap();
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(phantom.join("dataset.json")).unwrap())
            .unwrap();
    let has_calvaria: BTreeMap<String, bool> = truth["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["id"].as_str().unwrap().to_owned(),
                p["has_calvaria"].as_bool().unwrap_or(true),
            )
        })
        .collect();

    let out = dir.path().join("dataset");
    let summary = run_dataset(&cts, &out, &[]);
    assert_eq!(summary["series_found"], 3, "{summary}");
    assert_eq!(summary["ignored_files"], 1, "{summary}");
    assert_eq!(summary["reused"], 0);
    let rows = qc_rows(&out);
    assert_eq!(rows.len(), 3, "{rows:?}");
    let (status, _, reasons) = &rows["broken"];
    assert_eq!(status, "failed");
    assert!(reasons.contains("broken.nii"), "{reasons}");
    for id in ["p001", "p002"] {
        let (status, calvaria, reasons) = &rows[id];
        if has_calvaria[id] {
            assert_eq!(status, "ok", "{id}: {reasons}");
            assert_eq!(calvaria, "present", "{id}");
        } else {
            assert_eq!(status, "failed", "{id}");
            assert_eq!(calvaria, "missing", "{id}");
        }
    }
    let dataset = cranio::io::dataset::Dataset::read(&out.join("dataset.json")).unwrap();
    let ok: Vec<&str> = rows
        .iter()
        .filter(|(_, r)| r.0 == "ok")
        .map(|(id, _)| id.as_str())
        .collect();
    let mut pairs: Vec<&str> = dataset.pairs.iter().map(|p| p.id.as_str()).collect();
    pairs.sort_unstable();
    assert_eq!(pairs, ok);
    assert!(out.join("skulls.png").is_file());
    assert!(
        !out.join("faces.png").exists(),
        "faces only with --qc-faces"
    );

    // A re-run extracts nothing again and writes the same rows.
    let before = std::fs::read_to_string(out.join("qc.csv")).unwrap();
    let summary = run_dataset(&cts, &out, &["--qc-faces"]);
    assert_eq!(summary["reused"], 3, "{summary}");
    assert_eq!(std::fs::read_to_string(out.join("qc.csv")).unwrap(), before);
    assert!(out.join("faces.png").is_file());

    // Per-CT options: an impossible bone threshold fails that CT alone, with the reason.
    let csv = dir.path().join("options.csv");
    std::fs::write(&csv, "id,path,bone_hu\np001,,100000\n").unwrap();
    run_dataset(&cts, &out, &["--options", csv.to_str().unwrap()]);
    let rows = qc_rows(&out);
    assert_eq!(rows["p001"].0, "failed");
    assert!(
        rows["p001"].2.contains("bone threshold"),
        "{:?}",
        rows["p001"]
    );

    // A bad CSV is one clear line naming the file and line.
    std::fs::write(&csv, "id,bone_hu\np001,abc\n").unwrap();
    let output = cranio()
        .args(["dataset", "--ct-dir"])
        .arg(&cts)
        .arg("--out")
        .arg(&out)
        .arg("--options")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("options.csv:2: bone_hu \"abc\" is not a number"),
        "{stderr}"
    );
}

#[test]
fn the_real_headsq_ct_passes_with_its_thresholds_and_a_cut_calvaria() {
    let Some(headsq) = cranio_testkit::shared_data("vtk-headsq/headsq.nii.gz") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let cts = dir.path().join("cts");
    std::fs::create_dir_all(&cts).unwrap();
    std::fs::copy(&headsq, cts.join("headsq.nii.gz")).unwrap();
    let csv = dir.path().join("options.csv");
    // Raw scanner units (the data's README): skin 500, bone 1150.
    std::fs::write(&csv, "path,skin_hu,bone_hu\nheadsq.nii.gz,500,1150\n").unwrap();
    let out = dir.path().join("dataset");
    let summary = run_dataset(&cts, &out, &["--options", csv.to_str().unwrap()]);
    assert_eq!(summary["ok"], 1, "{summary}");
    let rows = qc_rows(&out);
    let (status, calvaria, reasons) = &rows["headsq"];
    assert_eq!(status, "ok", "{reasons}");
    // headsq runs nose to neck: its field of view ends above the skull and the skin alike.
    assert_eq!(calvaria, "cut_by_field_of_view");
}
