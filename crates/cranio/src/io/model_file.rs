//! The `.cranio` model file (DESIGN.md "Files", Model file): one safetensors file holding a
//! [`CranioModel`], little-endian, every tensor row-major.
//!
//! Entry points: [`write()`] / [`read()`] (what `CranioModel::save` / `CranioModel::load` call) and
//! [`to_bytes`] / [`parse`] (the same on memory, for tests).
//!
//! Tensors (`d_vert = 3(N_skin + M_skull)`, `r_*` the core's ranks, `d_*` the training variants,
//! `k_*` the design coordinates):
//! - `mean` f32 `[d_vert]`, `core` f32 `[d_vert, r_skull, r_fstt]` (the layout of
//!   `multilinear`), `u_skull` f64 `[d_skull, r_skull]`, `u_fstt` f64 `[d_fstt, r_fstt]`,
//!   `w_mean_skull`, `w_sd_skull` f64 `[r_skull]`, `w_mean_fstt`, `w_sd_fstt` f64 `[r_fstt]`;
//! - `design_skull` f64 `[r_skull, 1 + k_skull]` = `[offset | matrix]`, `design_fstt` likewise,
//!   when the model has a design;
//! - `skin_faces` u32 `[F_skin, 3]`, `skull_faces` u32 `[F_skull, 3]`, `mask_<name>` u32 `[n]`
//!   (`skin_*` masks index skin vertices, all others skull vertices);
//! - `linear_mean` f32 `[d_vert]`, `linear_basis` f32 `[d, d_vert]` (mode `k` contiguous),
//!   `linear_var` f64 `[d]`, when the bundle has the Eq. 9 model;
//! - `pca_<skull|head|fstt>_mean` f64 `[dim]`, `_basis` f64 `[dim, k]`, `_var` f64 `[k]`.
//!
//! Metadata (the safetensors `__metadata__` string map): `format` = `cranio-model`, `version` =
//! `2`, `n_skin`, `n_skull`, `units` = `mm`, `sha256` and `metadata` (the bundle's provenance
//! JSON object). `sha256` (hex) covers the header too: the other metadata entries in key order,
//! then per tensor in name order its name, dtype, shape and bytes, each length-prefixed.
//!
//! Reading checks the format and version, the checksum, every shape against `n_skin`/`n_skull`/
//! `r_skull`/`r_fstt`, factor matrices with at least as many rows as columns, PCA dimensions
//! against the vertex counts (the FSTT PCA: at most the `skull_outer` mask's size), face and
//! mask indices against the vertex counts, finite values, non-negative variances and standard
//! deviations, and unknown tensors; a failure is an [`IoError`] naming the file and the cause in
//! one line.
//!
//! Writing streams the tensors through a small buffer (no second copy of a 2.3 GB core) into a
//! temp file that is renamed over the target ([`super::write_atomic`]). Reading memory-maps the
//! file (one `unsafe` call, see `map_file`) and decodes each tensor into owned vectors, so the
//! model does not borrow the file.

use super::{write_atomic, IoError, IoErrorKind};
use crate::linear::LinearModel;
use crate::model::CranioModel;
use crate::multilinear::{DesignMap, MultilinearModel};
use crate::pca::Pca;
use faer::Mat;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::Path;

/// The `format` metadata value.
pub const FORMAT: &str = "cranio-model";
/// The `version` metadata value this build writes and reads (version 1 files, whose checksum
/// left the header out, are refused: rebuild the model).
pub const VERSION: &str = "2";

/// Elements converted to bytes per write.
const WRITE_CHUNK: usize = 1 << 14;

/// One tensor to write.
enum Data<'a> {
    F32(&'a [f32]),
    F64(Vec<f64>),
    U32(Vec<u32>),
}

struct Tensor<'a> {
    shape: Vec<usize>,
    data: Data<'a>,
}

