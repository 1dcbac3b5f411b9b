//! Tests of the HOSVD, Eq. 5 and the parameter maps on generated tensors with fixed seeds.

use super::*;
use crate::rng::Rng;

/// Row-major full factorial ±2 design of `k` modes (`2^k × k`).
pub(crate) fn factorial_design(k: usize) -> Vec<f64> {
    (0..1usize << k)
        .flat_map(|row| (0..k).map(move |j| if row >> j & 1 == 1 { 2.0 } else { -2.0 }))
        .collect()
}

/// A training set `X_ab = X̄ + S c_a + F c_b + Q (c_a ⊗ c_b) + noise·ε` on a full factorial ±2
/// design (`2^k_skull × 2^k_fstt` samples).
pub(crate) fn bilinear_data(
    n_skin: usize,
    n_skull: usize,
    k_skull: usize,
    k_fstt: usize,
    noise: f64,
    seed: u64,
) -> DataTensor {
    let mut rng = Rng::new(seed);
    let d_vert = 3 * (n_skin + n_skull);
    let (d_skull, d_fstt) = (1 << k_skull, 1 << k_fstt);
    let mean: Vec<f32> = (0..d_vert).map(|_| rng.range(-80.0, 80.0) as f32).collect();
    let s: Vec<f64> = (0..d_vert * k_skull).map(|_| rng.normal()).collect();
    let f: Vec<f64> = (0..d_vert * k_fstt).map(|_| 0.5 * rng.normal()).collect();
    let q: Vec<f64> = (0..d_vert * k_skull * k_fstt)
        .map(|_| 0.1 * rng.normal())
        .collect();
    let c_skull = factorial_design(k_skull);
    let c_fstt = factorial_design(k_fstt);
    let mut samples = Vec::with_capacity(d_vert * d_skull * d_fstt);
    for a in 0..d_skull {
        let ca = &c_skull[a * k_skull..(a + 1) * k_skull];
        for b in 0..d_fstt {
            let cb = &c_fstt[b * k_fstt..(b + 1) * k_fstt];
            for v in 0..d_vert {
                let mut x = mean[v] as f64;
                for i in 0..k_skull {
                    x += s[v * k_skull + i] * ca[i];
                    for j in 0..k_fstt {
                        x += q[(v * k_skull + i) * k_fstt + j] * ca[i] * cb[j];
                    }
                }
                for j in 0..k_fstt {
                    x += f[v * k_fstt + j] * cb[j];
                }
                samples.push((x + noise * rng.normal()) as f32);
            }
        }
    }
    DataTensor {
        n_skin,
        n_skull,
        d_skull,
        d_fstt,
        mean,
        samples,
        c_skull,
        k_skull,
        c_fstt,
        k_fstt,
    }
}

fn row(u: &Mat<f64>, i: usize) -> Vec<f64> {
    (0..u.ncols()).map(|j| u[(i, j)]).collect()
}

/// (max, RMS) vertex distance between every sample and Eq. 5 at its rows of U.
fn direct_reconstruction_error(model: &MultilinearModel, data: &DataTensor) -> (f64, f64) {
    let (mut max, mut sum, mut count) = (0.0f64, 0.0f64, 0usize);
    for a in 0..data.d_skull {
        for b in 0..data.d_fstt {
            let x = model.evaluate(&row(&model.u_skull, a), &row(&model.u_fstt, b));
            let sample = data.sample(a, b);
            for (p, q) in x.chunks_exact(3).zip(sample.chunks_exact(3)) {
                let d2: f64 = p
                    .iter()
                    .zip(q)
                    .map(|(&p, &q)| (p as f64 - q as f64).powi(2))
                    .sum();
                max = max.max(d2.sqrt());
                sum += d2;
                count += 1;
            }
        }
    }
    (max, (sum / count as f64).sqrt())
}

