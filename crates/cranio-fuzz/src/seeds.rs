//! Seed inputs: small files written by cranio's own writers ([`generated`]) and the files of a
//! folder sorted into targets by name ([`from_folder`], e.g. a `cranio phantom` dataset or the
//! real data in `../shared/data`).

use crate::{bundle, mutate, Target};
use cranio::ct::Volume;
use cranio::io::landmarks::{write_landmarks, Landmark};
use cranio::io::{Encoding, Format, Precision, WriteOptions};
use cranio::linear::LinearModel;
use cranio::model::CranioModel;
use cranio::multilinear::{DataTensor, HosvdOptions, MultilinearModel};
use cranio::rng::Rng;
use cranio::shapes::icosphere;
use glam::{DAffine3, DVec3};
use std::collections::BTreeMap;
use std::path::Path;

/// Files larger than this are not taken as seeds (runs stay well under a second).
const MAX_SEED: usize = 512 << 10;

/// Seeds of `target` written by cranio's writers into `scratch` (a folder this function owns).
pub fn generated(target: Target, scratch: &Path) -> Vec<Vec<u8>> {
    std::fs::create_dir_all(scratch).expect("scratch folder is writable");
    let sphere = icosphere(DVec3::new(1.0, -2.0, 3.0), 50.0, 1);
    let mut coloured = icosphere(DVec3::ZERO, 1.0, 0);
    coloured.colors = Some(vec![[200, 10, 30]; coloured.vertex_count()]);
    let meshes = [&sphere, &coloured];
    let written = |format: Format, options: WriteOptions| -> Vec<Vec<u8>> {
        meshes
            .iter()
            .map(|mesh| {
                let mut bytes = Vec::new();
                format
                    .write(&mut bytes, mesh, &options)
                    .expect("seed meshes are writable");
                bytes
            })
            .collect()
    };
    let f32_binary = WriteOptions {
        encoding: Encoding::Binary,
        precision: Precision::F32,
    };
    match target {
        Target::Ply => [WriteOptions::ascii(), WriteOptions::default(), f32_binary]
            .into_iter()
            .flat_map(|o| written(Format::Ply, o))
            .collect(),
        Target::Obj => written(Format::Obj, WriteOptions::default()),
        Target::Stl => [WriteOptions::ascii(), WriteOptions::default()]
            .into_iter()
            .flat_map(|o| written(Format::Stl, o))
            .collect(),
        Target::Off => written(Format::Off, WriteOptions::default()),
        Target::OffBinary => {
            let files = authors_files(scratch);
            files
                .into_iter()
                .filter(|(name, _)| name.ends_with(".off"))
                .map(|(_, bytes)| bytes)
                .collect()
        }
        Target::LandmarksJson => {
            let path = scratch.join("seed.json");
            let landmarks: Vec<Landmark> = ["nasion", "pogonion", "gonion_l"]
                .iter()
                .zip(&sphere.positions)
                .map(|(name, &position)| Landmark {
                    name: (*name).into(),
                    position,
                })
                .collect();
            write_landmarks(&path, &landmarks).expect("seed landmarks are writable");
            vec![std::fs::read(path).expect("written seed is readable")]
        }
        Target::LandmarksSlicer => vec![concat!(
            r#"{"markups":[{"type":"Fiducial","coordinateSystem":"LPS","controlPoints":["#,
            r#"{"label":"nasion","position":[1.5,-2.0,30.25]},"#,
            r#"{"label":"sella","position":[0,0,0]}]},"#,
            r#"{"coordinateSystem":"RAS","controlPoints":[{"label":"b","position":[4,5,6]}]}]}"#
        )
        .as_bytes()
        .to_vec()],
        Target::LandmarksPp => vec![br#"<!DOCTYPE PickedPoints>
<PickedPoints>
 <DocumentData><DataFileName name="skull.ply"/></DocumentData>
 <point x="1.5" y="-2" z="30.25" name="nasion" active="1"/>
 <point x="0" y="0" z="0" name="sella"/>
 <point x="9" y="9" z="9" name="off" active="0"/>
</PickedPoints>
"#
        .to_vec()],
        Target::Model => vec![cranio::io::model_file::to_bytes(&tiny_model())],
        Target::Authors => vec![bundle::encode(&authors_files(scratch))],
        Target::Nifti => {
            let dims = [6, 5, 4];
            let values: Vec<f32> = (0..120).map(|i| (i * 37 % 2000) as f32 - 1000.0).collect();
            let affine = DAffine3::from_scale(DVec3::new(0.5, 0.7, 2.5))
                * DAffine3::from_translation(DVec3::new(-3.0, 1.0, 2.0));
            let raw = cranio::io::volume::nifti::encode_nifti(&Volume::new(dims, values, affine));
            vec![mutate::gzip(&raw), raw]
        }
        Target::Dicom => vec![bundle::encode(&dicom_series())],
        Target::Dataset => Vec::new(),
    }
}