impl Tensor<'_> {
    fn dtype(&self) -> &'static str {
        match self.data {
            Data::F32(_) => "F32",
            Data::F64(_) => "F64",
            Data::U32(_) => "U32",
        }
    }

    fn byte_len(&self) -> usize {
        match &self.data {
            Data::F32(x) => 4 * x.len(),
            Data::F64(x) => 8 * x.len(),
            Data::U32(x) => 4 * x.len(),
        }
    }

    /// Calls `sink` with the little-endian bytes, in order, a chunk at a time.
    fn for_each_chunk(
        &self,
        sink: &mut dyn FnMut(&[u8]) -> std::io::Result<()>,
    ) -> std::io::Result<()> {
        let mut buffer = Vec::with_capacity(8 * WRITE_CHUNK);
        macro_rules! stream {
            ($values:expr) => {
                for chunk in $values.chunks(WRITE_CHUNK) {
                    buffer.clear();
                    chunk
                        .iter()
                        .for_each(|v| buffer.extend_from_slice(&v.to_le_bytes()));
                    sink(&buffer)?;
                }
            };
        }
        match &self.data {
            Data::F32(x) => stream!(x),
            Data::F64(x) => stream!(x),
            Data::U32(x) => stream!(x),
        }
        Ok(())
    }
}

/// A vector tensor `[len]`.
fn f64s(values: &[f64]) -> Tensor<'static> {
    Tensor {
        shape: vec![values.len()],
        data: Data::F64(values.to_vec()),
    }
}

/// A matrix as a row-major `[rows, cols]` tensor.
fn matrix(m: &Mat<f64>) -> Tensor<'static> {
    let values = (0..m.nrows())
        .flat_map(|i| (0..m.ncols()).map(move |j| m[(i, j)]))
        .collect();
    Tensor {
        shape: vec![m.nrows(), m.ncols()],
        data: Data::F64(values),
    }
}

fn faces(faces: &[[u32; 3]]) -> Tensor<'static> {
    Tensor {
        shape: vec![faces.len(), 3],
        data: Data::U32(faces.iter().flatten().copied().collect()),
    }
}

fn design(map: &DesignMap) -> Tensor<'static> {
    let (r, k) = (map.matrix.nrows(), map.matrix.ncols());
    let values = (0..r)
        .flat_map(|i| std::iter::once(map.offset[i]).chain((0..k).map(move |j| map.matrix[(i, j)])))
        .collect();
    Tensor {
        shape: vec![r, 1 + k],
        data: Data::F64(values),
    }
}

