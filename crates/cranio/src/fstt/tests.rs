use super::*;
use crate::mesh::clean::submesh;
use crate::rng::Rng;
use crate::shapes::icosphere;
use glam::DVec3;

const CENTRE: DVec3 = DVec3::new(1.0, 2.0, -3.0);

/// Known thickness on the direction `n` from the centre (mm).
fn thickness(n: DVec3) -> f64 {
    6.0 + 2.0 * n.y + n.z * n.x
}

/// Skull sphere (R = 50) and a skin at distance `thickness` along each direction; `dents` skin
/// vertices pushed 1.5 mm inward (CT noise).
fn pair(dents: usize) -> (TriMesh, TriMesh, Vec<f64>) {
    let skull = icosphere(CENTRE, 50.0, 3);
    let mut skin = icosphere(CENTRE, 1.0, 5);
    for p in skin.positions.iter_mut() {
        let n = (*p - CENTRE).normalize();
        *p = CENTRE + n * (50.0 + thickness(n));
    }
    let mut rng = Rng::new(5);
    for _ in 0..dents {
        let v = rng.below(skin.vertex_count());
        let n = (skin.positions[v] - CENTRE).normalize();
        skin.positions[v] -= 1.5 * n;
    }
    let truth = skull
        .positions
        .iter()
        .map(|p| thickness((*p - CENTRE).normalize()))
        .collect();
    (skull, skin, truth)
}

fn errors(radii: &[f64], truth: &[f64]) -> (f64, f64) {
    let e: Vec<f64> = radii
        .iter()
        .zip(truth)
        .map(|(r, t)| (r - t).abs())
        .collect();
    (
        e.iter().sum::<f64>() / e.len() as f64,
        e.iter().cloned().fold(0.0, f64::max),
    )
}

#[test]
fn outer_region_excludes_an_inner_wall_facing_inward() {
    let outer = icosphere(CENTRE, 50.0, 2);
    let mut inner = icosphere(CENTRE, 45.0, 2);
    inner.flip_orientation();
    let n = outer.vertex_count() as u32;
    let mut skull = outer.clone();
    skull.positions.extend(&inner.positions);
    skull
        .faces
        .extend(inner.faces.iter().map(|f| f.map(|v| v + n)));
    let skin = icosphere(CENTRE, 58.0, 3);
    let is_outer = outer_region(&skull, &skin, &Default::default());
    let missing: Vec<usize> = (0..n as usize).filter(|&v| !is_outer[v]).collect();
    assert!(
        missing.is_empty(),
        "not outer: {missing:?} {:?}",
        missing.first().map(|&v| skull.positions[v] - CENTRE)
    );
    assert!(is_outer[n as usize..].iter().all(|&b| !b));
    // Too thick for the search: nothing is outer.
    let far = OuterRegionOptions {
        max_thickness: 5.0,
        ..Default::default()
    };
    assert!(outer_region(&skull, &skin, &far).iter().all(|&b| !b));
}

/// A skull cap (the upper half of a sphere) inside a head: the skin above it has bone beneath,
/// the skin below does not — also where the cap's rim is nearby (rule 3 alone decides there) —
/// and a shallower depth drops the thick skin.
#[test]
fn bone_beneath_needs_the_bone_along_the_inward_normal() {
    let sphere = icosphere(CENTRE, 50.0, 3);
    let upper: Vec<bool> = sphere.positions.iter().map(|p| p.y >= CENTRE.y).collect();
    let (cap, _) = submesh(&sphere, &upper);
    let skin = icosphere(CENTRE, 60.0, 3);
    let beneath = bone_beneath(&skin, &cap, 25.0);
    let rim = crate::spatial::Bvh::new(&cap);
    let (mut above, mut below, mut below_near_rim) = (0, 0, 0);
    for (p, &b) in skin.positions.iter().zip(&beneath) {
        let height = (*p - CENTRE).y / 60.0;
        if height > 0.15 {
            assert!(b, "skin over the cap at {p}");
            above += 1;
        } else if height < -0.15 {
            assert!(!b, "skin below the cap at {p}");
            below += 1;
            below_near_rim += usize::from(rim.closest_point_within(*p, 25.0).is_some());
        }
    }
    assert!(above > 100 && below > 100 && below_near_rim > 10);
    // 10 mm of skin everywhere: nothing within 5 mm.
    assert!(bone_beneath(&skin, &cap, 5.0).iter().all(|&b| !b));
}

