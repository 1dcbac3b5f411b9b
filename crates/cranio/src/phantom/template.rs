//! The built-in template pair: skull and head skin meshed from the SDFs of [`super::anatomy`],
//! with every template mask of DESIGN.md and named landmarks made by construction.
//!
//! Masks (vertex indices, ascending):
//! - `skull_teeth`: vertices owned by a tooth ellipsoid; `skull_inner`: the brain cavity wall and
//!   the foramen magnum (inner table);
//! - `skull_outer`: vertices of the cranium or mandible (not teeth, inner table, orbit or nasal
//!   cavity walls) whose outward normal ray leaves the skull and crosses the skin within 60 mm;
//! - `skull_eval`: the facial part of `skull_outer` (z > 10 mm, y < 40 mm: face, forehead, jaw;
//!   calvaria and occiput excluded), as the paper's evaluation mask (Fig. 9);
//! - `skin_nose`, `skin_lips`, `skin_ears`: vertices owned by the nose, lip and ear primitives;
//!   `skin_eyes`: vertices in the eye regions in front of the orbits; `skin_hair`: vertices above
//!   a plane tilted from the forehead hairline to the occiput, ears excluded.
//!
//! Topology (default options): both meshes are closed, consistently oriented, one component; the
//! skull has genus 3 (Euler characteristic −4: handles where the zygomatic arches, rami and
//! temporal blocks fuse), the skin genus 2 (the ears' smooth union). Coarser options may add
//! handles. Marching-cubes samples are pushed off the iso-value by 12 % of a voxel (no slivers),
//! then 4 Taubin λ|μ iterations and 3 Newton projections onto the SDF's zero set.
//!
//! Landmarks are found by rays against the SDFs (or, for the deepest / most prominent midline
//! points, by the extreme of a fan of rays) and snapped to the nearest mesh vertex.

use super::anatomy::{SkinShape, SkullShape};
use super::meshing::{mesh_sdf, SdfMeshOptions};
use super::sdf::sphere_trace;
use super::{Landmark, Mandible, TemplatePair};
use crate::mesh::{Aabb, TriMesh};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Resolution of [`built_in_template`].
#[derive(Clone, Debug)]
pub struct TemplateOptions {
    /// Marching-cubes voxel of the skull, mm (3.9 → ≈ 18k vertices).
    pub skull_voxel: f64,
    /// Marching-cubes voxel of the skin, mm (5.0 → ≈ 9k vertices).
    pub skin_voxel: f64,
    /// Taubin smoothing iterations before projecting back onto the SDF.
    pub smoothing_iterations: usize,
}

impl Default for TemplateOptions {
    fn default() -> Self {
        Self {
            skull_voxel: 3.9,
            skin_voxel: 5.0,
            smoothing_iterations: 4,
        }
    }
}

impl TemplateOptions {
    /// A coarse template (≈ 3k skull, 2k skin vertices) for fast tests.
    pub fn coarse() -> Self {
        Self {
            skull_voxel: 6.0,
            skin_voxel: 7.0,
            smoothing_iterations: 3,
        }
    }
}

/// The built-in skull–skin template pair, deterministic for given options.
pub fn built_in_template(options: &TemplateOptions) -> TemplatePair {
    let skin_shape = SkinShape::new();
    let skull_shape = skin_shape.skull().clone();
    let skull_sdf = |p: DVec3| skull_shape.distance(p);
    let skin_sdf = |p: DVec3| skin_shape.distance(p);
    let skull_bounds = Aabb {
        min: DVec3::new(-80.0, -145.0, -115.0),
        max: DVec3::new(80.0, 95.0, 105.0),
    };
    let skin_bounds = Aabb {
        min: DVec3::new(-100.0, -155.0, -125.0),
        max: DVec3::new(100.0, 105.0, 135.0),
    };
    let mesh_options = |voxel| SdfMeshOptions {
        voxel,
        smoothing_iterations: options.smoothing_iterations,
        projection_steps: 3,
    };
    let (skull, skin) = rayon::join(
        || {
            mesh_sdf(
                &skull_sdf,
                &skull_bounds,
                &mesh_options(options.skull_voxel),
            )
        },
        || mesh_sdf(&skin_sdf, &skin_bounds, &mesh_options(options.skin_voxel)),
    );
    let mut masks = skull_masks(&skull, &skull_shape, &skin_shape);
    masks.extend(skin_masks(&skin, &skin_shape));
    let skull_weights: Vec<f64> = skull
        .positions
        .par_iter()
        .map(|&p| skull_shape.mandible_weight(p))
        .collect();
    // The mandible as a mask too (weights ≥ ½): a dataset carries it to model building, whose
    // registrations fit it as an articulated part.
    masks.insert(
        "skull_mandible".to_string(),
        (0u32..)
            .zip(&skull_weights)
            .filter(|(_, &w)| w >= 0.5)
            .map(|(v, _)| v)
            .collect(),
    );
    let mandible = Mandible {
        skull_weights,
        // The condyles sit at (±50, −41, −8); the hinge axis runs through both.
        hinge_point: DVec3::new(0.0, -41.0, -8.0),
        hinge_axis: DVec3::X,
    };
    let skull_landmarks = landmarks(&skull, &skull_sdf, false);
    let skin_landmarks = landmarks(&skin, &skin_sdf, true);
    TemplatePair {
        skull,
        skin,
        masks,
        skull_landmarks,
        skin_landmarks,
        mandible: Some(mandible),
    }
}

