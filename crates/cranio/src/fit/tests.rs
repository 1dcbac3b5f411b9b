//! Tests of the MLM fit (§5.3) and the weight-change transfer (§6.3) on small trained synthetic
//! models (real HOSVD of a generated data tensor), fixed seeds.

use super::synthetic::{synthetic_model, SyntheticModelOptions};
use super::*;
use crate::model::CranioModel;
use crate::registration::Directions;
use crate::rng::Rng;
use crate::shapes::icosphere;
use glam::{DMat3, DVec3};

/// An asymmetric head-like pair (squashed spheres with a "nose"), skull inside skin.
pub(crate) fn base_meshes() -> (TriMesh, TriMesh) {
    let shape = |p: DVec3, radius: f64| {
        let q = DVec3::new(0.8 * p.x, 1.1 * p.y + 0.002 * p.y * p.y, p.z);
        let nose = DVec3::new(0.0, 0.0, 0.25 * radius)
            * (-(p - DVec3::new(0.0, -10.0, radius)).length_squared() / (2.0 * 400.0)).exp();
        q + nose
    };
    let skin = icosphere(DVec3::ZERO, 90.0, 3).map_positions(|p| shape(p, 90.0));
    let skull = icosphere(DVec3::ZERO, 75.0, 3).map_positions(|p| shape(p, 75.0));
    (skin, skull)
}

pub(crate) fn fixture(seed: u64) -> (CranioModel, TriMesh, TriMesh) {
    let (skin, skull) = base_meshes();
    let model = synthetic_model(
        &skin,
        &skull,
        &SyntheticModelOptions {
            seed,
            ..Default::default()
        },
    )
    .unwrap();
    (model, skin, skull)
}

/// The MLM at a prior draw (seed `seed`): all its positions (model frame), and a noise-free
/// skin-only scan of it (the template's faces) at a random pose of about `scale`, with the pose.
fn skin_instance_scan(
    model: &CranioModel,
    skin: &TriMesh,
    seed: u64,
    scale: f64,
) -> (Vec<DVec3>, TriMesh, Similarity) {
    let mlm = &model.multilinear;
    let mut rng = Rng::new(seed);
    let w_s = draw(&mlm.w_mean_skull, &mlm.w_sd_skull, 1.0, &mut rng);
    let w_f = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, 1.0, &mut rng);
    let truth = points(&mlm.evaluate(&w_s, &w_f));
    let pose = random_pose(&mut rng, scale);
    let scan = TriMesh::new(
        truth[..skin.vertex_count()]
            .iter()
            .map(|&p| pose.apply(p))
            .collect(),
        skin.faces.clone(),
    );
    (truth, scan, pose)
}

/// Prior draw `w̄ + scale σ ⊙ z` (fixed columns stay at `w̄`).
pub(crate) fn draw(mean: &[f64], spread: &[f64], scale: f64, rng: &mut Rng) -> Vec<f64> {
    mean.iter()
        .zip(spread)
        .map(|(m, s)| m + scale * s * rng.normal())
        .collect()
}

