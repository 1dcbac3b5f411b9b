//! Morton (Z-order) sorting of query points, so that consecutive queries of a batch are close in
//! space and touch the same tree nodes.

use crate::mesh::Aabb;
use glam::DVec3;
use rayon::prelude::*;

/// Queries per parallel task of [`par_map_along_morton`].
const CHUNK: usize = 256;

/// `query(i)` for every index `i` of `points`, evaluated in parallel along their Morton curve
/// (each task a run of consecutive queries, which touch the same tree nodes and triangles:
/// queries in a mesh's vertex order jump about and miss the caches), returned in index order.
/// The results are those of any other evaluation order.
pub fn par_map_along_morton<T: Send>(
    points: &[DVec3],
    query: impl Fn(usize) -> T + Sync + Send,
) -> Vec<T> {
    par_map_along_morton_with(points, |_: &mut (), i| query(i))
}

/// [`par_map_along_morton`] with a state that each task's run of consecutive queries passes on
/// (from `S::default()`; e.g. the previous query's answer as the next one's seed).
pub(super) fn par_map_along_morton_with<S: Default, T: Send>(
    points: &[DVec3],
    query: impl Fn(&mut S, usize) -> T + Sync + Send,
) -> Vec<T> {
    let order = morton_order(points);
    let chunks: Vec<Vec<(u32, T)>> = order
        .par_chunks(CHUNK)
        .map(|chunk| {
            let mut state = S::default();
            chunk
                .iter()
                .map(|&i| (i, query(&mut state, i as usize)))
                .collect()
        })
        .collect();
    let mut results: Vec<Option<T>> = (0..points.len()).map(|_| None).collect();
    for (i, result) in chunks.into_iter().flatten() {
        results[i as usize] = Some(result);
    }
    results
        .into_iter()
        .map(|r| r.expect("the Morton order visits every index once"))
        .collect()
}

/// Indices `0..#P` of `points` sorted by their 63-bit Morton code in the points' bounding box
/// (ties, including non-finite points, by index).
fn morton_order(points: &[DVec3]) -> Vec<u32> {
    let bounds = Aabb::from_points(points.iter().filter(|p| p.is_finite()));
    let scale =
        (DVec3::splat(((1u64 << 21) - 1) as f64) / bounds.extent()).min(DVec3::splat(1e300));
    let mut keyed: Vec<(u64, u32)> = points
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let code = if p.is_finite() {
                let cell = ((p - bounds.min) * scale).max(DVec3::ZERO);
                spread(cell.x as u64) | spread(cell.y as u64) << 1 | spread(cell.z as u64) << 2
            } else {
                0
            };
            (code, i as u32)
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Spreads the low 21 bits of `x` to every third bit.
fn spread(x: u64) -> u64 {
    let mut x = x.min((1 << 21) - 1);
    x = (x | x << 32) & 0x001f_0000_0000_ffff;
    x = (x | x << 16) & 0x001f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_interleaves() {
        assert_eq!(spread(0b111), 0b1001001);
        assert_eq!(spread((1 << 21) - 1).count_ones(), 21);
    }

    #[test]
    fn order_is_a_permutation_and_local() {
        let points: Vec<DVec3> = (0..64)
            .map(|i| DVec3::new((i % 4) as f64, (i / 4 % 4) as f64, (i / 16) as f64))
            .rev()
            .collect();
        let mut order = morton_order(&points);
        // The first 8 cells along the curve form the 2×2×2 corner block at the origin.
        assert!(order[..8]
            .iter()
            .all(|&i| points[i as usize].max_element() <= 1.0));
        order.sort_unstable();
        assert_eq!(order, (0..64).collect::<Vec<u32>>());
        assert!(morton_order(&[]).is_empty());
    }

    #[test]
    fn map_along_the_curve_returns_results_in_index_order() {
        let mut rng = crate::rng::Rng::new(3);
        let mut points: Vec<DVec3> = (0..2000).map(|_| 50.0 * rng.normal_vec3()).collect();
        points[7] = DVec3::new(f64::NAN, 0.0, 0.0);
        let mapped = par_map_along_morton(&points, |i| (i, points[i].x.to_bits()));
        let expected: Vec<(usize, u64)> = (0..points.len())
            .map(|i| (i, points[i].x.to_bits()))
            .collect();
        assert_eq!(mapped, expected);
        assert!(par_map_along_morton(&[], |i| i).is_empty());
    }
}
