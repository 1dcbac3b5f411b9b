use super::*;
use crate::mesh::topology::{connected_components, edge_manifold_report, euler_characteristic};
use crate::spatial::Bvh;
use std::sync::OnceLock;

fn coarse() -> &'static TemplatePair {
    static PAIR: OnceLock<TemplatePair> = OnceLock::new();
    PAIR.get_or_init(|| built_in_template(&TemplateOptions::coarse()))
}

fn coarse_observation(noise: f64) -> ObservationOptions {
    ObservationOptions {
        skull_voxel: 2.5,
        skin_voxel: 3.5,
        noise_sigma: noise,
        ..ObservationOptions::default()
    }
}

fn mask(pair: &TemplatePair, name: &str) -> std::collections::BTreeSet<u32> {
    pair.masks[name].iter().copied().collect()
}

#[test]
fn template_meshes_are_closed_single_component_manifolds() {
    let pair = coarse();
    for mesh in [&pair.skull, &pair.skin] {
        let report = edge_manifold_report(mesh);
        assert!(report.is_closed(), "{report:?}");
        assert_eq!(connected_components(mesh).1, 1);
        assert!(mesh.signed_volume() > 0.0, "outward orientation");
        // Even: a closed orientable surface has Euler characteristic 2 − 2·genus.
        assert_eq!(euler_characteristic(mesh) % 2, 0);
    }
    // Proportions: head ≈ 150–180 × 230–250 × 220–240 mm (with ears and nose).
    let e = pair.skin.bounding_box().extent();
    assert!(
        (150.0..185.0).contains(&e.x)
            && (225.0..255.0).contains(&e.y)
            && (210.0..245.0).contains(&e.z),
        "{e}"
    );
}

#[test]
fn masks_are_non_empty_and_disjoint_where_they_should_be() {
    let pair = coarse();
    for name in [
        "skull_outer",
        "skull_teeth",
        "skull_inner",
        "skull_eval",
        "skull_mandible",
        "skin_eyes",
        "skin_ears",
        "skin_hair",
        "skin_nose",
        "skin_lips",
    ] {
        assert!(!pair.masks[name].is_empty(), "{name} empty");
        let bound = if name.starts_with("skull") {
            pair.skull.vertex_count()
        } else {
            pair.skin.vertex_count()
        };
        assert!(pair.masks[name].iter().all(|&v| (v as usize) < bound));
    }
    let outer = mask(pair, "skull_outer");
    assert!(outer.is_disjoint(&mask(pair, "skull_teeth")));
    assert!(outer.is_disjoint(&mask(pair, "skull_inner")));
    assert!(mask(pair, "skull_eval").is_subset(&outer));
    let skin = ["skin_eyes", "skin_ears", "skin_nose", "skin_lips"];
    for (i, a) in skin.iter().enumerate() {
        for b in &skin[i + 1..] {
            assert!(mask(pair, a).is_disjoint(&mask(pair, b)), "{a} ∩ {b}");
        }
    }
    assert!(mask(pair, "skin_hair").is_disjoint(&mask(pair, "skin_ears")));
    // The outer region is the larger part of the skull; the inner table a sizeable one.
    assert!(outer.len() * 3 > pair.skull.vertex_count());
}

#[test]
fn landmarks_are_on_the_meshes_and_anatomically_ordered() {
    let pair = coarse();
    let get = |list: &[Landmark], name: &str| {
        list.iter()
            .find(|l| l.name == name)
            .map(|l| l.position)
            .unwrap()
    };
    for list in [&pair.skull_landmarks, &pair.skin_landmarks] {
        assert!(get(list, "porion_left").x > 50.0 && get(list, "porion_right").x < -50.0);
        assert!(get(list, "vertex").y > get(list, "nasion").y);
        assert!(get(list, "nasion").y > get(list, "gnathion").y);
    }
    assert!(
        get(&pair.skin_landmarks, "pronasale").z > get(&pair.skin_landmarks, "nasion").z + 10.0
    );
    // Soft tissue lies in front of bone.
    assert!(get(&pair.skin_landmarks, "nasion").z > get(&pair.skull_landmarks, "nasion").z);
}

