//! The hostile inputs of issue #30 through the library's readers and writers: each is refused
//! with a one-line error naming the file and the cause (or read correctly), none panics, hangs
//! or writes a file. The inputs are under `tests/fixtures/hostile/` or generated here.

use cranio::io::dataset::{Dataset, DatasetOptions};
use cranio::io::volume::dicom::read_dicom_series;
use cranio::io::{Format, IoErrorKind};
use cranio_testkit::hostile_dicom;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/hostile")
        .join(name)
}

/// Item 1: the colours of a second `vertex` element replaced the first's and the writers
/// indexed out of bounds.
#[test]
fn a_second_vertex_element_is_refused() {
    let path = fixture("two_vertex_elements.ply");
    let error = cranio::io::read_mesh(&path).unwrap_err();
    assert_eq!(
        error.to_string(),
        format!(
            "{}: bad header: line 7: a second \"vertex\" element",
            path.display()
        )
    );
}

/// Item 1, the writers' side: a mesh whose colours do not match its vertices is refused
/// before anything is written, by every format.
#[test]
fn writers_refuse_colours_that_do_not_match_the_vertices() {
    let mut mesh = cranio::shapes::icosphere(cranio::DVec3::ZERO, 1.0, 0);
    mesh.colors = Some(vec![[255, 0, 0]]);
    let dir = tempfile::tempdir().unwrap();
    for name in ["m.ply", "m.obj", "m.off", "m.stl"] {
        let path = dir.path().join(name);
        let error = cranio::io::write_mesh(&path, &mesh).unwrap_err();
        assert_eq!(
            error.to_string(),
            format!(
                "{}: counts do not match the data: 1 colours for 12 vertices",
                path.display()
            )
        );
        let format = Format::from_path(&path).unwrap();
        let mut bytes = Vec::new();
        let direct = format.write(&mut bytes, &mesh, &Default::default());
        assert!(direct.is_err() && bytes.is_empty(), "{name}");
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

/// Item 2: an element without properties and a count of 2^64 − 1 looped forever; its records
/// hold nothing, so the mesh is the three vertices.
#[test]
fn an_element_without_properties_is_skipped_at_once() {
    let start = std::time::Instant::now();
    let mesh = cranio::io::read_mesh(&fixture("endless_element.ply")).unwrap();
    assert_eq!((mesh.vertex_count(), mesh.face_count()), (3, 0));
    assert!(start.elapsed().as_secs_f64() < 5.0);
}

/// Counts no file can hold are refused before the records are read.
#[test]
fn a_count_beyond_the_data_is_refused_up_front() {
    let text = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                property float y\nproperty float z\nelement junk 18446744073709551615\n\
                property uchar a\nend_header\n";
    let mut bytes = text.as_bytes().to_vec();
    bytes.extend([0u8; 36]);
    let error = Format::Ply.parse(&bytes, "j.ply").unwrap_err();
    assert_eq!(
        error.to_string(),
        "j.ply: truncated: 18446744073709551615 junk records need at least \
         18446744073709551615 bytes, 0 remain"
    );
}

/// Item 4: a polygon with more corners than the file has vertices (one polygon of 20M corners
/// made 20M triangles) is refused before its corners are read.
#[test]
fn a_polygon_with_more_corners_than_vertices_is_refused() {
    let corners = 20_000_000u32;
    let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                      property float y\nproperty float z\nelement face 1\n\
                      property list int uchar vertex_indices\nend_header\n"
        .to_vec();
    bytes.extend([0u8; 36]);
    bytes.extend(corners.to_le_bytes());
    bytes.resize(bytes.len() + corners as usize, 1);
    let error = Format::Ply.parse(&bytes, "big.ply").unwrap_err();
    assert_eq!(
        error.to_string(),
        "big.ply: face 0 has 20000000 corners, more than the 3 vertices"
    );
}

/// Item 5: OBJ coordinates of 1e308 overflowed to inf in binary STL; every writer checks.
#[test]
fn coordinates_beyond_f32_are_refused_where_f32_is_written() {
    let mesh = cranio::io::read_mesh(&fixture("huge_coordinates.obj")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let stl = dir.path().join("o.stl");
    let error = cranio::io::write_mesh(&stl, &mesh).unwrap_err();
    assert_eq!(
        error.to_string(),
        format!(
            "{}: vertex 0: coordinate 1e308 is beyond the range of 32-bit floats",
            stl.display()
        )
    );
    assert!(!stl.exists());
    // f64 formats hold them exactly.
    let ply = dir.path().join("o.ply");
    cranio::io::write_mesh(&ply, &mesh).unwrap();
    assert_eq!(
        cranio::io::read_mesh(&ply).unwrap().positions,
        mesh.positions
    );
    let mut nan = mesh;
    nan.positions[2].y = f64::NAN;
    let obj = dir.path().join("n.obj");
    let error = cranio::io::write_mesh(&obj, &nan).unwrap_err();
    assert!(matches!(error.kind, IoErrorKind::NonFinite { vertex: 2 }));
    assert!(!obj.exists());
}

/// The error of reading a series of one slice with `bytes`, and the slice's path.
fn dicom_error(bytes: &[u8]) -> (String, PathBuf, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let slice = dir.path().join("IM0001.dcm");
    std::fs::write(&slice, bytes).unwrap();
    let error = read_dicom_series(dir.path()).unwrap_err().to_string();
    (error, slice, dir)
}

/// Item 3: 30000 nested sequences overflowed the DICOM parser's stack (an abort).
#[test]
fn dicom_nesting_deeper_than_64_is_refused() {
    let (error, slice, _dir) = dicom_error(&hostile_dicom::nested_sequences(30_000));
    assert!(
        error.starts_with(&format!(
            "{}: sequences nested deeper than 64 at byte ",
            slice.display()
        )),
        "{error}"
    );
}

/// Item 4: a 1 KB DICOM file declaring a 0xFFFFFFF0-byte element.
#[test]
fn a_dicom_length_beyond_the_file_is_refused() {
    let (error, slice, _dir) = dicom_error(&hostile_dicom::declared_length(0xFFFF_FFF0, 1024));
    assert_eq!(
        error,
        format!(
            "{}: element (7FE0,0010) at byte 262 declares a length of 4294967280 bytes, but \
             750 bytes remain",
            slice.display()
        )
    );
}

/// A dataset folder with a template pair and `dataset.json` holding `skulls`.
fn dataset_with(skulls: serde_json::Value) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["skull.ply", "skin.ply", "s1.ply"] {
        std::fs::write(dir.path().join(name), "ply").unwrap();
    }
    let json = serde_json::json!({
        "template": {"skull": "skull.ply", "skin": "skin.ply"},
        "skulls": skulls,
    });
    std::fs::write(dir.path().join("dataset.json"), json.to_string()).unwrap();
    dir
}

/// Item 6: ids are joined into work folders, so each must be one plain path component.
#[test]
fn dataset_ids_must_be_plain_names() {
    for id in [
        "../../../escape_zone/evil",
        "/tmp/evil",
        "..",
        "a/b",
        "a\\b",
        "",
    ] {
        let dir = dataset_with(serde_json::json!([{"id": id, "mesh": "s1.ply"}]));
        let error = Dataset::read(dir.path()).unwrap_err().to_string();
        let file = dir.path().join("dataset.json");
        assert_eq!(
            error,
            format!(
                "{}: skulls[0]: id {id:?} is not a plain name (ids must be one path component: \
                 no '/', '\\', '.', '..' or empty)",
                file.display()
            )
        );
    }
    let dir = dataset_with(serde_json::json!([{"id": "s-1 (left)", "mesh": "s1.ply"}]));
    assert_eq!(
        Dataset::read(dir.path()).unwrap().skulls[0].id,
        "s-1 (left)"
    );
}

/// Item 6: mesh paths must stay inside the dataset folder, after resolving symlinks, unless
/// outside paths are allowed.
#[test]
fn dataset_paths_must_stay_inside_the_folder() {
    let outside = tempfile::tempdir().unwrap();
    let target = outside.path().join("elsewhere.ply");
    std::fs::write(&target, "ply").unwrap();
    let absolute = target.display().to_string();
    let climbing = format!(
        "../{}/elsewhere.ply",
        outside.path().file_name().unwrap().to_string_lossy()
    );
    let mut cases = vec![absolute.clone(), climbing];
    #[cfg(unix)]
    cases.push("link.ply".into());
    for mesh in cases {
        let dir = dataset_with(serde_json::json!([{"id": "s1", "mesh": mesh}]));
        #[cfg(unix)]
        std::os::unix::fs::symlink(&target, dir.path().join("link.ply")).unwrap();
        let error = Dataset::read(dir.path()).unwrap_err().to_string();
        let root = dir.path().canonicalize().unwrap();
        assert_eq!(
            error,
            format!(
                "{}: skulls[0].mesh: {mesh:?} resolves to {}, outside the dataset folder {} \
                 (paths must stay inside it unless outside paths are allowed, \
                 --allow-outside-paths)",
                dir.path().join("dataset.json").display(),
                target.canonicalize().unwrap().display(),
                root.display()
            )
        );
        let allowed = Dataset::read_with(
            dir.path(),
            &DatasetOptions {
                allow_outside_paths: true,
            },
        )
        .unwrap();
        assert_eq!(
            allowed.skulls[0].mesh.canonicalize().unwrap(),
            target.canonicalize().unwrap()
        );
    }
}
