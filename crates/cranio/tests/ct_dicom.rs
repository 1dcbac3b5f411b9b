//! DICOM series: a synthetic CT series written with dicom-object and read back (voxels and
//! geometry), and one clear error per malformed folder.

use std::path::{Path, PathBuf};

use cranio::io::volume::dicom::read_dicom_series;
use cranio::io::volume::{read_volume, VolumeError};
use dicom_core::value::PixelFragmentSequence;
use dicom_core::{dicom_value, DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::meta::FileMetaTableBuilder;
use dicom_object::InMemDicomObject;
use glam::DVec3;

const COLUMNS: usize = 16;
const ROWS: usize = 12;
const SLICES: usize = 8;
const SLOPE: f64 = 2.0;
const INTERCEPT: f64 = -1024.0;
/// (row spacing, column spacing) as PixelSpacing stores them.
const PIXEL_SPACING: [f64; 2] = [0.7, 0.5];
const SLICE_GAP: f64 = 2.5;
const ORIGIN_LPS: [f64; 3] = [-10.0, -20.0, 30.0];

fn stored_value(i: usize, j: usize, k: usize) -> i16 {
    (i as i16 * 7 - j as i16 * 13 + k as i16 * 101) - 50
}

struct SliceSpec<'a> {
    series_uid: &'a str,
    position: [f64; 3],
    k: usize,
    transfer_syntax: &'a str,
}