/// What made a skull vertex.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SkullOwner {
    Cranium,
    Mandible,
    Teeth,
    Inner,
    Cavity,
}

fn skull_owner(shape: &SkullShape, p: DVec3) -> SkullOwner {
    let q = shape.parts(p);
    let solid = q
        .cranium
        .min(q.mandible)
        .min(q.upper_teeth)
        .min(q.lower_teeth);
    // The surface is max(solid, −cavities); the largest term owns the vertex.
    let cuts = [
        (-q.cavity, SkullOwner::Inner),
        (-q.foramen, SkullOwner::Inner),
        (-q.orbits, SkullOwner::Cavity),
        (-q.nasal_aperture, SkullOwner::Cavity),
    ];
    let (cut, owner) = cuts
        .iter()
        .copied()
        .fold((f64::NEG_INFINITY, SkullOwner::Inner), |a, b| {
            if b.0 > a.0 {
                b
            } else {
                a
            }
        });
    if cut > solid {
        return owner;
    }
    let teeth = q.upper_teeth.min(q.lower_teeth);
    if teeth < q.cranium.min(q.mandible) {
        SkullOwner::Teeth
    } else if q.mandible < q.cranium {
        SkullOwner::Mandible
    } else {
        SkullOwner::Cranium
    }
}

/// Whether the ray from `p` along `n` leaves the skull and crosses the skin within 60 mm.
fn faces_skin(skull: &SkullShape, skin: &SkinShape, p: DVec3, n: DVec3) -> bool {
    let mut s = 0.75;
    while s < 60.0 {
        let q = p + s * n;
        let d_skull = skull.distance(q);
        if d_skull < 0.0 {
            return false;
        }
        let d_skin = skin.distance(q);
        if d_skin > 0.0 {
            return true;
        }
        s += (0.8 * d_skull.min(-d_skin)).max(1.0);
    }
    false
}

fn indices(flags: &[bool]) -> Vec<u32> {
    (0..flags.len() as u32)
        .filter(|&v| flags[v as usize])
        .collect()
}

fn skull_masks(mesh: &TriMesh, shape: &SkullShape, skin: &SkinShape) -> BTreeMap<String, Vec<u32>> {
    let normals = mesh.vertex_normals();
    let owners: Vec<SkullOwner> = mesh
        .positions
        .par_iter()
        .map(|&p| skull_owner(shape, p))
        .collect();
    let outer: Vec<bool> = (0..mesh.vertex_count())
        .into_par_iter()
        .map(|v| {
            matches!(owners[v], SkullOwner::Cranium | SkullOwner::Mandible)
                && faces_skin(shape, skin, mesh.positions[v], normals[v])
        })
        .collect();
    let eval: Vec<bool> = (0..mesh.vertex_count())
        .map(|v| outer[v] && mesh.positions[v].z > 10.0 && mesh.positions[v].y < 40.0)
        .collect();
    let of = |owner| indices(&owners.iter().map(|&o| o == owner).collect::<Vec<_>>());
    BTreeMap::from([
        ("skull_outer".to_string(), indices(&outer)),
        ("skull_teeth".to_string(), of(SkullOwner::Teeth)),
        ("skull_inner".to_string(), of(SkullOwner::Inner)),
        ("skull_eval".to_string(), indices(&eval)),
    ])
}

