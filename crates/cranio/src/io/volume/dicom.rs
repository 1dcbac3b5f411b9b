//! DICOM series: a folder of single-frame CT slices → one [`Volume`] in world RAS+ mm.
//!
//! Steps: open every file (hidden files and `DICOMDIR` are skipped; anything else that is not
//! DICOM is an error; the element headers are pre-scanned first, refusing sequences nested
//! deeper than 64 and lengths beyond the file), require one SeriesInstanceUID, sort the slices
//! by the projection of ImagePositionPatient on the slice normal (row direction × column
//! direction of ImageOrientationPatient), check that all slices share size, orientation and pixel spacing and
//! that the positions are evenly spaced (a missing slice shows as a double gap), decode the pixels
//! (uncompressed, deflated, RLE, JPEG lossless / baseline and JPEG 2000 via dicom-pixeldata) and
//! apply each slice's RescaleSlope / RescaleIntercept.
//!
//! Frames: voxel `(i, j, k)` = (column, row, slice in sorted order); DICOM patient coordinates
//! are LPS, converted to RAS by negating x and y (DESIGN.md).

use std::path::{Path, PathBuf};

use dicom_dictionary_std::tags;
use dicom_object::{DefaultDicomObject, Tag};
use dicom_pixeldata::{ConvertOptions, ModalityLutOption, PixelDecoder};
use glam::{DAffine3, DMat3, DVec3};
use rayon::prelude::*;

use super::VolumeError;
use crate::ct::Volume;

/// Transfer syntaxes whose pixel data cranio decodes.
const SUPPORTED_TRANSFER_SYNTAXES: &[(&str, &str)] = &[
    ("1.2.840.10008.1.2", "implicit VR little endian"),
    ("1.2.840.10008.1.2.1", "explicit VR little endian"),
    ("1.2.840.10008.1.2.2", "explicit VR big endian"),
    (
        "1.2.840.10008.1.2.1.99",
        "deflated explicit VR little endian",
    ),
    ("1.2.840.10008.1.2.5", "RLE lossless"),
    ("1.2.840.10008.1.2.4.50", "JPEG baseline"),
    ("1.2.840.10008.1.2.4.51", "JPEG extended"),
    ("1.2.840.10008.1.2.4.57", "JPEG lossless"),
    ("1.2.840.10008.1.2.4.70", "JPEG lossless SV1"),
    ("1.2.840.10008.1.2.4.90", "JPEG 2000 lossless"),
    ("1.2.840.10008.1.2.4.91", "JPEG 2000"),
];

/// Relative tolerance on slice gaps, pixel spacings and orientations.
const RELATIVE_TOLERANCE: f64 = 1e-2;

/// The geometry and pixels of one slice file.
struct Slice {
    path: PathBuf,
    series_uid: String,
    rows: usize,
    columns: usize,
    /// (row spacing, column spacing) in mm: PixelSpacing as stored.
    pixel_spacing: [f64; 2],
    /// ImagePositionPatient (LPS mm): the centre of the first pixel.
    position: DVec3,
    /// Unit direction of increasing column index (along a row).
    row_direction: DVec3,
    /// Unit direction of increasing row index (down a column).
    column_direction: DVec3,
    object: DefaultDicomObject,
}

