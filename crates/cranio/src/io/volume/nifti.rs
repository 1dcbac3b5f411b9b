//! NIfTI-1 single-file volumes (`.nii`, `.nii.gz`): a small own codec.
//!
//! Reading: the 348-byte header in either byte order, datatypes u8/i8/i16/u16/i32/u32/f32/f64,
//! `scl_slope`/`scl_inter` scaling (slope 0 = unscaled, as the standard says), and the
//! voxel-to-world affine by the standard's precedence: the sform when `sform_code > 0`, else the
//! qform quaternion when `qform_code > 0`, else `pixdim` scaling. NIfTI world space is RAS+ mm,
//! cranio's world frame, so the affine is used as it is (`xyzt_units` in µm or m is converted).
//! Only 3-D volumes (a 4-D file with one time point is accepted); `.hdr`/`.img` pairs are not.
//!
//! Writing ([`write_nifti`]): little-endian f32 (or i16 when every value is an exact i16), with
//! the affine as sform and, when it is a rotation times a diagonal, also as qform.

use std::io::{Read, Write};
use std::path::Path;

use glam::{DAffine3, DMat3, DQuat, DVec3};

use super::VolumeError;
use crate::ct::Volume;

const HEADER_SIZE: usize = 348;

/// Reads a NIfTI-1 file (gzip-compressed or not, detected by magic bytes).
///
/// # Errors
/// [`VolumeError`] for an unreadable file, bad magic, truncated data, an unsupported datatype or
/// dimensionality, non-finite scaling or a singular affine.
pub fn read_nifti(path: &Path) -> Result<Volume, VolumeError> {
    let raw = std::fs::read(path).map_err(|e| VolumeError::io(path, e))?;
    let bytes = if raw.starts_with(&[0x1f, 0x8b]) {
        gunzip_declared(&raw).map_err(|failure| failure.at(path))?
    } else {
        raw
    };
    parse_nifti(&bytes).map_err(|failure| failure.at(path))
}

/// The most a deflate stream can expand (a little above its theoretical 1032:1).
const MAX_DEFLATE_RATIO: usize = 1040;

/// Decompresses a gzip NIfTI file up to the end of the voxel data its header declares: the
/// header first, then exactly the declared bytes, so that a stream expanding to far more (a
/// gzip bomb) is never decompressed beyond them. Parsing reports a stream that ends early.
fn gunzip_declared(raw: &[u8]) -> Result<Vec<u8>, Failure> {
    let gzip_error = |e: std::io::Error| Failure::Malformed(format!("gzip stream: {e}"));
    let mut decoder = flate2::read::MultiGzDecoder::new(raw);
    let mut bytes = Vec::with_capacity(HEADER_SIZE);
    (&mut decoder)
        .take(HEADER_SIZE as u64)
        .read_to_end(&mut bytes)
        .map_err(gzip_error)?;
    let end = Layout::parse(&bytes)?.data_end();
    bytes.reserve(
        end.min(raw.len().saturating_mul(MAX_DEFLATE_RATIO))
            .saturating_sub(bytes.len()),
    );
    decoder
        .take((end - bytes.len()) as u64)
        .read_to_end(&mut bytes)
        .map_err(gzip_error)?;
    Ok(bytes)
}

/// A parse failure before the path is attached.
enum Failure {
    Malformed(String),
    Unsupported(String),
}

impl Failure {
    fn at(self, path: &Path) -> VolumeError {
        match self {
            Failure::Malformed(reason) => VolumeError::malformed(path, reason),
            Failure::Unsupported(reason) => VolumeError::unsupported(path, reason),
        }
    }
}

/// Byte-order aware header field access.
struct Header<'a> {
    bytes: &'a [u8],
    is_big_endian: bool,
}

impl Header<'_> {
    fn i16(&self, offset: usize) -> i16 {
        let b = [self.bytes[offset], self.bytes[offset + 1]];
        if self.is_big_endian {
            i16::from_be_bytes(b)
        } else {
            i16::from_le_bytes(b)
        }
    }

    fn i32(&self, offset: usize) -> i32 {
        let b: [u8; 4] = self.bytes[offset..offset + 4].try_into().expect("4 bytes");
        if self.is_big_endian {
            i32::from_be_bytes(b)
        } else {
            i32::from_le_bytes(b)
        }
    }

    fn f32(&self, offset: usize) -> f32 {
        f32::from_bits(self.i32(offset) as u32)
    }

    fn f32s<const N: usize>(&self, offset: usize) -> [f64; N] {
        std::array::from_fn(|i| self.f32(offset + 4 * i) as f64)
    }
}