#[test]
fn untruncated_model_reproduces_every_training_sample() {
    let data = bilinear_data(30, 20, 3, 2, 0.3, 1);
    let (model, report) =
        MultilinearModel::from_data_with_report(&data, &HosvdOptions::default()).unwrap();
    assert_eq!((model.r_skull, model.r_fstt), (8, 4));
    let (max, _) = direct_reconstruction_error(&model, &data);
    assert!(max <= 1e-3, "max error {max} mm");
    assert!(report.max_error_mm <= 1e-9, "{report:?}");
    assert_eq!(report.retained_energy_skull, 1.0);
}

#[test]
fn truncated_model_reports_its_reconstruction_error() {
    let data = bilinear_data(25, 15, 3, 2, 0.5, 2);
    let options = HosvdOptions {
        skull_energy: Some(0.95),
        max_fstt_rank: Some(2),
        ..Default::default()
    };
    let (model, report) = MultilinearModel::from_data_with_report(&data, &options).unwrap();
    assert!(model.r_skull < 8 && model.r_fstt == 2, "{report:?}");
    assert!(report.retained_energy_skull >= 0.95);
    let (max, rms) = direct_reconstruction_error(&model, &data);
    assert!(rms > 0.1, "truncation should lose something: {rms}");
    assert!(
        (max - report.max_error_mm).abs() <= 1e-3,
        "{max} vs {report:?}"
    );
    assert!(
        (rms - report.rms_error_mm).abs() <= 1e-3,
        "{rms} vs {report:?}"
    );
}

#[test]
fn gram_hosvd_equals_dense_svd_of_the_unfolding() {
    let mut data = bilinear_data(4, 3, 2, 2, 1.0, 3);
    // Different numbers of variants per mode.
    data.d_fstt = 3;
    data.k_fstt = 1;
    data.c_fstt = vec![-2.0, 0.0, 2.0];
    data.samples.truncate(data.d_vert() * data.d_skull * 3);
    let model = MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap();
    let (report_model, report) =
        MultilinearModel::from_data_with_report(&data, &HosvdOptions::default()).unwrap();
    assert_eq!(model, report_model);
    let (dv, ds, df) = (data.d_vert(), data.d_skull, data.d_fstt);
    let centred = |v: usize, a: usize, b: usize| data.sample(a, b)[v] as f64 - data.mean[v] as f64;
    let unfoldings = [
        (
            Mat::from_fn(ds, dv * df, |a, j| centred(j / df, a, j % df)),
            &model.u_skull,
            &report.eigenvalues_skull,
        ),
        (
            Mat::from_fn(df, dv * ds, |b, j| centred(j / ds, j % ds, b)),
            &model.u_fstt,
            &report.eigenvalues_fstt,
        ),
    ];
    for (t, u, eigenvalues) in unfoldings {
        let svd = t.thin_svd().unwrap();
        let s = svd.S().column_vector();
        for k in 0..t.nrows() {
            let scale = eigenvalues[0];
            assert!(
                (s[k] * s[k] - eigenvalues[k]).abs() <= 1e-9 * scale,
                "λ_{k}"
            );
            let dot: f64 = (0..t.nrows()).map(|i| svd.U()[(i, k)] * u[(i, k)]).sum();
            assert!(
                (dot.abs() - 1.0).abs() < 1e-8,
                "column {k}: |dot| = {}",
                dot.abs()
            );
        }
    }
}

