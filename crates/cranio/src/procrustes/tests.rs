use super::*;
use crate::rng::Rng;
use std::path::Path;

/// The `v x y z` lines of an OBJ file (test helper; the real reader lives in `io`).
pub(crate) fn obj_vertices(path: &Path) -> Vec<DVec3> {
    let text = std::fs::read_to_string(path).expect("readable OBJ");
    text.lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| {
            let c: Vec<f64> = l
                .split_whitespace()
                .take(3)
                .map(|t| t.parse().expect("OBJ coordinate"))
                .collect();
            DVec3::new(c[0], c[1], c[2])
        })
        .collect()
}

fn random_similarity(rng: &mut Rng) -> Similarity {
    Similarity {
        scale: 10f64.powf(rng.range(-2.0, 2.0)),
        rotation: DMat3::from_quat(rng.rotation()),
        translation: rng.in_box(DVec3::splat(-100.0), DVec3::splat(100.0)),
    }
}

fn random_points(rng: &mut Rng, n: usize, half_extent: f64) -> Vec<DVec3> {
    (0..n)
        .map(|_| rng.in_box(DVec3::splat(-half_extent), DVec3::splat(half_extent)))
        .collect()
}

fn max_abs(m: DMat3) -> f64 {
    m.to_cols_array().iter().fold(0.0, |a, e| a.max(e.abs()))
}

#[track_caller]
fn assert_close(found: &Similarity, truth: &Similarity, tolerance: f64) {
    assert!(
        (found.scale / truth.scale - 1.0).abs() < tolerance,
        "scale {} vs {}",
        found.scale,
        truth.scale
    );
    assert!(
        max_abs(found.rotation - truth.rotation) < tolerance,
        "rotation {:?} vs {:?}",
        found.rotation,
        truth.rotation
    );
    let t_error = found.translation.distance(truth.translation);
    assert!(
        t_error < tolerance * truth.translation.length().max(1.0),
        "translation error {t_error}"
    );
}