/// What a header declares about the voxel data: byte order, dimensions, sample type, offset.
struct Layout {
    is_big_endian: bool,
    dims: [usize; 3],
    sample: Sample,
    /// The byte offset of the voxel data (`vox_offset`).
    start: usize,
}

impl Layout {
    /// Reads and checks the layout fields of the header at the start of `bytes`.
    fn parse(bytes: &[u8]) -> Result<Self, Failure> {
        let first_word: [u8; 4] =
            bytes
                .get(0..4)
                .and_then(|b| b.try_into().ok())
                .ok_or_else(|| {
                    Failure::Malformed(format!("truncated header ({} bytes)", bytes.len()))
                })?;
        let is_big_endian = match (
            i32::from_le_bytes(first_word),
            i32::from_be_bytes(first_word),
        ) {
            (348, _) => false,
            (_, 348) => true,
            _ => {
                return Err(Failure::Malformed(
                    "not a NIfTI-1 file (sizeof_hdr is not 348)".into(),
                ))
            }
        };
        if bytes.len() < HEADER_SIZE {
            return Err(Failure::Malformed(format!(
                "truncated header ({} bytes, a NIfTI-1 header has 348)",
                bytes.len()
            )));
        }
        let h = Header {
            bytes,
            is_big_endian,
        };
        match &bytes[344..348] {
            b"n+1\0" => {}
            b"ni1\0" => {
                return Err(Failure::Unsupported(
                    "a .hdr/.img pair; convert it to a single .nii file".into(),
                ))
            }
            other => {
                return Err(Failure::Malformed(format!(
                    "bad NIfTI-1 magic {other:?} (expected \"n+1\")"
                )))
            }
        }
        let dim: [i16; 8] = std::array::from_fn(|i| h.i16(40 + 2 * i));
        let dims = volume_dims(&dim)?;
        let sample = Sample::from_code(h.i16(70))?;
        let vox_offset = h.f32(108);
        if !(vox_offset.is_finite() && vox_offset >= HEADER_SIZE as f32) {
            return Err(Failure::Malformed(format!("bad vox_offset {vox_offset}")));
        }
        Ok(Self {
            is_big_endian,
            dims,
            sample,
            start: vox_offset as usize,
        })
    }

    /// The bytes of voxel data.
    fn data_len(&self) -> usize {
        self.dims.iter().product::<usize>() * self.sample.size()
    }

    /// The offset just past the voxel data.
    fn data_end(&self) -> usize {
        self.start.saturating_add(self.data_len())
    }
}

fn parse_nifti(bytes: &[u8]) -> Result<Volume, Failure> {
    let layout = Layout::parse(bytes)?;
    let needed = layout.data_len();
    let Layout {
        is_big_endian,
        dims,
        sample,
        start,
    } = layout;
    let h = Header {
        bytes,
        is_big_endian,
    };
    let data = bytes
        .get(start..)
        .filter(|rest| rest.len() >= needed)
        .ok_or_else(|| {
            Failure::Malformed(format!(
                "truncated voxel data ({} bytes after the header, {needed} needed for {}×{}×{} {})",
                bytes.len().saturating_sub(start),
                dims[0],
                dims[1],
                dims[2],
                sample.name()
            ))
        })?;
    let (slope, intercept) = (h.f32(112), h.f32(116));
    if !slope.is_finite() || !intercept.is_finite() {
        return Err(Failure::Malformed(format!(
            "non-finite scaling (scl_slope {slope}, scl_inter {intercept})"
        )));
    }
    let (slope, intercept) = if slope == 0.0 {
        (1.0, 0.0)
    } else {
        (slope, intercept)
    };
    let values = sample.decode(&data[..needed], is_big_endian, slope, intercept);

    let world_from_voxel = affine(&h)?;
    let determinant = world_from_voxel.matrix3.determinant();
    if !determinant.is_finite() || determinant.abs() < 1e-12 {
        return Err(Failure::Malformed(format!(
            "singular voxel-to-world affine (determinant {determinant})"
        )));
    }
    Ok(Volume::new(dims, values, world_from_voxel))
}