pub(crate) fn points(x: &[f32]) -> Vec<DVec3> {
    x.chunks_exact(3)
        .map(|c| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
        .collect()
}

pub(crate) fn rms(a: &[DVec3], b: &[DVec3]) -> f64 {
    assert_eq!(a.len(), b.len());
    (a.iter()
        .zip(b)
        .map(|(p, q)| p.distance_squared(*q))
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

/// RMS distance of `points` to the surface `mesh`.
pub(crate) fn surface_rms(mesh: &TriMesh, points: &[DVec3]) -> f64 {
    let d = crate::eval::surface_distances(mesh, points);
    (d.iter().map(|d| d * d).sum::<f64>() / d.len() as f64).sqrt()
}

pub(crate) fn max_distance(a: &[DVec3], b: &[DVec3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| p.distance(*q))
        .fold(0.0, f64::max)
}

pub(crate) fn random_pose(rng: &mut Rng, scale: f64) -> Similarity {
    Similarity {
        scale,
        rotation: DMat3::from_quat(rng.rotation()),
        translation: DVec3::new(rng.range(-50.0, 50.0), rng.range(-50.0, 50.0), 20.0),
    }
}

fn multilinear_weights(fit: &Fit) -> (Vec<f64>, Vec<f64>) {
    match &fit.weights {
        FitWeights::Multilinear { skull, fstt } => (skull.clone(), fstt.clone()),
        FitWeights::Linear(_) => panic!("an MLM fit returns MLM weights"),
    }
}

fn outer(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter()
        .flat_map(|x| b.iter().map(move |y| x * y))
        .collect()
}

/// Landmarks: template vertices at the mean shape, and the same vertices in the scan.
pub(crate) fn landmarks(mean_skin: &[DVec3], scan: &TriMesh) -> InitialAlignment {
    let ids = [0usize, 40, 97, 200, 333, 480, 601];
    InitialAlignment::Landmarks {
        template: ids.iter().map(|&i| mean_skin[i]).collect(),
        target: ids.iter().map(|&i| scan.positions[i]).collect(),
    }
}

/// (a) Known pose, no prior: the full skin + skull instance at random weights is fitted back to
/// ≤ 1e-3 mm, and `w_skull ⊗ w_fstt` (weights are defined up to `(α w_s, w_f / α)`) to 1e-3.
#[test]
fn known_pose_full_instance_is_fitted_back_exactly() {
    let (model, skin, skull) = fixture(11);
    let mlm = &model.multilinear;
    let mut rng = Rng::new(12);
    let w_s = draw(&mlm.w_mean_skull, &mlm.w_sd_skull, 1.0, &mut rng);
    let w_f = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, 1.0, &mut rng);
    let truth = points(&mlm.evaluate(&w_s, &w_f));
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
    let fit = fit_multilinear(&model, &scan, &options, &mut |_| {}).unwrap();
    let error = max_distance(&fit.model_positions, &truth);
    assert!(
        error <= 1e-3,
        "max vertex error {error} mm after {} it",
        fit.iterations
    );
    let (fs, ff) = multilinear_weights(&fit);
    let difference = outer(&fs, &ff)
        .iter()
        .zip(outer(&w_s, &w_f))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(difference <= 1e-3, "outer product differs by {difference}");
    assert!(fit.rms_mm < 1e-3);
    assert_eq!(fit.skin.vertex_count(), n_skin);
    assert_eq!(fit.skull.vertex_count(), skull.vertex_count());
}

/// (b) A noise-free skin-only scan at a random pose and scale (landmark start): the skin fits
/// to ≤ 0.05 mm RMS and the estimated skull is within 0.5 mm RMS of the generating skull; the
/// same scan in metres gives the same weights; a point-cloud copy gives the same skull.
#[test]
fn skin_scan_at_random_pose_estimates_the_skull() {
    let (model, skin, _) = fixture(21);
    let mlm = &model.multilinear;
    let (truth, scan, pose) = skin_instance_scan(&model, &skin, 22, 1.3);
    let n_skin = skin.vertex_count();
    let mean = points(&mlm.mean);
    let options = FitOptions {
        initial: landmarks(&mean[..n_skin], &scan),
        regularization: 1e-6,
        max_iterations: 250,
        relative_tolerance: 1e-10,
        step_tolerance_mm: 0.0,
        ..Default::default()
    };
    let fit = fit_multilinear(&model, &scan, &options, &mut |_| {}).unwrap();
    let skin_rms = surface_rms(&fit.skin, &scan.positions) / pose.scale;
    let truth_skull: Vec<DVec3> = truth[n_skin..].iter().map(|&p| pose.apply(p)).collect();
    let skull_rms = rms(&fit.skull.positions, &truth_skull) / pose.scale;
    assert!(skin_rms <= 0.05, "skin RMS {skin_rms} mm");
    assert!(skull_rms <= 0.5, "skull RMS {skull_rms} mm");
    assert!((fit.scan_from_model.scale / pose.scale - 1.0).abs() < 1e-3);

    let metres = scan.map_positions(|p| 0.001 * p);
    let options_m = FitOptions {
        initial: landmarks(&mean[..n_skin], &metres),
        ..options.clone()
    };
    let fit_m = fit_multilinear(&model, &metres, &options_m, &mut |_| {}).unwrap();
    let (a, b) = (multilinear_weights(&fit), multilinear_weights(&fit_m));
    let difference = outer(&a.0, &a.1)
        .iter()
        .zip(outer(&b.0, &b.1))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        difference < 1e-6,
        "metres change the weights by {difference}"
    );
    assert!((fit_m.scan_from_model.scale / fit.scan_from_model.scale - 1e-3).abs() < 1e-9);

    let cloud = TriMesh::point_cloud(scan.positions.clone());
    let fit_c = fit_multilinear(&model, &cloud, &options, &mut |_| {}).unwrap();
    let cloud_skull = rms(&fit_c.skull.positions, &truth_skull) / pose.scale;
    let cloud_skin = surface_rms(&fit_c.skin, &scan.positions) / pose.scale;
    assert!(cloud_skin <= 0.1, "point cloud: skin RMS {cloud_skin} mm");
    assert!(
        cloud_skull <= 2.0,
        "point cloud: skull RMS {cloud_skull} mm"
    );
}

/// A guided start ([`InitialAlignment::Guided`]: a deformed template in the scan's frame) gives
/// the fit its pose only: the model's mean skin placed by a pose fits the scan as the same
/// pose given directly does, and a start of the wrong length is an error naming the counts.
#[test]
fn a_guided_start_fits_as_its_pose() {
    let (model, skin, _) = fixture(35);
    let (_, scan, pose) = skin_instance_scan(&model, &skin, 36, 1.0);
    let mlm = &model.multilinear;
    let mean = points(&mlm.evaluate(&mlm.w_mean_skull, &mlm.w_mean_fstt));
    let start: Vec<DVec3> = mean[..skin.vertex_count()]
        .iter()
        .map(|&p| pose.apply(p))
        .collect();
    let fit_from = |initial: InitialAlignment| {
        let options = FitOptions {
            initial,
            ..Default::default()
        };
        fit_multilinear(&model, &scan, &options, &mut |_| {})
    };
    let given = fit_from(InitialAlignment::Given(pose)).unwrap();
    let guided = fit_from(InitialAlignment::Guided(start.clone())).unwrap();
    let worst = (given.model_positions.iter().zip(&guided.model_positions))
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f64::max);
    // The mean skin is not the model's mean term exactly, so the start's pose differs a
    // little and the two fits stop a little apart (within the fit's tolerance).
    assert!(worst < 0.05, "the fits differ by up to {worst} mm");
    assert!((guided.rms_mm - given.rms_mm).abs() <= 0.01 * given.rms_mm + 1e-6);
    let short = fit_from(InitialAlignment::Guided(start[1..].to_vec()));
    assert!(
        matches!(&short, Err(FitError::Alignment(why)) if why.contains("vertices")),
        "{:?}",
        short.err()
    );
}