fn write_slice(path: &Path, spec: &SliceSpec) {
    let pixels: Vec<u8> = (0..ROWS)
        .flat_map(|j| (0..COLUMNS).map(move |i| (i, j)))
        .flat_map(|(i, j)| stored_value(i, j, spec.k).to_le_bytes())
        .collect();
    let ds = |values: &[f64]| {
        let strings: Vec<String> = values.iter().map(|v| format!("{v}")).collect();
        PrimitiveValue::Strs(strings.into())
    };
    let instance_uid = format!("2.25.{}{}", 1000 + spec.k, spec.position[2].abs() as u64);
    let pixel_data = if spec.transfer_syntax == uids::EXPLICIT_VR_LITTLE_ENDIAN {
        DataElement::new(tags::PIXEL_DATA, VR::OW, PrimitiveValue::from(pixels))
    } else if spec.transfer_syntax == uids::RLE_LOSSLESS {
        DataElement::new(
            tags::PIXEL_DATA,
            VR::OB,
            PixelFragmentSequence::new(vec![0u32], vec![rle_encode_16bit(&pixels)]),
        )
    } else {
        DataElement::new(
            tags::PIXEL_DATA,
            VR::OB,
            PixelFragmentSequence::new_fragments(vec![pixels]),
        )
    };
    let object = InMemDicomObject::from_element_iter([
        DataElement::new(tags::SOP_CLASS_UID, VR::UI, uids::CT_IMAGE_STORAGE),
        DataElement::new(tags::SOP_INSTANCE_UID, VR::UI, instance_uid.as_str()),
        DataElement::new(tags::MODALITY, VR::CS, "CT"),
        DataElement::new(tags::STUDY_INSTANCE_UID, VR::UI, "2.25.1"),
        DataElement::new(tags::SERIES_INSTANCE_UID, VR::UI, spec.series_uid),
        DataElement::new(tags::IMAGE_POSITION_PATIENT, VR::DS, ds(&spec.position)),
        DataElement::new(
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            ds(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
        ),
        DataElement::new(tags::PIXEL_SPACING, VR::DS, ds(&PIXEL_SPACING)),
        DataElement::new(tags::SLICE_THICKNESS, VR::DS, ds(&[SLICE_GAP])),
        DataElement::new(tags::RESCALE_SLOPE, VR::DS, ds(&[SLOPE])),
        DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, ds(&[INTERCEPT])),
        DataElement::new(tags::SAMPLES_PER_PIXEL, VR::US, dicom_value!(U16, [1])),
        DataElement::new(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"),
        DataElement::new(tags::ROWS, VR::US, dicom_value!(U16, [ROWS as u16])),
        DataElement::new(tags::COLUMNS, VR::US, dicom_value!(U16, [COLUMNS as u16])),
        DataElement::new(tags::BITS_ALLOCATED, VR::US, dicom_value!(U16, [16])),
        DataElement::new(tags::BITS_STORED, VR::US, dicom_value!(U16, [16])),
        DataElement::new(tags::HIGH_BIT, VR::US, dicom_value!(U16, [15])),
        DataElement::new(tags::PIXEL_REPRESENTATION, VR::US, dicom_value!(U16, [1])),
        pixel_data,
    ]);
    object
        .with_meta(FileMetaTableBuilder::new().transfer_syntax(spec.transfer_syntax))
        .unwrap()
        .write_to_file(path)
        .unwrap();
}

/// DICOM RLE Lossless (PS3.5 Annex G) of little-endian 16-bit samples: a 64-byte header with
/// two segment offsets, then the high-byte and the low-byte planes as PackBits literal runs.
fn rle_encode_16bit(pixels: &[u8]) -> Vec<u8> {
    let planes: Vec<Vec<u8>> = [1usize, 0]
        .iter()
        .map(|&byte| {
            let plane: Vec<u8> = pixels.chunks_exact(2).map(|p| p[byte]).collect();
            let mut segment = Vec::new();
            for run in plane.chunks(128) {
                segment.push((run.len() - 1) as u8);
                segment.extend_from_slice(run);
            }
            if segment.len() % 2 == 1 {
                segment.push(0x80); // no-op
            }
            segment
        })
        .collect();
    let mut header = [0u32; 16];
    header[0] = 2;
    header[1] = 64;
    header[2] = 64 + planes[0].len() as u32;
    let mut out: Vec<u8> = header.iter().flat_map(|v| v.to_le_bytes()).collect();
    for plane in planes {
        out.extend(plane);
    }
    out
}

/// Writes the series (slice k at z = 30 + 2.5·k) into `dir`, under shuffled file names; `skip`
/// leaves slices out.
fn write_series(dir: &Path, series_uid: &str, skip: &[usize]) -> Vec<PathBuf> {
    write_series_with(dir, series_uid, skip, uids::EXPLICIT_VR_LITTLE_ENDIAN)
}

fn write_series_with(
    dir: &Path,
    series_uid: &str,
    skip: &[usize],
    transfer_syntax: &str,
) -> Vec<PathBuf> {
    let names = [5, 2, 7, 0, 3, 6, 1, 4];
    let mut paths = Vec::new();
    for k in (0..SLICES).filter(|k| !skip.contains(k)) {
        let path = dir.join(format!("IM{:04}_{series_uid}.dcm", names[k]));
        let position = [
            ORIGIN_LPS[0],
            ORIGIN_LPS[1],
            ORIGIN_LPS[2] + SLICE_GAP * k as f64,
        ];
        let spec = SliceSpec {
            series_uid,
            position,
            k,
            transfer_syntax,
        };
        write_slice(&path, &spec);
        paths.push(path);
    }
    paths
}

#[test]
fn a_written_series_reads_back_with_the_same_voxels_and_geometry() {
    for transfer_syntax in [uids::EXPLICIT_VR_LITTLE_ENDIAN, uids::RLE_LOSSLESS] {
        let dir = tempfile::tempdir().unwrap();
        write_series_with(dir.path(), "2.25.77", &[], transfer_syntax);
        check_round_trip(&read_volume(dir.path()).unwrap());
    }
}

fn check_round_trip(volume: &cranio::ct::Volume) {
    assert_eq!(volume.dims, [COLUMNS, ROWS, SLICES]);
    for k in 0..SLICES {
        for j in 0..ROWS {
            for i in 0..COLUMNS {
                let expected = (SLOPE * stored_value(i, j, k) as f64 + INTERCEPT) as f32;
                assert_eq!(
                    volume.values[volume.index(i, j, k)],
                    expected,
                    "voxel {i},{j},{k}"
                );
            }
        }
    }
    // LPS → RAS negates x and y: columns run along −x (0.5 mm), rows along −y (0.7 mm).
    let m = volume.world_from_voxel.matrix3;
    assert!(
        (m.x_axis - DVec3::new(-0.5, 0.0, 0.0)).length() < 1e-9,
        "{m:?}"
    );
    assert!(
        (m.y_axis - DVec3::new(0.0, -0.7, 0.0)).length() < 1e-9,
        "{m:?}"
    );
    assert!(
        (m.z_axis - DVec3::new(0.0, 0.0, SLICE_GAP)).length() < 1e-9,
        "{m:?}"
    );
    let origin = volume.world_from_voxel.translation;
    assert!(
        (origin - DVec3::new(10.0, 20.0, 30.0)).length() < 1e-9,
        "{origin}"
    );
    assert!(!volume.is_left_handed());
}

fn folder_error(dir: &Path) -> String {
    let error = read_dicom_series(dir).unwrap_err();
    let message = error.to_string();
    assert!(!message.contains('\n'), "one line: {message}");
    message
}

#[test]
fn a_missing_slice_is_reported_as_uneven_spacing_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let paths = write_series(dir.path(), "2.25.77", &[4]);
    let message = folder_error(dir.path());
    // The slice after the gap is k = 5, the 5th written file (k = 4 skipped).
    assert!(
        message.starts_with(&paths[4].display().to_string()),
        "{message}"
    );
    assert!(
        message.contains("slice gap of 5.000 mm") && message.contains("missing slice"),
        "{message}"
    );
}

