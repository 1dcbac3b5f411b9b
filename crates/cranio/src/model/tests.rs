//! Model file and authors' folder round trips, corruption and inconsistency errors, and the
//! Bielefeld mean model (skipped when `shared/data` is absent).

use super::*;
use crate::io::authors_model::{self, write_authors_model};
use crate::io::model_file;
use crate::multilinear::tests::bilinear_data;
use crate::multilinear::HosvdOptions;
use crate::pca::PcaOptions;
use crate::rng::Rng;
use crate::shapes::icosphere;
use faer::Mat;
use glam::DVec3;

/// A complete bundle on a 42-vertex skin sphere (r = 100) around a 42-vertex skull sphere
/// (r = 80): multilinear model with design, linear model, PCA models, masks, metadata.
pub(crate) fn tiny_model(seed: u64) -> CranioModel {
    let skin = icosphere(DVec3::ZERO, 100.0, 1);
    let skull = icosphere(DVec3::ZERO, 80.0, 1);
    let mut data = bilinear_data(skin.vertex_count(), skull.vertex_count(), 2, 2, 0.01, seed);
    let mean: Vec<f32> = skin
        .positions
        .iter()
        .chain(&skull.positions)
        .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let d = data.d_vert();
    for (i, x) in data.samples.iter_mut().enumerate() {
        *x += mean[i % d] - data.mean[i % d];
    }
    data.mean = mean;
    let multilinear = MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap();
    let linear = LinearModel::from_data(&data, data.d_skull + data.d_fstt).unwrap();
    let mut rng = Rng::new(seed);
    let pca = |dimension: usize, rng: &mut Rng| {
        let samples: Vec<Vec<f64>> = (0..5)
            .map(|_| (0..dimension).map(|_| rng.normal()).collect())
            .collect();
        Pca::fit(&samples, &PcaOptions::default()).unwrap()
    };
    let pca_skull = pca(3 * skull.vertex_count(), &mut rng);
    let pca_fstt = pca(21, &mut rng);
    let mut masks = BTreeMap::new();
    masks.insert("skull_outer".to_string(), (0..42).step_by(2).collect());
    masks.insert("skin_nose".to_string(), vec![1, 5, 41]);
    masks.insert("skull_teeth".to_string(), Vec::new());
    let mut metadata = serde_json::Map::new();
    metadata.insert("command".into(), "cranio build --quick".into());
    metadata.insert("licence".into(), "CC BY-NC-SA 4.0".into());
    CranioModel {
        multilinear,
        linear: Some(linear),
        skin_faces: skin.faces,
        skull_faces: skull.faces,
        masks,
        pca_skull: Some(pca_skull),
        pca_head: None,
        pca_fstt: Some(pca_fstt),
        metadata,
    }
}

