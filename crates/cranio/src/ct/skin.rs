//! The outer skin: threshold, solid head (everything the outside air does not reach), table
//! removal, surface. See `extract_skin`.

use std::time::Instant;

use super::mask::{Connectivity, Mask};
use super::surface::{self, SurfaceOptions};
use super::{ExtractError, ExtractOptions, Stage, TissueReport, Volume};
use crate::mesh::TriMesh;

/// The skin mask of `volume` on the work grid, with the report's mask fields filled.
///
/// 1. `value ≥ skin_threshold` inside the crop;
/// 2. air enclosed within an axial slice (the slice ⟂ the voxel axis closest to world z) is
///    filled: the airway, sinuses and mouth are tubes and pockets that the flood of step 3 could
///    otherwise reach through the trachea cut at the volume border;
/// 3. the outside = air 6-connected to the volume border and reachable by a diamond probe of
///    radius `outside_probe_mm` (a morphological opening of the air); the head = the rest, so
///    nostrils and ear canals narrower than the probe are closed off;
/// 4. an opening of radius `opening_mm` cuts thin bridges to the head holder / table; the largest
///    6-connected component of the opened head is kept, and the head is restricted to within
///    `opening + 1` voxels of it.
pub fn skin_mask(
    volume: &Volume,
    options: &ExtractOptions,
    crop: Option<(f64, f64)>,
    report: &mut TissueReport,
) -> Mask {
    let mut head = thresholded(volume, options.skin_threshold, crop);
    report.thresholded_voxels = head.count();
    let (axis, _) = volume.superior_axis();
    head.fill_slice_holes(axis);

    let probe = voxels(options.outside_probe_mm, volume);
    let mut closed = head.clone();
    closed.dilate(probe);
    let mut outside = closed.outside();
    outside.dilate(probe);
    let before = head.count();
    head.set_where(|w| !outside.contains(w));
    report.filled_voxels = head.count() - before;

    let opening = voxels(options.opening_mm, volume);
    let (removed, removed_voxels) = remove_attached_objects(&mut head, opening);
    report.components_removed = removed;
    report.component_voxels_removed = removed_voxels;
    report.kept_voxels = head.count();
    head
}

/// Separates the head from objects touching it (head holder, table) by an opening of radius
/// `radius` voxels, keeping the largest part and restoring thin parts of the head (ears, nose)
/// that the opening removed but that do not lead to the removed objects. Returns (components
/// removed, voxels removed).
///
/// With `E` = erode(head, r), `C` = its largest component, `O` = E ∖ C (the other objects'
/// cores): the head's opening is `head ∩ dilate(C, r)`, the objects' region is
/// `head ∩ dilate(O, r)`, and what is left over (thin structures) is removed only where it is
/// 6-connected to the objects' region.
fn remove_attached_objects(head: &mut Mask, radius: usize) -> (usize, usize) {
    let before = head.count();
    let mut core = head.clone();
    core.erode(radius);
    let mut others = core.clone();
    let Some((removed, _)) = core.keep_largest_component(Connectivity::Six) else {
        return (0, 0);
    };
    others.retain(|w| !core.contains(w));
    core.dilate(radius);
    others.dilate(radius);
    let objects = {
        let mut region = head.clone();
        region.retain(|w| !core.contains(w) && others.contains(w));
        region
    };
    let mut leftover = head.clone();
    leftover.retain(|w| !core.contains(w));
    let attached = leftover.reachable_from(&objects);
    head.retain(|w| !attached.contains(w));
    let (more, _) = head
        .keep_largest_component(Connectivity::Six)
        .unwrap_or((0, 0));
    (removed + more, before - head.count())
}

/// Skin mask, then surface: the largest mesh component, normals out.
pub(crate) fn extract_skin(
    volume: &Volume,
    options: &ExtractOptions,
    crop: Option<(f64, f64)>,
    progress: &mut dyn FnMut(Stage),
) -> Result<(TriMesh, TissueReport), ExtractError> {
    let mut report = TissueReport {
        threshold: options.skin_threshold,
        ..Default::default()
    };
    let start = Instant::now();
    let mask = skin_mask(volume, options, crop, &mut report);
    report.seconds_mask = start.elapsed().as_secs_f64();
    if report.kept_voxels == 0 {
        return Err(ExtractError::EmptyTissue {
            tissue: "skin",
            threshold: options.skin_threshold,
            crop_z: crop,
        });
    }
    options.check_cancel()?;
    progress(Stage::SkinSurface);
    let start = Instant::now();
    let surface_options = SurfaceOptions {
        iso: options.skin_threshold,
        min_component_fraction: 1.0,
        smoothing_iterations: options.smoothing_iterations,
    };
    let (mesh, removed) = surface::mask_surface(volume, &mask, &surface_options);
    report.mesh_components_removed = removed;
    report.vertices = mesh.vertex_count();
    report.faces = mesh.face_count();
    report.seconds_surface = start.elapsed().as_secs_f64();
    Ok((mesh, report))
}

/// `value ≥ threshold` inside the crop (world z of the voxel centre in `[z0, z1]`).
pub(crate) fn thresholded(volume: &Volume, threshold: f32, crop: Option<(f64, f64)>) -> Mask {
    let [nx, ny, _] = volume.dims;
    let values = &volume.values;
    let affine = volume.world_from_voxel;
    Mask::from_fn(volume.dims, |q| {
        values[q] >= threshold
            && crop.is_none_or(|(z0, z1)| {
                let p = glam::DVec3::new(
                    (q % nx) as f64,
                    ((q / nx) % ny) as f64,
                    (q / (nx * ny)) as f64,
                );
                let z = affine.transform_point3(p).z;
                z >= z0 && z <= z1
            })
    })
}

/// A length in mm as a whole number of voxels of the smallest voxel edge (rounded).
pub(crate) fn voxels(mm: f64, volume: &Volume) -> usize {
    let size = volume.voxel_size().min_element().max(1e-9);
    (mm / size).round() as usize
}