#[test]
fn truth_tissue_thickness_stays_above_the_floor_and_varies() {
    let pair = coarse();
    let options = PopulationOptions::default();
    let population = Population::new(pair, &options);
    let mut means = Vec::new();
    for index in 0..4 {
        let subject = population.subject(7, index);
        assert_eq!(subject.skull.vertex_count(), pair.skull.vertex_count());
        assert_eq!(subject.skin.faces, pair.skin.faces);
        let outer: Vec<f64> = pair.masks["skull_outer"]
            .iter()
            .map(|&v| subject.radii[v as usize])
            .collect();
        assert!(outer.iter().all(|r| r.is_finite()));
        let min = outer.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(min > 1.0, "subject {index}: thinnest tissue {min} mm");
        assert!(
            subject.radii.iter().filter(|r| r.is_nan()).count() + outer.len()
                == subject.radii.len()
        );
        means.push(outer.iter().sum::<f64>() / outer.len() as f64);
    }
    assert!(
        means.windows(2).any(|w| (w[0] - w[1]).abs() > 0.2),
        "{means:?}"
    );
}

/// The subject's tissue thicknesses where they are defined (the outer skull vertices).
fn finite_radii(subject: &Subject) -> Vec<f64> {
    subject
        .radii
        .iter()
        .copied()
        .filter(|r| r.is_finite())
        .collect()
}

/// The thickness change never turns the truth skin over: no triangle of a heavy (weight factor
/// 1.24, 1.50) or thin (0.72) subject faces against the template's (before the limits of the
/// module docs: 116, 159 and 86 of them), and the limits leave the change itself: the heaviest
/// subject's tissue stays much thicker than the thinnest's.
#[test]
fn heavy_and_thin_subjects_keep_an_unfolded_skin() {
    let pair = coarse();
    let population = Population::new(pair, &PopulationOptions::default());
    let template_normals = pair.skin.face_normals();
    let mut mean_thickness = Vec::new();
    for (seed, index, weight) in [(21, 1, 1.24), (5, 5, 1.50), (5, 9, 0.72)] {
        let subject = population.subject(seed, index);
        assert!((subject.parameters.weight_factor - weight).abs() < 0.01);
        let turned = (subject.skin.face_normals().iter())
            .zip(&template_normals)
            .filter(|(a, b)| a.dot(**b) <= 0.0)
            .count();
        assert_eq!(
            turned, 0,
            "seed {seed} subject {index}: turned-over triangles"
        );
        let radii = finite_radii(&subject);
        mean_thickness.push(radii.iter().sum::<f64>() / radii.len() as f64);
    }
    assert!(
        mean_thickness[1] > 1.3 * mean_thickness[2],
        "mean tissue thickness {mean_thickness:?}"
    );
}

#[test]
fn a_heavier_neck_is_not_a_longer_one() {
    // The same subjects without any tissue change (f = 1, g = 0; the other random draws are
    // the same) are the deformed template: against them, the change keeps the neck's cut face
    // in its plane, widens it with its rim for a heavy subject and narrows it for a thin one,
    // and still thickens the neck along its normals higher up.
    let pair = coarse();
    let is_cut = population::cut_face(&pair.skin);
    let cut_count = is_cut.iter().filter(|&&c| c).count();
    assert!(cut_count > 50, "{cut_count} cut-face vertices");
    assert!((pair.skin.positions.iter().zip(&is_cut))
        .filter(|(_, &c)| c)
        .all(|(p, _)| (p.y - super::anatomy::NECK_CUT_Y).abs() < 1.0));
    let changing = Population::new(pair, &PopulationOptions::default());
    let unchanged = Population::new(
        pair,
        &PopulationOptions {
            weight_sigma: 0.0,
            regional_sigma: 0.0,
            ..PopulationOptions::default()
        },
    );
    let spread = |mesh: &crate::mesh::TriMesh| -> f64 {
        let cut: Vec<DVec3> = (mesh.positions.iter().zip(&is_cut))
            .filter(|(_, &c)| c)
            .map(|(p, _)| *p)
            .collect();
        let centre = cut.iter().sum::<DVec3>() / cut.len() as f64;
        cut.iter().map(|p| p.distance(centre)).sum::<f64>() / cut.len() as f64
    };
    for (seed, index, weight) in [(5, 5, 1.50), (5, 9, 0.72)] {
        let (subject, base) = (
            changing.subject(seed, index),
            unchanged.subject(seed, index),
        );
        assert!((subject.parameters.weight_factor - weight).abs() < 0.01);
        let vertical = (subject.skin.positions.iter().zip(&base.skin.positions))
            .zip(&is_cut)
            .filter(|(_, &c)| c)
            .map(|((a, b), _)| (a.y - b.y).abs())
            .fold(0.0, f64::max);
        // (Along the normal, the cut of subject 5 moved down ~10 mm.)
        assert!(
            vertical < 0.1,
            "seed {seed} subject {index}: cut moved {vertical} mm"
        );
        let (wide, narrow) = (spread(&subject.skin), spread(&base.skin));
        if weight > 1.0 {
            assert!(wide > narrow + 1.0, "{wide} vs {narrow} mm");
        } else {
            assert!(wide < narrow - 0.5, "{wide} vs {narrow} mm");
        }
        // 40 mm above the cut the neck's change is along its normals.
        let normals = base.skin.vertex_normals();
        let (mut along, mut total) = (0.0, 0.0);
        for ((a, b), (n, p0)) in (subject.skin.positions.iter().zip(&base.skin.positions))
            .zip(normals.iter().zip(&pair.skin.positions))
        {
            if (p0.y - (super::anatomy::NECK_CUT_Y + 40.0)).abs() < 10.0 {
                along += (*a - *b).dot(*n).abs();
                total += a.distance(*b);
            }
        }
        assert!(along > 0.95 * total, "{along} of {total}");
    }
}

