//! CT extraction on the analytic synthetic head (truth surfaces known exactly) and on the real
//! headsq volume.

use cranio::ct::synthetic::{self, skin_distance, skull_distance, synthetic_head};
use cranio::ct::{extract, ExtractError, ExtractOptions, Volume};
use cranio::io::read_mesh;
use cranio::io::volume::read_volume;
use cranio::mesh::topology::{connected_components, edge_manifold_report, euler_characteristic};
use cranio::phantom::{
    built_in_template, write_dataset, CtOptions, DatasetOptions, TemplateOptions,
};
use cranio::procrustes::Similarity;
use cranio::spatial::Bvh;
use cranio::TriMesh;
use glam::DVec3;

const VOXEL: f64 = 3.0;

fn head(axis_signs: [f64; 3]) -> Volume {
    synthetic_head([68, 68, 68], [VOXEL; 3], axis_signs)
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, count) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    assert!(count > 0, "no samples");
    (sum / count as f64).sqrt()
}

fn component_count(mesh: &TriMesh) -> usize {
    connected_components(mesh).1
}

#[test]
fn synthetic_skin_and_skull_are_within_a_voxel_of_the_truth() {
    let volume = head([1.0, 1.0, 1.0]);
    let result = extract(&volume, &ExtractOptions::default()).unwrap();
    let (skin, skull, report) = (&result.skin, &result.skull, &result.report);

    // The bounds are half a voxel (the issue asks for one): the thresholds sit off the ramps'
    // midpoints (−300 HU is 67 % of the way from air to soft tissue), which shifts each surface
    // by a fixed fraction of a voxel.
    // Skin: one closed component, normals out, on the analytic surface (the neck's cut at the
    // volume's bottom, z < −95, is not part of the truth).
    assert_eq!(component_count(skin), 1);
    assert!(edge_manifold_report(skin).is_closed());
    assert!(skin.signed_volume() > 0.0);
    let skin_rms = rms(skin
        .positions
        .iter()
        .filter(|p| p.z > -95.0)
        .map(|&p| skin_distance(p)));
    println!(
        "skin: {} vertices, RMS {skin_rms:.3} mm",
        skin.vertex_count()
    );
    assert!(skin_rms < 0.5 * VOXEL, "skin RMS {skin_rms}");
    // No airway inside the skin: nothing within 12 mm of the tube's axis inside the head.
    let [ax, ay] = synthetic::AIRWAY_AXIS;
    let near_airway = skin
        .positions
        .iter()
        .filter(|p| p.z > -85.0 && p.z < 10.0)
        .filter(|p| ((p.x - ax).powi(2) + (p.y - ay).powi(2)).sqrt() < 12.0)
        .count();
    assert_eq!(near_airway, 0);
    // Table and head rest removed.
    let min_y = skin
        .positions
        .iter()
        .map(|p| p.y)
        .fold(f64::INFINITY, f64::min);
    assert!(min_y > -86.0, "skin reaches y = {min_y}: table kept");
    assert!(report.skin.components_removed >= 1, "{report:?}");

    // Skull: spine cut automatically just below the widest-to-narrow transition.
    assert!(report.is_cut_automatic);
    let cut = report.cut_z_mm.expect("an automatic cut");
    assert!((-68.0..-55.0).contains(&cut), "cut at {cut}");
    let min_z = skull
        .positions
        .iter()
        .map(|p| p.z)
        .fold(f64::INFINITY, f64::min);
    assert!(
        min_z > cut - VOXEL,
        "skull vertex at z = {min_z} below the cut {cut}"
    );
    assert!(skull.signed_volume() > 0.0);
    let skull_rms = rms(skull
        .positions
        .iter()
        .filter(|p| p.z > cut + VOXEL)
        .map(|&p| skull_distance(p)));
    println!(
        "skull: {} vertices, RMS {skull_rms:.3} mm, cut {cut:.2}",
        skull.vertex_count()
    );
    assert!(skull_rms < 0.5 * VOXEL, "skull RMS {skull_rms}");
    let (labels, count) = connected_components(skull);
    let mut sizes = vec![0usize; count];
    for &l in &labels {
        sizes[l as usize] += 1;
    }
    // The phantom's shell has no foramen magnum and the cut (below the inner table's lowest
    // point) leaves the cavity closed: outer and inner table are two large components.
    assert_eq!(count, 2, "component sizes {sizes:?}");
    assert!(
        sizes.iter().all(|&n| n > skull.vertex_count() / 4),
        "component sizes {sizes:?}"
    );
}

