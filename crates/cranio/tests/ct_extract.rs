//! CT extraction on the analytic synthetic head (truth surfaces known exactly) and on the real
//! headsq volume.

use cranio::ct::synthetic::{self, skin_distance, skull_distance, synthetic_head};
use cranio::ct::{extract, CutPlane, ExtractError, ExtractOptions, Side, Volume, WorldAxis};
use cranio::io::read_mesh;
use cranio::io::volume::read_volume;
use cranio::mesh::topology::{connected_components, edge_manifold_report, euler_characteristic};
use cranio::phantom::{
    built_in_template, write_dataset, CtOptions, DatasetOptions, TemplateOptions,
};
use cranio::procrustes::Similarity;
use cranio::spatial::Bvh;
use cranio::TriMesh;
use glam::{DAffine3, DMat3, DVec3};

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

    // Skull: spine cut automatically just below the widest-to-narrow transition, the header's
    // inferior end (−z) found as the spine's.
    assert!(report.cut.is_automatic);
    let plane = report.cut.plane.expect("an automatic cut");
    assert_eq!((plane.axis, plane.removed), (WorldAxis::Z, Side::Below));
    let spine = report.cut.spine.expect("the spine end");
    assert!(spine.is_header_inferior, "{spine:?}");
    assert_eq!((spine.voxel_axis, spine.inferior_index_sign), (2, -1));
    let cut = plane.position_mm;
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
        cut: Some(CutPlane::below_z(-90.0)),
        ..ExtractOptions::default()
    };
    let both = extract(&volume, &below_skull).unwrap();
    assert!(!both.report.cut.is_automatic);
    assert_eq!(both.report.cut.spine, None);
    assert_eq!(both.report.cut.column_voxels_removed, 0);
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

/// Skull vertices inside headsq's cervical-spine box: voxels i ∈ [26, 37] (central), j ∈ [36, 52]
/// (behind the pharynx), k ≥ 60 (below the skull base; the header's +k is inferior), in the
/// header's world mm (3.2 × 3.2 × 1.5 mm voxels, origin 0).
fn headsq_spine_vertices(skull: &TriMesh) -> usize {
    skull
        .positions
        .iter()
        .filter(|p| (26.0 * 3.2..=37.0 * 3.2).contains(&p.x))
        .filter(|p| (36.0 * 3.2..=52.0 * 3.2).contains(&p.y))
        .filter(|p| p.z >= 60.0 * 1.5)
        .count()
}

/// headsq (VTK's raw units, skin 500, bone 1150): its sform is diagonal (+k "superior") but the
/// neck is at +k and the face at −j. The automatic cut reads the spine's end from the bone (voxel
/// axis 2 towards +k, against the header), cuts above a world-z plane below the chin's upper part
/// and removes the vertebral column above the plane, keeping the mandible: one skull component,
/// no vertex in the spine's box (the plane alone keeps > 500 there), the mandible's front
/// beside the column intact.
#[test]
fn headsq_gives_one_skin_and_one_skull_component_without_the_spine() {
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

    let cut = &result.report.cut;
    assert!(cut.is_automatic);
    let spine = cut.spine.expect("a spine end");
    assert_eq!(
        (spine.voxel_axis, spine.inferior_index_sign),
        (2, 1),
        "{spine:?}"
    );
    assert!(!spine.is_header_inferior);
    let plane = cut.plane.expect("a plane");
    assert_eq!((plane.axis, plane.removed), (WorldAxis::Z, Side::Above));
    // Volume z ∈ [0, 138] mm; the chin and the spine leave it at the bottom (+z).
    assert!((100.0..135.0).contains(&plane.position_mm), "{plane:?}");
    let skull_box = result.skull.bounding_box();
    assert!(
        skull_box.max.z < plane.position_mm + 1.5,
        "skull reaches z = {}",
        skull_box.max.z
    );
    assert!(
        skull_box.extent().z < 130.0,
        "skull extent along the superior axis {}",
        skull_box.extent().z
    );
    assert!(cut.column_voxels_removed > 1000, "{cut:?}");
    assert_eq!(headsq_spine_vertices(&result.skull), 0);

    // The same plane without the column: the vertebrae beside the mandible stay.
    let plane_only = extract(
        &volume,
        &ExtractOptions {
            cut: Some(plane),
            ..options.clone()
        },
    )
    .unwrap();
    assert!(!plane_only.report.cut.is_automatic);
    let kept = headsq_spine_vertices(&plane_only.skull);
    assert!(kept > 500, "plane only: {kept} spine vertices");
    // The mandible's front (low, y < 100 mm) is untouched by the column's removal.
    let front = |mesh: &TriMesh| {
        mesh.positions
            .iter()
            .filter(|p| p.z > 105.0 && p.y < 100.0)
            .count()
    };
    let (front_auto, front_plane) = (front(&result.skull), front(&plane_only.skull));
    println!(
        "headsq: spine vertices {kept} → 0; mandible front {front_plane} → {front_auto} vertices"
    );
    assert!(front_plane > 500);
    assert!(
        front_auto * 100 >= front_plane * 95,
        "{front_auto} vs {front_plane}"
    );
}

/// The 48 signed permutation matrices (rows: anatomical axes as ± world axes).
fn signed_permutations() -> Vec<DMat3> {
    let permutations = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let mut matrices = Vec::new();
    for perm in permutations {
        for signs in 0..8 {
            let row = |a: usize| {
                let mut r = DVec3::ZERO;
                r[perm[a]] = if signs & (1 << a) != 0 { -1.0 } else { 1.0 };
                r
            };
            matrices.push(DMat3::from_cols(row(0), row(1), row(2)).transpose());
        }
    }
    matrices
}

