//! Initial FSTT radii (§4.2): minimum distance from each outer vertex to the skin (\[GBA*18\]),
//! undefined where the registered skull is farther than 2 mm from the raw extracted skull
//! (missing calvaria, Fig. 3), filled by harmonic interpolation (`Δr = 0`, cotangent Laplacian,
//! Dirichlet at the measured radii). Entry point: [`initial_radii`].
//!
//! Deviation (default [`InitialOptions::is_front_only`]): the minimum is taken over the skin in
//! front of the bone, i.e. in the half-space `(q − c)·n ≥ 0` of the vertex `c` with outward
//! normal `n` (each skin triangle clipped to it). A skin surface with interior sheets (the
//! Bielefeld mean skin continues into the mouth: oral lining behind the lips, 5–10 mm from the
//! maxilla and mandible through the bone) otherwise gives radii of 0.5–3 mm over the whole lower
//! face, where the outer skin is 10–15 mm away: offset dents 5–12 mm deep that Eq. (2) cannot
//! remove, since rule 1 prunes every correspondence farther than 1 mm and rule 4 rejects the rest
//! (the skin point nearest to a deep sphere-mesh point is the interior sheet). The paper's dents
//! (noisy skin vertices inside, §4.2) are the same effect at a smaller scale.

use super::{outer_faces, FsttError};
use crate::laplace::cotangent_laplacian;
use crate::mesh::Aabb;
use crate::mesh::{clean::submesh, topology::connected_components, TriMesh};
use crate::solve::harmonic_fill;
use crate::spatial::{closest_point_on_triangle, Bvh};
use crate::sphere_mesh::SphereBvh;
use glam::DVec3;
use rayon::prelude::*;

/// Options of [`initial_radii`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitialOptions {
    /// A skull vertex farther than this (mm) from the raw skull has no measured radius.
    pub raw_skull_tolerance: f64,
    /// Radii are raised to this floor (mm).
    pub radius_floor: f64,
    /// Minimum distance over the skin in front of the bone only (see the module docs); `false`:
    /// over the whole skin, as \[GBA*18\].
    pub is_front_only: bool,
}

impl Default for InitialOptions {
    fn default() -> Self {
        Self {
            raw_skull_tolerance: 2.0,
            radius_floor: crate::sphere_mesh::RADIUS_FLOOR,
            is_front_only: true,
        }
    }
}

/// Initial radii of a pair.
#[derive(Clone, Debug)]
pub struct InitialRadii {
    /// `#V` radii: finite on the FSTT region (vertices of faces whose corners are all outer),
    /// `NaN` elsewhere.
    pub radii: Vec<f64>,
    /// `#V` flags: the radius was measured (not filled).
    pub is_measured: Vec<bool>,
}

