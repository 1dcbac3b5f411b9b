//! Exact closest point on a triangle (and on a segment), with barycentric coordinates.
//!
//! [`closest_point_on_triangle`] follows Ericson, *Real-Time Collision Detection* §5.1.5: classify
//! `p` against the Voronoi regions of the three vertices, the three edges and the face using six
//! dot products, and project onto the one feature that owns it. Two additions make it robust:
//! every division is guarded (a zero denominator yields the feature's first endpoint), and
//! (near-)collinear triangles — where the region tests lose their meaning — are answered as the
//! closest of the three edges, which is exact for a collinear triangle.

use glam::DVec3;

/// A triangle with `|ab×ac|² ≤ this · ℓ⁴` (ℓ its longest edge), i.e. whose height is at most
/// 1e-7·ℓ, is treated as collinear: its interior is then within 1e-7·ℓ of an edge, so answering
/// with the closest edge point is exact to that tolerance.
const COLLINEAR_HEIGHT_SQUARED: f64 = 1e-14;

/// The point of triangle `abc` closest to `p` and its barycentric coordinates `[u, v, w]`
/// (`point = u·a + v·b + w·c`, `u + v + w = 1`, all ≥ 0).
///
/// Exact for every triangle, including needles and collinear or coincident corners. Among equally
/// close points of a degenerate triangle the one found first (edges ab, bc, ca) is returned.
#[inline]
pub fn closest_point_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, [f64; 3]) {
    closest_point_on_triangle_flagged(p, a, b, c, is_collinear(a, b, c))
}

/// Whether triangle `abc` is (nearly) collinear in the sense of `COLLINEAR_HEIGHT_SQUARED`
/// (coincident corners included).
#[inline]
pub(crate) fn is_collinear(a: DVec3, b: DVec3, c: DVec3) -> bool {
    let ab = b - a;
    let ac = c - a;
    let cross = ab.cross(ac).length_squared();
    let bc = c - b;
    let scale = ab
        .length_squared()
        .max(ac.length_squared())
        .max(bc.length_squared());
    cross <= COLLINEAR_HEIGHT_SQUARED * scale * scale
}

