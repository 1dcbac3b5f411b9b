//! Synthetic CT volumes of a CT pair: air −1000 HU, soft tissue ≈ 40 HU, bone 700–1500 HU, with
//! partial-volume edges and Gaussian noise, on an axis-aligned grid in the pair's scan frame (so
//! the volume's world coordinates are those of `pairs/<id>/`; its `pose.json` maps the truth there).

use super::meshing::covering_grid;
use super::remesh::{capped, signed_distance_on};
use crate::ct::Volume;
use crate::mesh::TriMesh;
use crate::procrustes::Similarity;
use crate::rng::Rng;
use crate::spatial::Bvh;
use glam::DVec3;

/// How CT volumes are synthesised.
#[derive(Clone, Debug)]
pub struct CtOptions {
    /// Voxel size, mm.
    pub voxel: f64,
    /// Soft tissue, HU.
    pub soft_tissue_hu: f64,
    /// Range of the subject's bone density, HU (uniform).
    pub bone_hu: [f64; 2],
    /// Noise standard deviation, HU.
    pub noise_hu: f64,
}

impl Default for CtOptions {
    fn default() -> Self {
        Self {
            voxel: 1.0,
            soft_tissue_hu: 40.0,
            bone_hu: [700.0, 1500.0],
            noise_hu: 20.0,
        }
    }
}

const AIR_HU: f64 = -1000.0;

/// The CT volume of truth `skull` and `skin` posed by `scan_from_truth` (scale 1).
pub fn synthesize_ct(
    skull: &TriMesh,
    skin: &TriMesh,
    scan_from_truth: &Similarity,
    options: &CtOptions,
    rng: &mut Rng,
) -> Volume {
    let skull = skull.map_positions(|p| scan_from_truth.apply(p));
    // Closed where the skin is open (neck, eyes), so that the head inside it is tissue.
    let skin = capped(skin).map_positions(|p| scan_from_truth.apply(p));
    let voxel = options.voxel;
    let (origin, dims) = covering_grid(&skin.bounding_box().expanded(3.0 * voxel), voxel);
    let skin_distance = signed_distance_on(&skin, &Bvh::new(&skin), origin, voxel, dims);
    let skull_distance = signed_distance_on(&skull, &Bvh::new(&skull), origin, voxel, dims);
    let bone_hu = rng.range(options.bone_hu[0], options.bone_hu[1]);
    // Fraction of a voxel inside a surface at signed distance d.
    let occupancy = |d: f32| (0.5 - d as f64 / voxel).clamp(0.0, 1.0);
    let values = skin_distance
        .values
        .iter()
        .zip(&skull_distance.values)
        .map(|(&d_skin, &d_skull)| {
            let tissue = occupancy(d_skin);
            let bone = occupancy(d_skull).min(tissue);
            let hu = AIR_HU
                + (options.soft_tissue_hu - AIR_HU) * tissue
                + (bone_hu - options.soft_tissue_hu) * bone;
            // Whole HU in the 12-bit CT range, so the NIfTI writer stores it as i16.
            (hu + options.noise_hu * rng.normal())
                .round()
                .clamp(-1024.0, 3071.0) as f32
        })
        .collect();
    let world_from_voxel = glam::DAffine3::from_scale_rotation_translation(
        DVec3::splat(voxel),
        glam::DQuat::IDENTITY,
        origin,
    );
    Volume::new(dims, values, world_from_voxel)
}