/// (c) For the fixed pairs of an iteration, each step (similarity, w_skull, w_fstt) does not
/// increase `E` (prior on, skin scan with an offset start and noise).
#[test]
fn each_block_step_does_not_increase_the_energy() {
    let (model, skin, _) = fixture(31);
    let mlm = &model.multilinear;
    let mut rng = Rng::new(32);
    let w_s = draw(&mlm.w_mean_skull, &mlm.w_sd_skull, 1.5, &mut rng);
    let w_f = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, 1.5, &mut rng);
    let truth = points(&mlm.evaluate(&w_s, &w_f));
    let n_skin = skin.vertex_count();
    let scan = TriMesh::new(
        truth[..n_skin]
            .iter()
            .map(|&p| p + 0.2 * rng.normal_vec3())
            .collect(),
        skin.faces.clone(),
    );
    let start = Similarity {
        scale: 1.03,
        rotation: DMat3::from_rotation_y(0.05),
        translation: DVec3::new(2.0, -1.0, 1.5),
    };
    let mut finals = Vec::new();
    for (joint, expected) in [
        (
            JointStep::GaussNewton,
            vec![
                Step::Correspondences,
                Step::Similarity,
                Step::SkullWeights,
                Step::FsttWeights,
                Step::Joint,
            ],
        ),
        (
            JointStep::Off,
            vec![
                Step::Correspondences,
                Step::Similarity,
                Step::SkullWeights,
                Step::FsttWeights,
            ],
        ),
        (
            JointStep::Only,
            vec![Step::Correspondences, Step::Similarity, Step::Joint],
        ),
    ] {
        let mut states = Vec::new();
        let options = FitOptions {
            initial: InitialAlignment::Given(start),
            max_iterations: 8,
            relative_tolerance: 0.0,
            joint,
            point_to_plane: None,
            ..Default::default()
        };
        let fit =
            fit_multilinear(&model, &scan, &options, &mut |s| states.push(s.clone())).unwrap();
        assert_eq!(states.len(), fit.iterations);
        assert!(states.len() >= 3);
        for state in &states {
            let kinds: Vec<Step> = state.steps.iter().map(|s| s.step).collect();
            assert_eq!(kinds, expected, "{joint:?}");
            for pair in state.steps.windows(2) {
                let tolerance = 1e-9 * pair[0].energy.max(1.0);
                assert!(
                    pair[1].energy <= pair[0].energy + tolerance,
                    "{joint:?} iteration {}: {:?} raised E {} → {}",
                    state.iteration,
                    pair[1].step,
                    pair[0].energy,
                    pair[1].energy
                );
            }
            assert_eq!(state.energy, state.steps.last().unwrap().energy);
        }
        assert!(fit.energies.last().unwrap() < &states[0].steps[0].energy);
        finals.push(*fit.energies.last().unwrap());
    }
    // The joint step alone reaches what the block steps plus the joint step reach.
    assert!(
        finals[2] <= finals[0] * (1.0 + 1e-3),
        "final E: blocks + joint {}, joint only {}",
        finals[0],
        finals[2]
    );

    // Point-to-plane pairs (the default): no Umeyama step, the joint step lowers their energy;
    // once converged, one point-to-point iteration (with its similarity step) ends the fit, at
    // no higher a point-to-point energy than the point-to-point iterations alone reach.
    let mut states = Vec::new();
    let options = FitOptions {
        initial: InitialAlignment::Given(start),
        max_iterations: 60,
        relative_tolerance: 1e-3,
        ..Default::default()
    };
    let fit = fit_multilinear(&model, &scan, &options, &mut |s| states.push(s.clone())).unwrap();
    let last = states.last().unwrap();
    let energies: Vec<f64> = states.iter().map(|s| s.energy).collect();
    assert!(!last.is_point_to_plane, "no convergence: {energies:?}");
    assert!(states[..states.len() - 1]
        .iter()
        .all(|s| s.is_point_to_plane));
    for state in &states {
        let kinds: Vec<Step> = state.steps.iter().map(|s| s.step).collect();
        let expected = if state.is_point_to_plane {
            vec![Step::Correspondences, Step::Joint]
        } else {
            vec![Step::Correspondences, Step::Similarity, Step::Joint]
        };
        assert_eq!(kinds, expected);
        for pair in state.steps.windows(2) {
            assert!(pair[1].energy <= pair[0].energy + 1e-9 * pair[0].energy.max(1.0));
        }
    }
    let point_to_plane = *fit.energies.last().unwrap();
    assert!(
        point_to_plane <= finals[2] * (1.0 + 1e-3),
        "point to point E after point to plane {point_to_plane}, point to point alone {} ({} \
         iterations)",
        finals[2],
        states.len()
    );
}