/// The synthetic head (skull shell with a spine column leaving the volume's bottom) with a lying
/// header: the anatomy at `anatomy_from_world · p`, on a permuted, flipped voxel lattice
/// (`voxel_axes`: world directions of the voxel axes). 4 mm voxels, 52³.
fn lying_head(anatomy_from_world: DMat3, voxel_axes: DMat3) -> Volume {
    let n = 52;
    let linear = voxel_axes * 4.0;
    let centre = DVec3::splat((n as f64 - 1.0) / 2.0);
    let affine = DAffine3::from_mat3_translation(linear, -(linear * centre));
    Volume::from_fn([n; 3], affine, |p| {
        synthetic::head_value(anatomy_from_world * p, 4.0)
    })
}

/// Every orientation of the anatomy against the header (48 signed permutations, on a permuted,
/// flipped voxel lattice): the automatic cut finds the spine's voxel axis and end, and no skull
/// vertex lies below the skull shell (the spine reaches 40 mm below it, to the volume's edge),
/// while the shell's top is kept.
#[test]
fn the_spine_is_cut_in_every_orientation_of_the_header() {
    // Voxel i → world −z, j → +x, k → −y.
    let voxel_axes = DMat3::from_cols(DVec3::NEG_Z, DVec3::X, DVec3::NEG_Y);
    let mut vertex_counts = Vec::new();
    for anatomy_from_world in signed_permutations() {
        let volume = lying_head(anatomy_from_world, voxel_axes);
        let result = extract(&volume, &ExtractOptions::default()).unwrap();
        let cut = &result.report.cut;
        let spine = cut
            .spine
            .unwrap_or_else(|| panic!("{anatomy_from_world}: no spine found"));
        // The anatomy's inferior direction in voxel space.
        let inferior_world = anatomy_from_world.transpose() * DVec3::NEG_Z;
        let inferior_voxel = voxel_axes.transpose() * inferior_world;
        let axis = (0..3).find(|&a| inferior_voxel[a].abs() > 0.5).unwrap();
        assert_eq!(
            (spine.voxel_axis, f64::from(spine.inferior_index_sign)),
            (axis, inferior_voxel[axis]),
            "{anatomy_from_world}"
        );
        assert_eq!(
            spine.is_header_inferior,
            inferior_world == DVec3::NEG_Z,
            "{anatomy_from_world}"
        );
        let anatomical_z: Vec<f64> = result
            .skull
            .positions
            .iter()
            .map(|&p| (anatomy_from_world * p).z)
            .collect();
        let (min_z, max_z) = anatomical_z
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &z| {
                (lo.min(z), hi.max(z))
            });
        assert!(
            min_z > -synthetic::SKULL_OUTER_RADIUS - 4.0,
            "{anatomy_from_world}: skull down to {min_z} (spine kept), cut {cut:?}"
        );
        assert!(
            max_z > synthetic::SKULL_OUTER_RADIUS - 4.0,
            "{anatomy_from_world}: top {max_z}"
        );
        vertex_counts.push(result.skull.vertex_count());
    }
    let (lo, hi) = (
        *vertex_counts.iter().min().unwrap(),
        *vertex_counts.iter().max().unwrap(),
    );
    println!("skull vertices over 48 orientations: {lo}–{hi}");
    assert!(hi * 100 <= lo * 102, "{vertex_counts:?}");
}

/// A given plane removes the named side, also against the header: on the head stored upside down
/// (anatomy = (x, −y, −z)), `Above z = 60` removes the spine, `Below z = −60` keeps it.
#[test]
fn an_explicit_cut_plane_removes_the_named_side() {
    let upside_down = DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0));
    let volume = lying_head(upside_down, DMat3::IDENTITY);
    let above = CutPlane {
        axis: WorldAxis::Z,
        position_mm: 60.0,
        removed: Side::Above,
    };
    let cut_above = |plane: CutPlane| {
        extract(
            &volume,
            &ExtractOptions {
                cut: Some(plane),
                ..ExtractOptions::default()
            },
        )
        .unwrap()
    };
    let result = cut_above(above);
    assert!(!result.report.cut.is_automatic);
    assert_eq!(result.report.cut.plane, Some(above));
    assert_eq!(result.report.cut.spine, None);
    assert!(result.report.cut.plane_voxels_removed > 0);
    let max_z = result.skull.bounding_box().max.z;
    assert!(max_z < 60.0 + 4.0, "skull up to {max_z}");
    let kept = cut_above(CutPlane::below_z(-60.0));
    let max_z = kept.skull.bounding_box().max.z;
    assert!(max_z > 95.0, "the spine (to z = 102) should stay: {max_z}");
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
/// The phantom's frame is +y up (not RAS+ superior = +z), so the skin's axial steps run along
/// the anterior axis; the phantom has no spine, no bone leaves its field of view, and the
/// automatic cut finds nothing to cut (before the cut read the spine from the bone it trimmed
/// the rearmost ~7 mm of the occiput).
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
    assert_eq!(result.report.cut.plane, None, "{:?}", result.report.cut);
    println!(
        "phantom: cut {:?}, truth skull z {:?}, extracted skull z {:?}",
        result.report.cut,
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