#[test]
fn design_map_is_exact_on_a_factorial_design_and_mean_maps_to_zero() {
    let (k_skull, k_fstt) = (3, 2);
    let data = bilinear_data(20, 10, k_skull, k_fstt, 0.0, 4);
    let options = HosvdOptions {
        max_skull_rank: Some(k_skull + 1),
        max_fstt_rank: Some(k_fstt + 1),
        ..Default::default()
    };
    let model = MultilinearModel::from_data(&data, &options).unwrap();
    for a in 0..data.d_skull {
        let c = &data.c_skull[a * k_skull..(a + 1) * k_skull];
        let w = model.weights_skull(c).unwrap();
        for (x, y) in w.iter().zip(row(&model.u_skull, a)) {
            assert!((x - y).abs() < 1e-3, "skull variant {a}: {w:?}");
        }
        let back = model.coordinates_skull(&w);
        assert!(
            back.iter().zip(c).all(|(x, y)| (x - y).abs() < 1e-6),
            "{back:?}"
        );
    }
    for b in 0..data.d_fstt {
        let c = &data.c_fstt[b * k_fstt..(b + 1) * k_fstt];
        let w = model.weights_fstt(c).unwrap();
        assert!(w
            .iter()
            .zip(row(&model.u_fstt, b))
            .all(|(x, y)| (x - y).abs() < 1e-3));
    }
    // c = 0 is the mean weights, and Eq. 5 there is the mean/mean sample X̄.
    let (w0s, w0f) = (
        model.weights_skull(&[]).unwrap(),
        model.weights_fstt(&[]).unwrap(),
    );
    assert!(w0s
        .iter()
        .zip(&model.w_mean_skull)
        .all(|(x, y)| (x - y).abs() < 1e-12));
    assert!(model
        .coordinates_skull(&model.w_mean_skull)
        .iter()
        .all(|c| c.abs() < 1e-9));
    assert!(model
        .coordinates_fstt(&model.w_mean_fstt)
        .iter()
        .all(|c| c.abs() < 1e-9));
    let x = model.evaluate(&w0s, &w0f);
    let max = x
        .iter()
        .zip(&data.mean)
        .map(|(&p, &q)| (p - q).abs())
        .fold(0.0f32, f32::max);
    assert!(max < 1e-3, "X(w(0)) - X̄ = {max}");
    assert_eq!(
        model.weights_skull(&[0.0; 4]),
        Err(ModelError::TooManyCoordinates {
            mode: "skull",
            given: 4,
            max: 3
        })
    );
}

#[test]
fn without_a_design_sigma_steps_follow_the_non_constant_columns() {
    let data = bilinear_data(10, 10, 2, 2, 0.2, 5);
    let mut model = MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap();
    model.design_skull = None;
    model.design_fstt = None;
    // The centred FSTT unfolding's leading column is almost constant and is skipped.
    let free = params::free_columns(&model.w_mean_fstt, &model.w_sd_fstt);
    assert!(
        !free.contains(&0),
        "{:?} / {:?}",
        model.w_mean_fstt,
        model.w_sd_fstt
    );
    let w = model.weights_fstt(&[1.5]).unwrap();
    let k = free[0];
    for (j, (wj, mean)) in w.iter().zip(&model.w_mean_fstt).enumerate() {
        let step = if j == k {
            1.5 * model.w_sd_fstt[k]
        } else {
            0.0
        };
        assert!((wj - (mean + step)).abs() < 1e-15);
    }
    let c = model.coordinates_fstt(&w);
    assert!((c[0] - 1.5).abs() < 1e-12 && c[1..].iter().all(|x| x.abs() < 1e-12));
    assert_eq!(model.fstt_coordinates(), free.len());
}

