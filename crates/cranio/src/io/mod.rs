//! Mesh files and atomic writes — the only module of cranio that touches the file system.
//!
//! Entry points:
//! - [`read_mesh`]: a [`TriMesh`] from a `.ply`, `.obj`, `.stl` or `.off` file (format from the
//!   extension, case-insensitive);
//! - [`write_mesh`] (binary PLY for `.ply`) and [`write_mesh_with`] ([`WriteOptions`]): a mesh
//!   into a file, atomically; [`write_meshes`]: several into an [`OutputFolder`] (a folder that
//!   appears whole or not at all), all checked first;
//! - [`write_atomic`] / [`write_text_atomic`]: any output through a temp file in the target folder
//!   and a rename, so that a failed run leaves no half-written file;
//! - [`write_png`]: a rendered [`crate::render::Image`];
//! - [`volume`]: CT volumes — NIfTI-1 read/write, DICOM series read.
//!
//! - [`volume`]: CT volumes — NIfTI-1 files and DICOM series ([`volume::read_volume`]).
//!
//! - [`landmarks`]: named landmark files (cranio JSON, Slicer `.mrk.json`, MeshLab `.pp`).
//!
//! - [`model_file`]: the `.cranio` model file (safetensors); [`authors_model`]: the authors'
//!   published model folder (`mlm_tensor.tensor`, `matrix_U_*.matrix`, mean meshes).
//!
//! Each format module ([`ply`], [`obj`], [`stl`], [`off`]) has `parse(bytes, name)`,
//! `read(reader, name)` and `write(writer, mesh, options)`, so that tests need no files.
//!
//! What is read (DESIGN.md "Files"):
//! - PLY: ascii, binary little/big endian; any scalar type for `x y z`; face lists
//!   `vertex_indices`/`vertex_index` of any count/index type; `red green blue` colours (integers
//!   0..255 or floats 0..1); other properties and elements are skipped; no face element = point
//!   cloud.
//! - OBJ: `v` (with `v x y z r g b` colours when every vertex has them), `f` with `v`, `v/vt`,
//!   `v//vn`, `v/vt/vn` and negative (relative) indices; other statements are ignored.
//! - STL: binary (recognised by its size, `84 + 50·n` bytes) and ascii; vertices welded exactly.
//! - OFF: ascii `OFF`/`COFF`/`NOFF`/`CNOFF` and `OFF BINARY` (either byte order, detected from the
//!   counts; the authors' Bielefeld files are little-endian without per-face colour counts).
//!
//! Polygons are triangulated as fans `(p0, p_i, p_i+1)`. Every reader validates what it returns:
//! at least one vertex, finite coordinates, face indices in range. Malformed input gives an
//! [`IoError`] whose one-line Display is `<file>: <cause>`; no reader panics on user data, and
//! preallocation is bounded by the file size, not by the counts a header claims.

mod atomic;
pub mod authors_model;
pub mod cephalometry;
pub mod dataset;
pub mod landmarks;
pub mod model_file;
pub mod obj;
pub mod off;
mod parse;
pub mod ply;
mod png;
pub mod stl;
pub mod volume;

pub use atomic::{write_atomic, write_text_atomic, OutputFolder};
pub use png::write_png;

use crate::mesh::TriMesh;
use std::path::Path;

/// A failed read or write: the file and the cause. Displays as one line, `<file>: <cause>`.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {kind}")]
pub struct IoError {
    /// The file (path as given, or the name passed to a `parse`/`read` function).
    pub file: String,
    pub kind: IoErrorKind,
}