/// The model of seed 23 and a noise-free skin scan of an instance (seed 24, scale 0.8): the
/// model, the scan, its pose, the skin vertex count, the model's mean positions and the
/// generating skull in the scan's frame.
fn instance_problem() -> (
    CranioModel,
    TriMesh,
    Similarity,
    usize,
    Vec<DVec3>,
    Vec<DVec3>,
) {
    let (model, skin, _) = fixture(23);
    let (truth, scan, pose) = skin_instance_scan(&model, &skin, 24, 0.8);
    let n_skin = skin.vertex_count();
    let mean = points(&model.multilinear.mean);
    let truth_skull: Vec<DVec3> = truth[n_skin..].iter().map(|&p| pose.apply(p)).collect();
    (model, scan, pose, n_skin, mean, truth_skull)
}

/// The coarse stage (a vertex-clustered model first) reaches the same fit as the
/// full-resolution loop alone: a noise-free skin instance at a random pose gives the same
/// skull and the same energy.
#[test]
fn coarse_stage_reaches_the_full_resolution_fit() {
    let (model, scan, pose, n_skin, mean, truth_skull) = instance_problem();
    let mut results = Vec::new();
    for coarse in [
        None,
        Some(CoarseStage {
            vertices: 150,
            min_part_vertices: 0,
            scan_points: 400,
            ..Default::default()
        }),
    ] {
        let mut coarse_states = 0;
        let options = FitOptions {
            initial: landmarks(&mean[..n_skin], &scan),
            regularization: 1e-6,
            max_iterations: 100,
            relative_tolerance: 1e-8,
            step_tolerance_mm: 0.0,
            coarse,
            ..Default::default()
        };
        let fit = fit_multilinear(&model, &scan, &options, &mut |s| {
            coarse_states += usize::from(s.is_coarse)
        })
        .unwrap();
        assert_eq!(coarse_states, fit.coarse_iterations);
        assert_eq!(fit.coarse_iterations > 0, coarse.is_some());
        let skin_rms = surface_rms(&fit.skin, &scan.positions) / pose.scale;
        let skull_rms = rms(&fit.skull.positions, &truth_skull) / pose.scale;
        assert!(skin_rms <= 0.05, "{coarse:?}: skin RMS {skin_rms} mm");
        assert!(skull_rms <= 0.5, "{coarse:?}: skull RMS {skull_rms} mm");
        results.push((fit.rms_mm, skull_rms));
    }
    let ((rms_full, skull_full), (rms_coarse, skull_coarse)) = (results[0], results[1]);
    assert!(
        (rms_coarse - rms_full).abs() <= 0.01 + 0.05 * rms_full,
        "pair RMS: full only {rms_full}, with coarse stage {rms_coarse}"
    );
    assert!((skull_coarse - skull_full).abs() <= 0.05);
}