fn error_of(bytes: &[u8]) -> String {
    match model_file::parse(bytes, "m.cranio") {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn model_file_round_trips_exactly_and_is_deterministic() {
    let model = tiny_model(1);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.cranio");
    model.save(&path).unwrap();
    let back = CranioModel::load(&path).unwrap();
    assert_eq!(back, model);
    assert!(back.multilinear.design_skull.is_some());
    assert_eq!(std::fs::read(&path).unwrap(), model_file::to_bytes(&model));
    assert_eq!(
        model_file::to_bytes(&model),
        model_file::to_bytes(&tiny_model(1))
    );
    // A bundle without the optional parts round-trips too.
    let mut bare = model;
    bare.linear = None;
    bare.pca_skull = None;
    bare.pca_fstt = None;
    bare.multilinear.design_fstt = None;
    bare.masks.clear();
    bare.metadata.clear();
    let back = model_file::parse(&model_file::to_bytes(&bare), "bare").unwrap();
    assert_eq!(back, bare);
}

#[test]
fn corrupt_files_are_one_line_errors_never_panics() {
    let model = tiny_model(2);
    let bytes = model_file::to_bytes(&model);
    // A flipped bit in the tensor data fails the checksum.
    let mut flipped = bytes.clone();
    let last = flipped.len() - 10;
    flipped[last] ^= 0x10;
    let e = error_of(&flipped);
    assert!(e.starts_with("m.cranio: checksum mismatch"), "{e}");
    // Truncations and byte flips anywhere: errors, no panic.
    for cut in [0, 7, 8, 100, bytes.len() / 2, bytes.len() - 1] {
        let e = error_of(&bytes[..cut]);
        assert!(!e.contains('\n') && e.starts_with("m.cranio: "), "{e}");
    }
    let mut rng = Rng::new(9);
    for _ in 0..200 {
        let mut corrupt = bytes.clone();
        let at = rng.below(corrupt.len());
        corrupt[at] = corrupt[at].wrapping_add(1 + rng.below(255) as u8);
        let result = model_file::parse(&corrupt, "m.cranio");
        if let Err(e) = result {
            assert!(!e.to_string().contains('\n'));
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("none.cranio");
    let e = CranioModel::load(&missing).unwrap_err().to_string();
    assert!(e.starts_with(&missing.display().to_string()), "{e}");
    let short = dir.path().join("short.cranio");
    std::fs::write(&short, b"abc").unwrap();
    assert!(CranioModel::load(&short)
        .unwrap_err()
        .to_string()
        .contains("truncated"));
}

#[test]
fn inconsistent_models_are_rejected_on_load_with_the_cause() {
    let model = tiny_model(3);
    let mut wrong_u = model.clone();
    wrong_u.multilinear.u_skull = Mat::zeros(4, wrong_u.multilinear.r_skull + 1);
    wrong_u.multilinear.w_mean_skull.push(0.0);
    let e = error_of(&model_file::to_bytes(&wrong_u));
    assert!(e.contains("\"u_skull\" has shape"), "{e}");

    let mut face = model.clone();
    face.skull_faces[3][1] = 42;
    let e = error_of(&model_file::to_bytes(&face));
    assert!(e.contains("\"skull_faces\": index 42"), "{e}");

    let mut mask = model.clone();
    mask.masks.insert("skin_eyes".into(), vec![0, 99]);
    let e = error_of(&model_file::to_bytes(&mask));
    assert!(e.contains("\"mask_skin_eyes\": index 99"), "{e}");

    let mut nan = model.clone();
    nan.multilinear.core[17] = f32::NAN;
    let e = error_of(&model_file::to_bytes(&nan));
    assert!(e.contains("\"core\": non-finite value at index 17"), "{e}");

    let mut linear = model;
    if let Some(l) = linear.linear.as_mut() {
        l.variances.pop();
    }
    let e = error_of(&model_file::to_bytes(&linear));
    assert!(e.contains("\"linear_var\" has shape"), "{e}");
}

/// Issue #30, item 8: the checksum covers the header, so a bit flip that renames a tensor
/// (here `mask_skin_ears` → `mask_skin_earr`) is a checksum error.
#[test]
fn a_renamed_tensor_fails_the_checksum() {
    let mut model = tiny_model(7);
    model.masks.insert("skin_ears".into(), vec![1, 2, 3]);
    let bytes = model_file::to_bytes(&model);
    let at = bytes
        .windows(14)
        .position(|w| w == b"mask_skin_ears")
        .expect("the header names the mask");
    let mut flipped = bytes.clone();
    flipped[at + 13] ^= 0x01; // 's' → 'r'
    let e = error_of(&flipped);
    assert!(e.starts_with("m.cranio: checksum mismatch"), "{e}");
}

/// Issue #30, item 8: values the shapes allow but the model cannot have.
#[test]
fn inconsistent_values_are_rejected_naming_the_tensor() {
    let model = tiny_model(8);
    let mut negative = model.clone();
    if let Some(l) = negative.linear.as_mut() {
        l.variances[1] = -0.5;
    }
    let e = error_of(&model_file::to_bytes(&negative));
    assert!(
        e.contains("\"linear_var\": negative value -0.5 at index 1"),
        "{e}"
    );

    let mut no_rows = model.clone();
    no_rows.multilinear.u_skull = Mat::zeros(0, no_rows.multilinear.r_skull);
    let e = error_of(&model_file::to_bytes(&no_rows));
    assert!(e.contains("\"u_skull\" has 0 rows"), "{e}");

    let mut pca = model.clone();
    let other = pca.pca_fstt.clone();
    pca.pca_skull = other;
    let e = error_of(&model_file::to_bytes(&pca));
    assert!(
        e.contains("\"pca_skull_mean\" has shape [21], expected [126]"),
        "{e}"
    );

    let mut fstt = model.clone();
    fstt.masks.insert("skull_outer".into(), vec![0, 1, 2]);
    let e = error_of(&model_file::to_bytes(&fstt));
    assert!(
        e.contains("\"pca_fstt_mean\" has 21 values, expected 1 to 3"),
        "{e}"
    );

    let mut sd = model;
    sd.multilinear.w_sd_fstt[0] = -1.0;
    let e = error_of(&model_file::to_bytes(&sd));
    assert!(
        e.contains("\"w_sd_fstt\": negative value -1 at index 0"),
        "{e}"
    );
}

#[test]
fn other_formats_and_versions_are_rejected() {
    let model = tiny_model(4);
    let bytes = model_file::to_bytes(&model);
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + header_len]).unwrap();
    for (from, to, expected) in [
        ("\"version\":\"2\"", "\"version\":\"7\"", "version \"7\""),
        (
            "\"format\":\"cranio-model\"",
            "\"format\":\"cranio-other\"",
            "format",
        ),
        ("\"units\":\"mm\"", "\"units\":\"cm\"", "units \"cm\""),
        (
            "\"n_skin\":\"42\"",
            "\"n_skin\":\"43\"",
            "checksum mismatch",
        ),
        (
            "\"n_skull\":\"42\"",
            "\"n_skull\":\"4x\"",
            "n_skull is not a count",
        ),
    ] {
        assert!(header.contains(from), "{header}");
        let edited = header.replacen(from, to, 1);
        assert_eq!(edited.len(), header.len());
        let mut changed = bytes.clone();
        changed[8..8 + header_len].copy_from_slice(edited.as_bytes());
        let e = error_of(&changed);
        assert!(e.contains(expected), "{e}");
    }
}

#[test]
fn authors_folder_loads_and_evaluates_identically() {
    let model = tiny_model(5);
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("LICENSE.txt"),
        "CC BY-NC-SA 4.0 test licence",
    )
    .unwrap();
    write_authors_model(
        dir.path(),
        &model,
        &[3.0, 2.0, 1.0, 0.5],
        &[2.0, 1.0, 0.5, 0.1],
    )
    .unwrap();
    let back = CranioModel::load(dir.path()).unwrap();
    let (a, b) = (&model.multilinear, &back.multilinear);
    assert_eq!(
        (b.n_skin, b.n_skull, b.r_skull, b.r_fstt),
        (a.n_skin, a.n_skull, a.r_skull, a.r_fstt)
    );
    assert_eq!(b.mean, a.mean);
    assert_eq!(b.core, a.core);
    assert_eq!(b.u_skull, a.u_skull);
    assert_eq!(b.u_fstt, a.u_fstt);
    assert_eq!(b.w_mean_skull, a.w_mean_skull, "w̄ = column means of U");
    assert_eq!(b.w_sd_skull, a.w_sd_skull);
    assert!(b.design_skull.is_none() && back.linear.is_none());
    assert_eq!(back.skin_faces, model.skin_faces);
    assert_eq!(back.skull_faces, model.skull_faces);
    for row in [0, 3] {
        let ws: Vec<f64> = (0..a.r_skull).map(|k| a.u_skull[(row, k)]).collect();
        let wf: Vec<f64> = (0..a.r_fstt).map(|k| a.u_fstt[(1, k)]).collect();
        assert_eq!(b.evaluate(&ws, &wf), a.evaluate(&ws, &wf));
    }
    assert_eq!(back.metadata["licence"], "CC BY-NC-SA 4.0 test licence");
    assert_eq!(
        back.metadata["eigenvalues_fstt"],
        serde_json::json!([2.0, 1.0, 0.5, 0.1])
    );
    // The skull sphere lies inside the skin sphere: every skull vertex is on the outer side.
    assert_eq!(back.masks["skull_outer"].len(), 42);
    assert!(!back.masks["skull_eval"].is_empty());
    // The folder model saves as a .cranio file and loads back unchanged.
    let file = dir.path().join("authors.cranio");
    back.save(&file).unwrap();
    assert_eq!(CranioModel::load(&file).unwrap(), back);
}

#[test]
fn authors_folder_with_mismatched_shapes_is_an_error() {
    let model = tiny_model(6);
    let dir = tempfile::tempdir().unwrap();
    let mut wrong = model.clone();
    let rows = wrong.multilinear.u_skull.nrows();
    wrong.multilinear.u_skull =
        Mat::from_fn(rows, wrong.multilinear.r_skull - 1, |i, j| (i + j) as f64);
    write_authors_model(dir.path(), &model, &[1.0], &[1.0]).unwrap();
    // Overwrite U_skull with one column fewer than the tensor's skull mode.
    let other = tempfile::tempdir().unwrap();
    write_authors_model(other.path(), &wrong, &[1.0], &[1.0]).unwrap();
    std::fs::copy(
        other.path().join(authors_model::U_SKULL_FILE),
        dir.path().join(authors_model::U_SKULL_FILE),
    )
    .unwrap();
    let e = CranioModel::load(dir.path()).unwrap_err().to_string();
    let tensor = dir.path().join(authors_model::TENSOR_FILE);
    assert!(
        e.starts_with(&format!("{}: tensor dims", tensor.display())),
        "{e}"
    );
    // A truncated U matrix names that file.
    let u = dir.path().join(authors_model::U_FSTT_FILE);
    let bytes = std::fs::read(&u).unwrap();
    std::fs::write(&u, &bytes[..bytes.len() - 3]).unwrap();
    let e = CranioModel::load(dir.path()).unwrap_err().to_string();
    assert!(e.starts_with(&u.display().to_string()), "{e}");
    // A missing mesh names that file.
    std::fs::remove_file(dir.path().join(authors_model::SKIN_FILE)).unwrap();
    let e = CranioModel::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("skin.off"), "{e}");
}