/// Why reading or writing a file failed.
#[derive(Debug, thiserror::Error)]
pub enum IoErrorKind {
    /// The operating system refused (missing file, permissions, disk full, …).
    #[error("{0}")]
    Os(#[from] std::io::Error),
    #[error("unknown mesh format {extension:?} (expected .ply, .obj, .stl or .off)")]
    UnknownFormat { extension: String },
    #[error("bad header: {0}")]
    BadHeader(String),
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The data ends before the header's counts or the current record are complete.
    #[error("truncated: {0}")]
    Truncated(String),
    /// A token or record that is not what the format allows at that place.
    #[error("{0}")]
    Malformed(String),
    /// The data holds more (or other) records than the counts say.
    #[error("counts do not match the data: {0}")]
    CountMismatch(String),
    #[error(
        "{location}: vertex index {index} out of range (the file has {vertex_count} vertices)"
    )]
    IndexOutOfRange {
        location: String,
        index: i64,
        vertex_count: usize,
    },
    #[error("vertex {vertex} has a non-finite coordinate")]
    NonFinite { vertex: usize },
    /// A coordinate to be written as a 32-bit float is beyond its range.
    #[error("vertex {vertex}: coordinate {value:e} is beyond the range of 32-bit floats")]
    F32Overflow { vertex: usize, value: f64 },
    #[error("the file holds no vertices")]
    Empty,
}

impl IoError {
    pub fn new(file: impl Into<String>, kind: impl Into<IoErrorKind>) -> Self {
        Self {
            file: file.into(),
            kind: kind.into(),
        }
    }

    fn at(path: &Path, kind: impl Into<IoErrorKind>) -> Self {
        Self::new(path.display().to_string(), kind)
    }
}

/// A mesh file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Ply,
    Obj,
    Stl,
    Off,
}

impl Format {
    /// The format named by the extension of `path` (case-insensitive).
    ///
    /// # Errors
    /// [`IoErrorKind::UnknownFormat`] for any other extension or none.
    pub fn from_path(path: &Path) -> Result<Self, IoError> {
        let extension = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        match extension.as_str() {
            "ply" => Ok(Self::Ply),
            "obj" => Ok(Self::Obj),
            "stl" => Ok(Self::Stl),
            "off" => Ok(Self::Off),
            _ => Err(IoError::at(path, IoErrorKind::UnknownFormat { extension })),
        }
    }

    /// Parses a whole file's bytes in this format; `name` is used in errors.
    pub fn parse(self, bytes: &[u8], name: &str) -> Result<TriMesh, IoError> {
        match self {
            Self::Ply => ply::parse(bytes, name),
            Self::Obj => obj::parse(bytes, name),
            Self::Stl => stl::parse(bytes, name),
            Self::Off => off::parse(bytes, name),
        }
    }

    /// Whether this format with `options` stores coordinates as 32-bit floats.
    pub(crate) fn is_f32(self, options: &WriteOptions) -> bool {
        match self {
            Self::Ply => options.precision == Precision::F32,
            Self::Stl => options.encoding == Encoding::Binary,
            Self::Obj | Self::Off => false,
        }
    }

    /// Writes `mesh` in this format.
    ///
    /// # Errors
    /// An [`std::io::ErrorKind::InvalidData`] error, before anything is written, for a mesh with
    /// a non-finite coordinate (or one beyond the f32 range where the format stores f32), a face
    /// index out of range or a colour count that is not the vertex count; else the writer's.
    pub fn write(
        self,
        writer: &mut dyn std::io::Write,
        mesh: &TriMesh,
        options: &WriteOptions,
    ) -> std::io::Result<()> {
        match self {
            Self::Ply => ply::write(writer, mesh, options),
            Self::Obj => obj::write(writer, mesh, options),
            Self::Stl => stl::write(writer, mesh, options),
            Self::Off => off::write(writer, mesh, options),
        }
    }
}

/// Binary or text encoding, for the formats that have both (PLY, STL). OBJ and OFF are always
/// written as text.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Encoding {
    #[default]
    Binary,
    Ascii,
}

/// The scalar type of coordinates in PLY files (other formats: OBJ, OFF and ascii STL text is
/// always exact f64, binary STL always f32).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// `double`: positions round-trip exactly.
    #[default]
    F64,
    /// `float`: half the size, positions rounded to f32.
    F32,
}

/// How [`write_mesh_with`] writes a mesh.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WriteOptions {
    pub encoding: Encoding,
    pub precision: Precision,
}

impl WriteOptions {
    pub fn ascii() -> Self {
        Self {
            encoding: Encoding::Ascii,
            ..Self::default()
        }
    }
}