/// The tensors of `model` by name. Vectors take their own lengths (the reader checks them
/// against the core); the core and the linear basis must match their shapes.
///
/// # Panics
/// If `core` or a linear basis does not have the length of its shape fields (a bug in whatever
/// built the model).
#[track_caller]
fn tensors<'a>(model: &'a CranioModel) -> BTreeMap<String, Tensor<'a>> {
    let ml = &model.multilinear;
    let d_vert = ml.d_vert();
    assert_eq!(
        ml.core.len(),
        d_vert * ml.r_skull * ml.r_fstt,
        "core of d_vert × r_skull × r_fstt values"
    );
    assert_eq!(ml.mean.len(), d_vert, "mean of d_vert values");
    if let Some(linear) = &model.linear {
        assert_eq!(
            linear.basis.len() % linear.d_vert().max(1),
            0,
            "linear basis of d_vert × d values"
        );
        assert_eq!(
            linear.mean.len(),
            linear.d_vert(),
            "linear mean of d_vert values"
        );
    }
    let mut t = BTreeMap::new();
    let mut put = |name: &str, tensor: Tensor<'a>| {
        t.insert(name.to_string(), tensor);
    };
    put(
        "mean",
        Tensor {
            shape: vec![d_vert],
            data: Data::F32(&ml.mean),
        },
    );
    put(
        "core",
        Tensor {
            shape: vec![d_vert, ml.r_skull, ml.r_fstt],
            data: Data::F32(&ml.core),
        },
    );
    put("u_skull", matrix(&ml.u_skull));
    put("u_fstt", matrix(&ml.u_fstt));
    put("w_mean_skull", f64s(&ml.w_mean_skull));
    put("w_sd_skull", f64s(&ml.w_sd_skull));
    put("w_mean_fstt", f64s(&ml.w_mean_fstt));
    put("w_sd_fstt", f64s(&ml.w_sd_fstt));
    if let Some(map) = &ml.design_skull {
        put("design_skull", design(map));
    }
    if let Some(map) = &ml.design_fstt {
        put("design_fstt", design(map));
    }
    put("skin_faces", faces(&model.skin_faces));
    put("skull_faces", faces(&model.skull_faces));
    for (name, indices) in &model.masks {
        put(
            &format!("mask_{name}"),
            Tensor {
                shape: vec![indices.len()],
                data: Data::U32(indices.clone()),
            },
        );
    }
    if let Some(linear) = &model.linear {
        put(
            "linear_mean",
            Tensor {
                shape: vec![linear.d_vert()],
                data: Data::F32(&linear.mean),
            },
        );
        put(
            "linear_basis",
            Tensor {
                shape: vec![linear.basis.len() / linear.d_vert().max(1), linear.d_vert()],
                data: Data::F32(&linear.basis),
            },
        );
        put("linear_var", f64s(&linear.variances));
    }
    for (which, pca) in [
        ("skull", &model.pca_skull),
        ("head", &model.pca_head),
        ("fstt", &model.pca_fstt),
    ] {
        if let Some(pca) = pca {
            put(&format!("pca_{which}_mean"), f64s(&pca.mean));
            put(&format!("pca_{which}_basis"), matrix(&pca.basis));
            put(&format!("pca_{which}_var"), f64s(&pca.variances));
        }
    }
    t
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Feeds the metadata (every entry but `sha256`, in key order) into the checksum, each key and
/// value length-prefixed so that no two different maps hash alike.
fn hash_metadata<'m>(hasher: &mut Sha256, entries: impl Iterator<Item = (&'m str, &'m str)>) {
    let mut entries: Vec<(&str, &str)> = entries.filter(|(key, _)| *key != "sha256").collect();
    entries.sort_unstable();
    hasher.update((entries.len() as u64).to_le_bytes());
    for (key, value) in entries {
        hash_field(hasher, key.as_bytes());
        hash_field(hasher, value.as_bytes());
    }
}

/// Feeds one tensor's name, dtype and shape into the checksum (its bytes follow).
fn hash_tensor_header(hasher: &mut Sha256, name: &str, dtype: &str, shape: &[usize]) {
    hash_field(hasher, name.as_bytes());
    hash_field(hasher, dtype.as_bytes());
    hasher.update((shape.len() as u64).to_le_bytes());
    for &extent in shape {
        hasher.update((extent as u64).to_le_bytes());
    }
}

fn hash_field(hasher: &mut Sha256, bytes: &[u8]) {
    hasher.update((bytes.len() as u64).to_le_bytes());
    hasher.update(bytes);
}

/// The safetensors header (JSON, space-padded to a multiple of 8 bytes) for `tensors` laid out
/// in name order, with the metadata. The checksum covers the metadata and every tensor's name,
/// dtype, shape and bytes.
fn header(model: &CranioModel, tensors: &BTreeMap<String, Tensor<'_>>) -> std::io::Result<Vec<u8>> {
    let ml = &model.multilinear;
    let mut metadata: BTreeMap<&str, String> = BTreeMap::from([
        ("format", FORMAT.to_string()),
        ("version", VERSION.to_string()),
        ("n_skin", ml.n_skin.to_string()),
        ("n_skull", ml.n_skull.to_string()),
        ("units", "mm".to_string()),
        (
            "metadata",
            serde_json::Value::Object(model.metadata.clone()).to_string(),
        ),
    ]);
    let mut hasher = Sha256::new();
    hash_metadata(&mut hasher, metadata.iter().map(|(k, v)| (*k, v.as_str())));
    for (name, tensor) in tensors {
        hash_tensor_header(&mut hasher, name, tensor.dtype(), &tensor.shape);
        tensor.for_each_chunk(&mut |bytes| {
            hasher.update(bytes);
            Ok(())
        })?;
    }
    metadata.insert("sha256", hex(&hasher.finalize()));
    let mut entries = serde_json::Map::new();
    entries.insert("__metadata__".into(), serde_json::json!(metadata));
    let mut offset = 0usize;
    for (name, tensor) in tensors {
        let end = offset + tensor.byte_len();
        entries.insert(
            name.clone(),
            serde_json::json!({"dtype": tensor.dtype(), "shape": tensor.shape, "data_offsets": [offset, end]}),
        );
        offset = end;
    }
    let mut json = serde_json::to_vec(&serde_json::Value::Object(entries))?;
    while json.len() % 8 != 0 {
        json.push(b' ');
    }
    Ok(json)
}