/// [`closest_point_on_triangle`] with the collinearity test precomputed (the BVH stores it).
#[inline]
pub(crate) fn closest_point_on_triangle_flagged(
    p: DVec3,
    a: DVec3,
    b: DVec3,
    c: DVec3,
    is_collinear: bool,
) -> (DVec3, [f64; 3]) {
    if is_collinear {
        return closest_point_on_edges(p, a, b, c);
    }
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = ratio(d1, d1 - d3);
        return (a + v * ab, [1.0 - v, v, 0.0]);
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = ratio(d2, d2 - d6);
        return (a + w * ac, [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    let e4 = d4 - d3;
    let e5 = d5 - d6;
    if va <= 0.0 && e4 >= 0.0 && e5 >= 0.0 {
        let w = ratio(e4, e4 + e5);
        return (b + w * (c - b), [0.0, 1.0 - w, w]);
    }
    let sum = va + vb + vc;
    if !(va >= 0.0 && vb >= 0.0 && vc >= 0.0 && sum > 0.0) {
        // Rounding put `p` in no region (possible only for very thin triangles).
        return closest_point_on_edges(p, a, b, c);
    }
    let v = vb / sum;
    let w = vc / sum;
    let u = (1.0 - v - w).max(0.0);
    (a + v * ab + w * ac, [u, v, w])
}

/// `numerator / denominator` for `0 ≤ numerator ≤ denominator`, 0 when the denominator is 0.
#[inline]
fn ratio(numerator: f64, denominator: f64) -> f64 {
    if denominator > 0.0 {
        (numerator / denominator).min(1.0)
    } else {
        0.0
    }
}

/// The point of segment `ab` closest to `p` and its parameter `t ∈ [0, 1]` (`point = a + t·(b−a)`;
/// `t = 0` for a zero-length segment).
#[inline]
pub fn closest_point_on_segment(p: DVec3, a: DVec3, b: DVec3) -> (DVec3, f64) {
    let ab = b - a;
    let t = ratio((p - a).dot(ab).max(0.0), ab.length_squared());
    (a + t * ab, t)
}

/// The closest point on the three edges of `abc` (the answer for a collinear triangle).
fn closest_point_on_edges(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> (DVec3, [f64; 3]) {
    let (q_ab, t_ab) = closest_point_on_segment(p, a, b);
    let (q_bc, t_bc) = closest_point_on_segment(p, b, c);
    let (q_ca, t_ca) = closest_point_on_segment(p, c, a);
    let mut best = (q_ab, [1.0 - t_ab, t_ab, 0.0]);
    let mut best_d2 = p.distance_squared(q_ab);
    let d2 = p.distance_squared(q_bc);
    if d2 < best_d2 {
        best = (q_bc, [0.0, 1.0 - t_bc, t_bc]);
        best_d2 = d2;
    }
    if p.distance_squared(q_ca) < best_d2 {
        best = (q_ca, [t_ca, 0.0, 1.0 - t_ca]);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Independent reference: the plane projection when it falls inside (solved by a 2×2 normal
    /// system), else the best of the three edges.
    fn reference_distance(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
        let ab = b - a;
        let ac = c - a;
        let ap = p - a;
        let (g11, g12, g22) = (ab.dot(ab), ab.dot(ac), ac.dot(ac));
        let det = g11 * g22 - g12 * g12;
        let mut best = f64::INFINITY;
        if det > 1e-9 * g11 * g22 {
            let (r1, r2) = (ab.dot(ap), ac.dot(ap));
            let v = (g22 * r1 - g12 * r2) / det;
            let w = (g11 * r2 - g12 * r1) / det;
            if v >= 0.0 && w >= 0.0 && v + w <= 1.0 {
                best = p.distance(a + v * ab + w * ac);
            }
        }
        for (s, e) in [(a, b), (b, c), (c, a)] {
            best = best.min(p.distance(closest_point_on_segment(p, s, e).0));
        }
        best
    }

    fn check(p: DVec3, a: DVec3, b: DVec3, c: DVec3) {
        let (q, [u, v, w]) = closest_point_on_triangle(p, a, b, c);
        let scale = 1.0 + p.abs().max_element() + a.abs().max(b.abs()).max(c.abs()).max_element();
        assert!(u >= 0.0 && v >= 0.0 && w >= 0.0, "{u} {v} {w}");
        assert!((u + v + w - 1.0).abs() < 1e-12);
        assert!((u * a + v * b + w * c - q).abs().max_element() < 1e-12 * scale);
        let reference = reference_distance(p, a, b, c);
        let distance = p.distance(q);
        assert!(
            (distance - reference).abs() <= 1e-9 * scale,
            "distance {distance} vs reference {reference} for p={p} a={a} b={b} c={c}"
        );
    }

    #[test]
    fn matches_reference_on_random_triangles() {
        let mut rng = Rng::new(11);
        for _ in 0..20_000 {
            let a = rng.in_box(DVec3::splat(-1.0), DVec3::splat(1.0));
            let b = rng.in_box(DVec3::splat(-1.0), DVec3::splat(1.0));
            let c = rng.in_box(DVec3::splat(-1.0), DVec3::splat(1.0));
            let p = rng.in_box(DVec3::splat(-3.0), DVec3::splat(3.0));
            check(p, a, b, c);
        }
    }

    #[test]
    fn degenerate_and_needle_triangles() {
        let mut rng = Rng::new(12);
        for i in 0..20_000 {
            let a = rng.in_box(DVec3::splat(-1.0), DVec3::splat(1.0));
            let b = rng.in_box(DVec3::splat(-1.0), DVec3::splat(1.0));
            let t = rng.range(-1.5, 2.5);
            let off = rng.unit_vec3() * [0.0, 1e-16, 1e-9, 1e-5][i % 4];
            let c = match i % 3 {
                0 => a + t * (b - a) + off, // collinear or needle
                1 => a + off,               // coincident corners
                _ => b + off,
            };
            let p = rng.in_box(DVec3::splat(-3.0), DVec3::splat(3.0));
            check(p, a, b, c);
            check(p, c, a, b);
            check(p, a, a, a);
        }
    }

    #[test]
    fn analytic_regions() {
        let (a, b, c) = (DVec3::ZERO, DVec3::X, DVec3::Y);
        let (q, bary) = closest_point_on_triangle(DVec3::new(0.25, 0.25, 2.0), a, b, c);
        assert_eq!(q, DVec3::new(0.25, 0.25, 0.0));
        assert_eq!(bary, [0.5, 0.25, 0.25]);
        let (q, bary) = closest_point_on_triangle(DVec3::new(-1.0, -1.0, 0.0), a, b, c);
        assert_eq!((q, bary), (a, [1.0, 0.0, 0.0]));
        let (q, _) = closest_point_on_triangle(DVec3::new(1.0, 1.0, 0.0), a, b, c);
        assert!((q - DVec3::new(0.5, 0.5, 0.0)).length() < 1e-15);
    }
}