#[test]
fn subjects_are_determined_by_seed_and_index() {
    let pair = coarse();
    let population = Population::new(pair, &PopulationOptions::default());
    let a = population.subject(3, 1);
    let b = population.subject(3, 1);
    let c = population.subject(4, 1);
    assert_eq!(a.skull.positions, b.skull.positions);
    assert_eq!(a.skin.positions, b.skin.positions);
    assert_ne!(a.skull.positions, c.skull.positions);
    assert_ne!(a.parameters, c.parameters);
}

/// Without tissue change a subject keeps its skull and its skin is the template skin moved by
/// the subject's own `φ`, for every warp family.
#[test]
fn without_tissue_change_the_skin_follows_the_skull_alone() {
    let pair = coarse();
    let weights = pair.skin_mandible_weights();
    for preset in PopulationPreset::ALL {
        let options = preset.population();
        let with = Population::new(pair, &options);
        let without = Population::new(pair, &options.without_tissue_change());
        for index in [0, 5] {
            let (a, b) = (with.subject(2, index), without.subject(2, index));
            assert_eq!(a.skull.positions, b.skull.positions, "{}", preset.name());
            let phi = with.deformation(2, index);
            let largest = (pair.skin.positions.iter().enumerate())
                .map(|(v, &p)| {
                    let w = weights.as_ref().map_or(0.0, |w| w[v]);
                    phi.apply(p, w).distance(b.skin.positions[v])
                })
                .fold(0.0, f64::max);
            assert!(largest < 1e-9, "{}: {largest}", preset.name());
            let changed = (a.skin.positions.iter().zip(&b.skin.positions))
                .filter(|(p, q)| p.distance(**q) > 0.1)
                .count();
            assert!(changed > a.skin.vertex_count() / 2, "{}", preset.name());
        }
    }
}

/// Distances from `scan` mapped back by its pose to the `truth` surface.
fn distances_back(scan: &Scan, truth: &crate::mesh::TriMesh) -> Vec<f64> {
    let bvh = Bvh::new(truth);
    let back = scan.scan_from_truth.inverse();
    scan.mesh
        .positions
        .iter()
        .map(|&p| bvh.closest_point(back.apply(p)).unwrap().distance)
        .collect()
}

