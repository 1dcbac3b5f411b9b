//! The skull: threshold, largest bone component, the cut that removes the spine (a plane and
//! the column above it, [`super::cut`]), cavity filling, surface. See [`skull_mask`].

use std::time::Instant;

use glam::DVec3;

use super::cut::{self, Cut};
use super::mask::{Connectivity, Mask, PAD};
use super::skin::thresholded;
use super::surface::{self, SurfaceOptions};
use super::{ExtractError, ExtractOptions, Stage, TissueReport, Volume};
use crate::mesh::TriMesh;

/// The skull mask of `volume` on the work grid, the cut used, and the report's mask fields.
///
/// 1. `value ≥ bone_threshold` inside the crop; largest 26-connected component;
/// 2. bone on the removed side of the cut plane (`options.cut`, else [`cut::automatic_cut`],
///    which also removes the spine column above its plane) removed; largest component again
///    (the cut detaches vertebrae and the hyoid);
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
    let plane = match options.cut {
        Some(plane) => Some((plane, None)),
        None => cut::automatic_cut(volume, &bone, crop).map(|(plane, end)| (plane, Some(end))),
    };
    let mut cut = Cut {
        is_automatic: options.cut.is_none(),
        ..Cut::default()
    };
    if let Some((plane, end)) = plane {
        cut.plane = Some(plane);
        cut.spine = end;
        // The bone beyond the plane and the cranium's centre, both before the cut (step 5).
        let column_seed = end.map(|e| {
            let below = cut::slice_cells(volume, &bone, e.voxel_axis, e.first_removed_slice);
            let widest = cut::slice_cells(volume, &bone, e.voxel_axis, e.widest_slice);
            (below, cut::box_centre(&widest))
        });
        let before = bone.count();
        let affine = volume.world_from_voxel;
        bone.retain(|w| !plane.removes(affine.transform_point3(bone_coordinates(volume.dims, w))));
        cut.plane_voxels_removed = before - bone.count();
        if let (Some(end), Some((below, centre))) = (end, column_seed) {
            let (voxels, slices) = cut::remove_column(volume, &mut bone, &end, &below, centre);
            cut.column_voxels_removed = voxels;
            cut.column_slices = slices;
        }
        note_removed(bone.keep_largest_component(Connectivity::TwentySix));
        report.component_voxels_removed += cut.plane_voxels_removed + cut.column_voxels_removed;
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
    options.check_cancel()?;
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