/// Initial radii `r̄` of `skull` (template topology, `#V`) against `skin` (any topology): min
/// distance on the outer region, harmonic fill where no radius is measured (a connected part of
/// the region without any measured radius gets the median measured radius), floor applied.
///
/// # Errors
/// [`FsttError`] for a mask of the wrong length, an empty skin or region, no measured radius at
/// all, or a failed fill.
pub fn initial_radii(
    skull: &TriMesh,
    skin: &TriMesh,
    is_outer: &[bool],
    raw_skull: Option<&TriMesh>,
    options: &InitialOptions,
) -> Result<InitialRadii, FsttError> {
    if is_outer.len() != skull.vertex_count() {
        return Err(FsttError::MaskLength {
            mask: is_outer.len(),
            vertices: skull.vertex_count(),
        });
    }
    if skin.faces.is_empty() {
        return Err(FsttError::EmptySkin);
    }
    let in_region = outer_faces(skull, is_outer).1;
    if !in_region.iter().any(|&b| b) {
        return Err(FsttError::EmptyRegion);
    }
    let skin_bvh = Bvh::new(skin);
    let front = options.is_front_only.then(|| FrontSkin::new(skin));
    let normals = skull.vertex_normals();
    let raw_bvh = raw_skull.filter(|m| !m.faces.is_empty()).map(Bvh::new);
    let measured: Vec<Option<f64>> = skull
        .positions
        .par_iter()
        .zip(normals.par_iter())
        .zip(in_region.par_iter())
        .map(|((&p, &n), &inside)| {
            if !inside {
                return None;
            }
            if let Some(raw) = &raw_bvh {
                raw.closest_point_within(p, options.raw_skull_tolerance)?;
            }
            match (&front, n.try_normalize()) {
                (Some(front), Some(n)) => front.distance(p, n),
                _ => skin_bvh.closest_point(p).map(|hit| hit.distance),
            }
        })
        .collect();
    let mut known: Vec<f64> = measured.iter().flatten().copied().collect();
    if known.is_empty() {
        return Err(FsttError::NothingMeasured);
    }
    known.sort_by(f64::total_cmp);
    let median = known[known.len() / 2];
    // Harmonic fill on the region's submesh, one Dirichlet value per unmeasured component.
    let (region, old_of_new) = submesh(skull, &in_region);
    let mut values: Vec<Option<f64>> = old_of_new.iter().map(|&v| measured[v as usize]).collect();
    let (component, count) = connected_components(&region);
    let mut has_known = vec![false; count];
    for (c, v) in component.iter().zip(&values) {
        has_known[*c as usize] |= v.is_some();
    }
    for (c, v) in component.iter().zip(values.iter_mut()) {
        if !has_known[*c as usize] && v.is_none() {
            *v = Some(median);
        }
    }
    let filled = harmonic_fill(cotangent_laplacian(&region).as_ref(), &values)?;
    let mut radii = vec![f64::NAN; skull.vertex_count()];
    for (&v, r) in old_of_new.iter().zip(filled) {
        radii[v as usize] = r.max(options.radius_floor);
    }
    Ok(InitialRadii {
        radii,
        is_measured: measured.iter().map(Option::is_some).collect(),
    })
}

/// The skin's triangles in a hierarchy for distances restricted to a half-space.
struct FrontSkin<'a> {
    skin: &'a TriMesh,
    bvh: SphereBvh,
}

impl<'a> FrontSkin<'a> {
    fn new(skin: &'a TriMesh) -> Self {
        let boxes: Vec<(Aabb, f64)> = (0..skin.faces.len())
            .map(|f| (Aabb::from_points(&skin.triangle(f)), 0.0))
            .collect();
        Self {
            skin,
            bvh: SphereBvh::new(&boxes),
        }
    }

    /// Distance from `c` to the skin in the half-space `(q − c)·n ≥ 0` (`n` unit), if any.
    fn distance(&self, c: DVec3, n: DVec3) -> Option<f64> {
        self.bvh
            .nearest(c, f64::INFINITY, f64::NEG_INFINITY, |f, _| {
                clipped_distance(c, n, self.skin.triangle(f as usize))
            })
            .map(|(d, _)| d)
    }
}

/// Distance from `c` to the part of the triangle in the half-space `(q − c)·n ≥ 0`, if any
/// (the triangle clipped by the plane, Sutherland–Hodgman, then fanned).
fn clipped_distance(c: DVec3, n: DVec3, corners: [DVec3; 3]) -> Option<f64> {
    let h = corners.map(|q| (q - c).dot(n));
    if h.iter().all(|&x| x >= 0.0) {
        let (q, _) = closest_point_on_triangle(c, corners[0], corners[1], corners[2]);
        return Some((q - c).length());
    }
    let mut polygon: Vec<DVec3> = Vec::with_capacity(4);
    for k in 0..3 {
        let (a, b) = (corners[k], corners[(k + 1) % 3]);
        let (ha, hb) = (h[k], h[(k + 1) % 3]);
        if ha >= 0.0 {
            polygon.push(a);
        }
        if (ha >= 0.0) != (hb >= 0.0) {
            polygon.push(a + (b - a) * (ha / (ha - hb)));
        }
    }
    if polygon.len() < 3 {
        // A corner or an edge on the plane only.
        return polygon.iter().map(|q| (*q - c).length()).reduce(f64::min);
    }
    (1..polygon.len() - 1)
        .map(|k| {
            let (q, _) = closest_point_on_triangle(c, polygon[0], polygon[k], polygon[k + 1]);
            (q - c).length()
        })
        .reduce(f64::min)
}