/// A model on a 12-vertex skin and a 12-vertex skull (icosahedra), 3 × 3 samples of a random
/// bilinear field, with a linear model, a design and two masks: every tensor kind a model file
/// holds, in a few kilobytes.
pub fn tiny_model() -> CranioModel {
    let skin = icosphere(DVec3::ZERO, 100.0, 0);
    let skull = icosphere(DVec3::ZERO, 80.0, 0);
    let mean: Vec<f32> = skin
        .positions
        .iter()
        .chain(&skull.positions)
        .flat_map(|p| p.to_array().map(|x| x as f32))
        .collect();
    let d = mean.len();
    let mut rng = Rng::new(30);
    let (a, b): (Vec<f64>, Vec<f64>) = (
        (0..d).map(|_| rng.normal()).collect(),
        (0..d).map(|_| rng.normal()).collect(),
    );
    let levels = [-2.0, 0.0, 2.0];
    let mut samples = Vec::with_capacity(9 * d);
    for s in levels {
        for f in levels {
            samples.extend(
                (0..d).map(|v| (f64::from(mean[v]) + a[v] * s + b[v] * f + 0.1 * s * f) as f32),
            );
        }
    }
    let data = DataTensor {
        n_skin: skin.vertex_count(),
        n_skull: skull.vertex_count(),
        d_skull: 3,
        d_fstt: 3,
        mean: mean.clone(),
        samples,
        c_skull: levels.to_vec(),
        k_skull: 1,
        c_fstt: levels.to_vec(),
        k_fstt: 1,
    };
    let mut masks = BTreeMap::new();
    masks.insert("skull_outer".to_string(), vec![0, 3, 5]);
    masks.insert("skin_nose".to_string(), vec![1, 2]);
    CranioModel {
        multilinear: MultilinearModel::from_data(&data, &HosvdOptions::default())
            .expect("the seed data has full rank"),
        linear: Some(LinearModel::from_data(&data, 2).expect("the seed data has full rank")),
        skin_faces: skin.faces,
        skull_faces: skull.faces,
        masks,
        pca_skull: None,
        pca_head: None,
        pca_fstt: None,
        metadata: serde_json::Map::new(),
    }
}

/// The authors' folder files of [`tiny_model`], written by `write_authors_model`.
fn authors_files(scratch: &Path) -> Vec<(String, Vec<u8>)> {
    let dir = scratch.join("authors-seed");
    cranio::io::authors_model::write_authors_model(&dir, &tiny_model(), &[4.0, 1.0], &[2.0])
        .expect("the seed model is writable");
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .expect("written folder is readable")
        .map(|entry| {
            let entry = entry.expect("written folder is readable");
            let name = entry.file_name().to_string_lossy().into_owned();
            (
                name,
                std::fs::read(entry.path()).expect("written file is readable"),
            )
        })
        .collect();
    files.sort();
    files
}

/// Three 4 × 3 CT slices, explicit VR little endian, 2.5 mm apart.
fn dicom_series() -> Vec<(String, Vec<u8>)> {
    use dicom_core::{dicom_value, DataElement, PrimitiveValue, VR};
    use dicom_dictionary_std::{tags, uids};
    use dicom_object::meta::FileMetaTableBuilder;
    use dicom_object::InMemDicomObject;
    let text = |values: &[f64]| {
        PrimitiveValue::Strs(
            values
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .into(),
        )
    };
    let us = |value: u16| dicom_value!(U16, [value]);
    (0..3)
        .map(|k| {
            let pixels: Vec<u8> = (0..12i16)
                .flat_map(|i| (i * 50 - 300 + k * 7).to_le_bytes())
                .collect();
            let uid = format!("2.25.30{k}");
            let object = InMemDicomObject::from_element_iter([
                DataElement::new(tags::SOP_CLASS_UID, VR::UI, uids::CT_IMAGE_STORAGE),
                DataElement::new(tags::SOP_INSTANCE_UID, VR::UI, uid.as_str()),
                DataElement::new(tags::MODALITY, VR::CS, "CT"),
                DataElement::new(tags::SERIES_INSTANCE_UID, VR::UI, "2.25.3030"),
                DataElement::new(
                    tags::IMAGE_POSITION_PATIENT,
                    VR::DS,
                    text(&[-5.0, 4.0, 2.5 * f64::from(k)]),
                ),
                DataElement::new(
                    tags::IMAGE_ORIENTATION_PATIENT,
                    VR::DS,
                    text(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
                ),
                DataElement::new(tags::PIXEL_SPACING, VR::DS, text(&[0.8, 0.6])),
                DataElement::new(tags::RESCALE_SLOPE, VR::DS, text(&[1.0])),
                DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, text(&[-1024.0])),
                DataElement::new(tags::SAMPLES_PER_PIXEL, VR::US, us(1)),
                DataElement::new(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"),
                DataElement::new(tags::ROWS, VR::US, us(3)),
                DataElement::new(tags::COLUMNS, VR::US, us(4)),
                DataElement::new(tags::BITS_ALLOCATED, VR::US, us(16)),
                DataElement::new(tags::BITS_STORED, VR::US, us(16)),
                DataElement::new(tags::HIGH_BIT, VR::US, us(15)),
                DataElement::new(tags::PIXEL_REPRESENTATION, VR::US, us(1)),
                DataElement::new(tags::PIXEL_DATA, VR::OW, PrimitiveValue::from(pixels)),
            ]);
            let mut bytes = Vec::new();
            object
                .with_meta(
                    FileMetaTableBuilder::new().transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN),
                )
                .expect("the seed meta group is complete")
                .write_all(&mut bytes)
                .expect("writing into a Vec does not fail");
            (format!("IM{k}.dcm"), bytes)
        })
        .collect()
}