/// Reads a mesh; the format comes from the extension of `path` (`.ply .obj .stl .off`, any case).
///
/// # Errors
/// An [`IoError`] naming `path` for an unknown extension, an unreadable file or malformed data.
pub fn read_mesh(path: &Path) -> Result<TriMesh, IoError> {
    let format = Format::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|e| IoError::at(path, e))?;
    format.parse(&bytes, &path.display().to_string())
}

/// [`read_mesh`], and the values of the scalar vertex property `property` (`#V`) when `path` is
/// a PLY file that has one (`None` otherwise, and for other formats).
///
/// # Errors
/// As [`read_mesh`].
pub fn read_mesh_with_vertex_scalar(
    path: &Path,
    property: &str,
) -> Result<(TriMesh, Option<Vec<f64>>), IoError> {
    let format = Format::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|e| IoError::at(path, e))?;
    let name = path.display().to_string();
    match format {
        Format::Ply => ply::parse_with_vertex_scalar(&bytes, &name, property),
        other => Ok((other.parse(&bytes, &name)?, None)),
    }
}

/// All bytes of `reader`; `name` is used in errors. The per-format `read` functions parse these.
fn read_all(mut reader: impl std::io::Read, name: &str) -> Result<Vec<u8>, IoError> {
    let mut bytes = Vec::new();
    reader
        .read_to_end(&mut bytes)
        .map_err(|e| IoError::new(name, e))?;
    Ok(bytes)
}

/// Writes `mesh` atomically with the default [`WriteOptions`] (binary PLY for `.ply`, binary STL
/// for `.stl`, text for `.obj` and `.off`).
pub fn write_mesh(path: &Path, mesh: &TriMesh) -> Result<(), IoError> {
    write_mesh_with(path, mesh, &WriteOptions::default())
}

/// Writes `mesh` atomically in the format of `path`'s extension.
///
/// # Errors
/// An [`IoError`] naming `path` for an unknown extension, a mesh that cannot be written (see
/// [`Format::write`]) or a failed write; no file is then left at `path` (an existing one is kept
/// unchanged).
pub fn write_mesh_with(path: &Path, mesh: &TriMesh, options: &WriteOptions) -> Result<(), IoError> {
    let format = Format::from_path(path)?;
    check_mesh(mesh, format.is_f32(options)).map_err(|kind| IoError::at(path, kind))?;
    write_atomic(path, |w| format.write(w, mesh, options))
}

/// Writes meshes into `folder` as `(file name, mesh)`, each with the default [`WriteOptions`],
/// after checking them all: a mesh that cannot be written (see [`Format::write`]) fails the
/// call before any file is written. Errors name the files as in [`OutputFolder::target`].
///
/// # Errors
/// An [`IoError`] naming the first file that cannot be written.
pub fn write_meshes(folder: &OutputFolder, meshes: &[(&str, &TriMesh)]) -> Result<(), IoError> {
    let options = WriteOptions::default();
    let shown = |name: &str| folder.target().join(name);
    for &(name, mesh) in meshes {
        let format = Format::from_path(&shown(name))?;
        check_mesh(mesh, format.is_f32(&options))
            .map_err(|kind| IoError::at(&shown(name), kind))?;
    }
    for &(name, mesh) in meshes {
        write_mesh_with(&folder.path(name), mesh, &options).map_err(|e| IoError {
            file: shown(name).display().to_string(),
            ..e
        })?;
    }
    Ok(())
}

/// Checks a freshly parsed mesh: at least one vertex, finite coordinates, face indices in range,
/// colours (if any) one per vertex.
pub(crate) fn validated(mesh: TriMesh) -> Result<TriMesh, IoErrorKind> {
    if mesh.positions.is_empty() {
        return Err(IoErrorKind::Empty);
    }
    check_mesh(&mesh, false)?;
    Ok(mesh)
}

