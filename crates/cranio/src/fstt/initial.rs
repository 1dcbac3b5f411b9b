//! Initial FSTT radii (§4.2): minimum distance from each outer vertex to the skin ([GBA*18]),
//! undefined where the registered skull is farther than 2 mm from the raw extracted skull
//! (missing calvaria, Fig. 3), filled by harmonic interpolation (`Δr = 0`, cotangent Laplacian,
//! Dirichlet at the measured radii).

use super::{outer_faces, FsttError};
use crate::laplace::cotangent_laplacian;
use crate::mesh::{clean::submesh, topology::connected_components, TriMesh};
use crate::solve::harmonic_fill;
use crate::spatial::Bvh;
use rayon::prelude::*;

/// Options of [`initial_radii`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitialOptions {
    /// A skull vertex farther than this (mm) from the raw skull has no measured radius.
    pub raw_skull_tolerance: f64,
    /// Radii are raised to this floor (mm).
    pub radius_floor: f64,
}

impl Default for InitialOptions {
    fn default() -> Self {
        Self {
            raw_skull_tolerance: 2.0,
            radius_floor: crate::sphere_mesh::RADIUS_FLOOR,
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
    let raw_bvh = raw_skull.filter(|m| !m.faces.is_empty()).map(Bvh::new);
    let measured: Vec<Option<f64>> = skull
        .positions
        .par_iter()
        .zip(in_region.par_iter())
        .map(|(&p, &inside)| {
            if !inside {
                return None;
            }
            if let Some(raw) = &raw_bvh {
                raw.closest_point_within(p, options.raw_skull_tolerance)?;
            }
            skin_bvh.closest_point(p).map(|hit| hit.distance)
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
