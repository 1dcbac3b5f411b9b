//! Exact signed distance to one sphere-mesh wedge (Eq. 1 of §4.1) and its closest point.
//!
//! A wedge is the skeleton triangle `(c₁, c₂, c₃)` swept by a sphere whose radius is interpolated
//! barycentrically from `(r₁, r₂, r₃)`. Its signed distance at `x` is
//!
//! `f(x) = min_{α ∈ Δ²} ‖x − c(α)‖ − r(α)`,  `c(α) = Σ αᵢcᵢ`, `r(α) = Σ αᵢrᵢ`.
//!
//! # Method (closed form, no iteration)
//! `α ↦ ‖x − c(α)‖` is convex (a norm of an affine map) and `r` is linear, so `f` is a convex
//! minimisation over the simplex: any stationary point is the global minimum, and when none lies
//! inside the simplex the minimum is on its boundary. We therefore
//! 1. solve for the interior stationary point in closed form: with the in-plane radius gradient
//!    `g` (`g·(c₂−c₁) = r₂−r₁`, `g·(c₃−c₁) = r₃−r₁`, `g` in the plane) stationarity says the unit
//!    direction `d = (x − q)/‖x − q‖` has tangential part `−g`, so it exists iff `‖g‖ < 1`; then
//!    `d = −g ± √(1−‖g‖²) n` (the sign of `x`'s side), `‖x − q‖ = |(x − c₁)·n| / √(1−‖g‖²)`, and
//!    `q = x − ‖x − q‖ d`. If `q`'s barycentrics are in the simplex, that is the answer (for `x`
//!    on the skeleton this gives `q = x` and the distance `−r(x)`);
//! 2. otherwise take the best of the three edges, each a 1-D convex problem solved exactly: along
//!    an edge of length `L` with radius slope `k = Δr/L`, `‖k‖ ≥ 1` makes the function monotone
//!    (one end sphere contains the other: the minimum is at an endpoint), else the minimiser is
//!    `t = s₀ + kρ/(L√(1−k²))` clamped to `[0, 1]` (`s₀`: projection parameter of `x`, `ρ`: its
//!    distance to the edge's line).
//!
//! Degenerate (collinear or coincident) skeletons have no interior stationary point to look for:
//! when `α ↦ c(α)` is not injective, moving inside the simplex along its kernel keeps `c` fixed
//! and changes `r` linearly, so some boundary point is at least as good; step 2 alone is exact.

use glam::DVec3;

/// A triangle whose squared doubled area is below this times its longest edge⁴ is degenerate.
const DEGENERATE_AREA_SQUARED: f64 = 1e-14;

/// The closest point of a wedge to a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WedgeHit {
    /// Signed distance `‖x − c‖ − r` (negative inside the wedge).
    pub distance: f64,
    /// Barycentric coordinates `[α, β, γ]` of the minimiser on the skeleton triangle.
    pub barycentric: [f64; 3],
    /// Skeleton point `c = αc₁ + βc₂ + γc₃`.
    pub center: DVec3,
    /// Interpolated radius `r = αr₁ + βr₂ + γr₃`.
    pub radius: f64,
}

impl WedgeHit {
    /// Outward unit normal of the sphere-mesh at the closest point, `(x − c)/‖x − c‖`; when `x` is
    /// on the skeleton (direction undefined) `fallback` (e.g. the skeleton normal).
    pub fn normal(&self, x: DVec3, fallback: DVec3) -> DVec3 {
        (x - self.center).try_normalize().unwrap_or(fallback)
    }

    /// The closest point on the sphere-mesh, `s = c + r (x − c)/‖x − c‖` (Fig. 4).
    pub fn surface_point(&self, x: DVec3, fallback: DVec3) -> DVec3 {
        self.center + self.radius * self.normal(x, fallback)
    }
}

/// One wedge with its precomputed frame: corners, radii, unit normal, in-plane radius gradient.
#[derive(Clone, Copy, Debug)]
pub struct Wedge {
    /// Skeleton corners `c₁, c₂, c₃`.
    pub corners: [DVec3; 3],
    /// Corner radii `r₁, r₂, r₃` (≥ 0).
    pub radii: [f64; 3],
    e1: DVec3,
    e2: DVec3,
    /// Unit normal `(c₂−c₁)×(c₃−c₁)/‖…‖`, zero for a degenerate skeleton.
    normal: DVec3,
    /// Inverse Gram matrix `[[g11, g12], [g12, g22]]` of `(e1, e2)`.
    inverse_gram: [f64; 3],
    /// In-plane gradient of the radius.
    gradient: DVec3,
    is_degenerate: bool,
}