/// The step tolerance ([`FitOptions::step_tolerance_mm`]) ends the fit when an iteration moved
/// the skin by less than it, near where the energy test alone ends it, in fewer iterations; the
/// tangential weight μ = 0.01 converges in a fraction of μ = 0.1's iterations, to a lower energy.
#[test]
fn step_tolerance_ends_the_fit_where_the_energy_test_does() {
    let (model, scan, pose, n_skin, mean, truth_skull) = instance_problem();
    let run = |step_tolerance_mm: f64, mu: f64| {
        let options = FitOptions {
            initial: landmarks(&mean[..n_skin], &scan),
            regularization: 0.01,
            max_iterations: 100,
            step_tolerance_mm,
            point_to_plane: Some(mu),
            coarse: None,
            ..Default::default()
        };
        let mut steps = Vec::new();
        let fit = fit_multilinear(&model, &scan, &options, &mut |s| steps.push(s.step_mm)).unwrap();
        let skull_rms = rms(&fit.skull.positions, &truth_skull) / pose.scale;
        (steps, *fit.energies.last().unwrap(), skull_rms)
    };
    let (energy_only, e_energy, skull_energy) = run(0.0, DEFAULT_TANGENTIAL_WEIGHT);
    let (stepped, e_stepped, skull_stepped) = run(0.05, DEFAULT_TANGENTIAL_WEIGHT);
    let (crawl, e_crawl, _) = run(0.0, 0.1);
    // The last point-to-plane iteration of the stepped fit moved less than the tolerance (the
    // one after it is the final point-to-point iteration); the ones before did not.
    let n = stepped.len();
    assert!(n >= 2 && stepped[n - 2] <= 0.05, "{stepped:?}");
    assert!(stepped[..n - 2].iter().all(|&s| s > 0.05), "{stepped:?}");
    assert!(
        n < energy_only.len(),
        "{n} vs {} iterations",
        energy_only.len()
    );
    assert!(e_stepped <= 1.02 * e_energy, "E {e_stepped} vs {e_energy}");
    assert!(
        (skull_stepped - skull_energy).abs() <= 0.05,
        "skull RMS {skull_stepped} vs {skull_energy} mm"
    );
    assert!(
        2 * energy_only.len() < crawl.len() && e_energy < e_crawl,
        "μ = 0.01: {} iterations, E {e_energy}; μ = 0.1: {} iterations, E {e_crawl}",
        energy_only.len(),
        crawl.len()
    );
}

