//! The marching-cubes case table, generated from the cube's geometry instead of typed in.
//!
//! Conventions (unit cube, cell-local):
//! - corner `c` in `0..8` sits at `(c & 1, (c >> 1) & 1, (c >> 2) & 1)`; bit `c` of a case index is
//!   set when corner `c` is *inside* (value < iso);
//! - edge `e` in `0..12` runs along axis `e / 4` from the corner with that axis bit 0 to the corner
//!   with it 1; `r = e % 4` holds the two other coordinates, lower axis first: x-edges `(y, z)`,
//!   y-edges `(x, z)`, z-edges `(x, y)`, each as `r = low + 2·high`;
//! - face `f` in `0..6` is the side `f % 2` of axis `f / 2`, outward normal `±e_axis`.
//!
//! Generation, per case: on every face, connect the face's edge crossings by segments (two crossings:
//! one segment; four crossings — the ambiguous checkerboard — cut off the two corners chosen by
//! [`AmbiguousFaces`]). The choice depends only on the face's four corner signs, so the two cells
//! sharing a face always agree on it: the surface has no cracks. Segments are directed so that the
//! surface's normal points from inside to outside; every crossing then has one incoming and one
//! outgoing segment, and the segments form disjoint directed loops. Each loop is a polygon,
//! triangulated by minimum-weight dynamic programming that never uses a diagonal between two
//! crossings on a common cube face (such a diagonal could be chosen by both cells sharing the face
//! and give a non-manifold edge). Orientation is inherited from the loop.

use super::AmbiguousFaces;
use glam::DVec3;
use std::sync::OnceLock;

/// The two corners of each edge, from the lower to the higher coordinate along its axis.
pub(super) const EDGE_CORNERS: [[usize; 2]; 12] = edge_corners();

const fn edge_corners() -> [[usize; 2]; 12] {
    let mut out = [[0usize; 2]; 12];
    let mut e = 0;
    while e < 12 {
        let axis = e / 4;
        let (low, high) = ((e % 4) & 1, (e % 4) >> 1);
        // Bits of the two axes other than `axis`, in increasing axis order.
        let (a1, a2) = match axis {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let base = (low << a1) | (high << a2);
        out[e] = [base, base | (1 << axis)];
        e += 1;
    }
    out
}

fn corner_position(c: usize) -> DVec3 {
    DVec3::new((c & 1) as f64, (c >> 1 & 1) as f64, (c >> 2 & 1) as f64)
}

fn edge_midpoint(e: usize) -> DVec3 {
    let [a, b] = EDGE_CORNERS[e];
    0.5 * (corner_position(a) + corner_position(b))
}

/// The four edges of face `f` (those whose two corners both lie on it).
fn face_edges(f: usize) -> Vec<usize> {
    let (axis, side) = (f / 2, f % 2);
    (0..12)
        .filter(|&e| EDGE_CORNERS[e].iter().all(|&c| (c >> axis & 1) == side))
        .collect()
}

/// Whether edges `a` and `b` lie on a common cube face.
pub(super) fn share_face(a: usize, b: usize) -> bool {
    (0..6).any(|f| {
        let edges = face_edges(f);
        edges.contains(&a) && edges.contains(&b)
    })
}

/// The common corner of two edges, if any.
fn common_corner(a: usize, b: usize) -> Option<usize> {
    EDGE_CORNERS[a]
        .iter()
        .copied()
        .find(|c| EDGE_CORNERS[b].contains(c))
}

/// Triangles (as cell-edge triples) of all 256 cases, flattened: case `k` owns
/// `triangles[offsets[k]..offsets[k + 1]]`.
pub(super) struct CaseTable {
    offsets: [u16; 257],
    triangles: Vec<[u8; 3]>,
}

impl CaseTable {
    #[inline]
    pub(super) fn triangles(&self, case: usize) -> &[[u8; 3]] {
        &self.triangles[self.offsets[case] as usize..self.offsets[case + 1] as usize]
    }

    fn generate(rule: AmbiguousFaces) -> Self {
        let mut offsets = [0u16; 257];
        let mut triangles = Vec::new();
        for case in 0..256 {
            for polygon in case_loops(case, rule) {
                triangles.extend(
                    triangulate(&polygon)
                        .into_iter()
                        .map(|t| t.map(|e| e as u8)),
                );
            }
            offsets[case + 1] = triangles.len() as u16;
        }
        Self { offsets, triangles }
    }
}

/// The table for `rule`, generated once.
pub(super) fn case_table(rule: AmbiguousFaces) -> &'static CaseTable {
    static SEPARATE_INSIDE: OnceLock<CaseTable> = OnceLock::new();
    static SEPARATE_OUTSIDE: OnceLock<CaseTable> = OnceLock::new();
    match rule {
        AmbiguousFaces::SeparateInside => SEPARATE_INSIDE.get_or_init(|| CaseTable::generate(rule)),
        AmbiguousFaces::SeparateOutside => {
            SEPARATE_OUTSIDE.get_or_init(|| CaseTable::generate(rule))
        }
    }
}

