//! Kd-tree queries against brute force, with duplicates and empty input.

use cranio::rng::Rng;
use cranio::spatial::KdTree;
use cranio::DVec3;

/// All `(index, d²)` sorted by `(d², index)`.
fn sorted_by_distance(points: &[DVec3], p: DVec3) -> Vec<(u32, f64)> {
    let mut all: Vec<(u32, f64)> = points
        .iter()
        .enumerate()
        .map(|(i, q)| (i as u32, p.distance_squared(*q)))
        .collect();
    all.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    all
}

fn cloud(count: usize, seed: u64) -> Vec<DVec3> {
    let mut rng = Rng::new(seed);
    let mut points: Vec<DVec3> = (0..count)
        .map(|_| rng.in_box(DVec3::splat(-10.0), DVec3::splat(10.0)))
        .collect();
    // Duplicates, and points on a grid (many equal coordinates and equal distances).
    for i in 0..count / 10 {
        points.push(points[i * 3]);
        points.push(DVec3::new((i % 5) as f64, (i / 5 % 5) as f64, 0.0));
    }
    points
}

fn same(found: &[(u32, f64)], reference: &[(u32, f64)]) {
    assert_eq!(found.len(), reference.len());
    for (f, r) in found.iter().zip(reference) {
        assert_eq!(f.0, r.0);
        assert!((f.1 - r.1.sqrt()).abs() < 1e-12);
    }
}

#[test]
fn queries_match_brute_force() {
    let points = cloud(3000, 1);
    let tree = KdTree::new(&points);
    assert_eq!(tree.len(), points.len());
    let mut rng = Rng::new(2);
    let queries: Vec<DVec3> = (0..300)
        .map(|i| match i % 3 {
            0 => points[rng.below(points.len())], // exactly on a (maybe duplicated) point
            1 => DVec3::new(rng.below(5) as f64, rng.below(5) as f64, 0.5), // equidistant ties
            _ => rng.in_box(DVec3::splat(-15.0), DVec3::splat(15.0)),
        })
        .collect();
    let batch = tree.nearest_batch(&queries);
    for (i, &p) in queries.iter().enumerate() {
        let reference = sorted_by_distance(&points, p);
        let nearest = tree.nearest(p).unwrap();
        same(&[nearest], &reference[..1]);
        assert_eq!(batch[i], Some(nearest));
        for k in [1, 5, 17] {
            same(&tree.k_nearest(p, k), &reference[..k]);
        }
        let r = [0.0, 0.5, 1.0, 2.5][i % 4];
        let inside: Vec<(u32, f64)> = reference.iter().copied().filter(|x| x.1 <= r * r).collect();
        same(&tree.within_radius(p, r), &inside);
        match inside.first() {
            Some(first) => same(&[tree.nearest_within(p, r).unwrap()], &[*first]),
            None => assert_eq!(tree.nearest_within(p, r), None),
        }
    }
}

#[test]
fn all_duplicates_and_tiny_sets() {
    let points = vec![DVec3::new(1.0, 2.0, 3.0); 500];
    let tree = KdTree::new(&points);
    assert_eq!(tree.nearest(DVec3::ZERO).unwrap().0, 0);
    let k = tree.k_nearest(DVec3::ZERO, 4);
    assert_eq!(k.iter().map(|x| x.0).collect::<Vec<_>>(), vec![0, 1, 2, 3]);
    assert_eq!(
        tree.within_radius(DVec3::new(1.0, 2.0, 3.0), 0.0).len(),
        500
    );
    let single = KdTree::new(&[DVec3::X]);
    assert_eq!(single.k_nearest(DVec3::ZERO, 3), vec![(0, 1.0)]);
}

#[test]
fn empty_and_non_finite_give_nothing() {
    let tree = KdTree::new(&[]);
    assert!(tree.is_empty());
    assert_eq!(tree.nearest(DVec3::ZERO), None);
    assert_eq!(tree.nearest_within(DVec3::ZERO, 1.0), None);
    assert!(tree.k_nearest(DVec3::ZERO, 3).is_empty());
    assert!(tree.within_radius(DVec3::ZERO, 1.0).is_empty());
    assert_eq!(tree.nearest_batch(&[DVec3::ZERO]), vec![None]);
    let tree = KdTree::new(&[DVec3::NAN, DVec3::ONE]);
    assert_eq!(tree.len(), 1);
    assert_eq!(tree.nearest(DVec3::ZERO).unwrap().0, 1);
    assert_eq!(tree.nearest(DVec3::NAN), None);
    assert_eq!(tree.nearest_within(DVec3::ZERO, -1.0), None);
    assert_eq!(tree.k_nearest(DVec3::ZERO, 0), vec![]);
}