/// Seeds of `target` among the files under `folder` (recursively), by name: `.ply`, `.obj`,
/// `.stl`, `.off` (`OFF BINARY` first line → `off_binary`), `.mrk.json`, `.pp`,
/// `*landmarks.json`, `dataset.json` (bundled with an empty file for every relative path it
/// names), `.cranio`, `.nii`/`.nii.gz`, a folder of `.dcm` files (one bundle) and a folder
/// holding `mlm_tensor.tensor` or `matrix_U_skull.matrix` (the authors' files in it, one
/// bundle; a large tensor is left out). Files over 512 KiB are skipped.
pub fn from_folder(target: Target, folder: &Path) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut stack = vec![folder.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut members = Vec::new();
        let mut paths: Vec<_> = entries.filter_map(Result::ok).map(|e| e.path()).collect();
        paths.sort();
        for path in paths {
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let name = path
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            let Ok(bytes) = std::fs::read(&path) else {
                continue;
            };
            if bytes.len() > MAX_SEED {
                continue;
            }
            if file_target(&name, &bytes) == Some(target) {
                if target == Target::Dataset {
                    out.push(dataset_bundle(bytes));
                } else {
                    out.push(bytes);
                }
            } else if matches!(target, Target::Dicom | Target::Authors) && member_of(target, &name)
            {
                members.push((name, bytes));
            }
        }
        let complete = match target {
            Target::Dicom => !members.is_empty(),
            _ => members
                .iter()
                .any(|(n, _)| n == cranio::io::authors_model::U_SKULL_FILE),
        };
        if complete {
            out.push(bundle::encode(&members));
        }
    }
    out
}

/// The single-file target a file named `name` seeds.
fn file_target(name: &str, bytes: &[u8]) -> Option<Target> {
    let lower = name.to_ascii_lowercase();
    Some(if lower.ends_with(".ply") {
        Target::Ply
    } else if lower.ends_with(".obj") {
        Target::Obj
    } else if lower.ends_with(".stl") {
        Target::Stl
    } else if lower.ends_with(".off") {
        if bytes.starts_with(b"OFF BINARY") {
            Target::OffBinary
        } else {
            Target::Off
        }
    } else if lower.ends_with(".mrk.json") {
        Target::LandmarksSlicer
    } else if lower.ends_with(".pp") {
        Target::LandmarksPp
    } else if lower == "dataset.json" {
        Target::Dataset
    } else if lower.ends_with("landmarks.json") {
        Target::LandmarksJson
    } else if lower.ends_with(".cranio") {
        Target::Model
    } else if lower.ends_with(".nii") || lower.ends_with(".nii.gz") {
        Target::Nifti
    } else {
        return None;
    })
}

fn member_of(target: Target, name: &str) -> bool {
    match target {
        Target::Dicom => name.to_ascii_lowercase().ends_with(".dcm"),
        _ => [".matrix", ".vector", ".tensor", ".off", ".txt"]
            .iter()
            .any(|e| name.ends_with(e)),
    }
}

/// `dataset.json` bytes bundled with an empty file for every relative path its strings name.
fn dataset_bundle(bytes: Vec<u8>) -> Vec<u8> {
    let mut files = vec![("dataset.json".to_string(), bytes.clone())];
    let mut strings = Vec::new();
    if let Ok(json) = serde_json::from_slice::<serde_json::Value>(&bytes) {
        collect_strings(&json, &mut strings);
    }
    for s in strings {
        if s.contains('.')
            && !s.starts_with('/')
            && !s.contains("..")
            && !files.iter().any(|(p, _)| *p == s)
        {
            files.push((s, Vec::new()));
        }
    }
    bundle::encode(&files)
}

fn collect_strings(value: &serde_json::Value, out: &mut Vec<String>) {
    match value {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Array(items) => items.iter().for_each(|v| collect_strings(v, out)),
        serde_json::Value::Object(map) => map.values().for_each(|v| collect_strings(v, out)),
        _ => {}
    }
}
