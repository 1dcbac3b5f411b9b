//! The face region of a skin without masks, where an FSTT offset (§4.1) can represent the skin:
//! the evaluation region of the paper's Fig. 1 story (initial vs optimised radii vs union of
//! spheres). Entry points: [`face_region`], [`bone_beneath`] (rules 2 and 3 alone: where any
//! offset of the skull can represent the skin), [`face_rms`], [`outer_sheet_rms`].
//!
//! A skin vertex `p` (normal `n`) is in the face region when all of these hold (skin and skull
//! in one frame, mm, +y up, +z anterior, outward-oriented faces):
//! 1. *front*: `p.z >` the skin's bounding-box centre `z`;
//! 2. *bone nearby*: the skull surface is within [`FaceRegionOptions::max_depth`] (25 mm, as
//!    [`crate::training::samples::NO_BONE_DISTANCE`]) of `p`;
//! 3. *bone beneath*: the ray from `p` along `−n` meets the skull within `max_depth` (drops the
//!    skin over the orbit openings, i.e. the eyes, and over the nasal aperture);
//! 4. *not nose, lips or ears* (§4.3: the offset cannot represent them), by boxes relative to the
//!    pronasale `P` (the most anterior skin vertex within 10 mm of the skin's mid-sagittal
//!    plane `x = centre.x`), with `dx = |p.x − P.x|`, `dy = p.y − P.y`:
//!    nose `dx < 24`, `−18 ≤ dy ≤ 45`; lips `dx < 30`, `−55 ≤ dy < −18`; ears `dx > 75`.
//!    The sizes are for an adult head in mm (checked on the Bielefeld mean skin: subnasale at
//!    `dy ≈ −16`, labiomental fold at `dy ≈ −53`, nasion at `dy ≈ +45`, alae at `dx ≈ 17`, ears
//!    beyond `dx ≈ 76`, the head's width at the face ≤ 72).

use super::outer::RayMesh;
use crate::mesh::TriMesh;
use crate::spatial::Bvh;
use glam::DVec3;
use rayon::prelude::*;

/// Options of [`face_region`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceRegionOptions {
    /// Bone must be within this distance of, and along the inward normal beneath, the skin (mm).
    pub max_depth: f64,
    /// Exclude the nose, lips and ears (rule 4).
    pub is_excluding_features: bool,
}

impl Default for FaceRegionOptions {
    fn default() -> Self {
        Self {
            max_depth: 25.0,
            is_excluding_features: true,
        }
    }
}

/// `#V(skin)` flags: the face region of `skin` over `skull` (see the module docs).
pub fn face_region(skin: &TriMesh, skull: &TriMesh, options: &FaceRegionOptions) -> Vec<bool> {
    let bounds = skin.bounding_box();
    let centre = bounds.center();
    let pronasale = skin
        .positions
        .iter()
        .filter(|p| (p.x - centre.x).abs() < 10.0)
        .max_by(|a, b| a.z.total_cmp(&b.z))
        .copied()
        .unwrap_or(centre);
    let is_feature = |p: DVec3| {
        let (dx, dy) = ((p.x - pronasale.x).abs(), p.y - pronasale.y);
        let nose = dx < 24.0 && (-18.0..=45.0).contains(&dy);
        let lips = dx < 30.0 && (-55.0..-18.0).contains(&dy);
        nose || lips || dx > 75.0
    };
    bone_beneath_where(skin, skull, options.max_depth, |p| {
        p.z > centre.z && !(options.is_excluding_features && is_feature(p))
    })
}

/// `#V(skin)` flags: the skin vertices with bone beneath them — the skull surface within
/// `max_depth` of the vertex (rule 2 of the module docs) and met by the ray along the inward
/// normal within `max_depth` (rule 3). An offset of the skull (§4.1) can only represent the skin
/// there: where the flag is false (the neck, the floor of the mouth under the chin, the skin
/// over the orbits and the nasal aperture) the offset is a rounded cap of the nearest bone's
/// spheres, not the skin. A vertex without a normal (isolated, degenerate faces) is false.
pub fn bone_beneath(skin: &TriMesh, skull: &TriMesh, max_depth: f64) -> Vec<bool> {
    bone_beneath_where(skin, skull, max_depth, |_| true)
}

/// [`bone_beneath`] for the vertices at positions where `keep` holds (false elsewhere; `keep`
/// is asked first, so the searches run only for those).
fn bone_beneath_where(
    skin: &TriMesh,
    skull: &TriMesh,
    max_depth: f64,
    keep: impl Fn(DVec3) -> bool + Sync,
) -> Vec<bool> {
    let (bone, rays) = (Bvh::new(skull), RayMesh::new(skull));
    let normals = skin.vertex_normals();
    skin.positions
        .par_iter()
        .zip(normals.par_iter())
        .map(|(&p, &n)| {
            let Some(n) = n.try_normalize() else {
                return false;
            };
            keep(p)
                && bone.closest_point_within(p, max_depth).is_some()
                && rays.first_hit(p, -n, max_depth).is_some()
        })
        .collect()
}

/// RMS distance (mm) from the `selected` vertices of `from` to the surface `to`, and how many
/// were measured (`NaN` RMS for none).
pub fn face_rms(from: &TriMesh, selected: &[bool], to: &TriMesh) -> (f64, usize) {
    let bvh = Bvh::new(to);
    let squares: Vec<f64> = from
        .positions
        .par_iter()
        .zip(selected.par_iter())
        .filter(|(_, &s)| s)
        .filter_map(|(p, _)| bvh.closest_point(*p).map(|h| h.distance * h.distance))
        .collect();
    let n = squares.len();
    ((squares.iter().sum::<f64>() / n as f64).sqrt(), n)
}

/// RMS distance (mm) from the outer sheet of `offset` facing the face region to `skin`, and the
/// count: offset vertices whose closest skin point lies on a triangle with three `face` corners
/// and whose normal agrees with that triangle's (positive dot product). This leaves out the
/// offset's inner sheets (inside the bone, the orbits, the nasal cavity) and the parts facing
/// excluded skin.
pub fn outer_sheet_rms(offset: &TriMesh, skin: &TriMesh, face: &[bool]) -> (f64, usize) {
    let bvh = Bvh::new(skin);
    let skin_normals = skin.face_normals();
    let normals = offset.vertex_normals();
    let squares: Vec<f64> = offset
        .positions
        .par_iter()
        .zip(normals.par_iter())
        .filter_map(|(p, n)| {
            let hit = bvh.closest_point(*p)?;
            let f = hit.triangle as usize;
            let on_face = skin.faces[f].iter().all(|&v| face[v as usize]);
            (on_face && n.dot(skin_normals[f]) > 0.0).then_some(hit.distance * hit.distance)
        })
        .collect();
    let n = squares.len();
    ((squares.iter().sum::<f64>() / n as f64).sqrt(), n)
}