fn write_to(w: &mut dyn Write, model: &CranioModel) -> std::io::Result<()> {
    write_tensors(w, model, &tensors(model))
}

fn write_tensors(
    w: &mut dyn Write,
    model: &CranioModel,
    tensors: &BTreeMap<String, Tensor<'_>>,
) -> std::io::Result<()> {
    let header = header(model, tensors)?;
    w.write_all(&(header.len() as u64).to_le_bytes())?;
    w.write_all(&header)?;
    for tensor in tensors.values() {
        tensor.for_each_chunk(&mut |bytes| w.write_all(bytes))?;
    }
    Ok(())
}

/// The whole `.cranio` file of `model` in memory.
pub fn to_bytes(model: &CranioModel) -> Vec<u8> {
    let mut bytes = Vec::new();
    write_to(&mut bytes, model).expect("writing into a Vec does not fail");
    bytes
}

/// Writes `model` to `path` atomically.
///
/// # Errors
/// An [`IoError`] naming `path` for a non-finite value or if the file cannot be written (no file
/// is then left at `path`).
pub fn write(path: &Path, model: &CranioModel) -> Result<(), IoError> {
    let tensors = tensors(model);
    if let Some((name, index)) = first_non_finite(&tensors) {
        return Err(IoError::new(
            path.display().to_string(),
            IoErrorKind::Malformed(format!(
                "tensor {name:?}: non-finite value at index {index} (not written)"
            )),
        ));
    }
    write_atomic(path, |w| write_tensors(w, model, &tensors))
}

/// The first tensor holding a non-finite value, and the value's index.
fn first_non_finite(tensors: &BTreeMap<String, Tensor<'_>>) -> Option<(String, usize)> {
    tensors.iter().find_map(|(name, tensor)| {
        let index = match &tensor.data {
            Data::F32(x) => x.iter().position(|v| !v.is_finite()),
            Data::F64(x) => x.iter().position(|v| !v.is_finite()),
            Data::U32(_) => None,
        };
        index.map(|i| (name.clone(), i))
    })
}

/// Memory-maps `file` read-only.
///
/// Why `unsafe` is sound here: a mapping is undefined behaviour only if the file is changed
/// while mapped. cranio itself never modifies a model file in place (every write goes to a temp
/// file that is renamed over the target, which leaves the mapped inode untouched), and the map
/// lives only while [`read`] decodes it into owned vectors. Another program truncating the
/// file during those seconds is outside what a reader can defend against.
#[allow(unsafe_code)]
fn map_file(file: &std::fs::File) -> std::io::Result<memmap2::Mmap> {
    // SAFETY: see the doc comment: read-only, short-lived, never modified in place by cranio.
    unsafe { memmap2::Mmap::map(file) }
}

/// Reads a `.cranio` file.
///
/// # Errors
/// An [`IoError`] naming `path`: unreadable file, not a safetensors file, wrong format or
/// version, a missing/unknown tensor, a wrong shape or dtype, an index out of range, a
/// non-finite value, or a checksum mismatch.
pub fn read(path: &Path) -> Result<CranioModel, IoError> {
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| IoError::new(&name, e))?;
    let len = file.metadata().map_err(|e| IoError::new(&name, e))?.len();
    if len < 8 {
        return Err(IoError::new(
            &name,
            IoErrorKind::Truncated(format!("{len} bytes, not a model file")),
        ));
    }
    let map = map_file(&file).map_err(|e| IoError::new(&name, e))?;
    parse(&map, &name)
}

