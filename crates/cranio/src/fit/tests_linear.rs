//! Tests of the LM fit (Eq. 9, §6) on the trained synthetic models of [`super::tests`].

use super::tests::{draw, fixture, landmarks, max_distance, points, random_pose, surface_rms};
use super::*;
use crate::rng::Rng;

fn linear_weights(fit: &Fit) -> Vec<f64> {
    match &fit.weights {
        FitWeights::Linear(w) => w.clone(),
        FitWeights::Multilinear { .. } => panic!("an LM fit returns LM weights"),
    }
}

/// (d) Known pose, no prior: the full LM instance at random weights is fitted back to 1e-3 mm
/// and its weights to 1e-3 σ; the coordinates are `w / √λ`.
#[test]
fn linear_known_pose_instance_is_fitted_back_exactly() {
    let (model, skin, skull) = fixture(71);
    let lm = model.linear.as_ref().unwrap();
    let mut rng = Rng::new(72);
    let spread: Vec<f64> = lm.variances.iter().map(|v| v.sqrt()).collect();
    let w = draw(&vec![0.0; lm.modes()], &spread, 1.0, &mut rng);
    let truth = points(&lm.evaluate(&w));
    let n_skin = skin.vertex_count();
    let mut faces = skin.faces.clone();
    faces.extend(skull.faces.iter().map(|f| f.map(|v| v + n_skin as u32)));
    let scan = TriMesh::new(truth.clone(), faces);
    let options = FitOptions {
        part: ModelPart::Both,
        initial: InitialAlignment::Given(Similarity::identity()),
        pose: PoseUpdate::Fixed,
        regularization: 0.0,
        max_iterations: 300,
        relative_tolerance: 1e-12,
        step_tolerance_mm: 0.0,
        ..Default::default()
    };
    let fit = fit_linear(&model, &scan, &options, &mut |_| {}).unwrap();
    let error = max_distance(&fit.model_positions, &truth);
    assert!(error <= 1e-3, "max vertex error {error} mm");
    let fitted = linear_weights(&fit);
    for k in 0..w.len() {
        assert!(
            (fitted[k] - w[k]).abs() <= 1e-3 * spread[k],
            "mode {k}: {} vs {}",
            fitted[k],
            w[k]
        );
    }
    let FitWeights::Linear(c) = &fit.coordinates else {
        panic!("LM coordinates");
    };
    assert!((c[0] - fitted[0] / spread[0]).abs() < 1e-12);
}

/// (d) LM from a skin scan at a random pose: each step lowers `E` for its fixed pairs, the skin
/// fits closely, and the scan in metres gives the same weights.
#[test]
fn linear_skin_fit_decreases_the_energy_and_is_unit_free() {
    let (model, skin, _) = fixture(81);
    let lm = model.linear.as_ref().unwrap();
    let mut rng = Rng::new(82);
    let spread: Vec<f64> = lm.variances.iter().map(|v| v.sqrt()).collect();
    let w = draw(&vec![0.0; lm.modes()], &spread, 1.0, &mut rng);
    let truth = points(&lm.evaluate(&w));
    let n_skin = skin.vertex_count();
    let pose = random_pose(&mut rng, 0.8);
    let scan = TriMesh::new(
        truth[..n_skin].iter().map(|&p| pose.apply(p)).collect(),
        skin.faces.clone(),
    );
    let mean = points(&lm.mean);
    let options = FitOptions {
        initial: landmarks(&mean[..n_skin], &scan),
        regularization: 1e-6,
        max_iterations: 60,
        relative_tolerance: 1e-10,
        step_tolerance_mm: 0.0,
        joint: JointStep::GaussNewton,
        point_to_plane: None,
        ..Default::default()
    };
    let mut states = Vec::new();
    let fit = fit_linear(&model, &scan, &options, &mut |s| states.push(s.clone())).unwrap();
    for state in &states {
        let kinds: Vec<Step> = state.steps.iter().map(|s| s.step).collect();
        assert_eq!(
            kinds,
            [
                Step::Correspondences,
                Step::Similarity,
                Step::Weights,
                Step::Joint
            ]
        );
        for pair in state.steps.windows(2) {
            assert!(
                pair[1].energy <= pair[0].energy + 1e-9 * pair[0].energy.max(1.0),
                "iteration {}: {:?} raised E",
                state.iteration,
                pair[1].step
            );
        }
    }
    let skin_rms = surface_rms(&fit.skin, &scan.positions) / pose.scale;
    assert!(skin_rms < 0.05, "skin RMS {skin_rms} mm");

    let metres = scan.map_positions(|p| 0.001 * p);
    let options_m = FitOptions {
        initial: landmarks(&mean[..n_skin], &metres),
        ..options.clone()
    };
    let fit_m = fit_linear(&model, &metres, &options_m, &mut |_| {}).unwrap();
    let (a, b) = (linear_weights(&fit), linear_weights(&fit_m));
    for k in 0..a.len() {
        assert!((a[k] - b[k]).abs() < 1e-6 * spread[k], "mode {k}");
    }
}