/// Reads the DICOM series in `folder` (see the module docs for the checks).
///
/// # Errors
/// [`VolumeError`] naming the offending file (or the folder for series-level problems): not
/// DICOM, missing geometry tags, an unsupported transfer syntax, mixed series, a single slice,
/// uneven or duplicate slice positions, differing slice sizes or orientations, undecodable pixels.
pub fn read_dicom_series(folder: &Path) -> Result<Volume, VolumeError> {
    let mut paths = Vec::new();
    let entries = std::fs::read_dir(folder).map_err(|e| VolumeError::io(folder, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| VolumeError::io(folder, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') || name.eq_ignore_ascii_case("DICOMDIR") {
            continue;
        }
        if entry.path().is_file() {
            paths.push(entry.path());
        }
    }
    paths.sort();
    if paths.is_empty() {
        return Err(VolumeError::inconsistent(
            folder,
            "no DICOM files in the folder",
        ));
    }
    read_dicom_files(folder, &paths)
}

/// Reads the DICOM series made of `paths` (one series, as [`read_dicom_series`] checks);
/// `label` (the folder) names series-level problems. `cranio dataset` uses it for a series
/// found among others in one folder.
///
/// # Errors
/// As [`read_dicom_series`].
pub fn read_dicom_files(label: &Path, paths: &[PathBuf]) -> Result<Volume, VolumeError> {
    if paths.is_empty() {
        return Err(VolumeError::inconsistent(label, "no DICOM files"));
    }
    let slices: Vec<Slice> = paths
        .par_iter()
        .map(|path| read_slice(path))
        .collect::<Result<_, _>>()?;
    let slices = one_series(label, slices)?;
    assemble(slices)
}

fn read_slice(path: &Path) -> Result<Slice, VolumeError> {
    let bytes = std::fs::read(path).map_err(|e| VolumeError::io(path, e))?;
    super::dicom_scan::prescan(&bytes).map_err(|cause| VolumeError::malformed(path, cause))?;
    drop(bytes);
    let object = dicom_object::open_file(path)
        .map_err(|e| VolumeError::malformed(path, format!("not a readable DICOM file ({e})")))?;
    let transfer_syntax = object
        .meta()
        .transfer_syntax()
        .trim_end_matches('\0')
        .trim();
    if !SUPPORTED_TRANSFER_SYNTAXES
        .iter()
        .any(|(uid, _)| *uid == transfer_syntax)
    {
        let name = dicom_transfer_syntax_name(transfer_syntax);
        return Err(VolumeError::unsupported(
            path,
            format!("transfer syntax {transfer_syntax} ({name})"),
        ));
    }
    let text = |tag: Tag, name: &str| -> Result<String, VolumeError> {
        let element = object
            .element(tag)
            .map_err(|_| VolumeError::malformed(path, format!("missing {name}")))?;
        element
            .to_str()
            .map(|s| s.trim_end_matches('\0').trim().to_string())
            .map_err(|e| VolumeError::malformed(path, format!("bad {name}: {e}")))
    };
    let floats = |tag: Tag, name: &str, count: usize| -> Result<Vec<f64>, VolumeError> {
        let values = object
            .element(tag)
            .map_err(|_| VolumeError::malformed(path, format!("missing {name}")))?
            .to_multi_float64()
            .map_err(|e| VolumeError::malformed(path, format!("bad {name}: {e}")))?;
        if values.len() != count || values.iter().any(|v| !v.is_finite()) {
            return Err(VolumeError::malformed(
                path,
                format!("bad {name}: {values:?} (expected {count} finite numbers)"),
            ));
        }
        Ok(values)
    };
    let integer = |tag: Tag, name: &str| -> Result<usize, VolumeError> {
        object
            .element(tag)
            .map_err(|_| VolumeError::malformed(path, format!("missing {name}")))?
            .to_int::<u32>()
            .map(|v| v as usize)
            .map_err(|e| VolumeError::malformed(path, format!("bad {name}: {e}")))
    };
    let frames = match object.element_opt(tags::NUMBER_OF_FRAMES) {
        Ok(Some(element)) => element.to_int::<u32>().unwrap_or(1),
        _ => 1,
    };
    if frames != 1 {
        return Err(VolumeError::unsupported(
            path,
            format!("a multi-frame image ({frames} frames); cranio reads one slice per file"),
        ));
    }
    let samples = match object.element_opt(tags::SAMPLES_PER_PIXEL) {
        Ok(Some(element)) => element.to_int::<u32>().unwrap_or(1),
        _ => 1,
    };
    if samples != 1 {
        return Err(VolumeError::unsupported(
            path,
            format!("{samples} samples per pixel; a CT slice has 1"),
        ));
    }
    let orientation = floats(
        tags::IMAGE_ORIENTATION_PATIENT,
        "ImageOrientationPatient",
        6,
    )?;
    let row_direction = DVec3::new(orientation[0], orientation[1], orientation[2]);
    let column_direction = DVec3::new(orientation[3], orientation[4], orientation[5]);
    let is_orthonormal = (row_direction.length() - 1.0).abs() < RELATIVE_TOLERANCE
        && (column_direction.length() - 1.0).abs() < RELATIVE_TOLERANCE
        && row_direction.dot(column_direction).abs() < RELATIVE_TOLERANCE;
    if !is_orthonormal {
        return Err(VolumeError::malformed(
            path,
            format!("ImageOrientationPatient {orientation:?} is not two orthonormal directions"),
        ));
    }
    let spacing = floats(tags::PIXEL_SPACING, "PixelSpacing", 2)?;
    if spacing.iter().any(|&s| s <= 0.0) {
        return Err(VolumeError::malformed(
            path,
            format!("bad PixelSpacing {spacing:?}"),
        ));
    }
    let position = floats(tags::IMAGE_POSITION_PATIENT, "ImagePositionPatient", 3)?;
    Ok(Slice {
        path: path.to_path_buf(),
        series_uid: text(tags::SERIES_INSTANCE_UID, "SeriesInstanceUID")?,
        rows: integer(tags::ROWS, "Rows")?,
        columns: integer(tags::COLUMNS, "Columns")?,
        pixel_spacing: [spacing[0], spacing[1]],
        position: DVec3::from_slice(&position),
        row_direction: row_direction.normalize(),
        column_direction: column_direction.normalize(),
        object,
    })
}

fn dicom_transfer_syntax_name(uid: &str) -> &'static str {
    match uid {
        "1.2.840.10008.1.2.4.80" | "1.2.840.10008.1.2.4.81" => "JPEG-LS",
        "1.2.840.10008.1.2.4.100" | "1.2.840.10008.1.2.4.101" | "1.2.840.10008.1.2.4.102" => {
            "MPEG video"
        }
        "1.2.840.10008.1.2.4.201" | "1.2.840.10008.1.2.4.202" | "1.2.840.10008.1.2.4.203" => {
            "HTJ2K"
        }
        _ => "not one of the uncompressed, RLE, JPEG or JPEG 2000 syntaxes cranio decodes",
    }
}

