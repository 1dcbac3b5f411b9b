//! FSTT offset of a skull as a sphere-mesh (§4.1, Eq. 1) or as a union of spheres (\[GBA*18\]).
//!
//! The facial soft tissue is one thickness radius per outer-skull vertex. Every skull triangle
//! whose three corners carry a radius, convolved with the barycentrically interpolated sphere, is
//! a *wedge* ([`wedge`]: exact closed-form distance, see its docs); the offset surface is the zero
//! set of the minimum wedge signed distance (Eq. 1), extracted by marching cubes ([`offset`]).
//!
//! Entry points:
//! - [`SphereMesh::new`] (wedges) / [`SphereMesh::union_of_spheres`] (one sphere per vertex, the
//!   baseline) from a `#V` skull and `#V` radii (`NaN` = vertex without radius);
//! - [`SphereMesh::signed_distance`], [`SphereMesh::signed_distance_clamped`] (narrow band),
//!   [`SphereMesh::closest`] (closest sphere-mesh point `s = c + r (p − c)/‖p − c‖` with its
//!   triangle and barycentric coordinates, §4.2), all pruned by a BVH over the primitives'
//!   sphere-swept boxes;
//! - [`offset_surface`] / [`sphere_mesh_offset`]: grid evaluation + marching cubes, outer
//!   component only ([`OffsetOptions`]).
//!
//! Radius floor: every radius is raised to [`SphereMeshOptions::radius_floor`] (default
//! [`RADIUS_FLOOR`] = 0.5 mm) when the sphere-mesh is built, so PCA instances whose radii dip
//! below zero still give a valid offset.

mod bvh;
pub mod offset;
#[cfg(test)]
mod tests;
pub mod wedge;

pub(crate) use bvh::{ray_triangle, SphereBvh};
pub use offset::{offset_surface, sphere_mesh_offset, OffsetOptions, OffsetSurface, Pruning};
pub use wedge::{Wedge, WedgeHit};

use crate::mesh::{Aabb, TriMesh};
use glam::DVec3;

/// Smallest radius a sphere-mesh uses, in mm (documented floor of §4.2 radii and PCA instances).
pub const RADIUS_FLOOR: f64 = 0.5;

/// Why a sphere-mesh could not be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SphereMeshError {
    /// The radii do not match the skull's vertices.
    #[error("{radii} radii for a skull of {vertices} vertices")]
    RadiusCount { radii: usize, vertices: usize },
    /// No triangle (or vertex, for a union of spheres) carries radii.
    #[error("no skull {what} carries a radius: the FSTT region is empty")]
    Empty { what: &'static str },
    /// A radius or position is infinite.
    #[error("vertex {vertex} has a non-finite position or an infinite radius")]
    NonFinite { vertex: usize },
}

/// Options of [`SphereMesh::new`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereMeshOptions {
    /// Radii below this are raised to it (mm); default [`RADIUS_FLOOR`].
    pub radius_floor: f64,
}

impl Default for SphereMeshOptions {
    fn default() -> Self {
        Self {
            radius_floor: RADIUS_FLOOR,
        }
    }
}

/// Which primitives a [`SphereMesh`] is made of.
#[derive(Clone, Debug)]
enum Primitives {
    /// One wedge per skull triangle with three radii (Eq. 1).
    Wedges(Vec<Wedge>),
    /// One sphere per vertex with a radius: `(centre, radius)`.
    Spheres(Vec<(DVec3, f64)>),
}

/// The closest point of a sphere-mesh to a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereMeshHit {
    /// Index of the primitive in this sphere-mesh (a hint for [`SphereMesh::closest_within`]).
    pub primitive: u32,
    /// Primitive index: for wedges the skull face index, for spheres the skull vertex index.
    pub source: u32,
    /// Minimiser on that primitive (for spheres: barycentric `[1, 0, 0]`).
    pub hit: WedgeHit,
    /// Closest point on the sphere-mesh surface.
    pub point: DVec3,
    /// Outward unit normal there.
    pub normal: DVec3,
}

