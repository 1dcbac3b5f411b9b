//! The authors' published multilinear model (DESIGN.md "Files", the authors' published model):
//! a folder that cranio reads wherever it takes a model.
//!
//! Entry points: [`read_authors_model`] (what `CranioModel::load` calls for a folder) and
//! [`write_authors_model`] (the same layout, for tests and for exporting a model).
//!
//! Files (all little-endian):
//! - `mlm_tensor.tensor`: three u32 dims, then `dim0·dim1·dim2` f64 with element `(i0, i1, i2)`
//!   at `i2 + i1·dim2 + i0·dim1·dim2`; mode 0 = the `3(N_skin + M_skull)` coordinates (skin
//!   first, xyz interleaved), mode 1 = skull, mode 2 = FSTT — the layout of our core tensor;
//! - `matrix_U_skull.matrix`, `matrix_U_fstt.matrix`: u32 rows, u32 cols, column-major f64;
//! - `eigenvalues_skull.vector`, `eigenvalues_fstt.vector`: u32 `n`, then `n` f64 (optional; kept
//!   in the metadata as `eigenvalues_skull` / `eigenvalues_fstt`);
//! - `skin.off`, `skull.off`: the mean meshes (`OFF BINARY`); `X̄` = skin positions then skull
//!   positions, the faces are the template faces;
//! - `LICENSE.txt` (optional): its text goes into the metadata as `licence` (the Bielefeld model
//!   is CC BY-NC-SA 4.0).
//!
//! Priors: `w̄` = column means of `U`, spread = column standard deviations
//! (`MultilinearModel::priors_from_u`); no design map, no linear model, no PCA models. Masks:
//! `skull_outer` and `skull_eval` derived from the mean meshes as for any user template
//! (`phantom::TemplatePair::from_meshes`, well under a second at Bielefeld size).

use super::{read_mesh, write_atomic, IoError, IoErrorKind};
use crate::mesh::TriMesh;
use crate::model::CranioModel;
use crate::multilinear::MultilinearModel;
use crate::phantom::TemplatePair;
use faer::Mat;
use glam::DVec3;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::Path;

/// The tensor file of the folder.
pub const TENSOR_FILE: &str = "mlm_tensor.tensor";
pub const U_SKULL_FILE: &str = "matrix_U_skull.matrix";
pub const U_FSTT_FILE: &str = "matrix_U_fstt.matrix";
pub const EIGENVALUES_SKULL_FILE: &str = "eigenvalues_skull.vector";
pub const EIGENVALUES_FSTT_FILE: &str = "eigenvalues_fstt.vector";
pub const SKIN_FILE: &str = "skin.off";
pub const SKULL_FILE: &str = "skull.off";
pub const LICENSE_FILE: &str = "LICENSE.txt";

/// f64 values decoded per read of the tensor (the full published tensor is 4.6 GB of f64).
const READ_CHUNK: usize = 1 << 16;

fn malformed(path: &Path, cause: String) -> IoError {
    IoError::at(path, IoErrorKind::Malformed(cause))
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|e| IoError::at(path, e))
}

fn u32_at(bytes: &[u8], at: usize) -> Option<usize> {
    let b = bytes.get(at..at + 4)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
}

/// `count` finite f64 starting at byte `at`, which must end the file.
fn f64s_to_end(path: &Path, bytes: &[u8], at: usize, count: usize) -> Result<Vec<f64>, IoError> {
    let expected = count
        .checked_mul(8)
        .and_then(|n| n.checked_add(at))
        .ok_or_else(|| malformed(path, format!("header count {count} is too large")))?;
    if bytes.len() != expected {
        return Err(IoError::at(
            path,
            IoErrorKind::CountMismatch(format!(
                "{count} values need {expected} bytes, the file has {}",
                bytes.len()
            )),
        ));
    }
    let values: Vec<f64> = bytes[at..]
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
        .collect();
    if let Some(index) = values.iter().position(|x| !x.is_finite()) {
        return Err(malformed(
            path,
            format!("non-finite value at index {index}"),
        ));
    }
    Ok(values)
}

/// A `.matrix` file: u32 rows, u32 cols, column-major f64.
///
/// # Errors
/// An [`IoError`] naming `path`: unreadable, no header, no rows or no columns, a size that is
/// not the header's, a non-finite value.
pub fn read_matrix(path: &Path) -> Result<Mat<f64>, IoError> {
    let bytes = read_bytes(path)?;
    let (Some(rows), Some(cols)) = (u32_at(&bytes, 0), u32_at(&bytes, 4)) else {
        return Err(IoError::at(
            path,
            IoErrorKind::Truncated("no matrix header".into()),
        ));
    };
    // Checked before the matrix is made: a 0 × 2³¹ header holds no values but would still
    // build (and loop over) two billion empty columns.
    if rows == 0 || cols == 0 {
        return Err(malformed(path, format!("empty {rows} × {cols} matrix")));
    }
    let values = f64s_to_end(path, &bytes, 8, rows.saturating_mul(cols))?;
    Ok(Mat::from_fn(rows, cols, |i, j| values[j * rows + i]))
}