impl Wedge {
    /// The wedge of skeleton triangle `corners` with corner `radii`.
    pub fn new(corners: [DVec3; 3], radii: [f64; 3]) -> Self {
        let [c1, c2, c3] = corners;
        let (e1, e2) = (c2 - c1, c3 - c1);
        let cross = e1.cross(e2);
        let longest = e1
            .length_squared()
            .max(e2.length_squared())
            .max((c3 - c2).length_squared());
        let area_squared = cross.length_squared();
        // NaN-safe: a non-finite area counts as degenerate.
        let is_degenerate =
            area_squared.is_nan() || area_squared <= DEGENERATE_AREA_SQUARED * longest * longest;
        let (normal, inverse_gram, gradient) = if is_degenerate {
            (DVec3::ZERO, [0.0; 3], DVec3::ZERO)
        } else {
            let (g11, g12, g22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
            let det = g11 * g22 - g12 * g12;
            let inverse = [g22 / det, -g12 / det, g11 / det];
            let (d1, d2) = (radii[1] - radii[0], radii[2] - radii[0]);
            let a = inverse[0] * d1 + inverse[1] * d2;
            let b = inverse[1] * d1 + inverse[2] * d2;
            (cross.normalize(), inverse, a * e1 + b * e2)
        };
        Self {
            corners,
            radii,
            e1,
            e2,
            normal,
            inverse_gram,
            gradient,
            is_degenerate,
        }
    }

    /// Unit normal of the skeleton triangle (zero when degenerate).
    pub fn skeleton_normal(&self) -> DVec3 {
        self.normal
    }

    /// Whether the skeleton is (nearly) collinear or has coincident corners.
    pub fn is_degenerate(&self) -> bool {
        self.is_degenerate
    }

    /// Signed distance from `x` to the wedge and its minimiser (Eq. 1 for one wedge), exact.
    pub fn closest(&self, x: DVec3) -> WedgeHit {
        if !self.is_degenerate {
            if let Some(hit) = self.interior(x) {
                return hit;
            }
        }
        let [c1, c2, c3] = self.corners;
        let [r1, r2, r3] = self.radii;
        let a = edge_closest(x, c1, c2, r1, r2);
        let b = edge_closest(x, c2, c3, r2, r3);
        let c = edge_closest(x, c3, c1, r3, r1);
        let mut best = WedgeHit {
            distance: a.0,
            barycentric: [1.0 - a.1, a.1, 0.0],
            center: c1 + a.1 * (c2 - c1),
            radius: r1 + a.1 * (r2 - r1),
        };
        if b.0 < best.distance {
            best = WedgeHit {
                distance: b.0,
                barycentric: [0.0, 1.0 - b.1, b.1],
                center: c2 + b.1 * (c3 - c2),
                radius: r2 + b.1 * (r3 - r2),
            };
        }
        if c.0 < best.distance {
            best = WedgeHit {
                distance: c.0,
                barycentric: [c.1, 0.0, 1.0 - c.1],
                center: c3 + c.1 * (c1 - c3),
                radius: r3 + c.1 * (r1 - r3),
            };
        }
        best
    }

    /// The interior stationary point, if it lies in the (closed) simplex.
    fn interior(&self, x: DVec3) -> Option<WedgeHit> {
        let g2 = self.gradient.length_squared();
        if g2 >= 1.0 {
            return None;
        }
        let lift = (1.0 - g2).sqrt();
        let height = (x - self.corners[0]).dot(self.normal);
        let side = if height < 0.0 { -1.0 } else { 1.0 };
        let direction = -self.gradient + side * lift * self.normal;
        let q = x - (height.abs() / lift) * direction;
        let w = q - self.corners[0];
        let (w1, w2) = (w.dot(self.e1), w.dot(self.e2));
        let [i11, i12, i22] = self.inverse_gram;
        let beta = i11 * w1 + i12 * w2;
        let gamma = i12 * w1 + i22 * w2;
        let alpha = 1.0 - beta - gamma;
        if alpha < 0.0 || beta < 0.0 || gamma < 0.0 {
            return None;
        }
        let center = self.corners[0] + beta * self.e1 + gamma * self.e2;
        let radius = alpha * self.radii[0] + beta * self.radii[1] + gamma * self.radii[2];
        Some(WedgeHit {
            distance: (x - center).length() - radius,
            barycentric: [alpha, beta, gamma],
            center,
            radius,
        })
    }
}

/// Minimum over `t ∈ [0, 1]` of `‖x − (a + t(b − a))‖ − (ra + t(rb − ra))`: `(value, t)`.
#[inline]
fn edge_closest(x: DVec3, a: DVec3, b: DVec3, ra: f64, rb: f64) -> (f64, f64) {
    let e = b - a;
    let w = x - a;
    let length_squared = e.length_squared();
    let dr = rb - ra;
    let value = |t: f64| (w - t * e).length() - (ra + t * dr);
    if length_squared.is_nan() || length_squared <= 0.0 {
        // Coincident ends: the distance to the point is fixed; the larger radius wins.
        let t = if dr > 0.0 { 1.0 } else { 0.0 };
        return (value(t), t);
    }
    let length = length_squared.sqrt();
    let k = dr / length;
    let t = if k >= 1.0 {
        1.0
    } else if k <= -1.0 {
        0.0
    } else {
        let s0 = w.dot(e) / length_squared;
        let rho = (w - s0 * e).length();
        (s0 + k * rho / (length * (1.0 - k * k).sqrt())).clamp(0.0, 1.0)
    };
    (value(t), t)
}

/// Signed distance to a sphere, `B(x, c, r) = ‖x − c‖ − r`.
#[inline]
pub fn sphere_distance(x: DVec3, center: DVec3, radius: f64) -> f64 {
    (x - center).length() - radius
}