/// A skull with FSTT radii as an implicit surface: wedges (§4.1) or a union of spheres.
#[derive(Clone, Debug)]
pub struct SphereMesh {
    primitives: Primitives,
    /// Skull face (wedges) or vertex (spheres) index of each primitive.
    sources: Vec<u32>,
    /// A cheap lower bound of each primitive's distance ([`Bound`]).
    bounding: Vec<Bound>,
    bvh: SphereBvh,
    bounds: Aabb,
}

impl SphereMesh {
    /// The sphere-mesh of `skull` (`#V` vertices) with `radii` (`#V`; `NaN` = no radius): one wedge
    /// per face whose three corners have radii. Radii are raised to the floor.
    ///
    /// # Errors
    /// [`SphereMeshError`] for a radius count mismatch, infinite data, or no wedge at all.
    pub fn new(
        skull: &TriMesh,
        radii: &[f64],
        options: &SphereMeshOptions,
    ) -> Result<Self, SphereMeshError> {
        let radii = checked_radii(skull, radii, options)?;
        let mut wedges = Vec::new();
        let mut sources = Vec::new();
        for (f, face) in skull.faces.iter().enumerate() {
            let r = face.map(|v| radii[v as usize]);
            if r.iter().all(|r| !r.is_nan()) {
                wedges.push(Wedge::new(skull.triangle(f), r));
                sources.push(f as u32);
            }
        }
        if wedges.is_empty() {
            return Err(SphereMeshError::Empty { what: "triangle" });
        }
        let bounding = wedges
            .iter()
            .map(|w| {
                let centre = (w.corners[0] + w.corners[1] + w.corners[2]) / 3.0;
                let spread = (0..3)
                    .map(|k| (w.corners[k] - centre).length())
                    .fold(0.0, f64::max);
                Bound {
                    centre,
                    normal: w.skeleton_normal(),
                    spread,
                    radius: max3(w.radii),
                }
            })
            .collect();
        let boxes: Vec<(Aabb, f64)> = wedges
            .iter()
            .map(|w| (Aabb::from_points(&w.corners), max3(w.radii)))
            .collect();
        Ok(Self::assemble(
            Primitives::Wedges(wedges),
            sources,
            bounding,
            &boxes,
        ))
    }

    /// The union of spheres of \[GBA*18\]: one sphere per vertex with a radius (the baseline).
    ///
    /// # Errors
    /// As [`SphereMesh::new`].
    pub fn union_of_spheres(
        skull: &TriMesh,
        radii: &[f64],
        options: &SphereMeshOptions,
    ) -> Result<Self, SphereMeshError> {
        let radii = checked_radii(skull, radii, options)?;
        let (spheres, sources): (Vec<(DVec3, f64)>, Vec<u32>) = radii
            .iter()
            .enumerate()
            .filter(|(_, r)| !r.is_nan())
            .map(|(v, &r)| ((skull.positions[v], r), v as u32))
            .unzip();
        if spheres.is_empty() {
            return Err(SphereMeshError::Empty { what: "vertex" });
        }
        let boxes: Vec<(Aabb, f64)> = spheres
            .iter()
            .map(|&(c, r)| (Aabb::from_points(&[c]), r))
            .collect();
        let bounding = spheres
            .iter()
            .map(|&(centre, radius)| Bound {
                centre,
                normal: DVec3::ZERO,
                spread: 0.0,
                radius,
            })
            .collect();
        Ok(Self::assemble(
            Primitives::Spheres(spheres),
            sources,
            bounding,
            &boxes,
        ))
    }

    fn assemble(
        primitives: Primitives,
        sources: Vec<u32>,
        bounding: Vec<Bound>,
        boxes: &[(Aabb, f64)],
    ) -> Self {
        let bounds = boxes
            .iter()
            .fold(Aabb::EMPTY, |acc, (b, r)| acc.union(b.expanded(*r)));
        Self {
            primitives,
            sources,
            bounding,
            bvh: SphereBvh::new(boxes),
            bounds,
        }
    }