/// Checks that all slices belong to one series with at least two slices.
fn one_series(folder: &Path, slices: Vec<Slice>) -> Result<Vec<Slice>, VolumeError> {
    let mut series: Vec<(&str, usize, &Path)> = Vec::new();
    for slice in &slices {
        match series
            .iter_mut()
            .find(|(uid, _, _)| *uid == slice.series_uid)
        {
            Some(entry) => entry.1 += 1,
            None => series.push((&slice.series_uid, 1, &slice.path)),
        }
    }
    if series.len() > 1 {
        let listing: Vec<String> = series
            .iter()
            .map(|(uid, count, first)| format!("{uid}: {count} files, e.g. {}", file_name(first)))
            .collect();
        return Err(VolumeError::inconsistent(
            folder,
            format!(
                "{} series in one folder ({}); put each series in its own folder",
                series.len(),
                listing.join("; ")
            ),
        ));
    }
    if slices.len() < 2 {
        return Err(VolumeError::inconsistent(
            &slices[0].path,
            "a single slice; a CT volume needs at least two slices",
        ));
    }
    Ok(slices)
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

/// Sorts, checks the geometry and decodes the pixels into one volume.
fn assemble(mut slices: Vec<Slice>) -> Result<Volume, VolumeError> {
    let first = &slices[0];
    let normal = first.row_direction.cross(first.column_direction);
    for slice in &slices[1..] {
        if slice.rows != first.rows || slice.columns != first.columns {
            return Err(VolumeError::inconsistent(
                &slice.path,
                format!(
                    "{}×{} pixels, but {} has {}×{}",
                    slice.columns,
                    slice.rows,
                    file_name(&first.path),
                    first.columns,
                    first.rows
                ),
            ));
        }
        let same_orientation = (slice.row_direction - first.row_direction).length()
            < RELATIVE_TOLERANCE
            && (slice.column_direction - first.column_direction).length() < RELATIVE_TOLERANCE;
        if !same_orientation {
            return Err(VolumeError::inconsistent(
                &slice.path,
                format!(
                    "ImageOrientationPatient differs from {}",
                    file_name(&first.path)
                ),
            ));
        }
        let spacing_differs = (0..2).any(|a| {
            (slice.pixel_spacing[a] - first.pixel_spacing[a]).abs()
                > RELATIVE_TOLERANCE * first.pixel_spacing[a]
        });
        if spacing_differs {
            return Err(VolumeError::inconsistent(
                &slice.path,
                format!(
                    "PixelSpacing {:?} differs from {:?} in {}",
                    slice.pixel_spacing,
                    first.pixel_spacing,
                    file_name(&first.path)
                ),
            ));
        }
    }
    slices.sort_by(|a, b| {
        a.position
            .dot(normal)
            .total_cmp(&b.position.dot(normal))
            .then_with(|| a.path.cmp(&b.path))
    });
    let depths: Vec<f64> = slices.iter().map(|s| s.position.dot(normal)).collect();
    let gaps: Vec<f64> = depths.windows(2).map(|w| w[1] - w[0]).collect();
    let mut sorted_gaps = gaps.clone();
    sorted_gaps.sort_by(f64::total_cmp);
    let typical = sorted_gaps[sorted_gaps.len() / 2];
    for (index, &gap) in gaps.iter().enumerate() {
        let (before, after) = (&slices[index].path, &slices[index + 1].path);
        if gap <= RELATIVE_TOLERANCE * typical.max(1e-3) {
            return Err(VolumeError::inconsistent(
                after,
                format!(
                    "same slice position as {} (duplicate slice?)",
                    file_name(before)
                ),
            ));
        }
        if (gap - typical).abs() > RELATIVE_TOLERANCE * typical {
            return Err(VolumeError::inconsistent(
                after,
                format!(
                    "slice gap of {gap:.3} mm after {}, the other slices are {typical:.3} mm apart \
                     (missing slice or non-uniform spacing)",
                    file_name(before)
                ),
            ));
        }
    }

    let (columns, rows) = (slices[0].columns, slices[0].rows);
    let step = (slices[slices.len() - 1].position - slices[0].position) / (slices.len() - 1) as f64;
    let [row_spacing, column_spacing] = slices[0].pixel_spacing;
    let lps_from_voxel = DAffine3::from_mat3_translation(
        DMat3::from_cols(
            slices[0].row_direction * column_spacing,
            slices[0].column_direction * row_spacing,
            step,
        ),
        slices[0].position,
    );
    let ras_from_lps = DAffine3::from_mat3(DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0)));
    let world_from_voxel = ras_from_lps * lps_from_voxel;

    let pixels: Vec<Vec<f32>> = slices
        .par_iter()
        .map(|slice| decode(slice, rows * columns))
        .collect::<Result<_, _>>()?;
    let values = pixels.concat();
    Ok(Volume::new(
        [columns, rows, slices.len()],
        values,
        world_from_voxel,
    ))
}