fn skin_masks(mesh: &TriMesh, shape: &SkinShape) -> BTreeMap<String, Vec<u32>> {
    #[derive(Clone, Copy, PartialEq, Eq)]
    enum Owner {
        Face,
        Nose,
        Lips,
        Ears,
    }
    let owners: Vec<Owner> = mesh
        .positions
        .par_iter()
        .map(|&p| {
            let q = shape.parts(p);
            let rest = q.base.min(q.eyelids).min(q.neck);
            let candidates = [
                (q.nose, Owner::Nose),
                (q.lips, Owner::Lips),
                (q.ears, Owner::Ears),
            ];
            candidates
                .iter()
                .copied()
                .fold((rest, Owner::Face), |a, b| if b.0 < a.0 { b } else { a })
                .1
        })
        .collect();
    let eye_region = |p: DVec3| {
        let dx = (p.x.abs() - 32.0) / 17.0;
        let dy = (p.y + 29.0) / 12.0;
        dx * dx + dy * dy < 1.0 && p.z > 70.0
    };
    let hairline_normal = DVec3::new(0.0, 1.0, -0.45).normalize();
    let hair = |p: DVec3| (p - DVec3::new(0.0, 50.0, 0.0)).dot(hairline_normal) > 0.0;
    let flags =
        |f: &dyn Fn(usize) -> bool| indices(&(0..mesh.vertex_count()).map(f).collect::<Vec<_>>());
    let p = &mesh.positions;
    BTreeMap::from([
        (
            "skin_nose".to_string(),
            flags(&|v| owners[v] == Owner::Nose),
        ),
        (
            "skin_lips".to_string(),
            flags(&|v| owners[v] == Owner::Lips),
        ),
        (
            "skin_ears".to_string(),
            flags(&|v| owners[v] == Owner::Ears),
        ),
        (
            "skin_eyes".to_string(),
            flags(&|v| owners[v] == Owner::Face && eye_region(p[v])),
        ),
        (
            "skin_hair".to_string(),
            flags(&|v| owners[v] == Owner::Face && hair(p[v])),
        ),
    ])
}

/// The vertex of `mesh` nearest to `p` (brute force; landmarks are few).
pub fn nearest_vertex(mesh: &TriMesh, p: DVec3) -> u32 {
    let mut best = (f64::INFINITY, 0u32);
    for (i, q) in mesh.positions.iter().enumerate() {
        let d = q.distance_squared(p);
        if d < best.0 {
            best = (d, i as u32);
        }
    }
    best.1
}

/// A named ray: where it first enters the solid.
fn ray_hit(sdf: &impl Fn(DVec3) -> f64, origin: DVec3, direction: DVec3) -> Option<DVec3> {
    sphere_trace(sdf, origin, direction.normalize(), 500.0)
}

/// Midline rays along −z at heights `y0..y1`; the hit with the smallest (`deepest`) or largest z.
fn midline_extreme(sdf: &impl Fn(DVec3) -> f64, y0: f64, y1: f64, deepest: bool) -> Option<DVec3> {
    let hits = (0..=40).filter_map(|i| {
        let y = y0 + (y1 - y0) * i as f64 / 40.0;
        ray_hit(sdf, DVec3::new(0.0, y, 250.0), -DVec3::Z)
    });
    if deepest {
        hits.min_by(|a, b| a.z.total_cmp(&b.z))
    } else {
        hits.max_by(|a, b| a.z.total_cmp(&b.z))
    }
}

fn landmarks(mesh: &TriMesh, sdf: &impl Fn(DVec3) -> f64, is_skin: bool) -> Vec<Landmark> {
    let s2 = std::f64::consts::FRAC_1_SQRT_2;
    let mut found: Vec<(&str, Option<DVec3>)> = vec![
        (
            "vertex",
            ray_hit(sdf, DVec3::new(0.0, 250.0, -12.0), -DVec3::Y),
        ),
        (
            "opisthocranion",
            ray_hit(sdf, DVec3::new(0.0, 15.0, -250.0), DVec3::Z),
        ),
        ("glabella", midline_extreme(sdf, -8.0, 10.0, false)),
        ("nasion", midline_extreme(sdf, -24.0, -4.0, true)),
        ("pogonion", midline_extreme(sdf, -136.0, -112.0, false)),
        (
            "menton",
            ray_hit(sdf, DVec3::new(0.0, -300.0, 84.0), DVec3::Y),
        ),
        (
            "gnathion",
            ray_hit(
                sdf,
                DVec3::new(0.0, -128.0 - 150.0 * s2, 86.0 + 150.0 * s2),
                DVec3::new(0.0, s2, -s2),
            ),
        ),
        (
            "porion_left",
            ray_hit(sdf, DVec3::new(250.0, -28.0, -6.0), -DVec3::X),
        ),
        (
            "porion_right",
            ray_hit(sdf, DVec3::new(-250.0, -28.0, -6.0), DVec3::X),
        ),
        (
            "zygion_left",
            ray_hit(sdf, DVec3::new(250.0, -38.0, 30.0), -DVec3::X),
        ),
        (
            "zygion_right",
            ray_hit(sdf, DVec3::new(-250.0, -38.0, 30.0), DVec3::X),
        ),
    ];
    if is_skin {
        found.push(("pronasale", midline_extreme(sdf, -70.0, -20.0, false)));
        found.push((
            "labrale_superius",
            ray_hit(sdf, DVec3::new(0.0, -84.0, 250.0), -DVec3::Z),
        ));
        found.push((
            "labrale_inferius",
            ray_hit(sdf, DVec3::new(0.0, -101.0, 250.0), -DVec3::Z),
        ));
    }
    found
        .into_iter()
        .filter_map(|(name, hit)| {
            hit.map(|p| Landmark {
                name: name.to_string(),
                position: mesh.positions[nearest_vertex(mesh, p) as usize],
            })
        })
        .collect()
}