#[test]
fn a_left_handed_affine_still_gives_outward_normals() {
    let right = extract(&head([1.0, 1.0, 1.0]), &ExtractOptions::default()).unwrap();
    let left = extract(&head([-1.0, 1.0, 1.0]), &ExtractOptions::default()).unwrap();
    let (v_right, v_left) = (right.skin.signed_volume(), left.skin.signed_volume());
    assert!(v_left > 0.0 && v_right > 0.0, "{v_left} {v_right}");
    assert!(
        (v_left - v_right).abs() < 1e-3 * v_right,
        "{v_left} vs {v_right}"
    );
    assert!(left.skull.signed_volume() > 0.0);
    let sphere = 4.0 / 3.0 * std::f64::consts::PI * synthetic::HEAD_RADIUS.powi(3);
    assert!(
        v_right > sphere && v_right < 1.3 * sphere,
        "{v_right} vs sphere {sphere}"
    );
}

#[test]
fn outer_only_fills_the_intracranial_cavity() {
    let volume = head([1.0, 1.0, 1.0]);
    let below_skull = ExtractOptions {
        cut_z: Some(-90.0),
        ..ExtractOptions::default()
    };
    let both = extract(&volume, &below_skull).unwrap();
    assert!(!both.report.is_cut_automatic);
    let radius = |p: &DVec3| p.length();
    let near = |mesh: &TriMesh, r: f64| {
        mesh.positions
            .iter()
            .filter(|p| (radius(p) - r).abs() < 1.5)
            .count()
    };
    assert!(near(&both.skull, synthetic::SKULL_INNER_RADIUS) > 100);
    assert_eq!(
        component_count(&both.skull),
        2,
        "outer (with spine) and inner table"
    );
    let outer = extract(
        &volume,
        &ExtractOptions {
            is_outer_only: true,
            ..below_skull
        },
    )
    .unwrap();
    assert_eq!(near(&outer.skull, synthetic::SKULL_INNER_RADIUS), 0);
    assert_eq!(component_count(&outer.skull), 1);
    assert!(
        outer.report.skull.filled_voxels > 10_000,
        "{:?}",
        outer.report.skull
    );
}

#[test]
fn the_crop_limits_both_surfaces_and_closes_them() {
    let volume = head([1.0, 1.0, 1.0]);
    let options = ExtractOptions {
        crop_z: Some((200.0, -40.0)),
        ..ExtractOptions::default()
    };
    let result = extract(&volume, &options).unwrap();
    for mesh in [&result.skin, &result.skull] {
        let min_z = mesh
            .positions
            .iter()
            .map(|p| p.z)
            .fold(f64::INFINITY, f64::min);
        assert!(
            (-40.0 - VOXEL..=-40.0 + VOXEL).contains(&min_z),
            "min z {min_z}"
        );
    }
    assert!(edge_manifold_report(&result.skin).is_closed());
    assert_eq!(result.report.crop_z_mm, Some([-40.0, 200.0]));
}

#[test]
fn bad_thresholds_and_options_are_errors() {
    let volume = synthetic_head([24, 24, 24], [9.0; 3], [1.0; 3]);
    let too_high = ExtractOptions {
        skin_threshold: 5000.0,
        ..ExtractOptions::default()
    };
    assert!(matches!(
        extract(&volume, &too_high),
        Err(ExtractError::EmptyTissue { tissue: "skin", .. })
    ));
    let nan = ExtractOptions {
        bone_threshold: f32::NAN,
        ..ExtractOptions::default()
    };
    assert!(matches!(
        extract(&volume, &nan),
        Err(ExtractError::InvalidOption(_))
    ));
    let empty_crop = ExtractOptions {
        crop_z: Some((5.0, 5.0)),
        ..ExtractOptions::default()
    };
    assert!(matches!(
        extract(&volume, &empty_crop),
        Err(ExtractError::InvalidOption(_))
    ));
}

#[test]
fn extraction_is_deterministic() {
    let volume = synthetic_head([40, 40, 40], [5.0; 3], [1.0; 3]);
    let a = extract(&volume, &ExtractOptions::default()).unwrap();
    let b = extract(&volume, &ExtractOptions::default()).unwrap();
    assert_eq!(a.skin.positions, b.skin.positions);
    assert_eq!(a.skin.faces, b.skin.faces);
    assert_eq!(a.skull.positions, b.skull.positions);
}

