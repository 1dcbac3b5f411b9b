//! Signed distance primitives and their smooth combinations (negative inside, mm), after the
//! closed forms collected by Inigo Quilez ("distance functions"). Ellipsoids use the usual
//! first-order bound `k0·(k0 − 1)/k1`, exact on the surface and good near it, which is all that
//! marching cubes and the surface projection of [`project_to_surface`] need.
//!
//! Combinations: [`smooth_union`] (polynomial smooth minimum) and [`smooth_subtract`]; a
//! [`sphere_trace`] ray query and a central-difference [`gradient`] for any `Fn(DVec3) -> f64`.

use glam::DVec3;

/// Ellipsoid centred at `center` with semi-axes `radii` (approximate distance, exact zero set).
pub fn ellipsoid(p: DVec3, center: DVec3, radii: DVec3) -> f64 {
    let q = p - center;
    let k0 = (q / radii).length();
    let k1 = (q / (radii * radii)).length();
    if k1 < 1e-12 {
        return -radii.min_element();
    }
    k0 * (k0 - 1.0) / k1
}

/// Capsule: all points within `radius` of the segment `a`–`b` (exact).
pub fn capsule(p: DVec3, a: DVec3, b: DVec3, radius: f64) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_squared().max(1e-300)).clamp(0.0, 1.0);
    p.distance(a + t * ab) - radius
}

/// Round cone: the convex hull of a sphere of radius `ra` at `a` and one of radius `rb` at `b`
/// (exact).
pub fn round_cone(p: DVec3, a: DVec3, b: DVec3, ra: f64, rb: f64) -> f64 {
    let ba = b - a;
    let l2 = ba.length_squared();
    let rr = ra - rb;
    let a2 = l2 - rr * rr;
    let il2 = 1.0 / l2;
    let pa = p - a;
    let y = pa.dot(ba);
    let z = y - l2;
    let x2 = (pa * l2 - ba * y).length_squared();
    let y2 = y * y * l2;
    let z2 = z * z * l2;
    let k = rr.signum() * rr * rr * x2;
    if z.signum() * a2 * z2 > k {
        return (x2 + z2).sqrt() * il2 - rb;
    }
    if y.signum() * a2 * y2 < k {
        return (x2 + y2).sqrt() * il2 - ra;
    }
    ((x2 * a2 * il2).sqrt() + y * rr) * il2 - ra
}

/// Polynomial smooth minimum of two distances with blend radius `k` (`k = 0`: plain min).
pub fn smooth_union(a: f64, b: f64, k: f64) -> f64 {
    if k <= 0.0 {
        return a.min(b);
    }
    let h = (0.5 + 0.5 * (b - a) / k).clamp(0.0, 1.0);
    b + (a - b) * h - k * h * (1.0 - h)
}

/// `a` with `b` removed, creases rounded with radius `k`: the smooth maximum of `a` and `−b`.
pub fn smooth_subtract(a: f64, b: f64, k: f64) -> f64 {
    -smooth_union(-a, b, k)
}

/// Smooth union of many distances (folded left to right, so deterministic).
pub fn smooth_union_all(values: impl IntoIterator<Item = f64>, k: f64) -> f64 {
    values.into_iter().fold(f64::INFINITY, |acc, d| {
        if acc.is_infinite() {
            d
        } else {
            smooth_union(acc, d, k)
        }
    })
}

/// Central-difference gradient of `sdf` at `p` with step `h`.
pub fn gradient(sdf: &impl Fn(DVec3) -> f64, p: DVec3, h: f64) -> DVec3 {
    let dx = DVec3::new(h, 0.0, 0.0);
    let dy = DVec3::new(0.0, h, 0.0);
    let dz = DVec3::new(0.0, 0.0, h);
    DVec3::new(
        sdf(p + dx) - sdf(p - dx),
        sdf(p + dy) - sdf(p - dy),
        sdf(p + dz) - sdf(p - dz),
    ) / (2.0 * h)
}

/// Moves `p` onto the zero set of `sdf` by `iterations` Newton steps along the gradient.
pub fn project_to_surface(sdf: &impl Fn(DVec3) -> f64, mut p: DVec3, iterations: usize) -> DVec3 {
    for _ in 0..iterations {
        let g = gradient(sdf, p, 0.05);
        let g2 = g.length_squared();
        if g2 < 1e-12 {
            break;
        }
        let step = sdf(p) / g2;
        // Distances here are bounded by a voxel; a larger step means a bad gradient.
        if !step.is_finite() || step.abs() * g2.sqrt() > 5.0 {
            break;
        }
        p -= step * g;
    }
    p
}