/// A `.vector` file: u32 `n`, then `n` f64.
pub fn read_vector(path: &Path) -> Result<Vec<f64>, IoError> {
    let bytes = read_bytes(path)?;
    let Some(n) = u32_at(&bytes, 0) else {
        return Err(IoError::at(
            path,
            IoErrorKind::Truncated("no vector header".into()),
        ));
    };
    f64s_to_end(path, &bytes, 4, n)
}

/// The tensor file as f32, checked against the expected `dims` (rank per mode from `U`).
fn read_tensor(path: &Path, dims: [usize; 3]) -> Result<Vec<f32>, IoError> {
    let file = std::fs::File::open(path).map_err(|e| IoError::at(path, e))?;
    let length = file.metadata().map_err(|e| IoError::at(path, e))?.len();
    let mut reader = std::io::BufReader::with_capacity(1 << 20, file);
    let mut header = [0u8; 12];
    reader
        .read_exact(&mut header)
        .map_err(|_| IoError::at(path, IoErrorKind::Truncated("no tensor header".into())))?;
    let stored: Vec<usize> = (0..3).filter_map(|k| u32_at(&header, 4 * k)).collect();
    if stored != dims {
        return Err(malformed(
            path,
            format!(
                "tensor dims {stored:?} do not match the model: expected {dims:?} \
                 (3·(skin + skull vertices), columns of U_skull, columns of U_fstt)"
            ),
        ));
    }
    let count = dims[0] * dims[1] * dims[2];
    let expected = 12 + 8 * count as u64;
    if length != expected {
        return Err(IoError::at(
            path,
            IoErrorKind::CountMismatch(format!(
                "dims {dims:?} need {expected} bytes, the file has {length}"
            )),
        ));
    }
    let mut core = Vec::with_capacity(count);
    let mut buffer = vec![0u8; 8 * READ_CHUNK];
    while core.len() < count {
        let n = READ_CHUNK.min(count - core.len());
        reader
            .read_exact(&mut buffer[..8 * n])
            .map_err(|e| IoError::at(path, e))?;
        for b in buffer[..8 * n].chunks_exact(8) {
            let x = f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
            if !x.is_finite() {
                return Err(malformed(
                    path,
                    format!("non-finite value at index {}", core.len()),
                ));
            }
            core.push(x as f32);
        }
    }
    Ok(core)
}

/// Reads the authors' model folder `dir` (see the module doc).
///
/// # Errors
/// An [`IoError`] naming `dir` and every required file it lacks; else naming the offending
/// file: an unreadable one, a truncated or malformed one, or dims that do not agree between the
/// tensor, the U matrices and the meshes.
pub fn read_authors_model(dir: &Path) -> Result<CranioModel, IoError> {
    let missing: Vec<&str> = [
        SKIN_FILE,
        SKULL_FILE,
        U_SKULL_FILE,
        U_FSTT_FILE,
        TENSOR_FILE,
    ]
    .into_iter()
    .filter(|file| !dir.join(file).exists())
    .collect();
    if !missing.is_empty() {
        return Err(malformed(
            dir,
            format!(
                "a folder is read as the authors' model format, but it has no {}",
                missing.join(", ")
            ),
        ));
    }
    let skin = read_mesh(&dir.join(SKIN_FILE))?;
    let skull = read_mesh(&dir.join(SKULL_FILE))?;
    let u_skull = read_matrix(&dir.join(U_SKULL_FILE))?;
    let u_fstt = read_matrix(&dir.join(U_FSTT_FILE))?;
    let (n_skin, n_skull) = (skin.vertex_count(), skull.vertex_count());
    let d_vert = 3 * (n_skin + n_skull);
    let core = read_tensor(
        &dir.join(TENSOR_FILE),
        [d_vert, u_skull.ncols(), u_fstt.ncols()],
    )?;

    let mut metadata = serde_json::Map::new();
    metadata.insert("source".into(), "authors' published model folder".into());
    metadata.insert("folder".into(), dir.display().to_string().into());
    for (key, file) in [
        ("eigenvalues_skull", EIGENVALUES_SKULL_FILE),
        ("eigenvalues_fstt", EIGENVALUES_FSTT_FILE),
    ] {
        let path = dir.join(file);
        if path.exists() {
            metadata.insert(key.into(), read_vector(&path)?.into());
        }
    }
    let licence_path = dir.join(LICENSE_FILE);
    if licence_path.exists() {
        let text =
            std::fs::read_to_string(&licence_path).map_err(|e| IoError::at(&licence_path, e))?;
        metadata.insert("licence".into(), text.into());
    }

    let mean: Vec<f32> = skin
        .positions
        .iter()
        .chain(&skull.positions)
        .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let mut multilinear =
        MultilinearModel::without_design(n_skin, n_skull, mean, core, u_skull, u_fstt);
    multilinear.factor_skull();
    let (skin_faces, skull_faces) = (skin.faces.clone(), skull.faces.clone());
    let template = TemplatePair::from_meshes(skull, skin, BTreeMap::new(), Vec::new(), Vec::new());
    let masks = template
        .masks
        .into_iter()
        .filter(|(name, _)| name == "skull_outer" || name == "skull_eval")
        .collect();
    Ok(CranioModel {
        multilinear,
        linear: None,
        skin_faces,
        skull_faces,
        masks,
        pca_skull: None,
        pca_head: None,
        pca_fstt: None,
        metadata,
    })
}

