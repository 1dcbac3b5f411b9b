//! Tests of the Laplace posterior (`posterior.rs`): the system is the exact Hessian of the energy,
//! the covariance its inverse's weight block scaled by `σ² / W`, the properties that follow
//! (more pairs or less noise shrink every σ_v), the robust noise scale, and the sampler.

use super::*;
use crate::fit::blocks::affine_rows;
use crate::fit::joint::similarity_step;
use crate::fit::tests::{draw, fixture};
use crate::fit::{fit_linear, fit_multilinear, FitOptions, FitWeights, ModelPart};
use crate::model::CranioModel;
use crate::registration::InitialAlignment;
use faer::linalg::solvers::Solve;

/// Pairs on the skin of `model` at weights `w`: every `stride`-th vertex forward and a
/// barycentric point of every `stride`-th triangle, targets the model points plus `noise` mm
/// along random directions, random weights in [0.5, 1.5].
fn skin_pairs(model: &CranioModel, w: &[Vec<f64>], stride: usize, noise: f64, seed: u64) -> Pairs {
    let mlm = &model.multilinear;
    let rows = 0..3 * mlm.n_skin;
    let x = affine_rows(
        &mlm.mean(rows.clone()),
        &mlm.jacobian(0, w, rows.clone()),
        &w[0],
    );
    let mut rng = Rng::new(seed);
    let mut pairs = Pairs {
        tangential: 1.0,
        ..Default::default()
    };
    for v in (0..mlm.n_skin).step_by(stride) {
        pairs.corners.push(([v as u32; 3], [1.0, 0.0, 0.0]));
    }
    for f in model.skin_faces.iter().step_by(stride) {
        let (s, t) = (rng.uniform(), rng.uniform());
        let (s, t) = if s + t > 1.0 {
            (1.0 - s, 1.0 - t)
        } else {
            (s, t)
        };
        pairs.corners.push((*f, [1.0 - s - t, s, t]));
    }
    let points = pairs.model_points(&x);
    for p in points {
        pairs.targets.push(p + noise * rng.normal_vec3());
        pairs.weights.push(rng.range(0.5, 1.5));
    }
    pairs
}

fn skin_priors(model: &CranioModel, lambda: f64) -> Vec<BlockPrior> {
    let mlm = &model.multilinear;
    (0..2)
        .map(|b| {
            let (mean, spread) = mlm.prior(b);
            BlockPrior::new(mean, spread, lambda, 1e-9)
        })
        .collect()
}

fn prior_draw(model: &CranioModel, seed: u64) -> Vec<Vec<f64>> {
    let mlm = &model.multilinear;
    let mut rng = Rng::new(seed);
    vec![
        draw(&mlm.w_mean_skull, &mlm.w_sd_skull, 1.0, &mut rng),
        draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, 1.0, &mut rng),
    ]
}

