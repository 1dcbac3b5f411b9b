//! Face scans as users bring them — holes, specks, several components, a missing chin, turned
//! 180° about the vertical axis, in metres — are ordinary input for `skull-from-face`: the MLM fit
//! (§5.3, automatic alignment) estimates the skull of a model instance from each, and never
//! diverges. Input the model cannot explain at all is an error, not a result.
//!
//! Fixture: a trained synthetic model (`cranio::fit::synthetic`, real HOSVD) on the Bielefeld
//! mean skin and skull (`shared/data/bielefeld-mean`; skipped, saying so, when absent), a prior
//! draw of it as the truth, and a frontal face scan of its skin (the front-facing triangles).
//!
//! The bounds: the skull estimated from the clean frontal scan (mapped into the model frame by
//! the scan's known pose) is closer to the truth than 0.75 × the mean skull; a face alone does
//! not separate skull from soft tissue everywhere, so that is what the model can know. A
//! defective scan must give the same answer: its skull within [`DEFECT_TOLERANCE_MM`] of the
//! clean scan's distance to the truth. A wrong pose, a collapsed scale or a diverged fit is
//! centimetres off.

use cranio::fit::synthetic::{synthetic_model, SyntheticModelOptions};
use cranio::fit::{fit_multilinear, FitError, FitOptions};
use cranio::mesh::clean::remove_unreferenced;
use cranio::mesh::TriMesh;
use cranio::model::CranioModel;
use cranio::procrustes::Similarity;
use cranio::rng::Rng;
use cranio_testkit::shared_data;
use glam::{DMat3, DVec3};

struct Fixture {
    model: CranioModel,
    /// The truth's skull (model frame).
    truth_skull: Vec<DVec3>,
    /// The mean skull (model frame).
    mean_skull: Vec<DVec3>,
    /// A frontal face scan of the truth's skin (model frame, template faces of the front).
    face: TriMesh,
}

fn fixture() -> Option<Fixture> {
    let (Some(skull_path), Some(skin_path)) = (
        shared_data("bielefeld-mean/skull.off"),
        shared_data("bielefeld-mean/skin.off"),
    ) else {
        return None;
    };
    let skull = cranio::io::read_mesh(&skull_path).expect("the Bielefeld skull reads");
    let skin = cranio::io::read_mesh(&skin_path).expect("the Bielefeld skin reads");
    let model = synthetic_model(
        &skin,
        &skull,
        &SyntheticModelOptions {
            amplitude: 3.0,
            seed: 7,
            ..Default::default()
        },
    )
    .expect("the synthetic model trains");
    let mlm = &model.multilinear;
    let mut rng = Rng::new(11);
    let mut draw = |mean: &[f64], spread: &[f64]| -> Vec<f64> {
        mean.iter()
            .zip(spread)
            .map(|(m, s)| m + 1.5 * s * rng.normal())
            .collect()
    };
    let w_skull = draw(&mlm.w_mean_skull, &mlm.w_sd_skull);
    let w_fstt = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt);
    let points = |x: Vec<f32>| -> Vec<DVec3> {
        x.chunks_exact(3)
            .map(|c| DVec3::new(c[0].into(), c[1].into(), c[2].into()))
            .collect()
    };
    let truth = points(mlm.evaluate(&w_skull, &w_fstt));
    let mean = points(mlm.evaluate(&mlm.w_mean_skull, &mlm.w_mean_fstt));
    let n_skin = mlm.n_skin;
    let truth_skin = TriMesh::new(truth[..n_skin].to_vec(), model.skin_faces.clone());
    // A frontal scan: triangles facing forward (+z) in front of the skull's centre.
    let centre_z = skull.bounding_box().center().z;
    let normals = truth_skin.face_normals();
    let keep: Vec<bool> = truth_skin
        .faces
        .iter()
        .zip(&normals)
        .map(|(f, n)| {
            let c = f
                .iter()
                .map(|&v| truth_skin.positions[v as usize])
                .sum::<DVec3>()
                / 3.0;
            n.z > 0.3 && c.z > centre_z
        })
        .collect();
    let face = keep_faces(&truth_skin, &keep);
    Some(Fixture {
        truth_skull: truth[n_skin..].to_vec(),
        mean_skull: mean[n_skin..].to_vec(),
        model,
        face,
    })
}