/// Masks: excluded vertices take no part in the pairs — a fit to a scan that is wrong only on a
/// masked region recovers the skull; without the mask the wrong region drags it away.
#[test]
fn masked_region_is_ignored() {
    let (mut model, skin, _) = fixture(41);
    let mlm = &model.multilinear;
    let mut rng = Rng::new(42);
    let w_s = draw(&mlm.w_mean_skull, &mlm.w_sd_skull, 1.0, &mut rng);
    let w_f = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, 1.0, &mut rng);
    let truth = points(&mlm.evaluate(&w_s, &w_f));
    let n_skin = skin.vertex_count();
    // "Hair": the top of the head, pushed out by 8 mm in the scan.
    let hair: Vec<u32> = (0..n_skin as u32)
        .filter(|&v| skin.positions[v as usize].y > 60.0)
        .collect();
    assert!(hair.len() > 20);
    let normals = TriMesh::new(truth[..n_skin].to_vec(), skin.faces.clone()).vertex_normals();
    let mut positions = truth[..n_skin].to_vec();
    for &v in &hair {
        positions[v as usize] += 8.0 * normals[v as usize];
    }
    let scan = TriMesh::new(positions, skin.faces.clone());
    model.masks.insert("skin_hair".into(), hair);
    let options = FitOptions {
        initial: InitialAlignment::Given(Similarity::identity()),
        regularization: 1e-6,
        max_iterations: 60,
        relative_tolerance: 1e-10,
        step_tolerance_mm: 0.0,
        correspondences: CorrespondenceOptions {
            directions: Directions::TemplateToTarget,
            keep_fraction: 1.0,
            ..FitOptions::default().correspondences
        },
        ..Default::default()
    };
    let fit = fit_multilinear(&model, &scan, &options, &mut |_| {}).unwrap();
    let masked = rms(&fit.skull.positions, &truth[n_skin..]);
    let unmasked_options = FitOptions {
        masks: Some(Vec::new()),
        ..options.clone()
    };
    let fit_u = fit_multilinear(&model, &scan, &unmasked_options, &mut |_| {}).unwrap();
    let unmasked = rms(&fit_u.skull.positions, &truth[n_skin..]);
    assert!(masked < 0.6, "masked fit: skull RMS {masked} mm");
    assert!(
        unmasked > 4.0 * masked,
        "unmasked {unmasked} vs masked {masked}"
    );
}