/// The directed face segments of `case`: `(from_edge, to_edge)` pairs.
pub(super) fn face_segments(case: usize, rule: AmbiguousFaces) -> Vec<(usize, usize)> {
    let inside = |c: usize| case >> c & 1 == 1;
    let mut segments = Vec::new();
    for f in 0..6 {
        let (axis, side) = (f / 2, f % 2);
        let normal = DVec3::AXES[axis] * if side == 1 { 1.0 } else { -1.0 };
        let edges = face_edges(f);
        let crossing: Vec<usize> = edges
            .iter()
            .copied()
            .filter(|&e| inside(EDGE_CORNERS[e][0]) != inside(EDGE_CORNERS[e][1]))
            .collect();
        let corners: Vec<usize> = (0..8).filter(|&c| (c >> axis & 1) == side).collect();
        let center = corners.iter().map(|&c| corner_position(c)).sum::<DVec3>() / 4.0;
        let pairs: Vec<(usize, usize)> = match crossing.len() {
            0 => Vec::new(),
            2 => vec![(crossing[0], crossing[1])],
            4 => {
                let cut_inside = rule == AmbiguousFaces::SeparateInside;
                corners
                    .iter()
                    .filter(|&&c| inside(c) == cut_inside)
                    .map(|&c| {
                        let mut at_corner = edges
                            .iter()
                            .copied()
                            .filter(|&e| EDGE_CORNERS[e].contains(&c));
                        (at_corner.next().unwrap(), at_corner.next().unwrap())
                    })
                    .collect()
            }
            n => unreachable!("a face has an even number of crossings, got {n}"),
        };
        for (p, q) in pairs {
            // `toward_outside`: in the face plane, from the inside region to the outside region.
            let toward_outside = match common_corner(p, q) {
                Some(c) if inside(c) => center - corner_position(c),
                Some(c) => corner_position(c) - center,
                None => {
                    let mean = |want: bool| {
                        corners
                            .iter()
                            .filter(|&&c| inside(c) == want)
                            .map(|&c| corner_position(c))
                            .sum::<DVec3>()
                            / 2.0
                    };
                    mean(false) - mean(true)
                }
            };
            // A surface with normal N bounded on this face runs along N × (−n_face)… which, with N
            // ≈ toward_outside, is toward_outside × n_face.
            let direction = toward_outside.cross(normal);
            if (edge_midpoint(q) - edge_midpoint(p)).dot(direction) > 0.0 {
                segments.push((p, q));
            } else {
                segments.push((q, p));
            }
        }
    }
    segments
}

/// The directed loops of crossing edges of `case`, each starting at its lowest edge; loops ordered
/// by their starting edge.
pub(super) fn case_loops(case: usize, rule: AmbiguousFaces) -> Vec<Vec<usize>> {
    let mut next = [usize::MAX; 12];
    for (p, q) in face_segments(case, rule) {
        assert_eq!(
            next[p],
            usize::MAX,
            "case {case}: edge {p} has two outgoing segments"
        );
        next[p] = q;
    }
    let mut visited = [false; 12];
    let mut loops = Vec::new();
    for start in 0..12 {
        if next[start] == usize::MAX || visited[start] {
            continue;
        }
        let mut polygon = Vec::new();
        let mut e = start;
        while !visited[e] {
            visited[e] = true;
            polygon.push(e);
            e = next[e];
            assert_ne!(e, usize::MAX, "case {case}: open segment chain");
        }
        assert_eq!(e, start, "case {case}: segments do not form a loop");
        loops.push(polygon);
    }
    loops
}

