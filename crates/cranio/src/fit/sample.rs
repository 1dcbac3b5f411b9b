//! Uniform subsampling of a scan to about `count` points (§5.3 "we uniformly sub-sample the
//! scanner data to approximately 100k points"): a voxel grid whose cell size is bisected until
//! about `count` cells are occupied (secant steps in log–log, safeguarded by bisection); each occupied cell keeps its lowest-index point. Spatially
//! uniform whatever the scan's vertex density; deterministic.

use crate::mesh::Aabb;
use glam::DVec3;
use std::collections::HashMap;

/// Accept a cell size when the occupied cell count is within this fraction of `count`.
const COUNT_TOLERANCE: f64 = 0.05;
/// Cell sizes tried at most.
const MAX_PASSES: usize = 20;

/// Ascending indices of about `count` spatially uniform points of `points` (all of them when
/// `points.len() ≤ count`). Non-finite points are never selected.
pub fn uniform_subsample(points: &[DVec3], count: usize) -> Vec<u32> {
    let finite = || (0..points.len() as u32).filter(|&i| points[i as usize].is_finite());
    if points.len() <= count || count == 0 {
        return finite().collect();
    }
    let bounds = Aabb::from_points(points.iter().filter(|p| p.is_finite()));
    let diagonal = bounds.diagonal();
    if diagonal.is_nan() || diagonal <= 0.0 {
        return finite().take(1).collect();
    }
    let select = |cell: f64| -> Vec<u32> {
        let mut first: HashMap<(i64, i64, i64), u32> = HashMap::new();
        for i in finite() {
            let q = (points[i as usize] - bounds.min) / cell;
            first
                .entry((q.x as i64, q.y as i64, q.z as i64))
                .or_insert(i);
        }
        let mut kept: Vec<u32> = first.into_values().collect();
        kept.sort_unstable();
        kept
    };
    // Occupied cells fall as the cell grows, about as `cell^-k` (k = 2 on a surface, 3 in a
    // volume, 1 along a curve): secant steps on log(count) against log(cell), with the
    // exponent measured from the last two cell sizes, kept inside the bracket [low, high] and
    // bisected when a step would leave it. A surface needs 3–4 passes (bisection alone: ≈ 10).
    let error = |kept: &[u32]| (kept.len() as f64 - count as f64).abs() / count as f64;
    let (mut low, mut high) = (diagonal * 1e-6, diagonal);
    let mut cell = diagonal / (count as f64).sqrt();
    let mut best = select(cell);
    let mut last: Option<(f64, usize)> = None;
    for _ in 0..MAX_PASSES {
        let kept = if last.is_none() {
            best.clone()
        } else {
            select(cell)
        };
        let n = kept.len().max(1);
        if kept.len() > count {
            low = cell;
        } else {
            high = cell;
        }
        let is_done = error(&kept) <= COUNT_TOLERANCE;
        if error(&kept) < error(&best) {
            best = kept;
        }
        if is_done {
            break;
        }
        let exponent = match last {
            Some((c, m)) if (c / cell).ln().abs() > 1e-9 && m != n => {
                ((m as f64).ln() - (n as f64).ln()) / (cell / c).ln()
            }
            _ => 2.0,
        }
        .clamp(0.5, 4.0);
        last = Some((cell, n));
        let next = cell * (n as f64 / count as f64).powf(1.0 / exponent);
        cell = if next > low && next < high {
            next
        } else {
            (low * high).sqrt()
        };
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A plane sampled densely on one half and sparsely on the other: the subsample has about
    /// the requested size and is spread evenly over both halves (by area).
    #[test]
    fn subsample_is_uniform_over_uneven_density() {
        let mut rng = Rng::new(5);
        let mut points = Vec::new();
        for _ in 0..40_000 {
            points.push(DVec3::new(rng.range(0.0, 1.0), rng.range(0.0, 1.0), 0.0));
        }
        for _ in 0..10_000 {
            points.push(DVec3::new(rng.range(1.0, 2.0), rng.range(0.0, 1.0), 0.0));
        }
        let kept = uniform_subsample(&points, 4000);
        let n = kept.len() as f64;
        assert!((n - 4000.0).abs() <= 0.06 * 4000.0, "{n} points kept");
        let left = kept.iter().filter(|&&i| points[i as usize].x < 1.0).count() as f64;
        assert!(
            (left / n - 0.5).abs() < 0.06,
            "left half holds {:.3}",
            left / n
        );
        assert!(kept.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(uniform_subsample(&points[..100], 4000).len(), 100);
    }

    /// Points filling a volume and points along a curve (occupied cells ∝ cell⁻³ and cell⁻¹,
    /// not the surface's cell⁻²) are subsampled to the requested size as well.
    #[test]
    fn subsample_reaches_the_count_in_a_volume_and_along_a_curve() {
        let mut rng = Rng::new(9);
        let volume: Vec<DVec3> = (0..60_000)
            .map(|_| {
                DVec3::new(
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 2.0),
                    rng.range(0.0, 3.0),
                )
            })
            .collect();
        let curve: Vec<DVec3> = (0..60_000)
            .map(|_| {
                let t = rng.range(0.0, 6.0);
                DVec3::new(t.cos(), t.sin(), 0.2 * t)
            })
            .collect();
        for (name, points) in [("volume", &volume), ("curve", &curve)] {
            for count in [2000, 20_000] {
                let n = uniform_subsample(points, count).len() as f64;
                assert!(
                    (n - count as f64).abs() <= 0.06 * count as f64,
                    "{name}: {n} points kept of {count} asked"
                );
            }
        }
    }
}
