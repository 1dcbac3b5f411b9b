//! The skull: threshold, largest bone component, cut plane below the skull, cavity filling,
//! surface. See [`skull_mask`] and [`automatic_cut_z`].

use std::time::Instant;

use glam::DVec3;
use rayon::prelude::*;

use super::mask::{Connectivity, Mask, PAD};
use super::skin::thresholded;
use super::surface::{self, SurfaceOptions};
use super::{ExtractError, ExtractOptions, Stage, TissueReport, Volume};
use crate::mesh::TriMesh;

/// Left-right width of a slice, relative to the widest, below which the automatic cut falls.
pub const CUT_WIDTH_FRACTION: f64 = 0.4;

/// The cut plane used for the skull.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cut {
    /// World z (mm) below which bone was removed; `None`: nothing was cut.
    pub z: Option<f64>,
    pub is_automatic: bool,
}

/// The automatic cut plane for a bone mask: scanning the axial slices (⟂ the voxel axis closest
/// to world z) from the widest one downwards (towards −z), the first slice whose left-right
/// (world x) extent of bone is below [`CUT_WIDTH_FRACTION`] of the widest starts the part to
/// remove — the spine is much narrower than the skull and the mandible. Returns the world z
/// halfway between that slice and the one above it, or `None` when no slice is that narrow.
pub fn automatic_cut_z(volume: &Volume, bone: &Mask) -> Option<f64> {
    let (axis, _) = volume.superior_axis();
    let n = volume.dims[axis];
    let affine = volume.world_from_voxel;
    let empty = vec![(f64::INFINITY, f64::NEG_INFINITY); n];
    let [wx, wy, _] = bone.dims;
    // Per work-grid slab, then merged (min and max are exact, so the order does not matter).
    let x_range = (0..bone.dims[2])
        .into_par_iter()
        .map(|k| {
            let mut x_range = empty.clone();
            for w in k * wx * wy..(k + 1) * wx * wy {
                if bone.contains(w) {
                    let c = bone.coordinates(w).map(|v| (v - PAD) as f64);
                    let x = affine.transform_point3(DVec3::from_array(c)).x;
                    let slice = &mut x_range[(c[axis]) as usize];
                    *slice = (slice.0.min(x), slice.1.max(x));
                }
            }
            x_range
        })
        .reduce(
            || empty.clone(),
            |a, b| {
                a.iter()
                    .zip(&b)
                    .map(|(p, q)| (p.0.min(q.0), p.1.max(q.1)))
                    .collect()
            },
        );
    let centre_z = |s: usize| {
        let mut c = volume.dims.map(|d| (d as f64 - 1.0) / 2.0);
        c[axis] = s as f64;
        affine.transform_point3(DVec3::from_array(c)).z
    };
    // Slices ordered from superior to inferior.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| centre_z(b).total_cmp(&centre_z(a)));
    let width = |s: usize| (x_range[s].1 - x_range[s].0).max(0.0);
    let widest = order
        .iter()
        .copied()
        .reduce(|a, b| if width(b) > width(a) { b } else { a })?;
    let max_width = width(widest);
    if max_width <= 0.0 {
        return None;
    }
    let from = order.iter().position(|&s| s == widest)?;
    order[from..]
        .windows(2)
        .find(|pair| width(pair[1]) < CUT_WIDTH_FRACTION * max_width)
        .map(|pair| 0.5 * (centre_z(pair[0]) + centre_z(pair[1])))
}

/// The skull mask of `volume` on the work grid, the cut used, and the report's mask fields.
///
/// 1. `value ≥ bone_threshold` inside the crop; largest 26-connected component;
/// 2. bone below the cut plane (`cut_z`, else [`automatic_cut_z`]) removed; largest component
///    again (the cut detaches vertebrae and the hyoid);
/// 3. enclosed background regions filled: up to `max_cavity_ml` (diploë, sinus interiors), or
///    all of them with `is_outer_only`.
pub fn skull_mask(
    volume: &Volume,
    options: &ExtractOptions,
    crop: Option<(f64, f64)>,
    report: &mut TissueReport,
) -> (Mask, Cut) {
    let mut bone = thresholded(volume, options.bone_threshold, crop);
    report.thresholded_voxels = bone.count();
    let mut note_removed = |removed: Option<(usize, usize)>| {
        if let Some((components, voxels)) = removed {
            report.components_removed += components;
            report.component_voxels_removed += voxels;
        }
    };
    note_removed(bone.keep_largest_component(Connectivity::TwentySix));
    let cut = match options.cut_z {
        Some(z) => Cut {
            z: Some(z),
            is_automatic: false,
        },
        None => Cut {
            z: automatic_cut_z(volume, &bone),
            is_automatic: true,
        },
    };
    if let Some(cut_z) = cut.z {
        let before = bone.count();
        let affine = volume.world_from_voxel;
        bone.retain(|w| {
            let c = bone_coordinates(volume.dims, w);
            affine.transform_point3(c).z >= cut_z
        });
        let below = before - bone.count();
        note_removed(bone.keep_largest_component(Connectivity::TwentySix));
        report.component_voxels_removed += below;
    }
    let voxel_mm3 = volume.world_from_voxel.matrix3.determinant().abs();
    let max_voxels = if options.is_outer_only {
        usize::MAX
    } else {
        (options.max_cavity_ml * 1000.0 / voxel_mm3.max(1e-12)) as usize
    };
    let (_, filled) = bone.fill_cavities(max_voxels);
    report.filled_voxels = filled;
    report.kept_voxels = bone.count();
    (bone, cut)
}

/// Volume voxel coordinates (as f64) of work-grid index `w`.
fn bone_coordinates(dims: [usize; 3], w: usize) -> DVec3 {
    let work = dims.map(|n| n + 2 * PAD);
    let c = [
        w % work[0],
        (w / work[0]) % work[1],
        w / (work[0] * work[1]),
    ];
    DVec3::new(
        c[0] as f64 - PAD as f64,
        c[1] as f64 - PAD as f64,
        c[2] as f64 - PAD as f64,
    )
}

/// Skull mask, then surface: mesh components below `min_component_fraction` dropped.
pub(crate) fn extract_skull(
    volume: &Volume,
    options: &ExtractOptions,
    crop: Option<(f64, f64)>,
    progress: &mut dyn FnMut(Stage),
) -> Result<(TriMesh, TissueReport, Cut), ExtractError> {
    let mut report = TissueReport {
        threshold: options.bone_threshold,
        ..Default::default()
    };
    let start = Instant::now();
    let (mask, cut) = skull_mask(volume, options, crop, &mut report);
    report.seconds_mask = start.elapsed().as_secs_f64();
    if report.kept_voxels == 0 {
        return Err(ExtractError::EmptyTissue {
            tissue: "bone",
            threshold: options.bone_threshold,
            crop_z: crop,
        });
    }
    progress(Stage::SkullSurface);
    let start = Instant::now();
    let surface_options = SurfaceOptions {
        iso: options.bone_threshold,
        min_component_fraction: options.min_component_fraction,
        smoothing_iterations: options.smoothing_iterations,
    };
    let (mesh, removed) = surface::mask_surface(volume, &mask, &surface_options);
    report.mesh_components_removed = removed;
    report.vertices = mesh.vertex_count();
    report.faces = mesh.face_count();
    report.seconds_surface = start.elapsed().as_secs_f64();
    Ok((mesh, report, cut))
}