/// Parses the bytes of a `.cranio` file; `name` is used in errors.
///
/// # Errors
/// As [`read`].
pub fn parse(bytes: &[u8], name: &str) -> Result<CranioModel, IoError> {
    let malformed = |cause: String| IoError::new(name, IoErrorKind::Malformed(cause));
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| malformed(format!("not a safetensors model file ({e})")))?;
    let tensors = SafeTensors::deserialize(bytes)
        .map_err(|e| malformed(format!("not a safetensors model file ({e})")))?;
    let empty = std::collections::HashMap::new();
    let meta = header.metadata().as_ref().unwrap_or(&empty);
    let field = |key: &str| {
        meta.get(key)
            .map(String::as_str)
            .ok_or_else(|| malformed(format!("metadata has no {key:?}")))
    };
    let format = field("format")?;
    if format != FORMAT {
        return Err(malformed(format!(
            "metadata format is {format:?}, not {FORMAT:?}"
        )));
    }
    let version = field("version")?;
    if version != VERSION {
        return Err(IoError::new(
            name,
            IoErrorKind::Unsupported(format!(
                "model file version {version:?} (this cranio reads version {VERSION}; rebuild the model with cranio build)"
            )),
        ));
    }
    let units = field("units")?;
    if units != "mm" {
        return Err(IoError::new(
            name,
            IoErrorKind::Unsupported(format!("units {units:?} (expected \"mm\")")),
        ));
    }
    let count = |key: &str| {
        field(key)?
            .parse::<usize>()
            .map_err(|_| malformed(format!("metadata {key} is not a count")))
    };
    let (n_skin, n_skull) = (count("n_skin")?, count("n_skull")?);
    let metadata = match serde_json::from_str::<serde_json::Value>(field("metadata")?) {
        Ok(serde_json::Value::Object(map)) => map,
        _ => {
            return Err(malformed(
                "metadata \"metadata\" is not a JSON object".into(),
            ))
        }
    };

    let mut names: Vec<&str> = tensors.names();
    names.sort_unstable();
    let sha = checksum(meta, &tensors, &names).map_err(malformed)?;
    let expected_sha = field("sha256")?;
    if sha != expected_sha {
        return Err(malformed(format!(
            "checksum mismatch (sha256 of the header and tensors is {sha}, the header says {expected_sha}): the file is corrupt"
        )));
    }

    let reader = Reader {
        name,
        tensors: &tensors,
        used: Default::default(),
    };
    let model = reader.model(n_skin, n_skull, metadata)?;
    if let Some(unknown) = names.iter().find(|n| !reader.used.borrow().contains(**n)) {
        return Err(malformed(format!("unknown tensor {unknown:?}")));
    }
    Ok(model)
}

/// The `sha256` a file with these metadata and tensors (`names` in name order) must carry.
fn checksum(
    meta: &std::collections::HashMap<String, String>,
    tensors: &SafeTensors<'_>,
    names: &[&str],
) -> Result<String, String> {
    let mut hasher = Sha256::new();
    hash_metadata(
        &mut hasher,
        meta.iter().map(|(k, v)| (k.as_str(), v.as_str())),
    );
    for &tensor in names {
        let view = tensors
            .tensor(tensor)
            .map_err(|e| format!("{tensor}: {e}"))?;
        hash_tensor_header(&mut hasher, tensor, dtype_name(view.dtype()), view.shape());
        hasher.update(view.data());
    }
    Ok(hex(&hasher.finalize()))
}

