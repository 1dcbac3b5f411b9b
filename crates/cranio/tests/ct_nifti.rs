//! NIfTI-1 reading: round trips through the writer, every datatype, qform / pixdim fallbacks,
//! scaling, the real headsq volume, and one clear error per malformed input.

use cranio::ct::Volume;
use cranio::io::volume::nifti::{encode_nifti, read_nifti, write_nifti};
use cranio::io::volume::{read_volume, VolumeError};
use cranio::rng::Rng;
use glam::{DAffine3, DMat3, DQuat, DVec3};

fn oblique_volume(is_integer: bool) -> Volume {
    let mut rng = Rng::new(11);
    let dims = [5, 4, 3];
    let values = (0..60)
        .map(|_| {
            let v = rng.range(-1000.0, 2000.0) as f32;
            if is_integer {
                v.round()
            } else {
                v
            }
        })
        .collect();
    let rotation = DMat3::from_quat(DQuat::from_axis_angle(
        DVec3::new(1.0, 2.0, 3.0).normalize(),
        0.4,
    ));
    let affine = DAffine3::from_mat3_translation(
        rotation * DMat3::from_diagonal(DVec3::new(0.8, 1.1, 2.5)),
        DVec3::new(-90.0, 12.5, 40.0),
    );
    Volume::new(dims, values, affine)
}

fn assert_affine_close(a: DAffine3, b: DAffine3, tolerance: f64) {
    let (ma, mb) = (a.matrix3.to_cols_array(), b.matrix3.to_cols_array());
    for (x, y) in ma.iter().zip(&mb) {
        assert!((x - y).abs() < tolerance, "{a:?} vs {b:?}");
    }
    assert!(
        (a.translation - b.translation).length() < tolerance * 100.0,
        "{a:?} vs {b:?}"
    );
}

fn patch(bytes: &mut [u8], offset: usize, value: &[u8]) {
    bytes[offset..offset + value.len()].copy_from_slice(value);
}

#[test]
fn round_trip_keeps_values_and_affine_for_f32_gz_and_i16_plain() {
    let dir = tempfile::tempdir().unwrap();
    for (is_integer, name) in [(false, "a.nii.gz"), (true, "b.nii")] {
        let volume = oblique_volume(is_integer);
        let path = dir.path().join(name);
        write_nifti(&path, &volume).unwrap();
        let back = read_volume(&path).unwrap();
        assert_eq!(back.dims, volume.dims);
        assert_eq!(back.values, volume.values);
        assert_affine_close(back.world_from_voxel, volume.world_from_voxel, 1e-5);
    }
}