    /// Number of primitives (wedges or spheres).
    pub fn len(&self) -> usize {
        self.sources.len()
    }

    /// Whether there are no primitives (never true for a successfully built sphere-mesh).
    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }

    /// Box holding the whole offset volume (skeletons grown by their radii).
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }

    /// Skull face (wedges) or vertex (spheres) index of every primitive.
    pub fn sources(&self) -> &[u32] {
        &self.sources
    }

    /// The wedges (empty for a union of spheres).
    pub fn wedges(&self) -> &[Wedge] {
        match &self.primitives {
            Primitives::Wedges(w) => w,
            Primitives::Spheres(_) => &[],
        }
    }

    #[inline]
    fn primitive_closest(&self, k: u32, x: DVec3) -> WedgeHit {
        match &self.primitives {
            Primitives::Wedges(w) => w[k as usize].closest(x),
            Primitives::Spheres(s) => {
                let (c, r) = s[k as usize];
                WedgeHit {
                    distance: (x - c).length() - r,
                    barycentric: [1.0, 0.0, 0.0],
                    center: c,
                    radius: r,
                }
            }
        }
    }

    #[inline]
    fn pruned_distance(&self, k: u32, x: DVec3, best: f64) -> Option<f64> {
        if self.bounding[k as usize].lower_bound(x) >= best {
            return None;
        }
        Some(self.primitive_closest(k, x).distance)
    }

    /// Eq. (1): the signed distance of `x` to the sphere-mesh (negative inside), exact.
    pub fn signed_distance(&self, x: DVec3) -> f64 {
        self.signed_distance_clamped(x, f64::INFINITY)
    }

    /// Eq. (1) clamped to `[−band, band]`: exact wherever `|dist(x)| < band`; otherwise `band` or
    /// `−band` with the right sign. Every primitive whose lower bound is `≥ band` is skipped, and
    /// the search stops as soon as some primitive is `< −band` away.
    pub fn signed_distance_clamped(&self, x: DVec3, band: f64) -> f64 {
        match self
            .bvh
            .nearest(x, band, -band, |k, best| self.pruned_distance(k, x, best))
        {
            Some((d, _)) => d.max(-band),
            None => band,
        }
    }

    /// [`Self::signed_distance_clamped`] starting from primitive `hint` (e.g. a neighbouring
    /// query's answer, which makes the BVH search prune much more): `(value, primitive)`, the
    /// value exact when in `(−band, band)`, else `≥ band` or `−band`; the primitive attaining it
    /// when one is below `band`.
    pub(crate) fn clamped_with_hint(
        &self,
        x: DVec3,
        band: f64,
        hint: Option<u32>,
    ) -> (f64, Option<u32>) {
        let (mut best, mut best_primitive) = (band, None);
        if let Some(k) = hint {
            let d = self.primitive_closest(k, x).distance;
            if d < best {
                (best, best_primitive) = (d, Some(k));
            }
            if best < -band {
                return (-band, best_primitive);
            }
        }
        match self
            .bvh
            .nearest(x, best, -band, |k, b| self.pruned_distance(k, x, b))
        {
            Some((d, k)) => (d.max(-band), Some(k)),
            None => (best.max(-band), best_primitive),
        }
    }

    /// Eq. (1) by a linear scan over all primitives (the unpruned reference).
    pub fn signed_distance_brute_force(&self, x: DVec3) -> f64 {
        (0..self.len() as u32)
            .map(|k| self.primitive_closest(k, x).distance)
            .fold(f64::INFINITY, f64::min)
    }

    /// The closest sphere-mesh point to `x` (§4.2, Fig. 4): the primitive minimising Eq. (1), its
    /// minimiser and `s = c + r (x − c)/‖x − c‖`. Ties go to the primitive found first.
    pub fn closest(&self, x: DVec3) -> Option<SphereMeshHit> {
        let (_, k) = self
            .bvh
            .nearest(x, f64::INFINITY, f64::NEG_INFINITY, |k, best| {
                self.pruned_distance(k, x, best)
            })?;
        Some(self.hit(k, x))
    }

    /// [`Self::closest`] when the closest sphere-mesh point is at most `max_distance` from `x`
    /// (`|Eq. (1)| ≤ max_distance`), else `None`; the same hit as [`Self::closest`] (same
    /// traversal order, only primitives provably farther than `max_distance` are skipped), much
    /// cheaper for queries far outside or deep inside. `hint` (a primitive index, e.g. the
    /// previous answer for the same query) is evaluated first, which tightens the search; on an
    /// exact tie the hint wins.
    pub fn closest_within(
        &self,
        x: DVec3,
        max_distance: f64,
        hint: Option<u32>,
    ) -> Option<SphereMeshHit> {
        // Just above `max_distance`, so that a hit at exactly `max_distance` is found.
        let cutoff = max_distance + max_distance.abs() * f64::EPSILON + f64::MIN_POSITIVE;
        let mut best = (cutoff, None);
        if let Some(k) = hint.filter(|&k| (k as usize) < self.len()) {
            let d = self.primitive_closest(k, x).distance;
            if d < -max_distance {
                return None;
            }
            if d < best.0 {
                best = (d, Some(k));
            }
        }
        let (d, k) = match self.bvh.nearest(x, best.0, -max_distance, |k, b| {
            self.pruned_distance(k, x, b)
        }) {
            Some(found) => found,
            None => (best.0, best.1?),
        };
        (d.abs() <= max_distance).then(|| self.hit(k, x))
    }

    fn hit(&self, k: u32, x: DVec3) -> SphereMeshHit {
        let hit = self.primitive_closest(k, x);
        let fallback = match &self.primitives {
            Primitives::Wedges(w) => w[k as usize].skeleton_normal(),
            Primitives::Spheres(_) => DVec3::Z,
        };
        let normal = hit.normal(x, fallback);
        SphereMeshHit {
            primitive: k,
            source: self.sources[k as usize],
            hit,
            point: hit.center + hit.radius * normal,
            normal,
        }
    }
}