/// The model file `bytes` with its `sha256` metadata entry set to the checksum of its other
/// metadata and its tensors, or `None` when `bytes` is not a safetensors file. For tools that
/// edit a model file's header or tensors in place (the fuzzer's structure-aware mutations):
/// [`parse`] then checks the edited content instead of stopping at the checksum.
pub fn reseal(bytes: &[u8]) -> Option<Vec<u8>> {
    let (_, header) = SafeTensors::read_metadata(bytes).ok()?;
    let tensors = SafeTensors::deserialize(bytes).ok()?;
    let empty = std::collections::HashMap::new();
    let meta = header.metadata().as_ref().unwrap_or(&empty);
    let mut names: Vec<&str> = tensors.names();
    names.sort_unstable();
    let sha = checksum(meta, &tensors, &names).ok()?;
    let header_len = usize::try_from(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?)).ok()?;
    let data = bytes.get(8usize.checked_add(header_len)?..)?;
    let mut json: serde_json::Value = serde_json::from_slice(bytes.get(8..8 + header_len)?).ok()?;
    let metadata = json
        .as_object_mut()?
        .entry("__metadata__")
        .or_insert_with(|| serde_json::json!({}));
    metadata
        .as_object_mut()?
        .insert("sha256".into(), sha.into());
    let mut text = serde_json::to_vec(&json).ok()?;
    while text.len() % 8 != 0 {
        text.push(b' ');
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend(text);
    out.extend(data);
    Some(out)
}

/// The name [`Tensor::dtype`] writes for `dtype` (others do not occur in a valid file).
fn dtype_name(dtype: Dtype) -> &'static str {
    match dtype {
        Dtype::F32 => "F32",
        Dtype::F64 => "F64",
        Dtype::U32 => "U32",
        _ => "other",
    }
}

/// The dimension a PCA must have.
#[derive(Clone, Copy)]
enum Dimension {
    Exactly(usize),
    AtMost(usize),
}

/// Typed, shape-checked access to the tensors of one file.
struct Reader<'a, 'data> {
    name: &'a str,
    tensors: &'a SafeTensors<'data>,
    used: std::cell::RefCell<BTreeSet<String>>,
}