/// At a zero-residual optimum the Gauss–Newton `S` is half the exact Hessian of
/// `E(w, Γ) = Σ ω_i ‖x_i(w) − Γ y_i‖² / W + E_reg` (central finite differences of the energy in
/// the free weight columns and the seven pose parameters, Eq. 5 evaluated exactly), and the
/// covariance is `(σ² / W)` times the weight block of `(H / 2)⁻¹`.
#[test]
fn system_is_half_the_finite_difference_hessian() {
    let (model, _, _) = fixture(5);
    let mlm = &model.multilinear;
    let w0 = prior_draw(&model, 6);
    let pairs = skin_pairs(&model, &w0, 3, 0.0, 7);
    let priors = skin_priors(&model, 0.1);
    let rows = 0..3 * mlm.n_skin;
    let mean = mlm.mean(rows.clone());
    let jacobians = mlm.jacobians(&w0, rows.clone());
    let x0 = affine_rows(&mean, &jacobians[0], &w0[0]);
    let quadratic = VertexQuadratic::new(&pairs, mlm.n_skin);
    let input = AtOptimum {
        pairs: &pairs,
        quadratic: &quadratic,
        x: &x0,
        jacobians: &jacobians,
        priors: &priors,
        has_pose: true,
    };
    let (system, columns) = half_hessian(&input);
    let n_w = columns.len();
    let n = n_w + 7;
    assert_eq!(system.nrows(), n);
    let total: f64 = pairs.weights.iter().sum();
    let center = pairs.target_centroid();
    let energy = |theta: &[f64]| -> f64 {
        let mut w = w0.clone();
        for (i, &(b, k)) in columns.iter().enumerate() {
            w[b][k] += theta[i];
        }
        let x = affine_rows(&mean, &mlm.jacobian(0, &w, rows.clone()), &w[0]);
        let gamma = similarity_step(center, &theta[n_w..], 1.0);
        pairs.fit_energy_moved(&x, Some(&gamma))
            + priors.iter().zip(&w).map(|(p, w)| p.energy(w)).sum::<f64>()
    };
    let h = 1e-4;
    let mut hessian = Mat::<f64>::zeros(n, n);
    let mut largest = 0.0f64;
    for i in 0..n {
        for j in 0..n {
            let at = |si: f64, sj: f64| {
                let mut theta = vec![0.0; n];
                theta[i] += si * h;
                theta[j] += sj * h;
                energy(&theta)
            };
            hessian[(i, j)] =
                (at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0)) / (4.0 * h * h);
            largest = largest.max(hessian[(i, j)].abs());
        }
    }
    for i in 0..n {
        for j in 0..n {
            let (exact, gauss_newton) = (hessian[(i, j)], 2.0 * system[(i, j)]);
            assert!(
                (exact - gauss_newton).abs() <= 1e-5 * largest,
                "H[{i}][{j}]: finite differences {exact}, 2 S {gauss_newton} (max {largest})"
            );
        }
    }
    let sigma = 0.7;
    let (covariance, _) = weight_covariance(&input, sigma).unwrap();
    let half = Mat::<f64>::from_fn(n, n, |i, j| 0.5 * hessian[(i, j)]);
    let inverse = half.partial_piv_lu().solve(Mat::<f64>::identity(n, n));
    let scale = sigma * sigma / total;
    for i in 0..n_w {
        for j in 0..n_w {
            let expected = scale * inverse[(i, j)];
            let got = covariance[i * n_w + j];
            let size = scale * inverse[(i, i)].abs().max(inverse[(j, j)].abs());
            assert!(
                (got - expected).abs() <= 1e-4 * size,
                "Σ[{i}][{j}] = {got}, inverse of the Hessian {expected}"
            );
        }
    }
}