fn rms(a: &[DVec3], b: &[DVec3]) -> f64 {
    (a.iter()
        .zip(b)
        .map(|(p, q)| p.distance_squared(*q))
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

/// The faces flagged in `keep` (one flag per face), without unreferenced vertices.
fn keep_faces(mesh: &TriMesh, keep: &[bool]) -> TriMesh {
    let faces = mesh
        .faces
        .iter()
        .zip(keep)
        .filter(|(_, &k)| k)
        .map(|(f, _)| *f)
        .collect();
    remove_unreferenced(&TriMesh::new(mesh.positions.clone(), faces)).0
}

/// Drops the faces whose centroid satisfies `drop`.
fn without(mesh: &TriMesh, drop: impl Fn(DVec3) -> bool) -> TriMesh {
    let keep: Vec<bool> = mesh
        .faces
        .iter()
        .map(|f| !drop(f.iter().map(|&v| mesh.positions[v as usize]).sum::<DVec3>() / 3.0))
        .collect();
    keep_faces(mesh, &keep)
}

/// Fits the face scan `scan` (model frame) seen at `pose` and returns the skull's vertex RMS to
/// the truth and the mean skull's, both in the model frame.
fn skull_errors(fixture: &Fixture, scan: &TriMesh, pose: &Similarity) -> (f64, f64) {
    let posed = scan.map_positions(|p| pose.apply(p));
    let fit = fit_multilinear(&fixture.model, &posed, &FitOptions::default(), &mut |_| {})
        .expect("an ordinary face scan is fitted");
    println!(
        "  fit: scale {:.4} (true {:.4}), residual {:.3} mm, {} + {} iterations, c_skull {:?}",
        fit.scan_from_model.scale,
        pose.scale,
        fit.rms_mm,
        fit.coarse_iterations,
        fit.iterations,
        fit.coordinates
    );
    let inverse = pose.inverse();
    let estimate: Vec<DVec3> = fit
        .skull
        .positions
        .iter()
        .map(|&p| inverse.apply(p))
        .collect();
    (
        rms(&estimate, &fixture.truth_skull),
        rms(&fixture.mean_skull, &fixture.truth_skull),
    )
}

/// How much farther from the truth a defective scan's skull may be than the clean scan's (mm):
/// a quarter of the model's spread here (the mean skull is several mm from the truth).
const DEFECT_TOLERANCE_MM: f64 = 0.5;

/// The clean frontal scan's skull error (asserted to beat the mean skull clearly).
fn clean_error(fixture: &Fixture) -> f64 {
    let (clean, mean) = skull_errors(fixture, &fixture.face, &pose(0, 1.0, 0));
    println!("clean: skull {clean:.3} mm from the truth (mean skull {mean:.3} mm)");
    assert!(
        clean <= 0.75 * mean,
        "the clean scan's skull is {clean:.3} mm from the truth, the mean skull {mean:.3} mm"
    );
    clean
}

fn check(name: &str, fixture: &Fixture, scan: &TriMesh, pose: &Similarity, clean: f64) {
    let (estimate, mean) = skull_errors(fixture, scan, pose);
    println!("{name}: skull {estimate:.3} mm from the truth (clean scan {clean:.3}, mean skull {mean:.3} mm)");
    assert!(
        estimate <= clean + DEFECT_TOLERANCE_MM,
        "{name}: the skull is {estimate:.3} mm from the truth, the clean scan's {clean:.3} mm"
    );
}

fn pose(seed: u64, scale: f64, quarter_turns_about_y: u32) -> Similarity {
    let mut rng = Rng::new(seed);
    let turn =
        DMat3::from_rotation_y(f64::from(quarter_turns_about_y) * std::f64::consts::FRAC_PI_2);
    let tilt = DMat3::from_euler(
        glam::EulerRot::XYZ,
        rng.range(-0.2, 0.2),
        rng.range(-0.3, 0.3),
        rng.range(-0.2, 0.2),
    );
    Similarity {
        scale,
        rotation: turn * tilt,
        translation: DVec3::new(rng.range(-80.0, 80.0), rng.range(-80.0, 80.0), 300.0) * scale,
    }
}

#[test]
fn faces_with_holes_specks_several_components_or_no_chin_give_the_skull() {
    let Some(fixture) = fixture() else { return };
    let clean = clean_error(&fixture);
    let face = &fixture.face;
    let bounds = face.bounding_box();
    let mut rng = Rng::new(3);

    // Holes: 12 disks of 4–8 mm radius (the shadows and dark spots of a real scan).
    let holes: Vec<(DVec3, f64)> = (0..12)
        .map(|_| {
            let v = rng.below(face.vertex_count());
            (face.positions[v], rng.range(4.0, 8.0))
        })
        .collect();
    let holed = without(face, |c| holes.iter().any(|(h, r)| c.distance(*h) < *r));
    check("holes", &fixture, &holed, &pose(1, 1.0, 0), clean);

    // Specks: 40 small floating triangles up to 30 mm in front of the face.
    let mut specked = holed.clone();
    for _ in 0..40 {
        let v = rng.below(face.vertex_count());
        let c = face.positions[v] + DVec3::new(0.0, 0.0, rng.range(5.0, 30.0));
        let speck = TriMesh::new(
            vec![
                c,
                c + DVec3::new(1.0, 0.0, 0.0),
                c + DVec3::new(0.0, 1.0, 0.0),
            ],
            vec![[0, 1, 2]],
        );
        specked = specked.disjoint_union(&speck);
    }
    check(
        "holes and specks",
        &fixture,
        &specked,
        &pose(2, 1.0, 0),
        clean,
    );

    // Several components: the face cut apart along a vertical and a horizontal strip.
    let centre = bounds.center();
    let pieces = without(face, |c| {
        (c.x - centre.x).abs() < 1.5 || (c.y - centre.y - 10.0).abs() < 1.5
    });
    let (_, count) = cranio::mesh::topology::connected_components(&pieces);
    assert!(count >= 4, "the cut leaves {count} components");
    check(
        "several components",
        &fixture,
        &pieces,
        &pose(3, 1.0, 0),
        clean,
    );

    // A missing chin: the lowest quarter of the face is not scanned.
    let chin = bounds.min.y + 0.25 * bounds.extent().y;
    let no_chin = without(face, |c| c.y < chin);
    check("missing chin", &fixture, &no_chin, &pose(4, 1.0, 0), clean);
}

#[test]
fn a_face_turned_half_round_or_in_metres_gives_the_skull() {
    let Some(fixture) = fixture() else { return };
    let clean = clean_error(&fixture);
    check(
        "turned 180° about y",
        &fixture,
        &fixture.face,
        &pose(5, 1.0, 2),
        clean,
    );
    check(
        "in metres",
        &fixture,
        &fixture.face,
        &pose(6, 0.001, 0),
        clean,
    );
}

#[test]
fn a_scan_the_model_cannot_explain_is_an_error() {
    let Some(fixture) = fixture() else { return };
    // A wavy sheet of the face's size: no face of the model comes near it.
    let bounds = fixture.face.bounding_box();
    let grid = cranio::shapes::grid(60, 60, 1.0 / 60.0).map_positions(|p| {
        let x = bounds.min.x + p.x * bounds.extent().x;
        let y = bounds.min.y + p.y * bounds.extent().y;
        DVec3::new(
            x,
            y,
            bounds.max.z + 25.0 * (x / 9.0).sin() * (y / 11.0).cos(),
        )
    });
    match fit_multilinear(&fixture.model, &grid, &FitOptions::default(), &mut |_| {}) {
        Err(FitError::Unexplained { rms_mm, .. }) => {
            println!("wavy sheet: not explained ({rms_mm:.2} mm)");
        }
        Err(other) => println!("wavy sheet: {other}"),
        Ok(fit) => panic!(
            "a wavy sheet was fitted as a face ({:.2} mm residual, scale {:.3})",
            fit.rms_mm, fit.scan_from_model.scale
        ),
    }
}