/// (e) On the model's own skin, the transfer is the model displacement `X(w_s, w̃_f) − X(w_s,
/// w_f)` (in the scan frame); on a re-meshed copy (subdivided, different vertex set) it matches
/// the displacement field interpolated at the new vertices approximately.
#[test]
fn weight_change_transfer_matches_the_model_displacement() {
    let (model, skin, _) = fixture(51);
    let mlm = &model.multilinear;
    let mut rng = Rng::new(52);
    let w_s = draw(&mlm.w_mean_skull, &mlm.w_sd_skull, 1.0, &mut rng);
    let w_f = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, 1.0, &mut rng);
    let w_new = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, 1.5, &mut rng);
    let n_skin = skin.vertex_count();
    let before = points(&mlm.evaluate(&w_s, &w_f));
    let after = points(&mlm.evaluate(&w_s, &w_new));
    let pose = random_pose(&mut rng, 0.001);
    let face = TriMesh::new(
        before[..n_skin].iter().map(|&p| pose.apply(p)).collect(),
        skin.faces.clone(),
    );
    let moved = transfer_weight_change(&model, &w_s, &w_f, &w_new, &pose, &face).unwrap();
    let expected: Vec<DVec3> = after[..n_skin].iter().map(|&p| pose.apply(p)).collect();
    let error = max_distance(&moved.positions, &expected) / pose.scale;
    assert!(error < 1e-3, "own mesh: {error} mm");
    assert_eq!(moved.faces, face.faces);
    let largest = max_distance(&before[..n_skin], &after[..n_skin]);
    assert!(
        largest > 0.5,
        "the weight change moves the skin ({largest} mm)"
    );

    // Re-meshed copy: one midpoint subdivision (new vertices on the edges, off the vertices).
    let mut positions = face.positions.clone();
    let mut expected = expected;
    let mut faces = Vec::new();
    let mut midpoint = std::collections::HashMap::new();
    for f in &face.faces {
        let mut m = [0u32; 3];
        for k in 0..3 {
            let (a, b) = (f[k].min(f[(k + 1) % 3]), f[k].max(f[(k + 1) % 3]));
            m[k] = *midpoint.entry((a, b)).or_insert_with(|| {
                positions.push(0.5 * (positions[a as usize] + positions[b as usize]));
                expected.push(0.5 * (expected[a as usize] + expected[b as usize]));
                positions.len() as u32 - 1
            });
        }
        faces.push([f[0], m[0], m[2]]);
        faces.push([f[1], m[1], m[0]]);
        faces.push([f[2], m[2], m[1]]);
        faces.push(m);
    }
    let remeshed = TriMesh::new(positions, faces);
    let moved = transfer_weight_change(&model, &w_s, &w_f, &w_new, &pose, &remeshed).unwrap();
    let error = rms(&moved.positions, &expected) / pose.scale;
    assert!(
        error < 0.05 * largest,
        "re-meshed: RMS {error} mm of {largest} mm"
    );
}

