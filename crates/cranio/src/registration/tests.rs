//! Unit tests of the registration internals.

use super::align::moments;
use crate::rng::Rng;
use glam::{DMat3, DVec3};

/// Principal axes of an anisotropic point cloud in a random rotation match the rotation's
/// columns (up to sign), in descending variance; the RMS radius is the analytic one.
#[test]
fn moments_recover_random_principal_axes() {
    let mut rng = Rng::new(11);
    for _ in 0..20 {
        let axis = rng.unit_vec3();
        let rotation = DMat3::from_axis_angle(axis, rng.range(0.0, std::f64::consts::TAU));
        let sigma = DVec3::new(5.0, 3.0, 1.0);
        let points: Vec<DVec3> = [-1.0, 1.0]
            .iter()
            .flat_map(|&s| (0..3).map(move |k| (s, k)))
            .map(|(s, k)| rotation * (s * sigma[k] * DVec3::AXES[k]) + DVec3::new(1.0, 2.0, 3.0))
            .collect();
        let weights = vec![1.0; points.len()];
        let (centroid, axes, radius) = moments(&points, &weights);
        assert!(centroid.distance(DVec3::new(1.0, 2.0, 3.0)) < 1e-12);
        assert!(axes.determinant() > 0.0);
        for k in 0..3 {
            let dot = axes.col(k).dot(rotation.col(k)).abs();
            assert!((dot - 1.0).abs() < 1e-9, "axis {k}: |dot| {dot}");
        }
        // Variance per axis: 2·σ²/6; radius = sqrt(trace).
        let expected = (sigma.length_squared() / 3.0).sqrt();
        assert!((radius - expected).abs() < 1e-9, "{radius} vs {expected}");
    }
}