/// A primitive's skeleton inside the disc of radius `spread` around `centre` in the plane through
/// it with unit `normal` (zero when degenerate or a sphere: then the ball of radius `spread`), its
/// radii ≤ `radius`.
#[derive(Clone, Copy, Debug)]
struct Bound {
    centre: DVec3,
    normal: DVec3,
    spread: f64,
    radius: f64,
}

impl Bound {
    /// `≤` the primitive's signed distance at `x`: with `h` the height of `x` over the plane and
    /// `ρ` its in-plane distance from the centre, every skeleton point is at least
    /// `√(max(ρ − spread, 0)² + h²)` away from `x`.
    #[inline]
    fn lower_bound(&self, x: DVec3) -> f64 {
        let v = x - self.centre;
        let h = v.dot(self.normal);
        let h2 = h * h;
        let rho = (v.length_squared() - h2).max(0.0).sqrt();
        let lateral = (rho - self.spread).max(0.0);
        (lateral * lateral + h2).sqrt() - self.radius
    }
}

fn max3(r: [f64; 3]) -> f64 {
    r[0].max(r[1]).max(r[2])
}

/// Radii checked against the skull and raised to the floor (`NaN` kept).
fn checked_radii(
    skull: &TriMesh,
    radii: &[f64],
    options: &SphereMeshOptions,
) -> Result<Vec<f64>, SphereMeshError> {
    if radii.len() != skull.vertex_count() {
        return Err(SphereMeshError::RadiusCount {
            radii: radii.len(),
            vertices: skull.vertex_count(),
        });
    }
    radii
        .iter()
        .zip(&skull.positions)
        .enumerate()
        .map(|(v, (&r, p))| {
            if r.is_nan() {
                Ok(f64::NAN)
            } else if r.is_infinite() || !p.is_finite() {
                Err(SphereMeshError::NonFinite { vertex: v })
            } else {
                Ok(r.max(options.radius_floor))
            }
        })
        .collect()
}
