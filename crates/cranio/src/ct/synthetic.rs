//! An analytic synthetic head CT for tests and benchmarks, with its truth surfaces.
//!
//! World RAS+ mm, values in HU: a spherical head (radius 80 mm, soft tissue 40 HU) on a neck
//! cylinder (radius 40 mm, z < −50) that runs out of the volume's bottom; a skull shell (outer
//! radius 70, inner 62, 1000 HU); an airway tube (radius 6 at x = 0, y = +20, from the neck's cut
//! up to z = 20, air); a spine cylinder (radius 10 at y = −25, z < −60, bone) fused to the
//! skull; a table slab behind the head (y ∈ [−97, −90], 200 HU) joined to the head by a thin rod
//! (radius 2, along y at x = z = 0). Edges are ramps one voxel wide (partial-volume effect), so
//! iso-surfaces sit at sub-voxel positions.

use glam::{DAffine3, DMat3, DVec3};

use super::Volume;

pub const AIR: f32 = -1000.0;
pub const SOFT_TISSUE: f32 = 40.0;
pub const BONE: f32 = 1000.0;
pub const TABLE: f32 = 200.0;
pub const HEAD_RADIUS: f64 = 80.0;
pub const NECK_RADIUS: f64 = 40.0;
pub const SKULL_OUTER_RADIUS: f64 = 70.0;
pub const SKULL_INNER_RADIUS: f64 = 62.0;
pub const AIRWAY_AXIS: [f64; 2] = [0.0, 20.0];
pub const AIRWAY_RADIUS: f64 = 6.0;
pub const AIRWAY_TOP: f64 = 20.0;

/// Signed distance (approximately, negative inside) to the truth skin: sphere ∪ neck cylinder.
pub fn skin_distance(p: DVec3) -> f64 {
    let sphere = p.length() - HEAD_RADIUS;
    let neck = ((p.x * p.x + p.y * p.y).sqrt() - NECK_RADIUS).max(p.z + 50.0);
    sphere.min(neck)
}

/// Unsigned distance to the truth skull surfaces (outer and inner table of the shell).
pub fn skull_distance(p: DVec3) -> f64 {
    let r = p.length();
    (r - SKULL_OUTER_RADIUS)
        .abs()
        .min((r - SKULL_INNER_RADIUS).abs())
}

fn airway_distance(p: DVec3) -> f64 {
    let radial = ((p.x - AIRWAY_AXIS[0]).powi(2) + (p.y - AIRWAY_AXIS[1]).powi(2)).sqrt();
    (radial - AIRWAY_RADIUS).max(p.z - AIRWAY_TOP)
}

fn bone_distance(p: DVec3) -> f64 {
    let r = p.length();
    let shell = (r - SKULL_OUTER_RADIUS).max(SKULL_INNER_RADIUS - r);
    let spine = ((p.x * p.x + (p.y + 25.0).powi(2)).sqrt() - 10.0).max(p.z + 60.0);
    shell.min(spine)
}

fn table_distance(p: DVec3) -> f64 {
    let slab = (-97.0 - p.y).max(p.y + 90.0);
    let rod = ((p.x * p.x + p.z * p.z).sqrt() - 2.0).max((-91.0 - p.y).max(p.y + 79.0));
    slab.min(rod)
}

/// The phantom's HU value at `p` with edges ramped over `ramp` mm.
pub fn head_value(p: DVec3, ramp: f64) -> f32 {
    let fraction = |distance: f64| (0.5 - distance / ramp).clamp(0.0, 1.0) as f32;
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let mut v = lerp(AIR, SOFT_TISSUE, fraction(skin_distance(p)));
    v = lerp(v, AIR, fraction(airway_distance(p)));
    v = lerp(v, BONE, fraction(bone_distance(p)));
    lerp(v, TABLE, fraction(table_distance(p)))
}

/// The phantom on an `n`³ lattice of `voxel_mm` voxels centred on the origin, with the given
/// axis signs (e.g. `[-1.0, 1.0, 1.0]` for a left-handed, negative-determinant affine).
pub fn synthetic_head(dims: [usize; 3], voxel_mm: [f64; 3], axis_signs: [f64; 3]) -> Volume {
    let scale = DVec3::from_array(voxel_mm) * DVec3::from_array(axis_signs);
    let half = DVec3::new(
        (dims[0] as f64 - 1.0) / 2.0,
        (dims[1] as f64 - 1.0) / 2.0,
        (dims[2] as f64 - 1.0) / 2.0,
    );
    let affine = DAffine3::from_mat3_translation(DMat3::from_diagonal(scale), -scale * half);
    let ramp = voxel_mm.iter().copied().fold(f64::INFINITY, f64::min);
    Volume::from_fn(dims, affine, |p| head_value(p, ramp))
}