/// `OFF BINARY`, little-endian, no colour counts (the authors' mean meshes).
fn write_off_binary(w: &mut dyn Write, mesh: &TriMesh) -> std::io::Result<()> {
    w.write_all(b"OFF BINARY\n")?;
    for count in [mesh.vertex_count(), mesh.face_count(), 0] {
        w.write_all(&(count as i32).to_le_bytes())?;
    }
    for p in &mesh.positions {
        for c in [p.x, p.y, p.z] {
            w.write_all(&(c as f32).to_le_bytes())?;
        }
    }
    for face in &mesh.faces {
        w.write_all(&3i32.to_le_bytes())?;
        for &i in face {
            w.write_all(&(i as i32).to_le_bytes())?;
        }
    }
    Ok(())
}

fn write_matrix(w: &mut dyn Write, m: &Mat<f64>) -> std::io::Result<()> {
    w.write_all(&(m.nrows() as u32).to_le_bytes())?;
    w.write_all(&(m.ncols() as u32).to_le_bytes())?;
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            w.write_all(&m[(i, j)].to_le_bytes())?;
        }
    }
    Ok(())
}

fn write_vector(w: &mut dyn Write, v: &[f64]) -> std::io::Result<()> {
    w.write_all(&(v.len() as u32).to_le_bytes())?;
    v.iter().try_for_each(|x| w.write_all(&x.to_le_bytes()))
}

/// The `mlm_tensor.tensor` file for `dims` and `values` (`dims` product long, layout of the
/// module doc), atomically.
///
/// # Panics
/// If `values` does not have `dims[0]·dims[1]·dims[2]` items or a dim exceeds `u32`.
#[track_caller]
pub fn write_tensor(
    path: &Path,
    dims: [usize; 3],
    values: impl ExactSizeIterator<Item = f64>,
) -> Result<(), IoError> {
    assert_eq!(
        values.len(),
        dims.iter().product::<usize>(),
        "one value per tensor element"
    );
    assert!(
        dims.iter().all(|&d| u32::try_from(d).is_ok()),
        "dims fit in u32"
    );
    write_atomic(path, |w| {
        for d in dims {
            w.write_all(&(d as u32).to_le_bytes())?;
        }
        values
            .into_iter()
            .try_for_each(|x| w.write_all(&x.to_le_bytes()))
    })
}

/// Writes the multilinear part of `model` into `dir` (created if missing) in the authors'
/// format: tensor (the core, as f64), U matrices, the given eigenvalues, and the mean meshes
/// (`X̄` split into skin and skull, with the template faces). The priors, design, linear model,
/// PCA models, masks and metadata are not part of that format and are not written.
///
/// # Errors
/// An [`IoError`] naming the file that could not be written.
pub fn write_authors_model(
    dir: &Path,
    model: &CranioModel,
    eigenvalues_skull: &[f64],
    eigenvalues_fstt: &[f64],
) -> Result<(), IoError> {
    std::fs::create_dir_all(dir).map_err(|e| IoError::at(dir, e))?;
    let ml = &model.multilinear;
    let points = |range: std::ops::Range<usize>| -> Vec<DVec3> {
        ml.mean[3 * range.start..3 * range.end]
            .chunks_exact(3)
            .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()))
            .collect()
    };
    let skin = TriMesh::new(points(0..ml.n_skin), model.skin_faces.clone());
    let skull = TriMesh::new(
        points(ml.n_skin..ml.n_skin + ml.n_skull),
        model.skull_faces.clone(),
    );
    write_atomic(&dir.join(SKIN_FILE), |w| write_off_binary(w, &skin))?;
    write_atomic(&dir.join(SKULL_FILE), |w| write_off_binary(w, &skull))?;
    write_atomic(&dir.join(U_SKULL_FILE), |w| write_matrix(w, &ml.u_skull))?;
    write_atomic(&dir.join(U_FSTT_FILE), |w| write_matrix(w, &ml.u_fstt))?;
    write_atomic(&dir.join(EIGENVALUES_SKULL_FILE), |w| {
        write_vector(w, eigenvalues_skull)
    })?;
    write_atomic(&dir.join(EIGENVALUES_FSTT_FILE), |w| {
        write_vector(w, eigenvalues_fstt)
    })?;
    write_tensor(
        &dir.join(TENSOR_FILE),
        [ml.d_vert(), ml.r_skull, ml.r_fstt],
        ml.core.iter().map(|&x| f64::from(x)),
    )
}