/// Loewner order: more pairs (a superset, same `σ`) give a smaller `σ_v` at every vertex, and
/// `Σ ∝ σ²` exactly (σ_v scales with the noise).
#[test]
fn more_pairs_and_less_noise_shrink_every_sigma() {
    let (model, _, _) = fixture(8);
    let mlm = &model.multilinear;
    let w0 = prior_draw(&model, 9);
    let priors = skin_priors(&model, 0.1);
    let rows = 0..3 * mlm.n_skin;
    let jacobians = mlm.jacobians(&w0, rows.clone());
    let x0 = affine_rows(&mlm.mean(rows.clone()), &jacobians[0], &w0[0]);
    let all = skin_pairs(&model, &w0, 1, 0.0, 10);
    // Half the face: the pairs whose targets lie on the +x side.
    let mut half = Pairs {
        tangential: 1.0,
        ..Default::default()
    };
    for i in 0..all.len() {
        if all.targets[i].x > 0.0 {
            half.corners.push(all.corners[i]);
            half.targets.push(all.targets[i]);
            half.weights.push(all.weights[i]);
        }
    }
    assert!(half.len() > 10 && half.len() < all.len());
    let positions: Vec<DVec3> = mlm
        .evaluate(&w0[0], &w0[1])
        .chunks_exact(3)
        .map(|c| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
        .collect();
    let normals = model_normals(
        &positions,
        mlm.n_skin,
        &model.skin_faces,
        &model.skull_faces,
    );
    let sigmas = |pairs: &Pairs, noise: f64| {
        let quadratic = VertexQuadratic::new(pairs, mlm.n_skin);
        let (covariance, columns) = weight_covariance(
            &AtOptimum {
                pairs,
                quadratic: &quadratic,
                x: &x0,
                jacobians: &jacobians,
                priors: &priors,
                has_pose: true,
            },
            noise,
        )
        .unwrap();
        vertex_sigmas(mlm, &w0, &normals, &covariance, &columns)
    };
    let (full, partial) = (sigmas(&all, 1.0), sigmas(&half, 1.0));
    assert_eq!(full.len(), mlm.n_skin + mlm.n_skull);
    for (v, (f, p)) in full.iter().zip(&partial).enumerate() {
        assert!(
            *f <= p * (1.0 + 1e-9),
            "vertex {v}: all pairs {f}, half {p}"
        );
    }
    let skull_mean = |s: &[f64]| s[mlm.n_skin..].iter().sum::<f64>() / mlm.n_skull as f64;
    assert!(skull_mean(&full) < skull_mean(&partial));
    let noisier = sigmas(&all, 3.0);
    for (f, q) in full.iter().zip(&noisier) {
        assert!((q - 3.0 * f).abs() <= 1e-9 * q.max(1e-12), "{q} vs 3 · {f}");
    }
}

/// The robust scale recovers `σ` of residuals `N(0, σ²)` along the normals with 5 % gross
/// outliers (the RMS would not).
#[test]
fn robust_noise_scale_ignores_outliers() {
    let mut rng = Rng::new(13);
    let sigma = 0.8;
    let mut pairs = Pairs::default();
    let x = vec![0.0; 3];
    for i in 0..20_000 {
        pairs.corners.push(([0; 3], [1.0, 0.0, 0.0]));
        let d = if i % 20 == 0 {
            50.0
        } else {
            sigma * rng.normal()
        };
        pairs.targets.push(d * rng.unit_vec3());
        pairs.weights.push(1.0);
    }
    let estimate = robust_noise_sigma(&pairs, &x);
    assert!(
        (estimate / sigma - 1.0).abs() < 0.1,
        "σ {estimate} for {sigma}"
    );
}

/// Draws of [`Posterior::sample_weights`] have mean `ŵ` and covariance `Σ_w` (20 000 draws:
/// each entry within 5 standard errors).
#[test]
fn samples_have_the_predicted_covariance() {
    let covariance = vec![4.0, 1.2, -0.6, 1.2, 1.0, 0.3, -0.6, 0.3, 0.5];
    let posterior = Posterior {
        columns: vec![(0, 0), (0, 2), (1, 1)],
        covariance: covariance.clone(),
        noise_sigma_mm: 1.0,
        pairs: 0,
        is_fstt_prior: false,
        skin_sigma_mm: Vec::new(),
        skull_sigma_mm: Vec::new(),
        seconds: 0.0,
    };
    let weights = vec![vec![1.0, 2.0, 3.0], vec![-1.0, 0.5]];
    let count = 20_000;
    let draws = posterior.sample_weights(&weights, count, &mut Rng::new(14));
    let values: Vec<[f64; 3]> = draws
        .iter()
        .map(|w| {
            assert_eq!(w[0][1], 2.0);
            assert_eq!(w[1][0], -1.0);
            [w[0][0] - 1.0, w[0][2] - 3.0, w[1][1] - 0.5]
        })
        .collect();
    for i in 0..3 {
        let mean = values.iter().map(|v| v[i]).sum::<f64>() / count as f64;
        let bound = 5.0 * (covariance[4 * i] / count as f64).sqrt();
        assert!(mean.abs() <= bound, "mean {i}: {mean}");
        for j in 0..3 {
            let c = values.iter().map(|v| v[i] * v[j]).sum::<f64>() / count as f64;
            let expected = covariance[3 * i + j];
            let standard_error = ((covariance[4 * i] * covariance[4 * j] + expected * expected)
                / count as f64)
                .sqrt();
            assert!(
                (c - expected).abs() <= 5.0 * standard_error,
                "Σ[{i}][{j}]: {c} vs {expected}"
            );
        }
    }
}

/// Every fit kind returns a posterior with finite positive σ_v on both parts; for a face fit
/// the unobserved skull is less certain than the observed skin, a noisier scan gives larger
/// σ_v, and for a skull fit of the MLM the FSTT block is the prior.
#[test]
fn fits_return_the_posterior() {
    let (model, _, _) = fixture(15);
    let w = prior_draw(&model, 16);
    let mlm = &model.multilinear;
    let truth: Vec<DVec3> = mlm
        .evaluate(&w[0], &w[1])
        .chunks_exact(3)
        .take(mlm.n_skin)
        .map(|c| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
        .collect();
    // In the model frame: the identity start is the pose.
    let scan = crate::mesh::TriMesh::new(truth, model.skin_faces.clone());
    let mut rng = Rng::new(17);
    let noisy = |amount: f64, rng: &mut Rng| {
        let mut out = scan.clone();
        out.positions
            .iter_mut()
            .for_each(|p| *p += amount * rng.normal_vec3());
        out
    };
    let options = FitOptions {
        initial: InitialAlignment::Given(crate::procrustes::Similarity::identity()),
        posterior: true,
        ..Default::default()
    };
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let quiet = fit_multilinear(&model, &noisy(0.2, &mut rng), &options, &mut |_| {}).unwrap();
    let loud = fit_multilinear(&model, &noisy(1.0, &mut rng), &options, &mut |_| {}).unwrap();
    let (quiet, loud) = (quiet.posterior.unwrap(), loud.posterior.unwrap());
    for p in [&quiet, &loud] {
        assert!(p
            .skin_sigma_mm
            .iter()
            .chain(&p.skull_sigma_mm)
            .all(|s| s.is_finite() && *s >= 0.0));
        assert!(!p.is_fstt_prior);
    }
    assert!(
        loud.noise_sigma_mm > 2.0 * quiet.noise_sigma_mm,
        "σ {} vs {}",
        loud.noise_sigma_mm,
        quiet.noise_sigma_mm
    );
    assert!(mean(&loud.skull_sigma_mm) > mean(&quiet.skull_sigma_mm));
    assert!(mean(&quiet.skull_sigma_mm) > 0.0);

    let linear = fit_linear(&model, &noisy(0.5, &mut rng), &options, &mut |_| {}).unwrap();
    let p = linear.posterior.unwrap();
    assert!(matches!(linear.weights, FitWeights::Linear(_)));
    assert!(p.columns.iter().all(|&(b, _)| b == 0));
    assert!(mean(&p.skull_sigma_mm) > 0.0);

    let skull_scan =
        crate::mesh::TriMesh::new(quiet_skull_positions(&model), model.skull_faces.clone());
    let skull_options = FitOptions {
        part: ModelPart::Skull,
        ..options
    };
    let fit = fit_multilinear(&model, &skull_scan, &skull_options, &mut |_| {}).unwrap();
    let p = fit.posterior.unwrap();
    assert!(p.is_fstt_prior);
    assert!(p.columns.iter().any(|&(b, _)| b == 1));
    // The skin of a skull fit varies with the FSTT the skull does not determine.
    assert!(mean(&p.skin_sigma_mm) > mean(&p.skull_sigma_mm));
}

/// The skull of the MLM at a prior draw (model frame).
fn quiet_skull_positions(model: &CranioModel) -> Vec<DVec3> {
    let w = prior_draw(model, 18);
    let mlm = &model.multilinear;
    mlm.evaluate(&w[0], &w[1])
        .chunks_exact(3)
        .skip(mlm.n_skin)
        .map(|c| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
        .collect()
}
