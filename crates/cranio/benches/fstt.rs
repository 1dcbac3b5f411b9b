//! FSTT radii on the Bielefeld mean pair (`shared/data/bielefeld-mean/{skull,skin}.off`), §4.2 and
//! the paper's Fig. 1 story: radii from the mean skull to the mean skin, the offset at 2 mm for
//! the union of spheres with [GBA*18]'s min-distance radii (Fig. 1a), the sphere-mesh with initial
//! radii (Fig. 1b; [GBA*18]'s min distance and ours, front-only, see [`cranio::fstt::initial`]) and
//! with the radii optimised by Eq. 2 (Fig. 1c), and the RMS distance between the mean skin's face
//! region and each offset.
//!
//! `cargo bench -p cranio --bench fstt`. Face region: [`cranio::fstt::face_region`] (front-facing
//! skin with bone within 25 mm and along the inward normal, without nose, lips, eyes and ears).
//! RMS skin → offset: each face-region skin vertex to the offset surface (the primary figure).
//! RMS offset → skin: [`cranio::fstt::outer_sheet_rms`], the offset's outer sheet facing the face
//! region. Timings (median of 3): outer region, initial radii (the baseline), Eq. 2 optimisation
//! (target ≤ 2 s; paper ≈ 30 s).

use cranio::fstt::{
    face_region, face_rms, initial_radii, optimize_radii, outer_region, outer_sheet_rms,
    InitialOptions, OptimizeOptions,
};
use cranio::sphere_mesh::{offset_surface, SphereMesh};
use cranio_testkit::{median_seconds, shared_data};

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
    let paper = InitialOptions {
        is_front_only: false,
        ..Default::default()
    };
    let paper_time = median_seconds(3, || {
        initial_radii(&skull, &skin, &is_outer, None, &paper).unwrap()
    });
    let min_distance = initial_radii(&skull, &skin, &is_outer, None, &paper).unwrap();
    let initial_time = median_seconds(3, || {
        initial_radii(&skull, &skin, &is_outer, None, &Default::default()).unwrap()
    });
    let initial = initial_radii(&skull, &skin, &is_outer, None, &Default::default()).unwrap();
    let region = initial.radii.iter().filter(|r| r.is_finite()).count();
    println!(
        "  initial radii, min distance [GBA*18] + fill, {region} radii   {paper_time}   (baseline)"
    );
    println!("  initial radii, front-only min distance + fill   {initial_time}");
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
    let optimized_paper = optimize_radii(&skull, &skin, &min_distance.radii, &options).unwrap();
    let mean = |radii: &[f64]| radii.iter().filter(|r| r.is_finite()).sum::<f64>() / region as f64;
    println!(
        "  mean radius: min distance {:.2}, front-only {:.2}, optimised {:.2} mm",
        mean(&min_distance.radii),
        mean(&initial.radii),
        mean(&optimized.radii)
    );
    let face = face_region(&skin, &skull, &Default::default());
    println!(
        "  face region: {} of {} skin vertices",
        face.iter().filter(|&&b| b).count(),
        skin.vertex_count()
    );
    let wedges = |radii: &[f64]| SphereMesh::new(&skull, radii, &Default::default()).unwrap();
    let spheres =
        |radii: &[f64]| SphereMesh::union_of_spheres(&skull, radii, &Default::default()).unwrap();
    let cases = [
        (
            "union of spheres, min distance [GBA*18]",
            spheres(&min_distance.radii),
        ),
        ("sphere-mesh, min distance", wedges(&min_distance.radii)),
        (
            "sphere-mesh, min distance, Eq. 2",
            wedges(&optimized_paper.radii),
        ),
        ("sphere-mesh, front-only initial", wedges(&initial.radii)),
        (
            "sphere-mesh, front-only, Eq. 2 (default)",
            wedges(&optimized.radii),
        ),
        (
            "union of spheres, front-only, Eq. 2",
            spheres(&optimized.radii),
        ),
    ];
    println!("  Fig. 1, offset at 2 mm: RMS on the face region (mm)");
    println!(
        "    {:<42} {:>20} {:>22}",
        "", "skin → offset", "offset → skin (outer)"
    );
    for (label, sm) in &cases {
        let offset = offset_surface(sm, &Default::default()).mesh;
        let (back, m) = face_rms(&skin, &face, &offset);
        let (forth, n) = outer_sheet_rms(&offset, &skin, &face);
        println!("    {label:<42} {back:>8.3} ({m:>5} v) {forth:>10.3} ({n:>5} v)");
    }
}