#[test]
fn poses_map_observations_back_onto_the_truth_and_noise_matches() {
    let pair = coarse();
    let subject = Population::new(pair, &PopulationOptions::default()).subject(5, 0);
    let landmarks = LandmarkVertices::new(pair);
    let clean = observe(&subject, &landmarks, &coarse_observation(0.0), 5, 0);
    for (scan, truth) in [
        (&clean.pair_skull, &subject.skull),
        (&clean.pair_skin, &subject.skin),
        (&clean.head, &subject.skin),
        (&clean.skull, &subject.skull),
    ] {
        let d = distances_back(scan, truth);
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        assert!(mean < 0.25, "re-meshing error {mean} mm");
        // A different topology.
        assert_ne!(scan.mesh.vertex_count(), truth.vertex_count());
    }
    assert!(edge_manifold_report(&clean.skull.mesh).is_closed());
    assert!(
        !edge_manifold_report(&clean.head.mesh).is_closed(),
        "face scan has a boundary"
    );
    let sigma = 0.6;
    let noisy = observe(&subject, &landmarks, &coarse_observation(sigma), 5, 0);
    let d = distances_back(&noisy.skull, &subject.skull);
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let expected = sigma * (2.0 / std::f64::consts::PI).sqrt();
    assert!(
        (mean - expected).abs() < 0.15 * expected + 0.05,
        "mean |d| {mean}, expected {expected}"
    );
    // Landmarks follow the pose.
    let nasion = noisy
        .pair_skin
        .landmarks
        .iter()
        .find(|l| l.name == "nasion")
        .unwrap();
    let back = noisy
        .pair_skin
        .scan_from_truth
        .inverse()
        .apply(nasion.position);
    assert!(
        Bvh::new(&subject.skin)
            .closest_point(back)
            .unwrap()
            .distance
            < 1e-6
    );
}

#[test]
fn dataset_bytes_depend_only_on_the_seed() {
    let pair = coarse();
    let options = |seed| DatasetOptions {
        subjects: 2,
        seed,
        observation: coarse_observation(0.1),
        ct: Some(CtOptions {
            voxel: 6.0,
            ..CtOptions::default()
        }),
        ..DatasetOptions::default()
    };
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    for (dir, seed) in dirs.iter().zip([9, 9, 10]) {
        write_dataset(dir.path(), pair, &options(seed), |_| {}).unwrap();
    }
    let files = [
        "dataset.json",
        "truth/001/skull.ply",
        "truth/002/radii.txt",
        "pairs/p001/skin.ply",
        "heads/h002.ply",
        "skulls/s001.ply",
        "truth/001/pose.json",
        "ct/p001.nii.gz",
        "template/masks/skull_outer.txt",
    ];
    for file in files {
        let a = std::fs::read(dirs[0].path().join(file)).unwrap();
        let b = std::fs::read(dirs[1].path().join(file)).unwrap();
        assert!(a == b, "{file} differs between runs");
    }
    let a = std::fs::read(dirs[0].path().join("truth/001/skull.ply")).unwrap();
    let c = std::fs::read(dirs[2].path().join("truth/001/skull.ply")).unwrap();
    assert_ne!(a, c);
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dirs[0].path().join("dataset.json")).unwrap())
            .unwrap();
    assert_eq!(json["pairs"].as_array().unwrap().len(), 2);
    assert_eq!(json["split"]["test"].as_array().unwrap().len(), 1);
    let radii = std::fs::read_to_string(dirs[0].path().join("truth/001/radii.txt")).unwrap();
    assert_eq!(radii.lines().count(), pair.skull.vertex_count());
}

#[test]
fn a_user_template_pair_of_spheres_gives_consistent_subjects() {
    let skull = crate::shapes::icosphere(glam::DVec3::ZERO, 70.0, 4);
    let skin = crate::shapes::icosphere(glam::DVec3::ZERO, 78.0, 3);
    let pair = TemplatePair::from_meshes(skull, skin, Default::default(), Vec::new(), Vec::new());
    assert!(pair.mandible.is_none());
    let outer = &pair.masks["skull_outer"];
    assert_eq!(
        outer.len(),
        pair.skull.vertex_count(),
        "every vertex of a sphere faces the skin"
    );
    assert!(!pair.masks["skull_eval"].is_empty());
    let subject = generate_subject(&pair, &PopulationOptions::default(), 1, 0);
    let radii = finite_radii(&subject);
    let mean = radii.iter().sum::<f64>() / radii.len() as f64;
    assert!(
        radii.iter().all(|&r| r > 1.5) && (4.0..14.0).contains(&mean),
        "mean {mean}"
    );
}