/// Checks that `mesh` is consistent and representable: finite coordinates (each within the f32
/// range when `is_f32`), face indices in range, colours (if any) one per vertex.
pub(crate) fn check_mesh(mesh: &TriMesh, is_f32: bool) -> Result<(), IoErrorKind> {
    for (vertex, p) in mesh.positions.iter().enumerate() {
        if !p.is_finite() {
            return Err(IoErrorKind::NonFinite { vertex });
        }
        if let Some(&value) = p
            .as_ref()
            .iter()
            .find(|x| is_f32 && x.abs() > f64::from(f32::MAX))
        {
            return Err(IoErrorKind::F32Overflow { vertex, value });
        }
    }
    let n = mesh.positions.len();
    if let Some((face, index)) = mesh
        .faces
        .iter()
        .enumerate()
        .find_map(|(f, t)| t.iter().find(|&&i| i as usize >= n).map(|&i| (f, i)))
    {
        return Err(IoErrorKind::IndexOutOfRange {
            location: format!("triangle {face}"),
            index: i64::from(index),
            vertex_count: n,
        });
    }
    match &mesh.colors {
        Some(colors) if colors.len() != n => Err(IoErrorKind::CountMismatch(format!(
            "{} colours for {n} vertices",
            colors.len()
        ))),
        _ => Ok(()),
    }
}

/// [`check_mesh`] for the format writers, as the `std::io::Error` they return.
pub(crate) fn check_writable(mesh: &TriMesh, is_f32: bool) -> std::io::Result<()> {
    check_mesh(mesh, is_f32)
        .map_err(|kind| std::io::Error::new(std::io::ErrorKind::InvalidData, kind.to_string()))
}

/// A polygon may not have more corners than the file has vertices, which bounds the triangles
/// a short file can produce by fan triangulation.
pub(crate) fn check_corners(face: u64, corners: u64, vertex_count: u32) -> Result<(), IoErrorKind> {
    if corners > u64::from(vertex_count) {
        return Err(IoErrorKind::Malformed(format!(
            "face {face} has {corners} corners, more than the {vertex_count} vertices"
        )));
    }
    Ok(())
}

/// Appends the fan triangulation `(p0, p_i, p_i+1)` of `polygon`; polygons with fewer than three
/// corners add nothing.
pub(crate) fn push_fan(faces: &mut Vec<[u32; 3]>, polygon: &[u32]) {
    if let [first, rest @ ..] = polygon {
        for pair in rest.windows(2) {
            faces.push([*first, pair[0], pair[1]]);
        }
    }
}

/// A capacity for `count` items that needs at least `min_item_bytes` bytes each of the
/// `remaining_bytes`: never more than the data can hold, whatever a header claims.
pub(crate) fn bounded_capacity(count: u64, remaining_bytes: usize, min_item_bytes: usize) -> usize {
    let fit = remaining_bytes / min_item_bytes.max(1);
    usize::try_from(count).unwrap_or(usize::MAX).min(fit)
}

/// A colour channel from a float in 0..1.
pub(crate) fn unit_to_u8(value: f64) -> u8 {
    if value.is_nan() {
        0
    } else {
        (value.clamp(0.0, 1.0) * 255.0).round() as u8
    }
}

/// A colour channel from an integer-valued 0..255.
pub(crate) fn byte_to_u8(value: f64) -> u8 {
    if value.is_nan() {
        0
    } else {
        value.clamp(0.0, 255.0).round() as u8
    }
}

/// Writes `x` so that parsing the text gives back the same f64: the shortest round-trip digits,
/// in exponent form for very small or large magnitudes.
pub(crate) fn write_f64(w: &mut dyn std::io::Write, x: f64) -> std::io::Result<()> {
    let magnitude = x.abs();
    if x == 0.0 || (1e-5..1e16).contains(&magnitude) {
        write!(w, "{x}")
    } else {
        write!(w, "{x:e}")
    }
}

/// Writes the three coordinates separated by spaces (no newline).
pub(crate) fn write_point(w: &mut dyn std::io::Write, p: glam::DVec3) -> std::io::Result<()> {
    write_f64(w, p.x)?;
    w.write_all(b" ")?;
    write_f64(w, p.y)?;
    w.write_all(b" ")?;
    write_f64(w, p.z)
}