/// Decodes one slice's stored values and applies its RescaleSlope / RescaleIntercept.
fn decode(slice: &Slice, count: usize) -> Result<Vec<f32>, VolumeError> {
    let path = &slice.path;
    let rescale = |tag: Tag, default: f64| -> Result<f64, VolumeError> {
        match slice.object.element_opt(tag) {
            Ok(Some(element)) => element
                .to_float64()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| VolumeError::malformed(path, "non-finite rescale slope/intercept")),
            _ => Ok(default),
        }
    };
    let slope = rescale(tags::RESCALE_SLOPE, 1.0)?;
    let intercept = rescale(tags::RESCALE_INTERCEPT, 0.0)?;
    let decoded = slice
        .object
        .decode_pixel_data()
        .map_err(|e| VolumeError::malformed(path, format!("cannot decode pixel data: {e}")))?;
    let options = ConvertOptions::new().with_modality_lut(ModalityLutOption::None);
    let stored: Vec<f64> = decoded
        .to_vec_with_options(&options)
        .map_err(|e| VolumeError::malformed(path, format!("cannot convert pixel data: {e}")))?;
    if stored.len() != count {
        return Err(VolumeError::malformed(
            path,
            format!("{} pixels decoded, {count} expected", stored.len()),
        ));
    }
    Ok(stored
        .into_iter()
        .map(|v| (slope * v + intercept) as f32)
        .collect())
}