/// First point where the ray `origin + s·direction` (unit direction, `0 ≤ s ≤ max_distance`)
/// enters the solid `sdf < 0`, by sphere tracing; `None` if it stays outside. `origin` must be
/// outside.
pub fn sphere_trace(
    sdf: &impl Fn(DVec3) -> f64,
    origin: DVec3,
    direction: DVec3,
    max_distance: f64,
) -> Option<DVec3> {
    let mut s = 0.0;
    // The approximate distances can overestimate slightly; step by a safety fraction.
    while s <= max_distance {
        let p = origin + s * direction;
        let d = sdf(p);
        if d < 0.01 {
            return Some(p);
        }
        s += (0.8 * d).max(0.01);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn primitives_vanish_on_their_surfaces_and_have_the_right_sign() {
        let c = DVec3::new(1.0, 2.0, 3.0);
        let r = DVec3::new(3.0, 5.0, 7.0);
        assert!(ellipsoid(c + DVec3::new(3.0, 0.0, 0.0), c, r).abs() < 1e-12);
        assert!(ellipsoid(c + DVec3::new(0.0, 0.0, 7.0), c, r).abs() < 1e-12);
        assert!(ellipsoid(c, c, r) < 0.0);
        assert!((ellipsoid(c + DVec3::new(0.0, 9.0, 0.0), c, r) - 4.0).abs() < 1e-9);
        let (a, b) = (DVec3::ZERO, DVec3::new(0.0, 10.0, 0.0));
        assert!((capsule(DVec3::new(5.0, 5.0, 0.0), a, b, 2.0) - 3.0).abs() < 1e-12);
        assert!((capsule(DVec3::new(0.0, 13.0, 0.0), a, b, 2.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn round_cone_matches_brute_force_distance_to_the_hull_of_two_spheres() {
        let (a, b, ra, rb) = (DVec3::ZERO, DVec3::new(0.0, 0.0, 20.0), 6.0, 2.0);
        // Brute force: the solid is the union of spheres along the segment with linear radius
        // (a superset-free description of the hull of two spheres when sampled finely).
        let brute = |p: DVec3| -> f64 {
            (0..=4000)
                .map(|i| {
                    let t = i as f64 / 4000.0;
                    p.distance(a.lerp(b, t)) - (ra + (rb - ra) * t)
                })
                .fold(f64::INFINITY, f64::min)
        };
        let mut rng = Rng::new(4);
        for _ in 0..200 {
            let p = rng.in_box(DVec3::splat(-15.0), DVec3::splat(30.0));
            let exact = round_cone(p, a, b, ra, rb);
            // The union of spheres lies inside the hull, so brute ≥ exact, and they agree
            // outside the tangent region within the sampling error.
            assert!(brute(p) >= exact - 1e-6, "{p}");
            if exact > 0.0 {
                assert!(brute(p) - exact < 0.35, "{p}: {} vs {exact}", brute(p));
            }
        }
    }

    #[test]
    fn smooth_union_is_below_both_and_equals_min_far_apart() {
        assert_eq!(smooth_union(1.0, 5.0, 2.0), 1.0);
        assert!(smooth_union(1.0, 1.0, 2.0) < 1.0);
        assert_eq!(smooth_union(1.0, 1.5, 0.0), 1.0);
        assert_eq!(smooth_subtract(-3.0, 10.0, 1.0), -3.0);
        assert!(smooth_subtract(-3.0, -5.0, 1.0) >= 5.0);
    }

    #[test]
    fn projection_and_sphere_trace_land_on_the_surface() {
        let sphere = |p: DVec3| ellipsoid(p, DVec3::ZERO, DVec3::new(10.0, 10.0, 10.0));
        let p = project_to_surface(&sphere, DVec3::new(3.0, 4.0, 12.0), 5);
        assert!(sphere(p).abs() < 1e-9);
        let hit = sphere_trace(&sphere, DVec3::new(0.0, 0.0, 50.0), -DVec3::Z, 100.0).unwrap();
        assert!((hit.z - 10.0).abs() < 0.02);
        assert!(sphere_trace(&sphere, DVec3::new(20.0, 0.0, 50.0), -DVec3::Z, 100.0).is_none());
    }
}
