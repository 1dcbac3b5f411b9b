//! Automatic alignment (issue: registration) on 100 random poses and units: the bumpy,
//! skull-sized phantom of the registration tests (`tests/common/registration_fixture.rs`),
//! re-meshed, noisy, at a random rotation, translation and scale (mm, metres, 1/16), registered
//! (similarity, then nonrigid) from the automatic alignment beside the landmark-initialised
//! registration of the same scan (the baseline). Success: surface RMS to the truth within 2× of
//! the landmark result. Then 20 front-only scans (the front half of the subject), with and
//! without the part hypotheses of `registration::align` (baseline). Success rates, median times.
//!
//! `cargo bench -p cranio --bench alignment`

#[path = "../tests/common/registration_fixture.rs"]
mod fixture;

use cranio::procrustes::Similarity;
use cranio::registration::{self, InitialAlignment, RegisterOptions};
use cranio::rng::Rng;
use cranio::{DVec3, TriMesh};
use fixture::*;

/// Surface RMS (truth mm) of the registered template, judged where `keep(truth vertex)`.
fn surface_error(
    registration: &registration::Registration,
    scan_from_truth: &Similarity,
    truth: &TriMesh,
    dense_truth: &TriMesh,
    keep: impl Fn(DVec3) -> bool,
) -> f64 {
    let truth_from_scan = scan_from_truth.inverse();
    let registered: Vec<DVec3> = registration
        .mesh
        .positions
        .iter()
        .zip(&truth.positions)
        .filter(|(_, t)| keep(**t))
        .map(|(&p, _)| truth_from_scan.apply(p))
        .collect();
    surface_rms(&registered, dense_truth)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let template_shape = StarShape::template();
    let template = template_shape.mesh(4);
    let ids = [0usize, 100, 400, 900, 1500, 2200];
    let scales = [1.0, 0.001, 1.0 / 16.0];
    let (mut successes, mut auto_times, mut landmark_times) = (0usize, Vec::new(), Vec::new());
    let mut failures = Vec::new();
    let poses = 100;
    for seed in 0..poses {
        let mut rng = Rng::new(1000 + seed);
        let truth_shape = template_shape.subject(&mut rng, 1.5);
        let scan_from_truth = random_pose(&mut rng, scales[seed as usize % 3]);
        let scan = observe(&truth_shape, 3.0, 0.1, &scan_from_truth, &mut rng);
        let truth = truth_shape.mesh(4);
        let dense = truth_shape.mesh(5);
        let landmarks = InitialAlignment::Landmarks {
            template: ids.iter().map(|&i| template.positions[i]).collect(),
            target: ids
                .iter()
                .map(|&i| scan_from_truth.apply(truth.positions[i]))
                .collect(),
        };
        let register = |initial: InitialAlignment| {
            let options = RegisterOptions {
                initial,
                ..RegisterOptions::default()
            };
            let started = std::time::Instant::now();
            let r = registration::register(&template, &scan, None, None, &options, &mut |_| {})
                .unwrap();
            (r, started.elapsed().as_secs_f64())
        };
        let (by_landmarks, t_landmarks) = register(landmarks);
        let (automatic, t_auto) = register(InitialAlignment::Automatic);
        let e_landmarks = surface_error(&by_landmarks, &scan_from_truth, &truth, &dense, |_| true);
        let e_auto = surface_error(&automatic, &scan_from_truth, &truth, &dense, |_| true);
        if e_auto <= 2.0 * e_landmarks {
            successes += 1;
        } else {
            failures.push(format!("seed {seed}: {e_auto:.2} vs {e_landmarks:.2} mm"));
        }
        auto_times.push(t_auto);
        landmark_times.push(t_landmarks);
    }
    println!(
        "automatic alignment, {poses} random poses and units: {successes}/{poses} within 2× of the \
         landmark-initialised surface RMS (target ≥ 95 %); registration median {:.2} s automatic, \
         {:.2} s from landmarks (baseline){}",
        median(auto_times),
        median(landmark_times),
        if failures.is_empty() {
            String::new()
        } else {
            format!("; failures: {}", failures.join(", "))
        }
    );

    // Front-only scans: the covered part (truth z > 10 mm) judged against the truth.
    let front_poses = 20;
    for parts in [4usize, 0] {
        let (mut ok, mut errors) = (0usize, Vec::new());
        for seed in 0..front_poses {
            let mut rng = Rng::new(5000 + seed);
            let truth_shape = template_shape.subject(&mut rng, 1.5);
            let scan_from_truth = random_pose(&mut rng, scales[seed as usize % 3]);
            let mut scan = front_part(&truth_shape.remeshed(3.0), 0.0);
            add_noise_and_pose(&mut scan, 0.1, &scan_from_truth, &mut rng);
            let truth = truth_shape.mesh(4);
            let dense = truth_shape.mesh(5);
            let mut options = RegisterOptions::default();
            options.automatic.part_hypotheses = parts;
            let r = registration::register(&template, &scan, None, None, &options, &mut |_| {})
                .unwrap();
            let e = surface_error(&r, &scan_from_truth, &truth, &dense, |t| t.z > 10.0);
            ok += usize::from(e <= 0.3);
            errors.push(e);
        }
        println!(
            "front-only scans, {front_poses} random poses, {}: {ok}/{front_poses} with surface RMS \
             ≤ 0.3 mm on the covered part (median {:.3} mm)",
            if parts > 0 {
                "with the part hypotheses (default)"
            } else {
                "without them (baseline)"
            },
            median(errors)
        );
    }
}