#[test]
fn two_series_in_one_folder_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_series(dir.path(), "2.25.77", &[]);
    write_series(dir.path(), "2.25.88", &[0, 1, 2, 3, 4]);
    let message = folder_error(dir.path());
    assert!(message.contains("2 series in one folder"), "{message}");
    assert!(
        message.contains("2.25.77: 8 files") && message.contains("2.25.88: 3 files"),
        "{message}"
    );
}

#[test]
fn a_single_slice_is_not_a_volume() {
    let dir = tempfile::tempdir().unwrap();
    let paths = write_series(dir.path(), "2.25.77", &[0, 1, 2, 3, 4, 5, 6]);
    let message = folder_error(dir.path());
    assert!(
        message.starts_with(&paths[0].display().to_string()),
        "{message}"
    );
    assert!(message.contains("a single slice"), "{message}");
}

#[test]
fn a_non_dicom_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    write_series(dir.path(), "2.25.77", &[]);
    let notes = dir.path().join("notes.txt");
    std::fs::write(&notes, "scanner notes").unwrap();
    let message = folder_error(dir.path());
    assert!(
        message.starts_with(&notes.display().to_string()),
        "{message}"
    );
    assert!(message.contains("not a readable DICOM file"), "{message}");
}

#[test]
fn an_unsupported_transfer_syntax_is_named() {
    let dir = tempfile::tempdir().unwrap();
    write_series(dir.path(), "2.25.77", &[7]);
    let path = dir.path().join("jpegls.dcm");
    let spec = SliceSpec {
        series_uid: "2.25.77",
        position: [
            ORIGIN_LPS[0],
            ORIGIN_LPS[1],
            ORIGIN_LPS[2] + SLICE_GAP * 7.0,
        ],
        k: 7,
        transfer_syntax: uids::JPEGLS_LOSSLESS,
    };
    write_slice(&path, &spec);
    let error = read_dicom_series(dir.path()).unwrap_err();
    assert!(matches!(error, VolumeError::Unsupported { .. }), "{error}");
    let message = error.to_string();
    assert!(
        message.starts_with(&path.display().to_string()),
        "{message}"
    );
    assert!(
        message.contains("1.2.840.10008.1.2.4.80") && message.contains("JPEG-LS"),
        "{message}"
    );
}

#[test]
fn an_empty_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let message = folder_error(dir.path());
    assert!(message.contains("no DICOM files"), "{message}");
}