/// Minimum-weight triangulation of the polygon `polygon` (cell-edge ids, in loop order), keeping its
/// orientation. Diagonal weight: squared distance between the edge midpoints, plus a prohibitive
/// penalty for two edges on a common face.
fn triangulate(polygon: &[usize]) -> Vec<[usize; 3]> {
    let n = polygon.len();
    let weight = |i: usize, j: usize| -> f64 {
        if j == i + 1 || (i == 0 && j == n - 1) {
            return 0.0; // a side of the polygon
        }
        let (a, b) = (polygon[i], polygon[j]);
        let penalty = if share_face(a, b) { 1e6 } else { 0.0 };
        penalty + edge_midpoint(a).distance_squared(edge_midpoint(b))
    };
    // cost[i][j]: best triangulation of the sub-polygon i..=j (chord i–j excluded); split[i][j]: its apex.
    let mut cost = vec![vec![0.0f64; n]; n];
    let mut split = vec![vec![0usize; n]; n];
    for gap in 2..n {
        for i in 0..n - gap {
            let j = i + gap;
            // The first apex of minimal cost (strict `<`), so the table is reproducible.
            let best = (i + 1..j)
                .map(|k| (cost[i][k] + cost[k][j] + weight(i, k) + weight(k, j), k))
                .fold(
                    (f64::INFINITY, 0),
                    |best, c| if c.0 < best.0 { c } else { best },
                );
            cost[i][j] = best.0;
            split[i][j] = best.1;
        }
    }
    let mut triangles = Vec::with_capacity(n.saturating_sub(2));
    let mut stack = vec![(0, n - 1)];
    while let Some((i, j)) = stack.pop() {
        if j < i + 2 {
            continue;
        }
        let k = split[i][j];
        triangles.push([polygon[i], polygon[k], polygon[j]]);
        stack.push((k, j));
        stack.push((i, k));
    }
    triangles
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    const RULES: [AmbiguousFaces; 2] = [
        AmbiguousFaces::SeparateInside,
        AmbiguousFaces::SeparateOutside,
    ];

    #[test]
    fn edges_join_corners_that_differ_in_one_axis() {
        for (e, &[a, b]) in EDGE_CORNERS.iter().enumerate() {
            assert_eq!(b - a, 1 << (e / 4), "edge {e}");
        }
        for f in 0..6 {
            assert_eq!(face_edges(f).len(), 4);
        }
    }

    /// Every case's triangles form a disk-like patch per loop: each face segment is used once (in
    /// its direction), every other triangle edge twice in opposite directions, and no triangle edge
    /// joins two crossings of one face unless it is that face's segment.
    #[test]
    fn every_case_is_a_consistent_patch() {
        for rule in RULES {
            let table = case_table(rule);
            for case in 0..256 {
                let segments = face_segments(case, rule);
                let crossings = (0..12)
                    .filter(|&e| {
                        (case >> EDGE_CORNERS[e][0] & 1) != (case >> EDGE_CORNERS[e][1] & 1)
                    })
                    .count();
                let loops = case_loops(case, rule);
                let triangles = table.triangles(case);
                assert_eq!(triangles.len() + 2 * loops.len(), crossings, "case {case}");
                let mut directed: HashMap<(u8, u8), i32> = HashMap::new();
                for t in triangles {
                    for k in 0..3 {
                        *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
                    }
                }
                for (&(a, b), &count) in &directed {
                    assert_eq!(count, 1, "case {case}: half-edge {a}->{b} repeated");
                    let is_segment = segments.contains(&(a as usize, b as usize));
                    let has_twin = directed.contains_key(&(b, a));
                    assert!(is_segment != has_twin, "case {case}: edge {a}-{b}");
                    if !is_segment {
                        assert!(
                            !share_face(a as usize, b as usize),
                            "case {case}: diagonal {a}-{b} on a face"
                        );
                    }
                }
                assert_eq!(
                    directed
                        .keys()
                        .filter(|&&(a, b)| segments.contains(&(a as usize, b as usize)))
                        .count(),
                    segments.len()
                );
            }
        }
    }

    /// The complement of a case under the opposite ambiguity rule is the same surface with the
    /// opposite orientation.
    #[test]
    fn complement_under_the_other_rule_flips_orientation() {
        for case in 0..256 {
            let mut a = face_segments(case, AmbiguousFaces::SeparateInside);
            let mut b: Vec<(usize, usize)> =
                face_segments(255 - case, AmbiguousFaces::SeparateOutside)
                    .into_iter()
                    .map(|(p, q)| (q, p))
                    .collect();
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b, "case {case}");
        }
    }

    /// A single inside corner gives one triangle whose normal points away from that corner.
    #[test]
    fn single_corner_normal_points_outward() {
        for c in 0..8 {
            let table = case_table(AmbiguousFaces::SeparateInside);
            let triangles = table.triangles(1 << c);
            assert_eq!(triangles.len(), 1);
            let [a, b, d] = triangles[0].map(|e| edge_midpoint(e as usize));
            let normal = (b - a).cross(d - a);
            assert!(normal.dot(a - corner_position(c)) > 0.0, "corner {c}");
        }
    }
}