impl<'data> Reader<'_, 'data> {
    fn error(&self, cause: String) -> IoError {
        IoError::new(self.name, IoErrorKind::Malformed(cause))
    }

    fn has(&self, tensor: &str) -> bool {
        self.tensors.tensor(tensor).is_ok()
    }

    /// The tensor `name` with dtype `dtype` and shape `shape` (`None` = any extent).
    fn view(
        &self,
        tensor: &str,
        dtype: Dtype,
        shape: &[Option<usize>],
    ) -> Result<TensorView<'data>, IoError> {
        let view = self
            .tensors
            .tensor(tensor)
            .map_err(|_| self.error(format!("missing tensor {tensor:?}")))?;
        self.used.borrow_mut().insert(tensor.to_string());
        if view.dtype() != dtype {
            return Err(self.error(format!(
                "tensor {tensor:?} is {:?}, expected {dtype:?}",
                view.dtype()
            )));
        }
        let fits = view.shape().len() == shape.len()
            && view
                .shape()
                .iter()
                .zip(shape)
                .all(|(&have, want)| want.is_none_or(|w| w == have));
        if !fits {
            let want: Vec<String> = shape
                .iter()
                .map(|d| d.map_or("*".into(), |d| d.to_string()))
                .collect();
            return Err(self.error(format!(
                "tensor {tensor:?} has shape {:?}, expected [{}]",
                view.shape(),
                want.join(", ")
            )));
        }
        Ok(view)
    }

    fn f32(
        &self,
        tensor: &str,
        shape: &[Option<usize>],
    ) -> Result<(Vec<usize>, Vec<f32>), IoError> {
        let view = self.view(tensor, Dtype::F32, shape)?;
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        self.finite(tensor, values.iter().map(|&x| x as f64))?;
        Ok((view.shape().to_vec(), values))
    }

    fn f64(
        &self,
        tensor: &str,
        shape: &[Option<usize>],
    ) -> Result<(Vec<usize>, Vec<f64>), IoError> {
        let view = self.view(tensor, Dtype::F64, shape)?;
        let values: Vec<f64> = view
            .data()
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
            .collect();
        self.finite(tensor, values.iter().copied())?;
        Ok((view.shape().to_vec(), values))
    }

    /// u32 indices, each below `bound`.
    fn indices(
        &self,
        tensor: &str,
        shape: &[Option<usize>],
        bound: usize,
        what: &str,
    ) -> Result<(Vec<usize>, Vec<u32>), IoError> {
        let view = self.view(tensor, Dtype::U32, shape)?;
        let values: Vec<u32> = view
            .data()
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if let Some(position) = values.iter().position(|&i| i as usize >= bound) {
            return Err(self.error(format!(
                "tensor {tensor:?}: index {} at position {position} out of range ({bound} {what} vertices)",
                values[position]
            )));
        }
        Ok((view.shape().to_vec(), values))
    }

    /// Variances and standard deviations: none negative.
    fn non_negative(&self, tensor: &str, values: &[f64]) -> Result<(), IoError> {
        match values.iter().position(|&x| x < 0.0) {
            Some(index) => Err(self.error(format!(
                "tensor {tensor:?}: negative value {} at index {index} (variances and standard deviations are >= 0)",
                values[index]
            ))),
            None => Ok(()),
        }
    }

    fn finite(&self, tensor: &str, mut values: impl Iterator<Item = f64>) -> Result<(), IoError> {
        match values.position(|x| !x.is_finite()) {
            Some(index) => Err(self.error(format!(
                "tensor {tensor:?}: non-finite value at index {index}"
            ))),
            None => Ok(()),
        }
    }

    /// A row-major `[rows, cols]` f64 tensor as a matrix.
    fn matrix(
        &self,
        tensor: &str,
        rows: Option<usize>,
        cols: Option<usize>,
    ) -> Result<Mat<f64>, IoError> {
        let (shape, values) = self.f64(tensor, &[rows, cols])?;
        Ok(Mat::from_fn(shape[0], shape[1], |i, j| {
            values[i * shape[1] + j]
        }))
    }

    /// A factor matrix `U` of `r` orthonormal columns: at least `r` rows (training variants).
    fn factor_matrix(&self, tensor: &str, r: usize) -> Result<Mat<f64>, IoError> {
        let m = self.matrix(tensor, None, Some(r))?;
        if m.nrows() < r {
            return Err(self.error(format!(
                "tensor {tensor:?} has {} rows, fewer than its {r} orthonormal columns need",
                m.nrows()
            )));
        }
        Ok(m)
    }

    fn design(&self, tensor: &str, r: usize) -> Result<Option<DesignMap>, IoError> {
        if !self.has(tensor) {
            return Ok(None);
        }
        let m = self.matrix(tensor, Some(r), None)?;
        if m.ncols() == 0 {
            return Err(self.error(format!("tensor {tensor:?} has no offset column")));
        }
        Ok(Some(DesignMap {
            offset: (0..r).map(|i| m[(i, 0)]).collect(),
            matrix: Mat::from_fn(r, m.ncols() - 1, |i, j| m[(i, j + 1)]),
        }))
    }

    fn faces(&self, tensor: &str, bound: usize, what: &str) -> Result<Vec<[u32; 3]>, IoError> {
        let (_, values) = self.indices(tensor, &[None, Some(3)], bound, what)?;
        Ok(values.chunks_exact(3).map(|f| [f[0], f[1], f[2]]).collect())
    }

    /// The PCA `pca_<which>_*`, if the file has one: `dimension` values of `what`, non-negative
    /// variances.
    fn pca(&self, which: &str, dimension: Dimension, what: &str) -> Result<Option<Pca>, IoError> {
        let names = ["mean", "basis", "var"].map(|part| format!("pca_{which}_{part}"));
        if !names.iter().any(|n| self.has(n)) {
            return Ok(None);
        }
        let exact = match dimension {
            Dimension::Exactly(d) => Some(d),
            Dimension::AtMost(_) => None,
        };
        let (shape, mean) = self.f64(&names[0], &[exact])?;
        if let Dimension::AtMost(bound) = dimension {
            if shape[0] == 0 || shape[0] > bound {
                return Err(self.error(format!(
                    "tensor {:?} has {} values, expected 1 to {bound} ({what})",
                    names[0], shape[0]
                )));
            }
        }
        let basis = self.matrix(&names[1], Some(shape[0]), None)?;
        let (_, variances) = self.f64(&names[2], &[Some(basis.ncols())])?;
        self.non_negative(&names[2], &variances)?;
        Ok(Some(Pca {
            mean,
            basis,
            variances,
        }))
    }

    fn linear(&self, n_skin: usize, n_skull: usize) -> Result<Option<LinearModel>, IoError> {
        let names = ["linear_mean", "linear_basis", "linear_var"];
        if !names.iter().any(|n| self.has(n)) {
            return Ok(None);
        }
        let d_vert = 3 * (n_skin + n_skull);
        let (_, mean) = self.f32(names[0], &[Some(d_vert)])?;
        let (shape, basis) = self.f32(names[1], &[None, Some(d_vert)])?;
        let (_, variances) = self.f64(names[2], &[Some(shape[0])])?;
        self.non_negative(names[2], &variances)?;
        Ok(Some(LinearModel {
            n_skin,
            n_skull,
            mean,
            basis,
            variances,
        }))
    }

    fn model(
        &self,
        n_skin: usize,
        n_skull: usize,
        metadata: serde_json::Map<String, serde_json::Value>,
    ) -> Result<CranioModel, IoError> {
        let d_vert = n_skin
            .checked_add(n_skull)
            .and_then(|n| n.checked_mul(3))
            .filter(|&d| d > 0)
            .ok_or_else(|| self.error(format!("bad vertex counts {n_skin} + {n_skull}")))?;
        let (_, mean) = self.f32("mean", &[Some(d_vert)])?;
        let (shape, core) = self.f32("core", &[Some(d_vert), None, None])?;
        let (r_skull, r_fstt) = (shape[1], shape[2]);
        if r_skull == 0 || r_fstt == 0 {
            return Err(self.error(format!("core has an empty mode ({r_skull} × {r_fstt})")));
        }
        let u_skull = self.factor_matrix("u_skull", r_skull)?;
        let u_fstt = self.factor_matrix("u_fstt", r_fstt)?;
        let vector = |tensor: &str, r: usize| self.f64(tensor, &[Some(r)]).map(|(_, v)| v);
        let spread = |tensor: &str, r: usize| {
            let values = vector(tensor, r)?;
            self.non_negative(tensor, &values).map(|()| values)
        };
        let multilinear = MultilinearModel {
            n_skin,
            n_skull,
            r_skull,
            r_fstt,
            mean,
            core,
            u_skull,
            u_fstt,
            w_mean_skull: vector("w_mean_skull", r_skull)?,
            w_mean_fstt: vector("w_mean_fstt", r_fstt)?,
            w_sd_skull: spread("w_sd_skull", r_skull)?,
            w_sd_fstt: spread("w_sd_fstt", r_fstt)?,
            design_skull: self.design("design_skull", r_skull)?,
            design_fstt: self.design("design_fstt", r_fstt)?,
            skull_factor: None,
        }
        .with_factored_skull();
        let mut masks = BTreeMap::new();
        for tensor in self.tensors.names() {
            if let Some(mask) = tensor.strip_prefix("mask_") {
                let (bound, what) = if mask.starts_with("skin_") {
                    (n_skin, "skin")
                } else {
                    (n_skull, "skull")
                };
                let (_, indices) = self.indices(tensor, &[None], bound, what)?;
                masks.insert(mask.to_string(), indices);
            }
        }
        let fstt_dimension = Dimension::AtMost(masks.get("skull_outer").map_or(n_skull, Vec::len));
        Ok(CranioModel {
            multilinear,
            linear: self.linear(n_skin, n_skull)?,
            skin_faces: self.faces("skin_faces", n_skin, "skin")?,
            skull_faces: self.faces("skull_faces", n_skull, "skull")?,
            masks,
            pca_skull: self.pca(
                "skull",
                Dimension::Exactly(3 * n_skull),
                "skull coordinates",
            )?,
            pca_head: self.pca("head", Dimension::Exactly(3 * n_skin), "skin coordinates")?,
            pca_fstt: self.pca("fstt", fstt_dimension, "outer skull vertices")?,
            metadata,
        })
    }
}
