use super::*;
use crate::rng::Rng;
use crate::shapes::icosphere;

#[test]
fn distances_to_a_sphere_are_radial() {
    let sphere = icosphere(DVec3::ZERO, 10.0, 4);
    let mut rng = Rng::new(7);
    let points: Vec<DVec3> = (0..200)
        .map(|_| {
            let d = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            d * (11.0 + 3.0 * rng.uniform())
        })
        .collect();
    let distances = surface_distances(&sphere, &points);
    for (p, d) in points.iter().zip(&distances) {
        // The polyhedron lies inside the sphere, within 0.1 mm at subdivision 4.
        let radial = p.length() - 10.0;
        assert!(*d >= radial - 1e-9 && *d <= radial + 0.1, "{d} vs {radial}");
    }
}

#[test]
fn point_cloud_reference_uses_nearest_vertex() {
    let cloud = TriMesh {
        positions: vec![DVec3::ZERO, DVec3::X * 3.0],
        faces: vec![],
        colors: None,
    };
    let d = surface_distances(
        &cloud,
        &[DVec3::new(1.0, 0.0, 0.0), DVec3::new(2.5, 0.0, 0.0)],
    );
    assert_eq!(d, vec![1.0, 0.5]);
}

#[test]
fn stats_match_direct_computation_and_respect_the_mask() {
    let d: Vec<f64> = (1..=100).map(f64::from).collect();
    let all = DistanceStats::from_distances(&d, None).unwrap();
    assert_eq!(all.count, 100);
    assert_eq!(all.max, 100.0);
    assert_eq!(all.p95, 95.0);
    assert!((all.mean - 50.5).abs() < 1e-12);
    let rms = (d.iter().map(|x| x * x).sum::<f64>() / 100.0).sqrt();
    assert!((all.rms - rms).abs() < 1e-12);
    let mask: Vec<bool> = (0..100).map(|i| i < 10).collect();
    let first = DistanceStats::from_distances(&d, Some(&mask)).unwrap();
    assert_eq!((first.count, first.max), (10, 10.0));
    assert!(DistanceStats::from_distances(&d, Some(&[false; 100])).is_none());
}

#[test]
fn colours_run_blue_to_red_and_clamp() {
    assert_eq!(distance_color(0.0, 3.0), [0, 0, 255]);
    assert_eq!(distance_color(1.5, 3.0), [0, 255, 0]);
    assert_eq!(distance_color(3.0, 3.0), [255, 0, 0]);
    assert_eq!(distance_color(9.0, 3.0), [255, 0, 0]);
    assert_eq!(distance_color(f64::NAN, 3.0), [128, 128, 128]);
    // Monotone in "redness minus blueness".
    let key = |c: [u8; 3]| c[0] as i32 - c[2] as i32;
    let keys: Vec<i32> = (0..=30)
        .map(|i| key(distance_color(i as f64 * 0.1, 3.0)))
        .collect();
    assert!(keys.windows(2).all(|w| w[0] <= w[1]));
}

#[test]
fn paired_interval_covers_the_true_difference() {
    // 200 repetitions of 25 pairs with true mean difference 0.3: about 95 % of the intervals cover
    // it (binomial: 190 ± 6).
    let mut rng = Rng::new(11);
    let mut covered = 0;
    for _ in 0..200 {
        let a: Vec<f64> = (0..25).map(|_| 2.0 + rng.normal()).collect();
        let b: Vec<f64> = a.iter().map(|x| x - 0.3 + 0.2 * rng.normal()).collect();
        let interval = PairedInterval::of(&a, &b).unwrap();
        assert!(
            interval.low <= interval.mean_difference && interval.mean_difference <= interval.high
        );
        covered += usize::from(interval.low <= 0.3 && 0.3 <= interval.high);
    }
    assert!(
        (178..=200).contains(&covered),
        "{covered} of 200 intervals cover"
    );
    assert!(PairedInterval::of(&[1.0], &[2.0]).is_none());
}

#[test]
fn t_quantile_is_continuous_past_the_table() {
    assert!((student_t_975(30) - 2.042).abs() < 1e-3);
    assert!((student_t_975(31) - 2.040).abs() < 2e-3);
    assert!((student_t_975(1000) - 1.962).abs() < 1e-3);
}