#[test]
fn qform_and_pixdim_are_used_when_the_sform_is_absent() {
    let volume = oblique_volume(true);
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = encode_nifti(&volume);
    patch(&mut bytes, 254, &0i16.to_le_bytes()); // sform_code = 0 → qform
    let path = dir.path().join("q.nii");
    std::fs::write(&path, &bytes).unwrap();
    assert_affine_close(
        read_nifti(&path).unwrap().world_from_voxel,
        volume.world_from_voxel,
        1e-5,
    );
    // A left-handed affine goes through the qform with qfac = −1.
    let mut flipped = volume.clone();
    flipped.world_from_voxel.matrix3.z_axis *= -1.0;
    let mut bytes = encode_nifti(&flipped);
    patch(&mut bytes, 254, &0i16.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let back = read_nifti(&path).unwrap();
    assert!(back.is_left_handed());
    assert_affine_close(back.world_from_voxel, flipped.world_from_voxel, 1e-5);
    // Neither form: pixdim scaling at the origin.
    patch(&mut bytes, 252, &0i16.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    let back = read_nifti(&path).unwrap();
    let expected = DAffine3::from_mat3(DMat3::from_diagonal(DVec3::new(0.8, 1.1, 2.5)));
    assert_affine_close(back.world_from_voxel, expected, 1e-6);
}

#[test]
fn every_datatype_decodes_with_scaling() {
    let stored: Vec<f64> = (0..60).map(|i| (i * 3) as f64).collect();
    let template = encode_nifti(&oblique_volume(true));
    let dir = tempfile::tempdir().unwrap();
    type Encode = fn(f64) -> Vec<u8>;
    let cases: [(i16, i16, Encode); 6] = [
        (2, 8, |v| vec![v as u8]),
        (512, 16, |v| (v as u16).to_le_bytes().to_vec()),
        (4, 16, |v| (-(v as i16)).to_le_bytes().to_vec()),
        (8, 32, |v| (v as i32 * 1000).to_le_bytes().to_vec()),
        (16, 32, |v| (v as f32 + 0.5).to_le_bytes().to_vec()),
        (64, 64, |v| (v + 0.25).to_le_bytes().to_vec()),
    ];
    for (datatype, bitpix, encode) in cases {
        let mut bytes = template[..352].to_vec();
        patch(&mut bytes, 70, &datatype.to_le_bytes());
        patch(&mut bytes, 72, &bitpix.to_le_bytes());
        patch(&mut bytes, 112, &2f32.to_le_bytes());
        patch(&mut bytes, 116, &(-5f32).to_le_bytes());
        bytes.extend(stored.iter().flat_map(|&v| encode(v)));
        let path = dir.path().join(format!("t{datatype}.nii"));
        std::fs::write(&path, &bytes).unwrap();
        let back = read_nifti(&path).unwrap();
        let expected: Vec<f32> = stored
            .iter()
            .map(|&v| {
                let raw = match datatype {
                    4 => -v,
                    8 => v * 1000.0,
                    16 => v + 0.5,
                    64 => v + 0.25,
                    _ => v,
                };
                (2.0 * raw - 5.0) as f32
            })
            .collect();
        assert_eq!(back.values, expected, "datatype {datatype}");
    }
}

fn error_of(bytes: &[u8], name: &str) -> (VolumeError, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    let error = read_nifti(&path).unwrap_err();
    let message = error.to_string();
    assert!(
        message.starts_with(&path.display().to_string()),
        "{message}"
    );
    assert!(!message.contains('\n'), "one line: {message}");
    (error, message)
}

#[test]
fn malformed_files_each_give_one_clear_error() {
    let good = encode_nifti(&oblique_volume(true));
    let (error, message) = error_of(&good[..good.len() - 7], "truncated.nii");
    assert!(
        matches!(error, VolumeError::Malformed { .. }) && message.contains("truncated voxel data"),
        "{message}"
    );
    let (_, message) = error_of(&good[..200], "short.nii");
    assert!(message.contains("truncated header"), "{message}");
    let mut bad_magic = good.clone();
    patch(&mut bad_magic, 344, b"xyz\0");
    let (_, message) = error_of(&bad_magic, "magic.nii");
    assert!(message.contains("bad NIfTI-1 magic"), "{message}");
    let (_, message) = error_of(
        b"this is a text file, not an image, but long enough to look at",
        "text.nii",
    );
    assert!(message.contains("not a NIfTI-1 file"), "{message}");
    let mut nan_scale = good.clone();
    patch(&mut nan_scale, 112, &f32::NAN.to_le_bytes());
    let (_, message) = error_of(&nan_scale, "nan.nii");
    assert!(message.contains("non-finite scaling"), "{message}");
    let mut complex = good.clone();
    patch(&mut complex, 70, &32i16.to_le_bytes());
    let (error, message) = error_of(&complex, "complex.nii");
    assert!(
        matches!(error, VolumeError::Unsupported { .. }) && message.contains("datatype 32"),
        "{message}"
    );
    let mut four_d = good.clone();
    patch(&mut four_d, 40, &4i16.to_le_bytes());
    patch(&mut four_d, 48, &2i16.to_le_bytes());
    let (_, message) = error_of(&four_d, "4d.nii");
    assert!(message.contains("4-D volume"), "{message}");
    let mut gz = vec![0x1f, 0x8b];
    gz.extend_from_slice(&[0; 10]);
    let (_, message) = error_of(&gz, "broken.nii.gz");
    assert!(message.contains("gzip"), "{message}");
    let missing = std::path::Path::new("/nonexistent/cranio/head.nii");
    let message = read_volume(missing).unwrap_err().to_string();
    assert!(
        message.starts_with("/nonexistent/cranio/head.nii: "),
        "{message}"
    );
}

#[test]
fn headsq_reads_with_its_documented_geometry() {
    let Some(path) = cranio_testkit::shared_data("vtk-headsq/headsq.nii.gz") else {
        return;
    };
    let volume = read_volume(&path).unwrap();
    assert_eq!(volume.dims, [64, 64, 93]);
    let size = volume.voxel_size();
    assert!((size - DVec3::new(3.2, 3.2, 1.5)).length() < 1e-5, "{size}");
    let (lo, hi) = volume.value_range();
    assert_eq!((lo, hi), (0.0, 3926.0));
}
