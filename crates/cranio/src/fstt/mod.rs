//! FSTT radii of a skull/skin pair (§4.2): outer-skull region, initial radii, Eq. (2).
//!
//! One thickness radius per outer-skull vertex (`#V` radii, `NaN` off the region). Steps:
//! 1. [`outer_region`]: which template vertices carry a radius (rays to the skin, see [`outer`]),
//!    or a `skull_outer` mask; the FSTT region is the faces with three outer corners;
//! 2. [`initial_radii`]: min distance to the skin in front of the bone (a documented deviation,
//!    see [`initial`]), undefined where the registered skull is farther
//!    than 2 mm from the raw extracted skull, harmonic fill there;
//! 3. [`optimize_radii`]: Eq. (2), alternating pruned sphere-mesh correspondences and a sparse
//!    solve under the λ schedule 1 → 0.1, one [`FitState`] per round.
//!
//! [`estimate_radii`] runs all three. [`face_region`] marks the skin an offset can represent
//! (evaluation of the Fig. 1 story, [`face`]). Every radius is kept ≥ the floor
//! ([`crate::sphere_mesh::RADIUS_FLOOR`], 0.5 mm).

pub mod face;
pub mod initial;
pub mod optimize;
pub mod outer;
#[cfg(test)]
mod tests;

pub use face::{bone_beneath, face_region, face_rms, outer_sheet_rms, FaceRegionOptions};
pub use initial::{initial_radii, InitialOptions, InitialRadii};
pub use optimize::{optimize_radii, FitState, OptimizeOptions, OptimizedRadii, PruningRules};
pub use outer::{outer_region, OuterRegionOptions};

use crate::mesh::TriMesh;

/// Why FSTT radii could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum FsttError {
    #[error("mask or radii have {mask} entries for a skull of {vertices} vertices")]
    MaskLength { mask: usize, vertices: usize },
    #[error("the skin has no triangles")]
    EmptySkin,
    #[error("the FSTT region is empty (no skull triangle has three outer corners)")]
    EmptyRegion,
    #[error("no outer skull vertex is within the raw-skull tolerance: no radius can be measured")]
    NothingMeasured,
    #[error(transparent)]
    Solve(#[from] crate::solve::SolveError),
    #[error(transparent)]
    SphereMesh(#[from] crate::sphere_mesh::SphereMeshError),
}

/// Options of [`estimate_radii`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FsttOptions {
    pub outer: OuterRegionOptions,
    pub initial: InitialOptions,
    pub optimize: OptimizeOptions,
    /// Stop after the initial radii (`--no-optimize`).
    pub is_initial_only: bool,
}

/// Radii of a pair and how they were obtained.
#[derive(Clone, Debug)]
pub struct FsttRadii {
    /// `#V` final radii (`NaN` off the region).
    pub radii: Vec<f64>,
    /// `#V` initial radii `r̄`.
    pub initial: Vec<f64>,
    /// `#V` outer flags used.
    pub is_outer: Vec<bool>,
    /// `#V`: radius measured (not harmonically filled).
    pub is_measured: Vec<bool>,
    /// Eq. (2) rounds (empty with `is_initial_only`).
    pub states: Vec<FitState>,
}

/// FSTT radii of `skull` (template topology) against `skin` (any topology); `raw_skull` marks
/// missing bone (radii there are filled), `is_outer` overrides the computed outer region.
///
/// # Errors
/// As [`initial_radii`] and [`optimize_radii`].
pub fn estimate_radii(
    skull: &TriMesh,
    skin: &TriMesh,
    raw_skull: Option<&TriMesh>,
    is_outer: Option<&[bool]>,
    options: &FsttOptions,
) -> Result<FsttRadii, FsttError> {
    let is_outer = match is_outer {
        Some(mask) => mask.to_vec(),
        None => outer_region(skull, skin, &options.outer),
    };
    let initial = initial_radii(skull, skin, &is_outer, raw_skull, &options.initial)?;
    let (radii, states) = if options.is_initial_only {
        (initial.radii.clone(), Vec::new())
    } else {
        let result = optimize_radii(skull, skin, &initial.radii, &options.optimize)?;
        (result.radii, result.states)
    };
    Ok(FsttRadii {
        radii,
        initial: initial.radii,
        is_outer,
        is_measured: initial.is_measured,
        states,
    })
}

/// Faces whose three corners are outer, and the vertices they use: `(#F flags, #V flags)`.
pub(crate) fn outer_faces(skull: &TriMesh, is_outer: &[bool]) -> (Vec<bool>, Vec<bool>) {
    let mut in_region = vec![false; skull.vertex_count()];
    let faces = skull
        .faces
        .iter()
        .map(|face| {
            let inside = face.iter().all(|&v| is_outer[v as usize]);
            if inside {
                for &v in face {
                    in_region[v as usize] = true;
                }
            }
            inside
        })
        .collect();
    (faces, in_region)
}
