//! The paper's Fig. 1 story on the Bielefeld mean pair (`shared/data/bielefeld-mean`, skipped with
//! a printed reason when absent; nothing is written): FSTT radii from the mean skull to the mean
//! skin (§4.2), the offset at 2 mm (§4.1), and the RMS distance from each face-region skin vertex
//! ([`cranio::fstt::face_region`]: front, bone within 25 mm and beneath, no nose, lips, eyes or
//! ears) to the offset surface, for
//! - the union of spheres with min-distance radii over the whole skin ([GBA*18], Fig. 1a),
//! - the sphere-mesh with the initial radii (Fig. 1b), [GBA*18]'s and ours (front-only min
//!   distance, [`cranio::fstt::InitialOptions::is_front_only`]),
//! - the sphere-mesh with the optimised radii (Eq. 2, Fig. 1c).
//!
//! Asserted: the front-only initial radii remove the lower-face dents of the min distance (the
//! mean skin continues into the mouth), Eq. 2 lowers the face RMS further, and the optimised
//! sphere-mesh beats [GBA*18]'s union of spheres.

use cranio::fstt::{
    face_region, face_rms, initial_radii, optimize_radii, outer_region, outer_sheet_rms,
    InitialOptions,
};
use cranio::sphere_mesh::{offset_surface, SphereMesh};
use cranio_testkit::shared_data;

#[test]
fn fig1_optimised_sphere_mesh_fits_the_face_better_than_initial_radii_and_union_of_spheres() {
    let (Some(skull_path), Some(skin_path)) = (
        shared_data("bielefeld-mean/skull.off"),
        shared_data("bielefeld-mean/skin.off"),
    ) else {
        return;
    };
    let skull = cranio::io::read_mesh(&skull_path).expect("skull reads");
    let skin = cranio::io::read_mesh(&skin_path).expect("skin reads");
    let is_outer = outer_region(&skull, &skin, &Default::default());
    let paper = InitialOptions {
        is_front_only: false,
        ..Default::default()
    };
    let min_distance = initial_radii(&skull, &skin, &is_outer, None, &paper).unwrap();
    let initial = initial_radii(&skull, &skin, &is_outer, None, &Default::default()).unwrap();
    let optimised = optimize_radii(&skull, &skin, &initial.radii, &Default::default()).unwrap();
    let face = face_region(&skin, &skull, &Default::default());
    let count = face.iter().filter(|&&b| b).count();
    // The front of the face without nose, lips, eyes and ears: thousands of the 24.6k vertices.
    assert!((3_000..12_000).contains(&count), "face region: {count}");
    let offsets = [
        SphereMesh::union_of_spheres(&skull, &min_distance.radii, &Default::default()).unwrap(),
        SphereMesh::new(&skull, &min_distance.radii, &Default::default()).unwrap(),
        SphereMesh::new(&skull, &initial.radii, &Default::default()).unwrap(),
        SphereMesh::new(&skull, &optimised.radii, &Default::default()).unwrap(),
    ]
    .map(|sm| offset_surface(&sm, &Default::default()).mesh);
    let rms = offsets.each_ref().map(|o| face_rms(&skin, &face, o).0);
    let outer_sheet = offsets
        .each_ref()
        .map(|o| outer_sheet_rms(o, &skin, &face).0);
    println!(
        "face RMS (mm): union of spheres [GBA*18] / sphere-mesh min distance / front-only initial / \
         optimised: skin → offset {rms:.3?}, offset (outer sheet) → skin {outer_sheet:.3?}"
    );
    let [union, min_distance_rms, initial_rms, optimised_rms] = rms;
    assert!(
        initial_rms < 0.8 * min_distance_rms,
        "front-only radii remove the lower-face dents: {rms:?}"
    );
    assert!(
        optimised_rms < initial_rms,
        "Eq. 2 lowers the face RMS: {rms:?}"
    );
    assert!(
        optimised_rms < union,
        "the optimised sphere-mesh beats the union of spheres: {rms:?}"
    );
}