/// (f) Bad input is an error, not a panic.
#[test]
fn bad_input_is_an_error() {
    let (model, skin, _) = fixture(61);
    let options = FitOptions {
        initial: InitialAlignment::Given(Similarity::identity()),
        ..Default::default()
    };
    let empty = TriMesh::new(Vec::new(), Vec::new());
    assert!(matches!(
        fit_multilinear(&model, &empty, &options, &mut |_| {}),
        Err(FitError::EmptyScan)
    ));
    assert!(matches!(
        fit_linear(&model, &empty, &options, &mut |_| {}),
        Err(FitError::EmptyScan)
    ));
    let mut nan = skin.clone();
    nan.positions[7].y = f64::NAN;
    assert!(matches!(
        fit_multilinear(&model, &nan, &options, &mut |_| {}),
        Err(FitError::NonFiniteScan(7))
    ));
    let mut bad_mask = model.clone();
    bad_mask
        .masks
        .insert("skin_ears".into(), vec![skin.vertex_count() as u32 + 5]);
    assert!(matches!(
        fit_multilinear(&bad_mask, &skin, &options, &mut |_| {}),
        Err(FitError::BadModel(_))
    ));
    let mut bad_core = model.clone();
    bad_core.multilinear.core.pop();
    assert!(matches!(
        fit_multilinear(&bad_core, &skin, &options, &mut |_| {}),
        Err(FitError::BadModel(_))
    ));
    let mut no_linear = model.clone();
    no_linear.linear = None;
    assert!(matches!(
        fit_linear(&no_linear, &skin, &options, &mut |_| {}),
        Err(FitError::NoLinearModel)
    ));
    // A far-away scan: no pair survives → an error.
    let far = skin.map_positions(|p| p + DVec3::splat(1e4));
    let strict = FitOptions {
        correspondences: CorrespondenceOptions {
            max_distance: 10.0,
            ..options.correspondences
        },
        ..options.clone()
    };
    assert!(matches!(
        fit_multilinear(&model, &far, &strict, &mut |_| {}),
        Err(FitError::NoCorrespondences { .. })
    ));
    let mlm = &model.multilinear;
    let mut nan_face = skin.clone();
    nan_face.positions[0].x = f64::INFINITY;
    assert!(matches!(
        transfer_weight_change(
            &model,
            &mlm.w_mean_skull,
            &mlm.w_mean_fstt,
            &mlm.w_mean_fstt,
            &Similarity::identity(),
            &nan_face
        ),
        Err(FitError::NonFiniteScan(0))
    ));
}

/// A skull fit leaves `w_fstt` at its prior mean (the mean-FSTT face, §6.1) and still fits the
/// skull: the skull part of the model barely depends on `w_fstt`.
#[test]
fn skull_fit_keeps_the_mean_fstt_and_fits_the_skull() {
    let (model, skin, skull) = fixture(31);
    let mlm = &model.multilinear;
    let mut rng = Rng::new(32);
    let w_s = draw(&mlm.w_mean_skull, &mlm.w_sd_skull, 1.0, &mut rng);
    let truth = points(&mlm.evaluate(&w_s, &mlm.w_mean_fstt));
    let n_skin = skin.vertex_count();
    let scan = TriMesh::new(truth[n_skin..].to_vec(), skull.faces.clone());
    let options = FitOptions {
        part: ModelPart::Skull,
        initial: InitialAlignment::Given(Similarity::identity()),
        pose: PoseUpdate::Fixed,
        regularization: 0.0,
        max_iterations: 100,
        relative_tolerance: 1e-12,
        step_tolerance_mm: 0.0,
        ..Default::default()
    };
    let fit = fit_multilinear(&model, &scan, &options, &mut |_| {}).unwrap();
    let (_, ff) = multilinear_weights(&fit);
    assert_eq!(ff, mlm.w_mean_fstt, "w_fstt stays at the prior mean");
    let error = max_distance(&fit.model_positions[n_skin..], &truth[n_skin..]);
    assert!(error <= 1e-2, "skull max vertex error {error} mm");
}

/// A cancel flag set while the fit runs ends it after that iteration with `Cancelled`; an unset
/// flag changes nothing.
#[test]
fn a_cancelled_fit_stops_after_the_iteration_it_is_in() {
    let (model, scan, _, n_skin, mean, _) = instance_problem();
    let flag = super::CancelFlag::default();
    let options = FitOptions {
        initial: landmarks(&mean[..n_skin], &scan),
        coarse: None,
        cancel: Some(flag.clone()),
        ..Default::default()
    };
    let mut states = 0;
    let result = fit_multilinear(&model, &scan, &options, &mut |_| {
        states += 1;
        if states == 2 {
            flag.cancel();
        }
    });
    assert!(matches!(result, Err(FitError::Cancelled)), "{result:?}");
    assert_eq!(states, 2);
    let uncancelled = FitOptions {
        cancel: Some(super::CancelFlag::default()),
        ..options
    };
    let mut states = 0;
    let fit = fit_multilinear(&model, &scan, &uncancelled, &mut |_| states += 1).unwrap();
    assert!(states > 2 && fit.iterations > 2, "{states} states");
}
