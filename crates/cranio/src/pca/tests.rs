use super::*;
use crate::rng::Rng;

/// `n` samples of dimension `d` on a known 2-D affine subspace plus nothing else.
fn planar_samples(n: usize, d: usize, seed: u64) -> (Vec<Vec<f64>>, Vec<f64>, Vec<f64>) {
    let mut rng = Rng::new(seed);
    let a: Vec<f64> = (0..d).map(|_| rng.normal()).collect();
    let b: Vec<f64> = (0..d).map(|_| rng.normal()).collect();
    let samples = (0..n)
        .map(|_| {
            let (s, t) = (3.0 * rng.normal(), rng.normal());
            (0..d).map(|i| 1.0 + s * a[i] + t * b[i]).collect()
        })
        .collect();
    (samples, a, b)
}

#[test]
fn modes_are_orthonormal_and_sorted_and_reproduce_the_samples() {
    let (samples, _, _) = planar_samples(12, 40, 7);
    let pca = Pca::fit(&samples, &PcaOptions::default()).unwrap();
    assert_eq!(pca.modes(), 2, "two-dimensional data has two modes");
    assert!(pca.variances[0] >= pca.variances[1]);
    for j in 0..2 {
        for k in 0..2 {
            let dot: f64 = (0..40).map(|i| pca.basis[(i, j)] * pca.basis[(i, k)]).sum();
            let expected = if j == k { 1.0 } else { 0.0 };
            assert!((dot - expected).abs() < 1e-10, "u{j}·u{k} = {dot}");
        }
    }
    for x in &samples {
        let c = pca.coordinates(x);
        let back = pca.instance(&c);
        let err = back
            .iter()
            .zip(x)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-9, "round trip error {err}");
    }
}

#[test]
fn variances_are_the_sample_variances_along_the_modes() {
    let (samples, _, _) = planar_samples(30, 10, 3);
    let pca = Pca::fit(&samples, &PcaOptions::default()).unwrap();
    let n = samples.len() as f64;
    for k in 0..pca.modes() {
        let proj: Vec<f64> = samples
            .iter()
            .map(|x| {
                (0..10)
                    .map(|i| (x[i] - pca.mean[i]) * pca.basis[(i, k)])
                    .sum()
            })
            .collect();
        let var = proj.iter().map(|p| p * p).sum::<f64>() / (n - 1.0);
        assert!((var - pca.variances[k]).abs() < 1e-9 * var.max(1.0));
    }
}

#[test]
fn max_modes_truncates_and_bad_input_is_an_error() {
    let (samples, _, _) = planar_samples(8, 6, 1);
    let options = PcaOptions {
        max_modes: 1,
        ..PcaOptions::default()
    };
    assert_eq!(Pca::fit(&samples, &options).unwrap().modes(), 1);
    assert_eq!(Pca::fit(&[], &options), Err(PcaError::NoSamples));
    let ragged = vec![vec![0.0; 3], vec![0.0; 2]];
    assert!(matches!(
        Pca::fit(&ragged, &options),
        Err(PcaError::LengthMismatch { sample: 1, .. })
    ));
    let nan = vec![vec![0.0; 3], vec![f64::NAN; 3]];
    assert_eq!(
        Pca::fit(&nan, &options),
        Err(PcaError::NonFinite { sample: 1 })
    );
}