#[test]
fn the_bielefeld_mean_pair_works_as_a_template() {
    let (Some(skull), Some(skin)) = (
        cranio_testkit::shared_data("bielefeld-mean/skull.off"),
        cranio_testkit::shared_data("bielefeld-mean/skin.off"),
    ) else {
        return;
    };
    let skull = crate::io::read_mesh(&skull).unwrap();
    let skin = crate::io::read_mesh(&skin).unwrap();
    let pair = TemplatePair::from_meshes(skull, skin, Default::default(), Vec::new(), Vec::new());
    let outer = pair.masks["skull_outer"].len();
    assert!(outer > pair.skull.vertex_count() / 5, "outer {outer}");
    // The FSTT region must cover the face: the sphere-mesh offset of the template skull with its
    // own thickness (distance to the skin) reaches the front skin with bone beneath.
    let mut thickness = vec![f64::NAN; pair.skull.vertex_count()];
    let near: Vec<f64> = crate::eval::surface_distances(&pair.skin, &pair.skull.positions);
    for &v in &pair.masks["skull_outer"] {
        thickness[v as usize] = near[v as usize].max(crate::sphere_mesh::RADIUS_FLOOR);
    }
    let sphere_mesh =
        crate::sphere_mesh::SphereMesh::new(&pair.skull, &thickness, &Default::default()).unwrap();
    let offset = crate::sphere_mesh::offset_surface(&sphere_mesh, &Default::default());
    let centre_z = pair.skin.bounding_box().center().z;
    let to_bone = crate::eval::surface_distances(&pair.skull, &pair.skin.positions);
    let face: Vec<glam::DVec3> = (0..pair.skin.vertex_count())
        .filter(|&v| pair.skin.positions[v].z > centre_z && to_bone[v] < 25.0)
        .map(|v| pair.skin.positions[v])
        .collect();
    let mut gaps = crate::eval::surface_distances(&offset.mesh, &face);
    gaps.sort_by(f64::total_cmp);
    // Measured: median 1.0 mm, p75 6.1 mm (the cheeks over concave bone stay dented until Eq. 2
    // grows the radii); the former mutual-nearest mask gave 11.6 mm and 39 mm.
    let (median, p75) = (gaps[gaps.len() / 2], gaps[gaps.len() * 3 / 4]);
    eprintln!("face skin → template offset: median {median:.2} mm, p75 {p75:.2} mm");
    assert!(median < 2.0 && p75 < 10.0, "median {median}, p75 {p75}");
    let subject = generate_subject(&pair, &PopulationOptions::default(), 2, 0);
    let mut radii: Vec<f64> = subject
        .radii
        .iter()
        .copied()
        .filter(|r| r.is_finite())
        .collect();
    radii.sort_by(f64::total_cmp);
    let median = radii[radii.len() / 2];
    assert!((3.0..20.0).contains(&median), "median FSTT {median} mm");
}

#[test]
fn ct_volume_has_air_soft_tissue_and_bone() {
    let pair = coarse();
    let pose = crate::procrustes::Similarity::identity();
    let mut rng = crate::rng::Rng::new(1);
    let volume = ct::synthesize_ct(
        &pair.skull,
        &pair.skin,
        &pose,
        &CtOptions {
            voxel: 3.0,
            ..CtOptions::default()
        },
        &mut rng,
    );
    let [nx, ny, _] = volume.dims;
    let origin = volume.world_from_voxel.translation;
    let at = |p: glam::DVec3| {
        let i = ((p - origin) / 3.0).round();
        volume.values[i.x as usize + nx * (i.y as usize + ny * i.z as usize)]
    };
    assert!(at(origin) < -900.0);
    // Inside the vault wall (outer table ≈ 6.5 mm thick at the top, y ≈ 84).
    let top = pair
        .skull_landmarks
        .iter()
        .find(|l| l.name == "vertex")
        .unwrap()
        .position;
    let bone = at(top - glam::DVec3::Y * 3.0);
    assert!(bone > 500.0, "bone {bone}");
    // The brain cavity counts as soft tissue in this phantom.
    assert!((at(glam::DVec3::new(0.0, 20.0, -10.0)) as f64 - 40.0).abs() < 100.0);
}

/// A sphere of radius 80 mm with the cap above z = 50 mm cut off (one hole).
fn open_sphere() -> TriMesh {
    let sphere = crate::shapes::icosphere(glam::DVec3::ZERO, 80.0, 4);
    let keep: Vec<bool> = sphere.positions.iter().map(|p| p.z < 50.0).collect();
    crate::mesh::clean::submesh(&sphere, &keep).0
}