fn volume_dims(dim: &[i16; 8]) -> Result<[usize; 3], Failure> {
    let rank = dim[0];
    if !(1..=7).contains(&rank) {
        return Err(Failure::Malformed(format!("bad dim[0] = {rank}")));
    }
    let size = |axis: usize| -> Result<usize, Failure> {
        if axis > rank as usize {
            return Ok(1);
        }
        match dim[axis] {
            n if n >= 1 => Ok(n as usize),
            n => Err(Failure::Malformed(format!("bad dim[{axis}] = {n}"))),
        }
    };
    for axis in 4..=7 {
        let extent = size(axis)?;
        if extent > 1 {
            return Err(Failure::Unsupported(format!(
                "{rank}-D volume (dim[{axis}] = {extent}); cranio reads 3-D CT volumes"
            )));
        }
    }
    Ok([size(1)?, size(2)?, size(3)?])
}

/// NIfTI datatypes cranio reads.
#[derive(Clone, Copy)]
enum Sample {
    U8,
    I8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Sample {
    fn from_code(code: i16) -> Result<Self, Failure> {
        Ok(match code {
            2 => Sample::U8,
            256 => Sample::I8,
            4 => Sample::I16,
            512 => Sample::U16,
            8 => Sample::I32,
            768 => Sample::U32,
            16 => Sample::F32,
            64 => Sample::F64,
            other => {
                return Err(Failure::Unsupported(format!(
                    "NIfTI datatype {other} (cranio reads u8, i8, i16, u16, i32, u32, f32, f64)"
                )))
            }
        })
    }

    fn size(self) -> usize {
        match self {
            Sample::U8 | Sample::I8 => 1,
            Sample::I16 | Sample::U16 => 2,
            Sample::I32 | Sample::U32 | Sample::F32 => 4,
            Sample::F64 => 8,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Sample::U8 => "u8",
            Sample::I8 => "i8",
            Sample::I16 => "i16",
            Sample::U16 => "u16",
            Sample::I32 => "i32",
            Sample::U32 => "u32",
            Sample::F32 => "f32",
            Sample::F64 => "f64",
        }
    }

    /// `slope · stored + intercept` for every sample, computed in f64 and stored as f32.
    fn decode(self, data: &[u8], is_big_endian: bool, slope: f32, intercept: f32) -> Vec<f32> {
        let size = self.size();
        let scale = |v: f64| (slope as f64 * v + intercept as f64) as f32;
        data.chunks_exact(size)
            .map(|c| {
                let mut b = [0u8; 8];
                b[..size].copy_from_slice(c);
                if is_big_endian {
                    b[..size].reverse();
                }
                let v = match self {
                    Sample::U8 => b[0] as f64,
                    Sample::I8 => b[0] as i8 as f64,
                    Sample::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
                    Sample::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
                    Sample::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Sample::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Sample::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Sample::F64 => f64::from_le_bytes(b),
                };
                scale(v)
            })
            .collect()
    }
}

/// The voxel-to-world affine by NIfTI precedence (sform, qform, pixdim), in mm.
fn affine(h: &Header) -> Result<DAffine3, Failure> {
    let pixdim: [f64; 8] = h.f32s(76);
    let unit_to_mm = match h.bytes[123] & 0x07 {
        1 => 1000.0, // metres
        3 => 0.001,  // micrometres
        _ => 1.0,    // mm, or unknown (treated as mm)
    };
    let (qform_code, sform_code) = (h.i16(252), h.i16(254));
    let affine = if sform_code > 0 {
        let rows: [[f64; 4]; 3] = [h.f32s(280), h.f32s(296), h.f32s(312)];
        DAffine3::from_mat3_translation(
            DMat3::from_cols_array_2d(&[
                [rows[0][0], rows[1][0], rows[2][0]],
                [rows[0][1], rows[1][1], rows[2][1]],
                [rows[0][2], rows[1][2], rows[2][2]],
            ]),
            DVec3::new(rows[0][3], rows[1][3], rows[2][3]),
        )
    } else if qform_code > 0 {
        let [b, c, d]: [f64; 3] = h.f32s(256);
        let offset: [f64; 3] = h.f32s(268);
        let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
        let qfac = if pixdim[0] < 0.0 { -1.0 } else { 1.0 };
        let rotation = DMat3::from_quat(DQuat::from_xyzw(b, c, d, a).normalize());
        let scale = DVec3::new(pixdim[1], pixdim[2], qfac * pixdim[3]);
        DAffine3::from_mat3_translation(
            rotation * DMat3::from_diagonal(scale),
            DVec3::from_array(offset),
        )
    } else {
        DAffine3::from_mat3(DMat3::from_diagonal(DVec3::new(
            pixdim[1], pixdim[2], pixdim[3],
        )))
    };
    let is_finite = affine.matrix3.to_cols_array().iter().all(|v| v.is_finite())
        && affine.translation.is_finite();
    if !is_finite {
        return Err(Failure::Malformed(
            "non-finite voxel-to-world affine".into(),
        ));
    }
    Ok(DAffine3::from_mat3_translation(
        affine.matrix3 * unit_to_mm,
        affine.translation * unit_to_mm,
    ))
}

/// Serialises `volume` as a NIfTI-1 file image (uncompressed): i16 samples when every value is
/// an exact i16, else f32; the affine as sform (code 2, aligned) and qform (code 2) when the
/// matrix is a rotation (or a rotation-reflection) times a positive diagonal.
pub fn encode_nifti(volume: &Volume) -> Vec<u8> {
    let is_i16 = volume
        .values
        .iter()
        .all(|&v| v.fract() == 0.0 && (i16::MIN as f32..=i16::MAX as f32).contains(&v));
    let mut header = vec![0u8; 352];
    let mut put =
        |offset: usize, bytes: &[u8]| header[offset..offset + bytes.len()].copy_from_slice(bytes);
    put(0, &348i32.to_le_bytes());
    let mut dim = [1i16; 8];
    dim[0] = 3;
    for axis in 0..3 {
        dim[axis + 1] = i16::try_from(volume.dims[axis]).expect("NIfTI-1 dims fit in i16");
    }
    for (i, d) in dim.iter().enumerate() {
        put(40 + 2 * i, &d.to_le_bytes());
    }
    let (datatype, bitpix) = if is_i16 { (4i16, 16i16) } else { (16, 32) };
    put(70, &datatype.to_le_bytes());
    put(72, &bitpix.to_le_bytes());
    let m = volume.world_from_voxel.matrix3;
    let spacing = volume.voxel_size();
    let rotation = DMat3::from_cols(
        m.x_axis / spacing.x,
        m.y_axis / spacing.y,
        m.z_axis / spacing.z,
    );
    let qfac = if rotation.determinant() < 0.0 {
        -1.0
    } else {
        1.0
    };
    let proper = DMat3::from_cols(rotation.x_axis, rotation.y_axis, rotation.z_axis * qfac);
    let is_orthonormal = (proper.transpose() * proper).abs_diff_eq(DMat3::IDENTITY, 1e-6);
    let pixdim = [qfac, spacing.x, spacing.y, spacing.z, 1.0, 1.0, 1.0, 1.0];
    for (i, p) in pixdim.iter().enumerate() {
        put(76 + 4 * i, &(*p as f32).to_le_bytes());
    }
    put(108, &352f32.to_le_bytes());
    put(112, &1f32.to_le_bytes());
    put(123, &[2]); // mm
    if is_orthonormal {
        let q = DQuat::from_mat3(&proper).normalize();
        let q = if q.w < 0.0 { -q } else { q };
        put(252, &2i16.to_le_bytes());
        for (i, v) in [q.x, q.y, q.z].iter().enumerate() {
            put(256 + 4 * i, &(*v as f32).to_le_bytes());
        }
    }
    put(254, &2i16.to_le_bytes());
    let t = volume.world_from_voxel.translation;
    for (i, v) in t.to_array().iter().enumerate() {
        put(268 + 4 * i, &(*v as f32).to_le_bytes());
    }
    let rows = [m.row(0), m.row(1), m.row(2)];
    for (r, row) in rows.iter().enumerate() {
        let values = [row.x, row.y, row.z, t[r]];
        for (i, v) in values.iter().enumerate() {
            put(280 + 16 * r + 4 * i, &(*v as f32).to_le_bytes());
        }
    }
    put(344, b"n+1\0");
    let mut bytes = header;
    if is_i16 {
        bytes.extend(volume.values.iter().flat_map(|&v| (v as i16).to_le_bytes()));
    } else {
        bytes.extend(volume.values.iter().flat_map(|&v| v.to_le_bytes()));
    }
    bytes
}

/// Writes `volume` as NIfTI-1 (gzip-compressed when the name ends in `.gz`), see
/// [`encode_nifti`]; atomically (temp file + rename, [`crate::io::write_atomic`]).
///
/// # Errors
/// [`crate::io::IoError`] when the file cannot be written.
pub fn write_nifti(path: &Path, volume: &Volume) -> Result<(), crate::io::IoError> {
    let bytes = encode_nifti(volume);
    let is_gzip = path.extension().is_some_and(|e| e == "gz");
    crate::io::write_atomic(path, |out| {
        if is_gzip {
            let mut encoder = flate2::write::GzEncoder::new(out, flate2::Compression::fast());
            encoder.write_all(&bytes)?;
            encoder.finish().map(|_| ())
        } else {
            out.write_all(&bytes)
        }
    })
}