#[test]
fn fast_evaluation_matches_the_naive_loop_and_the_partial_contractions() {
    let data = bilinear_data(40, 30, 3, 2, 0.5, 6);
    let model = MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap();
    let mut rng = Rng::new(7);
    let w_skull: Vec<f64> = (0..model.r_skull).map(|_| rng.normal() * 0.3).collect();
    let w_fstt: Vec<f64> = (0..model.r_fstt).map(|_| rng.normal() * 0.3).collect();
    let fast = model.evaluate(&w_skull, &w_fstt);
    let naive = model.evaluate_naive(&w_skull, &w_fstt);
    let close = |a: &[f32], b: &[f32], tol: f32| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol);
    assert!(close(&fast, &naive, 1e-4));
    let a = model.contract_fstt(&w_fstt);
    let via_a: Vec<f32> = (0..model.d_vert())
        .map(|v| {
            let row = &a[v * model.r_skull..(v + 1) * model.r_skull];
            model.mean[v]
                + row
                    .iter()
                    .zip(&w_skull)
                    .map(|(&x, &w)| x as f64 * w)
                    .sum::<f64>() as f32
        })
        .collect();
    assert!(close(&fast, &via_a, 1e-4));
    let cache = model.skull_cache(&w_skull);
    assert!(close(
        &fast,
        &model.evaluate_with_skull_cache(&cache, &w_fstt),
        1e-4
    ));
    let cache = model.fstt_cache(&w_fstt);
    assert!(close(
        &fast,
        &model.evaluate_with_fstt_cache(&cache, &w_skull),
        1e-4
    ));
    // One thread or many: bit-identical.
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (fast_1, model_1) = single.install(|| {
        let m = MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap();
        (model.evaluate(&w_skull, &w_fstt), m)
    });
    assert_eq!(fast, fast_1);
    assert_eq!(model, model_1);

    // Restricted to some vertices (skin and skull, any order): the same Eq. 5 there.
    let vertices = [65usize, 3, 0, 41, 69, 12];
    let selected = model.select_vertices(&vertices);
    assert_eq!((selected.n_skin, selected.n_skull), (vertices.len(), 0));
    let part = selected.evaluate(&w_skull, &w_fstt);
    for (i, &v) in vertices.iter().enumerate() {
        assert_eq!(part[3 * i..3 * i + 3], fast[3 * v..3 * v + 3], "vertex {v}");
    }
}

#[test]
fn bad_data_is_an_error_not_a_panic() {
    let mut data = bilinear_data(3, 3, 1, 1, 0.0, 8);
    data.samples.pop();
    assert!(matches!(
        MultilinearModel::from_data(&data, &HosvdOptions::default()),
        Err(ModelError::ShapeMismatch { .. })
    ));
    let mut data = bilinear_data(3, 3, 1, 1, 0.0, 8);
    data.samples[5] = f32::NAN;
    assert_eq!(
        MultilinearModel::from_data(&data, &HosvdOptions::default()),
        Err(ModelError::NonFinite {
            what: "samples".into(),
            index: 5
        })
    );
    let data = bilinear_data(3, 3, 1, 1, 0.0, 8);
    let bad = HosvdOptions {
        skull_energy: Some(1.5),
        ..Default::default()
    };
    assert!(matches!(
        MultilinearModel::from_data(&data, &bad),
        Err(ModelError::InvalidOption(_))
    ));
    let mut data = bilinear_data(3, 3, 1, 1, 0.0, 8);
    data.c_skull = vec![1.0, 1.0];
    assert!(matches!(
        MultilinearModel::from_data(&data, &HosvdOptions::default()),
        Err(ModelError::DegenerateDesign { mode: "skull", .. })
    ));
}

/// [`bilinear_data`] with the skull rows of sample `(a, b)` those of `(a, 0)`: the skull does not
/// depend on the FSTT variant, as in §5.1.
fn section_5_1_data(n_skin: usize, n_skull: usize, seed: u64) -> DataTensor {
    let mut data = bilinear_data(n_skin, n_skull, 3, 2, 0.5, seed);
    let d = data.d_vert();
    for a in 0..data.d_skull {
        let first = a * data.d_fstt * d;
        for b in 1..data.d_fstt {
            let start = (a * data.d_fstt + b) * d;
            data.samples
                .copy_within(first + 3 * n_skin..first + d, start + 3 * n_skin);
        }
    }
    data
}

