//! NIfTI-1 volume writer (single file `.nii`, gzip-compressed when the path ends in `.gz`):
//! a 348-byte header, an empty extension block and the voxels at offset 352, little-endian.
//! Both the qform and the sform hold the voxel-to-world map (an axis-aligned grid: voxel size and
//! origin), codes 1 ("scanner"), units mm. The gzip header carries no timestamp, so equal volumes
//! give equal bytes.

use super::{write_atomic, IoError};
use std::io::Write;
use std::path::Path;

/// An axis-aligned `i16` volume: `values[i + nx·(j + ny·k)]` is voxel `(i, j, k)` at world
/// position `origin + (i·dx, j·dy, k·dz)` (mm).
#[derive(Clone, Debug, PartialEq)]
pub struct VolumeI16 {
    pub dims: [usize; 3],
    /// Voxel size `[dx, dy, dz]`, mm.
    pub spacing: [f64; 3],
    /// World position of voxel `(0, 0, 0)`, mm.
    pub origin: [f64; 3],
    /// `nx·ny·nz` values, x fastest.
    pub values: Vec<i16>,
}

/// The 352 bytes before the voxel data.
fn header(volume: &VolumeI16, description: &str) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    let mut put =
        |offset: usize, bytes: &[u8]| h[offset..offset + bytes.len()].copy_from_slice(bytes);
    put(0, &348i32.to_le_bytes());
    put(38, b"r");
    let [nx, ny, nz] = volume.dims;
    let dim: [i16; 8] = [3, nx as i16, ny as i16, nz as i16, 1, 1, 1, 1];
    for (k, d) in dim.iter().enumerate() {
        put(40 + 2 * k, &d.to_le_bytes());
    }
    put(70, &4i16.to_le_bytes()); // datatype: INT16
    put(72, &16i16.to_le_bytes()); // bitpix
    let [dx, dy, dz] = volume.spacing;
    let pixdim: [f32; 8] = [1.0, dx as f32, dy as f32, dz as f32, 0.0, 0.0, 0.0, 0.0];
    for (k, d) in pixdim.iter().enumerate() {
        put(76 + 4 * k, &d.to_le_bytes());
    }
    put(108, &352f32.to_le_bytes()); // vox_offset
    put(112, &1f32.to_le_bytes()); // scl_slope
    put(123, &[2u8]); // xyzt_units: mm
    let text = description.as_bytes();
    put(148, &text[..text.len().min(79)]);
    put(252, &1i16.to_le_bytes()); // qform_code: scanner
    put(254, &1i16.to_le_bytes()); // sform_code: scanner
                                   // Identity quaternion (b = c = d = 0), offset = origin.
    let [ox, oy, oz] = volume.origin;
    put(268, &(ox as f32).to_le_bytes());
    put(272, &(oy as f32).to_le_bytes());
    put(276, &(oz as f32).to_le_bytes());
    let rows: [[f64; 4]; 3] = [[dx, 0.0, 0.0, ox], [0.0, dy, 0.0, oy], [0.0, 0.0, dz, oz]];
    for (r, row) in rows.iter().enumerate() {
        for (c, value) in row.iter().enumerate() {
            put(280 + 16 * r + 4 * c, &(*value as f32).to_le_bytes());
        }
    }
    put(344, b"n+1\0");
    h
}

/// Writes `volume` to `path` (atomically; gzip when the name ends in `.gz`).
///
/// # Errors
/// An [`IoError`] naming `path` if the file cannot be written.
///
/// # Panics
/// If `values.len()` does not match `dims` or a dimension exceeds `i16::MAX` (caller bugs).
#[track_caller]
pub fn write_nifti(path: &Path, volume: &VolumeI16, description: &str) -> Result<(), IoError> {
    let [nx, ny, nz] = volume.dims;
    assert_eq!(volume.values.len(), nx * ny * nz, "volume size");
    assert!(
        volume.dims.iter().all(|&d| d <= i16::MAX as usize),
        "NIfTI-1 dimension too large"
    );
    let mut bytes = header(volume, description);
    bytes.reserve(2 * volume.values.len());
    for v in &volume.values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let is_gzip = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"));
    write_atomic(path, |w| {
        if is_gzip {
            let mut encoder = flate2::GzBuilder::new()
                .mtime(0)
                .write(w, flate2::Compression::fast());
            encoder.write_all(&bytes)?;
            encoder.finish()?;
            Ok(())
        } else {
            w.write_all(&bytes)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    #[test]
    fn header_fields_and_data_round_trip_through_gzip() {
        let volume = VolumeI16 {
            dims: [3, 2, 2],
            spacing: [1.0, 1.5, 2.0],
            origin: [-10.0, 5.0, 7.5],
            values: (0..12).map(|v| v * 100 - 1000).collect(),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.nii.gz");
        write_nifti(&path, &volume, "test").unwrap();
        let mut bytes = Vec::new();
        flate2::read::GzDecoder::new(std::fs::File::open(&path).unwrap())
            .read_to_end(&mut bytes)
            .unwrap();
        let i16_at = |o: usize| i16::from_le_bytes([bytes[o], bytes[o + 1]]);
        let f32_at = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        assert_eq!(i32::from_le_bytes(bytes[0..4].try_into().unwrap()), 348);
        assert_eq!(&bytes[344..348], b"n+1\0");
        assert_eq!(
            [i16_at(40), i16_at(42), i16_at(44), i16_at(46)],
            [3, 3, 2, 2]
        );
        assert_eq!(i16_at(70), 4);
        assert_eq!([f32_at(80), f32_at(84), f32_at(88)], [1.0, 1.5, 2.0]);
        assert_eq!([f32_at(292), f32_at(308), f32_at(324)], [-10.0, 5.0, 7.5]);
        assert_eq!(f32_at(304), 1.5);
        assert_eq!(bytes.len(), 352 + 24);
        let data: Vec<i16> = (0..12).map(|k| i16_at(352 + 2 * k)).collect();
        assert_eq!(data, volume.values);
        // Determinism: same volume, same bytes.
        let again = dir.path().join("w.nii.gz");
        write_nifti(&again, &volume, "test").unwrap();
        assert_eq!(
            std::fs::read(&path).unwrap(),
            std::fs::read(&again).unwrap()
        );
    }
}