#[test]
fn headsq_gives_one_skin_and_one_skull_component() {
    let Some(path) = cranio_testkit::shared_data("vtk-headsq/headsq.nii.gz") else {
        return;
    };
    let volume = cranio::io::volume::read_volume(&path).unwrap();
    let options = ExtractOptions {
        skin_threshold: 500.0,
        bone_threshold: 1150.0,
        ..ExtractOptions::default()
    };
    let result = extract(&volume, &options).unwrap();
    for (name, mesh) in [("skin", &result.skin), ("skull", &result.skull)] {
        let bbox = mesh.bounding_box();
        println!(
            "headsq {name}: {} vertices, {} faces, {} components, euler {}, bbox {:?} – {:?}",
            mesh.vertex_count(),
            mesh.face_count(),
            component_count(mesh),
            euler_characteristic(mesh),
            bbox.min,
            bbox.max
        );
        assert!(mesh.signed_volume() > 0.0, "{name} inside out");
        assert!(edge_manifold_report(mesh).is_closed(), "{name} not closed");
    }
    println!("headsq report: {:?}", result.report);
    assert_eq!(component_count(&result.skin), 1);
    assert_eq!(component_count(&result.skull), 1);
    // The head fills most of the field of view: the skin's box spans most of the volume in x, y.
    let extent = result.skin.bounding_box().extent();
    assert!(extent.x > 150.0 && extent.y > 150.0, "{extent}");
}

/// RMS of the distances from `points` to the surface of `bvh`.
fn rms_to(points: &[DVec3], bvh: &Bvh) -> f64 {
    rms(points.iter().map(|&p| {
        bvh.closest_point(p)
            .map_or(f64::INFINITY, |hit| hit.distance)
    }))
}

/// `cranio phantom --ct` end to end through the library: a one-subject dataset with a 2 mm CT
/// (`ct/p001.nii.gz`), read back and extracted with the default pipeline; skin and skull are
/// within one voxel (RMS, both directions, vertices to the other surface) of the truth.
///
/// Frames: the phantom synthesises the CT from the truth meshes posed by the pair's
/// `scan_from_truth` (`truth/001/pose.json`), so the truth is compared after that pose. No
/// restriction is needed: the phantom has no spine or table, its skin no airway (so the
/// head-holder and airway steps remove nothing), and the whole truth skull and skin are compared.
/// The phantom's frame is +y up (not RAS+ superior = +z), so the pipeline's axial steps run along
/// the anterior axis: for this subject the automatic cut (z = −111.8) trims the rearmost ~7 mm of
/// the occiput (truth z ≥ −119.5). Those truth vertices stay in the truth→extracted RMS, which
/// is within the bound all the same.
#[test]
fn phantom_ct_skin_and_skull_are_within_a_voxel_of_the_truth() {
    let voxel = 2.0;
    let dir = tempfile::tempdir().unwrap();
    let template = built_in_template(&TemplateOptions::coarse());
    let options = DatasetOptions {
        subjects: 1,
        seed: 5,
        ct: Some(CtOptions {
            voxel,
            ..CtOptions::default()
        }),
        ..DatasetOptions::default()
    };
    write_dataset(dir.path(), &template, &options, |_| {}).unwrap();
    let read = |relative: &str| std::fs::read_to_string(dir.path().join(relative)).unwrap();
    let dataset: serde_json::Value = serde_json::from_str(&read("dataset.json")).unwrap();
    let (pair, truth) = (&dataset["pairs"][0], &dataset["truth"][0]);
    let file = |v: &serde_json::Value| dir.path().join(v.as_str().unwrap());
    let volume = read_volume(&file(&pair["ct"])).unwrap();
    assert!(
        (volume.voxel_size() - DVec3::splat(voxel))
            .abs()
            .max_element()
            < 1e-4
    );
    let pose: Similarity = serde_json::from_str(&read(truth["pose"].as_str().unwrap())).unwrap();
    let posed = |key: &str| {
        read_mesh(&file(&truth[key]))
            .unwrap()
            .map_positions(|p| pose.apply(p))
    };
    let result = extract(&volume, &ExtractOptions::default()).unwrap();
    assert_eq!(component_count(&result.skin), 1);
    let z_range = |mesh: &TriMesh| {
        let b = mesh.bounding_box();
        (b.min.z, b.max.z)
    };
    println!(
        "phantom: cut z {:?}, truth skull z {:?}, extracted skull z {:?}",
        result.report.cut_z_mm,
        z_range(&posed("skull")),
        z_range(&result.skull)
    );
    for (name, mesh, truth) in [
        ("skin", &result.skin, posed("skin")),
        ("skull", &result.skull, posed("skull")),
    ] {
        let to_truth = rms_to(&mesh.positions, &Bvh::new(&truth));
        let from_truth = rms_to(&truth.positions, &Bvh::new(mesh));
        println!(
            "phantom {name}: {} vertices, RMS to the truth {to_truth:.3} mm, truth to it \
             {from_truth:.3} mm (voxel {voxel} mm)",
            mesh.vertex_count()
        );
        assert!(to_truth < voxel, "{name}: RMS to the truth {to_truth} mm");
        assert!(
            from_truth < voxel,
            "{name}: RMS from the truth {from_truth} mm"
        );
    }
}