#[test]
fn recovers_random_similarities_exactly() {
    let mut rng = Rng::new(11);
    for _ in 0..50 {
        let truth = random_similarity(&mut rng);
        let source = random_points(&mut rng, 40, 10.0);
        let target: Vec<DVec3> = source.iter().map(|&p| truth.apply(p)).collect();
        let found = fit_similarity(&source, &target, None).unwrap();
        assert_close(&found, &truth, 1e-9);
        assert!((found.rotation.determinant() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn zero_weight_outliers_are_ignored() {
    let mut rng = Rng::new(12);
    for _ in 0..10 {
        let truth = random_similarity(&mut rng);
        let mut source = random_points(&mut rng, 30, 5.0);
        let mut target: Vec<DVec3> = source.iter().map(|&p| truth.apply(p)).collect();
        let mut weights: Vec<f64> = (0..30).map(|_| rng.range(0.1, 3.0)).collect();
        for _ in 0..15 {
            source.push(rng.in_box(DVec3::splat(-5.0), DVec3::splat(5.0)));
            target.push(rng.in_box(DVec3::splat(-1e3), DVec3::splat(1e3)));
            weights.push(0.0);
        }
        let found = fit_similarity(&source, &target, Some(&weights)).unwrap();
        assert_close(&found, &truth, 1e-9);
        // Unweighted, the outliers pull the fit away.
        let unweighted = fit_similarity(&source, &target, None).unwrap();
        assert!(max_abs(unweighted.rotation - truth.rotation) > 1e-3);
    }
}

/// Integer weights are the same as repeating points (brute-force reference).
#[test]
fn integer_weights_equal_repeated_points() {
    let mut rng = Rng::new(13);
    let source = random_points(&mut rng, 12, 3.0);
    let target: Vec<DVec3> = source
        .iter()
        .map(|&p| p + 0.3 * rng.normal_vec3())
        .collect();
    let weights: Vec<f64> = (0..12).map(|i| (i % 4) as f64).collect();
    let (mut repeated_source, mut repeated_target) = (Vec::new(), Vec::new());
    for i in 0..12 {
        for _ in 0..i % 4 {
            repeated_source.push(source[i]);
            repeated_target.push(target[i]);
        }
    }
    let weighted = fit_similarity(&source, &target, Some(&weights)).unwrap();
    let repeated = fit_similarity(&repeated_source, &repeated_target, None).unwrap();
    assert_close(&weighted, &repeated, 1e-12);
}

#[test]
fn rigid_fit_keeps_scale_one_and_finds_the_rotation() {
    let mut rng = Rng::new(14);
    let truth = Similarity {
        scale: 2.5,
        ..random_similarity(&mut rng)
    };
    let source = random_points(&mut rng, 50, 4.0);
    let target: Vec<DVec3> = source.iter().map(|&p| truth.apply(p)).collect();
    let rigid = fit_rigid(&source, &target, None).unwrap();
    assert_eq!(rigid.scale, 1.0);
    assert!(max_abs(rigid.rotation - truth.rotation) < 1e-9);
    // The translation matches the centroids.
    let mean = |p: &[DVec3]| p.iter().sum::<DVec3>() / p.len() as f64;
    let expected = mean(&target) - rigid.rotation * mean(&source);
    assert!(rigid.translation.distance(expected) < 1e-9 * expected.length().max(1.0));
}

#[test]
fn noisy_fit_residual_matches_the_noise_level() {
    let mut rng = Rng::new(15);
    let truth = random_similarity(&mut rng);
    let sigma = 0.1 * truth.scale;
    let source = random_points(&mut rng, 4000, 50.0);
    let target: Vec<DVec3> = source
        .iter()
        .map(|&p| truth.apply(p) + sigma * rng.normal_vec3())
        .collect();
    let found = fit_similarity(&source, &target, None).unwrap();
    let rms = rms_residual(&found, &source, &target, None);
    let expected = sigma * 3f64.sqrt();
    assert!(
        (rms / expected - 1.0).abs() < 0.05,
        "rms {rms}, expected {expected}"
    );
    // The true transform fits no better than the least-squares one.
    assert!(rms <= rms_residual(&truth, &source, &target, None));
    assert_close(&found, &truth, 1e-3);
}

#[test]
fn planar_points_and_reflections() {
    let mut rng = Rng::new(16);
    let truth = random_similarity(&mut rng);
    let source: Vec<DVec3> = (0..20)
        .map(|_| DVec3::new(rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), 0.0))
        .collect();
    let target: Vec<DVec3> = source.iter().map(|&p| truth.apply(p)).collect();
    assert_close(
        &fit_similarity(&source, &target, None).unwrap(),
        &truth,
        1e-9,
    );

    // A mirror image in 3D: the best proper rotation leaves a residual; with reflections allowed
    // the mirror is found exactly.
    let source = random_points(&mut rng, 20, 3.0);
    let mirror = DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0));
    let mirrored = Similarity {
        rotation: truth.rotation * mirror,
        ..truth
    };
    let target: Vec<DVec3> = source.iter().map(|&p| mirrored.apply(p)).collect();
    let proper = fit_similarity(&source, &target, None).unwrap();
    assert!((proper.rotation.determinant() - 1.0).abs() < 1e-12);
    assert!(rms_residual(&proper, &source, &target, None) > 0.1);
    let options = ProcrustesOptions {
        allow_reflection: true,
        ..Default::default()
    };
    let found = fit(&source, &target, None, &options).unwrap();
    assert_close(&found, &mirrored, 1e-9);
}

#[test]
fn degenerate_inputs_are_errors() {
    let p = [DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z];
    assert_eq!(
        fit_similarity(&p[..2], &p[..2], None),
        Err(ProcrustesError::TooFewPoints(2))
    );
    assert_eq!(
        fit_similarity(&p, &p, Some(&[0.0, 1.0, 0.0, 1.0])),
        Err(ProcrustesError::TooFewPoints(2))
    );
    assert_eq!(
        fit_similarity(&p, &p, Some(&[1.0, -1.0, 1.0, 1.0])),
        Err(ProcrustesError::InvalidWeight {
            index: 1,
            value: -1.0
        })
    );
    assert!(matches!(
        fit_similarity(&p, &p, Some(&[1.0, f64::NAN, 1.0, 1.0])),
        Err(ProcrustesError::InvalidWeight { index: 1, .. })
    ));
    let mut bad = p;
    bad[3].y = f64::NAN;
    assert_eq!(
        fit_rigid(&bad, &p, None),
        Err(ProcrustesError::NonFinitePoint { index: 3 })
    );
    // A NaN point with zero weight is dropped.
    assert!(fit_rigid(&bad, &p, Some(&[1.0, 1.0, 1.0, 0.0])).is_ok());
    let collinear: Vec<DVec3> = (0..10)
        .map(|i| DVec3::new(1.0, 2.0, 3.0) * i as f64)
        .collect();
    assert_eq!(
        fit_similarity(&collinear, &collinear, None),
        Err(ProcrustesError::Degenerate)
    );
    let coincident = vec![DVec3::ONE; 5];
    assert_eq!(
        fit_rigid(&coincident, &coincident, None),
        Err(ProcrustesError::Degenerate)
    );
}

#[test]
fn fit_is_equivariant_under_unit_changes() {
    let mut rng = Rng::new(17);
    let source = random_points(&mut rng, 30, 2.0);
    let target: Vec<DVec3> = source
        .iter()
        .map(|&p| 0.7 * DVec3::new(p.z, p.x, p.y) + 0.05 * rng.normal_vec3())
        .collect();
    let base = fit_similarity(&source, &target, None).unwrap();
    for factor in [1e-3, 1e3] {
        let scaled = |p: &[DVec3]| p.iter().map(|&q| q * factor).collect::<Vec<_>>();
        let found = fit_similarity(&scaled(&source), &scaled(&target), None).unwrap();
        assert!((found.scale / base.scale - 1.0).abs() < 1e-10);
        assert!(max_abs(found.rotation - base.rotation) < 1e-10);
        assert!(found.translation.distance(base.translation * factor) < 1e-10 * factor);
    }
}

#[test]
fn algebra_inverse_compose_affine() {
    let mut rng = Rng::new(18);
    let (a, b) = (random_similarity(&mut rng), random_similarity(&mut rng));
    let p = rng.in_box(DVec3::splat(-5.0), DVec3::splat(5.0));
    let identity = a.inverse().compose(&a);
    assert!((identity.scale - 1.0).abs() < 1e-12);
    assert!(max_abs(identity.rotation - DMat3::IDENTITY) < 1e-12);
    assert!(identity.translation.length() < 1e-10);
    assert!(a.inverse().apply(a.apply(p)).distance(p) < 1e-9);
    let ab = a.compose(&b);
    assert!(ab.apply(p).distance(a.apply(b.apply(p))) < 1e-9 * ab.apply(p).length().max(1.0));
    assert!(
        a.to_affine().transform_point3(p).distance(a.apply(p))
            < 1e-12 * a.apply(p).length().max(1.0)
    );
    assert_eq!(Similarity::identity().apply(p), p);
    let rigid = a.rigid_part();
    assert_eq!((rigid.scale, rigid.rotation), (1.0, a.rotation));
}

#[test]
fn json_is_row_major_and_round_trips() {
    // 90° about z: x ↦ y, y ↦ −x. Columns of R are the images of the axes.
    let rotation = DMat3::from_cols(DVec3::Y, -DVec3::X, DVec3::Z);
    let s = Similarity {
        scale: 2.0,
        rotation,
        translation: DVec3::new(1.0, 2.0, 3.0),
    };
    let json: serde_json::Value = serde_json::to_value(s).unwrap();
    let expected = serde_json::json!({
        "scale": 2.0,
        "rotation": [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        "translation": [1.0, 2.0, 3.0]
    });
    assert_eq!(json, expected);
    let read: Similarity = serde_json::from_value(expected).unwrap();
    assert_eq!(read, s);
    assert_eq!(read.apply(DVec3::X), DVec3::new(1.0, 4.0, 3.0));

    let mut rng = Rng::new(19);
    for _ in 0..20 {
        let a = random_similarity(&mut rng);
        let back: Similarity = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
        // serde_json's default float parser may be off by an ulp.
        assert_close(&back, &a, 1e-14);
    }
}

#[test]
fn json_rejects_invalid_transforms() {
    let bad = [
        r#"{"scale":0,"rotation":[[1,0,0],[0,1,0],[0,0,1]],"translation":[0,0,0]}"#,
        r#"{"scale":-1,"rotation":[[1,0,0],[0,1,0],[0,0,1]],"translation":[0,0,0]}"#,
        r#"{"scale":1,"rotation":[[2,0,0],[0,1,0],[0,0,1]],"translation":[0,0,0]}"#,
        r#"{"scale":1,"rotation":[[1,0,0],[0,1,0]],"translation":[0,0,0]}"#,
        r#"{"scale":1,"rotation":[[1,0,0],[0,1,0],[0,0,1]]}"#,
    ];
    for text in bad {
        assert!(serde_json::from_str::<Similarity>(text).is_err(), "{text}");
    }
}

#[test]
fn result_is_identical_for_any_thread_count() {
    let mut rng = Rng::new(20);
    let truth = random_similarity(&mut rng);
    let source = random_points(&mut rng, 30_000, 50.0);
    let target: Vec<DVec3> = source
        .iter()
        .map(|&p| truth.apply(p) + rng.normal_vec3())
        .collect();
    let weights: Vec<f64> = (0..source.len()).map(|_| rng.uniform()).collect();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let s = pool.install(|| fit_similarity(&source, &target, Some(&weights)).unwrap());
        serde_json::to_string(&s).unwrap()
    };
    assert_eq!(run(1), run(2));
}

/// Real data: the Yahoo skull's vertices moved by a known similarity are aligned back exactly.
#[test]
fn recovers_a_similarity_on_a_real_skull() {
    let Some(path) = cranio_testkit::shared_data("yahoo-skull/skull.obj") else {
        return;
    };
    let source = obj_vertices(&path);
    assert!(source.len() > 10_000);
    let mut rng = Rng::new(21);
    let truth = Similarity {
        scale: 16.0,
        ..random_similarity(&mut rng)
    };
    let target: Vec<DVec3> = source.iter().map(|&p| truth.apply(p)).collect();
    assert_close(
        &fit_similarity(&source, &target, None).unwrap(),
        &truth,
        1e-9,
    );
}
