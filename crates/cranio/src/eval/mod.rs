//! Evaluation of reconstructions (§6 of the paper): distance from each estimate vertex to the
//! reference surface, summarised on an evaluation mask (the paper's Fig. 9 — facial skull, no
//! teeth, calvaria restricted), distance colours (blue = 0 mm → red ≥ 3 mm, as Fig. 8), and
//! paired comparisons of two methods over many subjects (mean difference with a 95 % interval).
//!
//! Entry points: [`surface_distances`], [`DistanceStats::from_distances`], [`distance_colors`],
//! [`PairedInterval::of`].
//!
//! Distances are exact point-to-triangle distances through the BVH (not vertex-to-vertex), so an
//! estimate in any topology can be compared with a reference in any other.

pub mod cross_validation;
pub mod reconstruction;
#[cfg(test)]
mod tests;

use crate::mesh::TriMesh;
use crate::spatial::Bvh;
use glam::DVec3;

/// Distance from every point of `points` to the surface of `reference` (mm, or the meshes' unit).
/// A point cloud reference (no triangles) gives the distance to its nearest vertex.
pub fn surface_distances(reference: &TriMesh, points: &[DVec3]) -> Vec<f64> {
    if reference.is_point_cloud() {
        let tree = crate::spatial::KdTree::new(&reference.positions);
        return tree
            .nearest_batch(points)
            .into_iter()
            .map(|hit| hit.map_or(f64::INFINITY, |(_, d)| d))
            .collect();
    }
    Bvh::new(reference)
        .closest_points(points, None)
        .into_iter()
        .map(|hit| hit.map_or(f64::INFINITY, |h| h.distance))
        .collect()
}

/// Summary of a set of distances.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct DistanceStats {
    /// Number of distances summarised.
    pub count: usize,
    pub rms: f64,
    pub mean: f64,
    /// 95th percentile (nearest-rank).
    pub p95: f64,
    pub max: f64,
}

impl DistanceStats {
    /// Statistics of `distances[i]` for the `i` with `mask[i]` (all when `mask` is `None`);
    /// `None` when no distance is selected.
    ///
    /// # Panics
    /// If `mask` is given and not as long as `distances`.
    #[track_caller]
    pub fn from_distances(distances: &[f64], mask: Option<&[bool]>) -> Option<DistanceStats> {
        if let Some(mask) = mask {
            assert_eq!(mask.len(), distances.len(), "one mask flag per distance");
        }
        let mut selected: Vec<f64> = distances
            .iter()
            .enumerate()
            .filter(|&(i, _)| mask.is_none_or(|m| m[i]))
            .map(|(_, &d)| d)
            .collect();
        if selected.is_empty() {
            return None;
        }
        let n = selected.len();
        let sum: f64 = selected.iter().sum();
        let sum_squares: f64 = selected.iter().map(|d| d * d).sum();
        selected.sort_by(f64::total_cmp);
        let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n);
        Some(DistanceStats {
            count: n,
            rms: (sum_squares / n as f64).sqrt(),
            mean: sum / n as f64,
            p95: selected[rank - 1],
            max: selected[n - 1],
        })
    }
}

/// Colour of a distance: blue (0) → cyan → green → yellow → red (≥ `max_distance`), the colour
/// scale of the paper's Fig. 8. Non-finite distances are grey.
pub fn distance_color(distance: f64, max_distance: f64) -> [u8; 3] {
    if !distance.is_finite() {
        return [128, 128, 128];
    }
    let t = (distance / max_distance).clamp(0.0, 1.0);
    // Piecewise-linear through blue, cyan, green, yellow, red at t = 0, ¼, ½, ¾, 1.
    const STOPS: [[f64; 3]; 5] = [
        [0.0, 0.0, 255.0],
        [0.0, 255.0, 255.0],
        [0.0, 255.0, 0.0],
        [255.0, 255.0, 0.0],
        [255.0, 0.0, 0.0],
    ];
    let x = t * 4.0;
    let k = (x.floor() as usize).min(3);
    let f = x - k as f64;
    let mix = |c: usize| (STOPS[k][c] * (1.0 - f) + STOPS[k + 1][c] * f).round() as u8;
    [mix(0), mix(1), mix(2)]
}

/// [`distance_color`] of every distance.
pub fn distance_colors(distances: &[f64], max_distance: f64) -> Vec<[u8; 3]> {
    distances
        .iter()
        .map(|&d| distance_color(d, max_distance))
        .collect()
}

/// The paired comparison of two methods over the same subjects: the mean of the differences
/// `a_i − b_i` and its two-sided 95 % confidence interval (Student t with `n − 1` degrees of
/// freedom).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PairedInterval {
    pub count: usize,
    pub mean_difference: f64,
    pub low: f64,
    pub high: f64,
}

impl PairedInterval {
    /// `None` for fewer than two pairs.
    ///
    /// # Panics
    /// If `a` and `b` differ in length.
    #[track_caller]
    pub fn of(a: &[f64], b: &[f64]) -> Option<PairedInterval> {
        assert_eq!(a.len(), b.len(), "paired samples");
        let n = a.len();
        if n < 2 {
            return None;
        }
        let diffs: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        let mean = diffs.iter().sum::<f64>() / n as f64;
        let variance = diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let half = student_t_975(n - 1) * (variance / n as f64).sqrt();
        Some(PairedInterval {
            count: n,
            mean_difference: mean,
            low: mean - half,
            high: mean + half,
        })
    }
}

/// The 97.5 % quantile of Student's t with `dof` degrees of freedom: exact table values up to 30,
/// then the Cornish–Fisher expansion around the normal quantile (error < 1e-4 there).
fn student_t_975(dof: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    if (1..=30).contains(&dof) {
        return TABLE[dof - 1];
    }
    let z = 1.959_963_984_540_054_f64;
    let v = dof.max(1) as f64;
    z + (z.powi(3) + z) / (4.0 * v)
        + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * v * v)
        + (3.0 * z.powi(7) + 19.0 * z.powi(5) + 17.0 * z.powi(3) - 15.0 * z) / (384.0 * v.powi(3))
}