#[test]
fn initial_radii_are_min_distances_and_fill_a_missing_calvaria() {
    let (skull, skin, truth) = pair(0);
    let all = vec![true; skull.vertex_count()];
    let full = initial_radii(&skull, &skin, &all, None, &Default::default()).unwrap();
    let (mean, max) = errors(&full.radii, &truth);
    assert!(
        mean < 0.1 && max < 0.3,
        "initial vs truth: mean {mean}, max {max}"
    );
    // Raw skull without its top (y > 30 mm above the centre): radii there are filled.
    let keep: Vec<bool> = skull
        .positions
        .iter()
        .map(|p| p.y - CENTRE.y < 30.0)
        .collect();
    let raw = submesh(&skull, &keep).0;
    let partial = initial_radii(&skull, &skin, &all, Some(&raw), &Default::default()).unwrap();
    let filled = partial.is_measured.iter().filter(|&&m| !m).count();
    assert!(filled > 20, "{filled} radii filled");
    for v in 0..skull.vertex_count() {
        assert_eq!(
            partial.is_measured[v],
            keep[v] || (skull.positions[v].y - CENTRE.y) < 31.0 && partial.is_measured[v]
        );
        if partial.is_measured[v] {
            assert_eq!(partial.radii[v], full.radii[v]);
        } else {
            // Harmonic: within the range of the measured values, near the truth (≈ 8 mm at the top).
            assert!(
                (partial.radii[v] - truth[v]).abs() < 1.0,
                "filled {} vs {}",
                partial.radii[v],
                truth[v]
            );
        }
    }
}

#[test]
fn each_solve_lowers_the_energy_and_optimisation_removes_dents() {
    let (skull, skin, truth) = pair(300);
    let all = vec![true; skull.vertex_count()];
    let options = FsttOptions::default();
    let result = estimate_radii(&skull, &skin, None, Some(&all), &options).unwrap();
    assert!(!result.states.is_empty());
    for s in &result.states {
        assert!(s.energy <= s.energy_before * (1.0 + 1e-12), "{s:?}");
        assert!(s.correspondences > 1000);
    }
    assert!(result
        .radii
        .iter()
        .all(|&r| r >= crate::sphere_mesh::RADIUS_FLOOR));
    let (initial_mean, initial_max) = errors(&result.initial, &truth);
    let (mean, max) = errors(&result.radii, &truth);
    eprintln!("dented skin: initial mean {initial_mean:.3} max {initial_max:.3}; optimised mean {mean:.3} max {max:.3}");
    assert!(
        mean < 0.7 * initial_mean && max < initial_max,
        "optimised {mean}/{max} vs initial {initial_mean}/{initial_max}"
    );
}

#[test]
fn bad_inputs_are_errors() {
    let (skull, skin, _) = pair(0);
    let short = vec![true; 3];
    assert!(matches!(
        initial_radii(&skull, &skin, &short, None, &Default::default()),
        Err(FsttError::MaskLength { .. })
    ));
    let none = vec![false; skull.vertex_count()];
    assert!(matches!(
        initial_radii(&skull, &skin, &none, None, &Default::default()),
        Err(FsttError::EmptyRegion)
    ));
    let cloud = TriMesh::point_cloud(skin.positions.clone());
    let all = vec![true; skull.vertex_count()];
    assert!(matches!(
        initial_radii(&skull, &cloud, &all, None, &Default::default()),
        Err(FsttError::EmptySkin)
    ));
}