#[test]
fn skull_rows_of_section_5_1_data_are_evaluated_through_their_factor() {
    let data = section_5_1_data(40, 30, 6);
    let model = MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap();
    let factor = model
        .skull_factor
        .as_ref()
        .expect("rank-one skull rows found");
    assert_eq!(factor.first_row, 120);
    assert_eq!(factor.g.len(), 90 * model.r_skull);
    let reference = MultilinearModel {
        skull_factor: None,
        ..model.clone()
    };
    let mut rng = Rng::new(7);
    let w_skull: Vec<f64> = (0..model.r_skull).map(|_| rng.normal() * 0.3).collect();
    let w_fstt: Vec<f64> = (0..model.r_fstt).map(|_| rng.normal() * 0.3).collect();
    let close32 = |a: &[f32], b: &[f32]| {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 2e-4)
    };
    let close64 = |a: &[f64], b: &[f64]| {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(1.0f64, |m, x| m.max(x.abs()));
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5 * scale)
    };
    let full = model.evaluate(&w_skull, &w_fstt);
    assert!(close32(&full, &reference.evaluate(&w_skull, &w_fstt)));
    assert!(close32(&full, &model.evaluate_naive(&w_skull, &w_fstt)));
    for rows in [0..120, 120..210, 90..150, 150..151] {
        assert!(close32(
            &model.evaluate_rows(rows.clone(), &w_skull, &w_fstt),
            &full[rows.clone()]
        ));
        let (a, b) = model.contract_both_rows(rows.clone(), &w_fstt, &w_skull);
        let (ra, rb) = reference.contract_both_rows(rows.clone(), &w_fstt, &w_skull);
        assert!(close64(&a, &ra) && close64(&b, &rb), "rows {rows:?}");
    }
    assert!(close32(
        &model.contract_fstt(&w_fstt),
        &reference.contract_fstt(&w_fstt)
    ));
    assert!(close32(
        &model.contract_skull(&w_skull),
        &reference.contract_skull(&w_skull)
    ));
    let cache = model.skull_cache(&w_skull);
    assert!(close32(
        &model.evaluate_with_skull_cache(&cache, &w_fstt),
        &full
    ));
    let cache = model.fstt_cache(&w_fstt);
    assert!(close32(
        &model.evaluate_with_fstt_cache(&cache, &w_skull),
        &full
    ));

    // A selection that ends in skull vertices keeps them factored.
    let vertices = [3usize, 0, 41, 69, 45];
    let selected = model.select_vertices(&vertices);
    assert_eq!(selected.skull_factor.as_ref().map(|f| f.first_row), Some(6));
    let part = selected.evaluate(&w_skull, &w_fstt);
    for (i, &v) in vertices.iter().enumerate() {
        assert!(
            close32(&part[3 * i..3 * i + 3], &full[3 * v..3 * v + 3]),
            "vertex {v}"
        );
    }
    let (a, b) = selected.contract_both_rows(0..15, &w_fstt, &w_skull);
    let (ra, rb) =
        reference
            .select_vertices(&vertices)
            .contract_both_rows(0..15, &w_fstt, &w_skull);
    assert!(close64(&a, &ra) && close64(&b, &rb));
    // The same contractions on the vertices in place (the fit's coarse stage), factored skull
    // rows or not, without the copy.
    for m in [&model, &reference] {
        let (va, vb) = m.contract_both_vertices(&vertices, &w_fstt, &w_skull);
        assert!(close64(&va, &ra) && close64(&vb, &rb));
    }
}

#[test]
fn skull_rows_that_depend_on_the_fstt_weights_are_not_factored() {
    // bilinear_data's skull rows move with the FSTT variant: no factor, the core is used.
    let model = MultilinearModel::from_data(
        &bilinear_data(40, 30, 3, 2, 0.5, 6),
        &HosvdOptions::default(),
    )
    .unwrap();
    assert!(model.skull_factor.is_none());
    // One coordinate off rank one, or a NaN, is enough.
    let data = section_5_1_data(40, 30, 6);
    let model = MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap();
    let row = model.r_skull * model.r_fstt;
    for (value, what) in [(1e-3f32, "perturbed"), (f32::NAN, "NaN")] {
        let mut broken = model.clone();
        broken.core[150 * row + 1] += value;
        broken.factor_skull();
        assert!(broken.skull_factor.is_none(), "{what}");
    }
    // A skin-only model has nothing to factor.
    assert!(model.select_vertices(&[0, 1, 2]).skull_factor.is_none());
}
