//! FSTT radii on the Bielefeld mean pair (`shared/data/bielefeld-mean/{skull,skin}.off`), §4.2 and
//! the paper's Fig. 1 story: radii from the mean skull to the mean skin, the sphere-mesh offset at
//! 2 mm for the initial and the optimised radii and the union of spheres, and the RMS distance
//! from the mean skin's face region to each offset.
//!
//! `cargo bench -p cranio --bench fstt`. RMS (offset → skin): distance from offset vertices to the skin surface,
//! on the face region, outer sheet only (offset normal pointing away from the skull centroid; the
//! open outer region's offset also has an inner sheet inside the bone). Face region: anterior of the skin's
//! bounding-box centre (`z > centre.z`, the frame is +y up, +z anterior) and below its top 20 %
//! (`y < min.y + 0.8·extent.y`, no scalp). RMS (skin → offset): from the face region's skin
//! vertices with bone within 20 mm to the offset. Timings: outer region, initial radii, Eq. 2
//! optimisation (target ≤ 2 s; paper ≈ 30 s), beside the initial radii as the baseline.

use cranio::fstt::{initial_radii, optimize_radii, outer_region, OptimizeOptions};
use cranio::spatial::Bvh;
use cranio::sphere_mesh::{offset_surface, OffsetOptions, SphereMesh};
use cranio::TriMesh;
use cranio_testkit::{median_seconds, shared_data};

fn face_rms(skin: &TriMesh, offset: &TriMesh, skull_centre: cranio::DVec3) -> (f64, f64) {
    let bounds = skin.bounding_box();
    let (centre, extent) = (bounds.center(), bounds.extent());
    let bvh = Bvh::new(skin);
    let normals = offset.vertex_normals();
    let d: Vec<f64> = offset
        .positions
        .iter()
        .zip(&normals)
        .filter(|(p, n)| {
            p.z > centre.z && p.y < bounds.min.y + 0.8 * extent.y && n.dot(**p - skull_centre) > 0.0
        })
        .map(|(p, _)| bvh.closest_point(*p).map_or(f64::NAN, |h| h.distance))
        .collect();
    let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
    (rms, d.len() as f64)
}

/// The other direction: RMS distance from the skin's face vertices with bone within 20 mm (no
/// nose tip, lips or cheeks over the open mouth) to the offset, and the count. Unlike the offset
/// → skin figure it is not dominated by the offset's inner sheets (inside the nasal cavity, the
/// orbits), which face outward too.
fn face_rms_from_skin(skin: &TriMesh, offset: &TriMesh, skull: &TriMesh) -> (f64, f64) {
    let bounds = skin.bounding_box();
    let (centre, extent) = (bounds.center(), bounds.extent());
    let (offset_bvh, skull_bvh) = (Bvh::new(offset), Bvh::new(skull));
    let d: Vec<f64> = skin
        .positions
        .iter()
        .filter(|p| {
            p.z > centre.z
                && p.y < bounds.min.y + 0.8 * extent.y
                && skull_bvh.closest_point_within(**p, 20.0).is_some()
        })
        .map(|p| {
            offset_bvh
                .closest_point(*p)
                .map_or(f64::NAN, |h| h.distance)
        })
        .collect();
    let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
    (rms, d.len() as f64)
}

fn main() {
    let (Some(skull_path), Some(skin_path)) = (
        shared_data("bielefeld-mean/skull.off"),
        shared_data("bielefeld-mean/skin.off"),
    ) else {
        println!("fstt bench: Bielefeld mean pair absent, nothing to measure");
        return;
    };
    let skull = cranio::io::read_mesh(&skull_path).expect("skull reads");
    let skin = cranio::io::read_mesh(&skin_path).expect("skin reads");
    println!(
        "FSTT radii, Bielefeld mean skull ({} v) → mean skin ({} v)",
        skull.vertex_count(),
        skin.vertex_count()
    );
    let outer_time = median_seconds(3, || outer_region(&skull, &skin, &Default::default()));
    let is_outer = outer_region(&skull, &skin, &Default::default());
    println!(
        "  outer region: {} of {} vertices   {}",
        is_outer.iter().filter(|&&b| b).count(),
        skull.vertex_count(),
        outer_time
    );
    let initial_time = median_seconds(3, || {
        initial_radii(&skull, &skin, &is_outer, None, &Default::default()).unwrap()
    });
    let initial = initial_radii(&skull, &skin, &is_outer, None, &Default::default()).unwrap();
    let region = initial.radii.iter().filter(|r| r.is_finite()).count();
    println!("  initial radii (min distance + fill), {region} radii   {initial_time}   (baseline)");
    let options = OptimizeOptions::default();
    let optimize_time = median_seconds(3, || {
        optimize_radii(&skull, &skin, &initial.radii, &options).unwrap()
    });
    let optimized = optimize_radii(&skull, &skin, &initial.radii, &options).unwrap();
    println!(
        "  Eq. 2 optimisation ({} rounds)   {optimize_time}   (target ≤ 2 s; paper ≈ 30 s)",
        optimized.states.len()
    );
    for s in &optimized.states {
        println!(
            "    stage {} λ={:<4} round {}: {:>6} correspondences, E {:.5} → {:.5}, fit RMS {:.3} mm",
            s.stage, s.lambda, s.iteration, s.correspondences, s.energy_before, s.energy, s.fit_rms
        );
    }
    let change: Vec<f64> = initial
        .radii
        .iter()
        .zip(&optimized.radii)
        .filter(|(a, _)| a.is_finite())
        .map(|(a, b)| b - a)
        .collect();
    println!(
        "  radii: initial mean {:.2} mm, optimised − initial: mean {:+.3}, max {:+.3} mm",
        initial.radii.iter().filter(|r| r.is_finite()).sum::<f64>() / region as f64,
        change.iter().sum::<f64>() / change.len() as f64,
        change.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
    );
    let offset_options = OffsetOptions::default();
    let cases = [
        (
            "sphere-mesh, initial radii",
            SphereMesh::new(&skull, &initial.radii, &Default::default()).unwrap(),
        ),
        (
            "sphere-mesh, optimised radii",
            SphereMesh::new(&skull, &optimized.radii, &Default::default()).unwrap(),
        ),
        (
            "union of spheres, optimised radii",
            SphereMesh::union_of_spheres(&skull, &optimized.radii, &Default::default()).unwrap(),
        ),
        (
            "union of spheres, initial radii",
            SphereMesh::union_of_spheres(&skull, &initial.radii, &Default::default()).unwrap(),
        ),
    ];
    for (label, sm) in &cases {
        let offset = offset_surface(sm, &offset_options).mesh;
        let (rms, n) = face_rms(&skin, &offset, skull.centroid());
        let (back, m) = face_rms_from_skin(&skin, &offset, &skull);
        println!(
            "  RMS face, offset at 2 mm, {label:<34} offset → skin {rms:.3} mm ({n} v), skin → offset {back:.3} mm ({m} v)"
        );
    }
}