#[test]
fn re_meshing_an_open_surface_keeps_it_open_with_one_sheet() {
    let open = open_sphere();
    let voxel = 3.0;
    let out = remesh::remesh(&open, voxel);
    assert!(
        !crate::mesh::topology::boundary_loops(&out).is_empty(),
        "the hole stays open"
    );
    // Within a voxel of the input everywhere (the caps are cut there); off the sphere (a second
    // sheet behind the first, or the cap) only beside the hole's rim. Marching cubes of an exact
    // distance field of a sphere 80 mm across is off it by O(voxel²/R) ≪ voxel / 2.
    let to_input = crate::eval::surface_distances(&open, &out.positions);
    assert!(to_input.iter().all(|&d| d <= voxel + 1e-9));
    let off_sheet: Vec<&glam::DVec3> = out
        .positions
        .iter()
        .filter(|p| (p.length() - 80.0).abs() > 0.5 * voxel)
        .collect();
    assert!(
        off_sheet.iter().all(|p| p.z > 50.0 - 2.0 * voxel),
        "{} vertices off the sphere away from the rim, e.g. {:?}",
        off_sheet
            .iter()
            .filter(|p| p.z <= 50.0 - 2.0 * voxel)
            .count(),
        off_sheet.iter().find(|p| p.z <= 50.0 - 2.0 * voxel)
    );
    // The whole sheet is there: every input vertex away from the rim is near the output.
    let rim_free: Vec<glam::DVec3> = open
        .positions
        .iter()
        .filter(|p| p.z < 50.0 - 2.0 * voxel)
        .copied()
        .collect();
    let coverage = crate::eval::surface_distances(&out, &rim_free);
    assert!(coverage.iter().all(|&d| d < 0.5 * voxel));
}

#[test]
fn a_ct_of_an_open_skin_is_tissue_inside_it() {
    let skin = open_sphere();
    let skull = crate::shapes::icosphere(glam::DVec3::ZERO, 60.0, 3);
    let volume = ct::synthesize_ct(
        &skull,
        &skin,
        &crate::procrustes::Similarity::identity(),
        &CtOptions {
            voxel: 3.0,
            ..CtOptions::default()
        },
        &mut crate::rng::Rng::new(1),
    );
    let [nx, ny, _] = volume.dims;
    let origin = volume.world_from_voxel.translation;
    let at = |p: glam::DVec3| {
        let i = ((p - origin) / 3.0).round();
        volume.values[i.x as usize + nx * (i.y as usize + ny * i.z as usize)]
    };
    // Between skull and skin, opposite the hole and beside it: soft tissue (40 HU, noise 20 HU).
    for p in [
        glam::DVec3::new(70.0, 0.0, 0.0),
        glam::DVec3::new(0.0, -70.0, 0.0),
    ] {
        let hu = at(p);
        assert!((hu - 40.0).abs() < 100.0, "{hu} HU at {p}");
    }
}

/// With roles, each training subject gives one kind of scan, held-out subjects all three, and
/// `dataset.json` lists just what was written.
#[test]
fn roles_give_each_training_subject_one_kind_of_scan() {
    let pair = coarse();
    let roles = super::dataset::Roles {
        pairs: 2,
        skull_scans: 1,
        head_scans: 1,
        held_out: 1,
    };
    let options = DatasetOptions {
        subjects: 99,
        seed: 3,
        observation: coarse_observation(0.1),
        roles: Some(roles),
        ..DatasetOptions::default()
    };
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), pair, &options, |_| {}).unwrap();
    let dataset = crate::io::dataset::Dataset::read(dir.path()).unwrap();
    let subjects = |ids: Vec<&String>| ids.into_iter().cloned().collect::<Vec<_>>();
    assert_eq!(
        subjects(dataset.pairs.iter().map(|p| &p.subject).collect()),
        ["001", "002", "005"]
    );
    assert_eq!(
        subjects(dataset.skulls.iter().map(|s| &s.subject).collect()),
        ["003", "005"]
    );
    assert_eq!(
        subjects(dataset.heads.iter().map(|s| &s.subject).collect()),
        ["004", "005"]
    );
    assert_eq!(dataset.truth.len(), 5);
    assert_eq!(dataset.train, ["001", "002", "003", "004"]);
    assert_eq!(dataset.test, ["005"]);
    for absent in ["pairs/p003", "heads/h001.ply", "skulls/s004.ply"] {
        assert!(!dir.path().join(absent).exists(), "{absent} was written");
    }
}
