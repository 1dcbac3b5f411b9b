//! CT archive discovery on written DICOM files: several series in one folder, a series spread
//! over two folders, a localizer and two patients give one chosen series per patient, which reads
//! back as a volume with all its slices.

use cranio::archive::{discover, select, Choice, CtSource};
use dicom_core::{dicom_value, DataElement, PrimitiveValue, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::meta::FileMetaTableBuilder;
use dicom_object::InMemDicomObject;
use std::path::Path;

const SIZE: usize = 8;

/// One 8 × 8 slice of `series` at z = `gap`·k.
fn write_slice(path: &Path, patient: &str, series: &str, k: usize, gap: f64, image_type: &str) {
    let ds = |values: &[f64]| {
        let strings: Vec<String> = values.iter().map(|v| format!("{v}")).collect();
        PrimitiveValue::Strs(strings.into())
    };
    let pixels: Vec<u8> = (0..SIZE * SIZE)
        .flat_map(|i| ((i + k) as i16).to_le_bytes())
        .collect();
    let instance = format!("{series}.{k}");
    let object = InMemDicomObject::from_element_iter([
        DataElement::new(tags::SOP_CLASS_UID, VR::UI, uids::CT_IMAGE_STORAGE),
        DataElement::new(tags::SOP_INSTANCE_UID, VR::UI, instance.as_str()),
        DataElement::new(tags::MODALITY, VR::CS, "CT"),
        DataElement::new(tags::PATIENT_ID, VR::LO, patient),
        DataElement::new(tags::IMAGE_TYPE, VR::CS, image_type),
        DataElement::new(tags::SERIES_INSTANCE_UID, VR::UI, series),
        DataElement::new(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            ds(&[0.0, 0.0, gap * k as f64]),
        ),
        DataElement::new(
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            ds(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
        ),
        DataElement::new(tags::PIXEL_SPACING, VR::DS, ds(&[1.0, 1.0])),
        DataElement::new(tags::SAMPLES_PER_PIXEL, VR::US, dicom_value!(U16, [1])),
        DataElement::new(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"),
        DataElement::new(tags::ROWS, VR::US, dicom_value!(U16, [SIZE as u16])),
        DataElement::new(tags::COLUMNS, VR::US, dicom_value!(U16, [SIZE as u16])),
        DataElement::new(tags::BITS_ALLOCATED, VR::US, dicom_value!(U16, [16])),
        DataElement::new(tags::BITS_STORED, VR::US, dicom_value!(U16, [16])),
        DataElement::new(tags::HIGH_BIT, VR::US, dicom_value!(U16, [15])),
        DataElement::new(tags::PIXEL_REPRESENTATION, VR::US, dicom_value!(U16, [1])),
        DataElement::new(tags::PIXEL_DATA, VR::OW, PrimitiveValue::from(pixels)),
    ]);
    object
        .with_meta(FileMetaTableBuilder::new().transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN))
        .unwrap()
        .write_to_file(path)
        .unwrap();
}

fn write_series(dir: &Path, patient: &str, series: &str, slices: usize, gap: f64, kind: &str) {
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..slices {
        write_slice(
            &dir.join(format!("{series}_{k:03}")),
            patient,
            series,
            k,
            gap,
            kind,
        );
    }
}

#[test]
fn one_series_per_patient_from_mixed_folders() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let axial = "ORIGINAL\\PRIMARY\\AXIAL";
    // Patient A: a localizer, a 12-slice 2 mm series and a 12-slice 1 mm series in one folder.
    write_series(
        &root.join("a"),
        "A",
        "1.2.1",
        3,
        5.0,
        "ORIGINAL\\PRIMARY\\LOCALIZER",
    );
    write_series(&root.join("a"), "A", "1.2.2", 12, 2.0, axial);
    write_series(&root.join("a"), "A", "1.2.3", 12, 1.0, axial);
    // Patient B: one 16-slice series split over two folders, and a 12-slice one.
    for (k, sub) in (0..16).zip(std::iter::repeat(["b/part1", "b/part2"]).flatten()) {
        std::fs::create_dir_all(root.join(sub)).unwrap();
        write_slice(
            &root.join(sub).join(format!("s{k:03}")),
            "B",
            "1.3.1",
            k,
            1.0,
            axial,
        );
    }
    write_series(&root.join("b/other"), "B", "1.3.2", 12, 1.0, axial);
    std::fs::write(root.join("a/README"), b"not DICOM").unwrap();

    let found = discover(root).unwrap();
    assert_eq!(found.series.len(), 5, "{:?}", found.series);
    assert_eq!(found.ignored_files, 1);
    let choices = select(&found.series);
    let chosen: Vec<(&str, String)> = found
        .series
        .iter()
        .zip(&choices)
        .filter(|(_, c)| **c == Choice::Chosen)
        .map(|(s, _)| (s.patient.as_str(), s.name()))
        .collect();
    assert_eq!(
        chosen,
        [("A", "1.2.3".to_owned()), ("B", "1.3.1".to_owned())]
    );
    let localizer = found
        .series
        .iter()
        .position(|s| s.name() == "1.2.1")
        .unwrap();
    assert!(matches!(&choices[localizer], Choice::Skipped(r) if r.starts_with("localizer")));
    for series in found
        .series
        .iter()
        .zip(&choices)
        .filter(|(_, c)| **c == Choice::Chosen)
    {
        let volume = series.0.read().unwrap();
        let CtSource::Dicom { files, .. } = &series.0.source else {
            panic!("a DICOM series");
        };
        assert_eq!(volume.dims, [SIZE, SIZE, files.len()]);
    }
}