/// The published Bielefeld mean meshes, U matrices and eigenvalues with a generated tensor of
/// the right shape (the published tensor is not shipped; the shared folder is never written).
#[test]
fn bielefeld_mean_folder_with_a_generated_tensor_loads() {
    let Some(skin_path) =
        cranio_testkit::shared_data(&format!("bielefeld-mean/{}", authors_model::SKIN_FILE))
    else {
        return;
    };
    let source = skin_path.parent().expect("a file inside bielefeld-mean");
    let dir = tempfile::tempdir().unwrap();
    for file in [
        authors_model::SKIN_FILE,
        authors_model::SKULL_FILE,
        authors_model::U_SKULL_FILE,
        authors_model::U_FSTT_FILE,
        authors_model::EIGENVALUES_SKULL_FILE,
        authors_model::EIGENVALUES_FSTT_FILE,
        authors_model::LICENSE_FILE,
    ] {
        std::fs::copy(source.join(file), dir.path().join(file)).unwrap();
    }
    let skin = crate::io::read_mesh(&source.join(authors_model::SKIN_FILE)).unwrap();
    let skull = crate::io::read_mesh(&source.join(authors_model::SKULL_FILE)).unwrap();
    let u_skull = authors_model::read_matrix(&source.join(authors_model::U_SKULL_FILE)).unwrap();
    let u_fstt = authors_model::read_matrix(&source.join(authors_model::U_FSTT_FILE)).unwrap();
    assert_eq!(
        (skin.vertex_count(), skull.vertex_count()),
        (24_574, 69_122)
    );
    assert_eq!((u_skull.nrows(), u_skull.ncols()), (64, 7));
    assert_eq!((u_fstt.nrows(), u_fstt.ncols()), (32, 4));
    let dims = [3 * (24_574 + 69_122), u_skull.ncols(), u_fstt.ncols()];
    let mut rng = Rng::new(12);
    let count = dims.iter().product();
    let values: Vec<f64> = (0..count).map(|_| rng.normal()).collect();
    authors_model::write_tensor(
        &dir.path().join(authors_model::TENSOR_FILE),
        dims,
        values.iter().copied(),
    )
    .unwrap();
    let model = CranioModel::load(dir.path()).unwrap();
    let ml = &model.multilinear;
    assert_eq!(
        (ml.n_skin, ml.n_skull, ml.r_skull, ml.r_fstt),
        (24_574, 69_122, 7, 4)
    );
    assert_eq!(
        ml.mean[..3],
        [
            skin.positions[0].x as f32,
            skin.positions[0].y as f32,
            skin.positions[0].z as f32
        ]
    );
    assert_eq!(model.skull_faces, skull.faces);
    assert!(model.metadata["licence"]
        .as_str()
        .unwrap()
        .contains("Attribution-NonCommercial-ShareAlike"));
    let outer = &model.masks["skull_outer"];
    assert!(
        outer.len() > 5_000 && outer.len() < 69_122,
        "{}",
        outer.len()
    );
    assert!(model.masks["skull_eval"].len() < outer.len());
    // Eq. 5 on the loaded tensor: fast evaluation equals the naive loop.
    let fast = ml.evaluate(&ml.w_mean_skull, &ml.w_mean_fstt);
    let naive = ml.evaluate_naive(&ml.w_mean_skull, &ml.w_mean_fstt);
    let worst = fast
        .iter()
        .zip(&naive)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(worst < 1e-3, "{worst}");
    // The published FSTT mode has a constant leading column (DESIGN.md): 3 free columns.
    assert_eq!(ml.fstt_coordinates(), 3);
}
