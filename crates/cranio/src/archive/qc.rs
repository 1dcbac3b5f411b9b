//! Quality checks of one CT's extraction (`cranio dataset`): what makes a skin and skull usable
//! as a training pair.
//!
//! Checks ([`check`]), each failing with a one-line reason:
//! - skin: one connected component, closed (no boundary edge);
//! - skull: one cranium plus at most a separate mandible (a second component whose centroid lies
//!   below the cranium's along the head's up direction);
//! - plausible size: the skull's largest bounding-box extent in [`SKULL_EXTENT_MM`], the skin's in
//!   [`SKIN_EXTENT_MM`];
//! - head orientation found: the up direction is the opposite of the spine's direction when the
//!   automatic cut found the spine (`ct::cut`), else the opposite of the direction (searched over
//!   the sphere) along which the skin reaches farthest beyond the skull — the neck — which must be
//!   at least [`NECK_MIN_MM`]; the header is not trusted, as the cut does not trust it;
//! - calvaria present or cut: the skull's top along up is within [`CALVARIA_GAP_MM`] of the
//!   skin's top (present), or both reach the volume's edge (cut by the field of view); a skull
//!   ending lower under a complete scalp fails (`calvaria missing`).

use crate::ct::{Extraction, Volume};
use crate::mesh::topology::{connected_components, edge_manifold_report};
use crate::mesh::TriMesh;
use glam::DVec3;
use serde::Serialize;

/// Plausible largest extent of an adult skull (mm).
pub const SKULL_EXTENT_MM: [f64; 2] = [100.0, 320.0];
/// Plausible largest extent of a head's skin in a head CT (mm; the neck and shoulders may add).
pub const SKIN_EXTENT_MM: [f64; 2] = [120.0, 500.0];
/// How far the skin must reach beyond the skull towards the neck for the neck to tell the
/// orientation (mm): soft tissue elsewhere (face, scalp) is thinner.
pub const NECK_MIN_MM: f64 = 30.0;
/// Directions searched for the neck.
const NECK_DIRECTIONS: usize = 256;
/// Largest gap between the skull's and the skin's top for the calvaria to count as present (mm;
/// the scalp is 5–10 mm, hair is not in a CT).
pub const CALVARIA_GAP_MM: f64 = 20.0;

/// The state of the calvaria.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Calvaria {
    Present,
    /// The field of view ends above the skull and skin alike.
    CutByFieldOfView,
    Missing,
    /// Not judged (no orientation).
    Unknown,
}

impl Calvaria {
    pub fn name(self) -> &'static str {
        match self {
            Calvaria::Present => "present",
            Calvaria::CutByFieldOfView => "cut_by_field_of_view",
            Calvaria::Missing => "missing",
            Calvaria::Unknown => "unknown",
        }
    }
}

/// The outcome of [`check`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Qc {
    /// Failed checks, one line each (empty: the pair is usable).
    pub reasons: Vec<String>,
    pub skin_components: usize,
    pub skin_is_closed: bool,
    pub skull_components: usize,
    pub skull_extent_mm: f64,
    pub skin_extent_mm: f64,
    /// World up direction (unit), when found.
    pub up: Option<[f64; 3]>,
    /// How the orientation was found: `spine`, `neck` or `none`.
    pub orientation_from: &'static str,
    pub calvaria: Calvaria,
}

impl Qc {
    pub fn is_ok(&self) -> bool {
        self.reasons.is_empty()
    }
}

fn max_extent(mesh: &TriMesh) -> f64 {
    let e = mesh.bounding_box().extent();
    e.x.max(e.y).max(e.z)
}

/// Component count and each component's (centroid, vertex count).
fn components(mesh: &TriMesh) -> Vec<(DVec3, usize)> {
    let (ids, count) = connected_components(mesh);
    let mut sums = vec![(DVec3::ZERO, 0usize); count];
    for (p, &c) in mesh.positions.iter().zip(&ids) {
        sums[c as usize].0 += *p;
        sums[c as usize].1 += 1;
    }
    sums.into_iter()
        .filter(|s| s.1 > 0)
        .map(|(sum, n)| (sum / n as f64, n))
        .collect()
}

fn reach(mesh: &TriMesh, direction: DVec3) -> f64 {
    mesh.positions
        .iter()
        .map(|p| p.dot(direction))
        .fold(f64::NEG_INFINITY, f64::max)
}

/// The up direction and how it was found (see the module docs).
fn orientation(extraction: &Extraction, volume: &Volume) -> (Option<DVec3>, &'static str) {
    if let Some(spine) = extraction.report.cut.spine {
        let column = volume.world_from_voxel.matrix3.col(spine.voxel_axis);
        let inferior = column * f64::from(spine.inferior_index_sign);
        if inferior.length() > 0.0 {
            return (Some(-inferior.normalize()), "spine");
        }
    }
    // Fibonacci directions on the sphere: the neck of a posed CT need not follow a world axis.
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let best = (0..NECK_DIRECTIONS)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / NECK_DIRECTIONS as f64;
            let r = (1.0 - z * z).sqrt();
            let t = golden * i as f64;
            let d = DVec3::new(r * t.cos(), r * t.sin(), z);
            (reach(&extraction.skin, d) - reach(&extraction.skull, d), d)
        })
        .max_by(|a, b| a.0.total_cmp(&b.0));
    match best {
        Some((margin, d)) if margin >= NECK_MIN_MM => (Some(-d), "neck"),
        _ => (None, "none"),
    }
}

/// The volume's reach along `direction`: the farthest voxel centre.
fn volume_reach(volume: &Volume, direction: DVec3) -> f64 {
    let [nx, ny, nz] = volume.dims.map(|d| d.saturating_sub(1) as f64);
    let mut best = f64::NEG_INFINITY;
    for corner in [
        DVec3::new(0.0, 0.0, 0.0),
        DVec3::new(nx, 0.0, 0.0),
        DVec3::new(0.0, ny, 0.0),
        DVec3::new(0.0, 0.0, nz),
        DVec3::new(nx, ny, 0.0),
        DVec3::new(nx, 0.0, nz),
        DVec3::new(0.0, ny, nz),
        DVec3::new(nx, ny, nz),
    ] {
        best = best.max(
            volume
                .world_from_voxel
                .transform_point3(corner)
                .dot(direction),
        );
    }
    best
}

/// Runs the checks of the module docs on `extraction` of `volume`.
pub fn check(extraction: &Extraction, volume: &Volume) -> Qc {
    let mut reasons = Vec::new();
    let skin_parts = components(&extraction.skin);
    let skin_is_closed = edge_manifold_report(&extraction.skin).is_closed();
    if skin_parts.len() != 1 {
        reasons.push(format!(
            "skin: {} components (expected 1)",
            skin_parts.len()
        ));
    }
    if !skin_is_closed {
        reasons.push("skin: not closed (boundary edges)".to_owned());
    }
    let (up, orientation_from) = orientation(extraction, volume);
    if up.is_none() {
        reasons.push(
            "head orientation not found (no spine leaving the field of view, no neck below the skull)"
                .to_owned(),
        );
    }
    let mut skull_parts = components(&extraction.skull);
    skull_parts.sort_by_key(|p| std::cmp::Reverse(p.1));
    match skull_parts.len() {
        0 => reasons.push("skull: empty".to_owned()),
        1 => {}
        2 => {
            if let Some(up) = up {
                if skull_parts[1].0.dot(up) >= skull_parts[0].0.dot(up) {
                    reasons.push(
                        "skull: a second component above the cranium (expected at most a mandible)"
                            .to_owned(),
                    );
                }
            }
        }
        n => reasons.push(format!(
            "skull: {n} components (expected a cranium and at most a mandible)"
        )),
    }
    let skull_extent_mm = max_extent(&extraction.skull);
    let skin_extent_mm = max_extent(&extraction.skin);
    for (name, extent, [lo, hi]) in [
        ("skull", skull_extent_mm, SKULL_EXTENT_MM),
        ("skin", skin_extent_mm, SKIN_EXTENT_MM),
    ] {
        if !(lo..=hi).contains(&extent) {
            reasons.push(format!(
                "{name}: implausible size {extent:.0} mm (expected {lo:.0}–{hi:.0} mm)"
            ));
        }
    }
    let calvaria = match up {
        None => Calvaria::Unknown,
        Some(up) => {
            let voxel = volume.voxel_size().max_element();
            let edge = volume_reach(volume, up);
            let skull_top = reach(&extraction.skull, up);
            let skin_top = reach(&extraction.skin, up);
            if skull_top >= edge - 2.0 * voxel && skin_top >= edge - 2.0 * voxel {
                Calvaria::CutByFieldOfView
            } else if skin_top - skull_top <= CALVARIA_GAP_MM {
                Calvaria::Present
            } else {
                reasons.push(format!(
                    "calvaria missing: the skull ends {:.0} mm below the top of the skin",
                    skin_top - skull_top
                ));
                Calvaria::Missing
            }
        }
    };
    Qc {
        reasons,
        skin_components: skin_parts.len(),
        skin_is_closed,
        skull_components: skull_parts.len(),
        skull_extent_mm,
        skin_extent_mm,
        up: up.map(|u| u.to_array()),
        orientation_from,
        calvaria,
    }
}

/// `mesh` rotated so that `up` (world, unit) points along +y, the model frame's up (contact
/// sheets); unchanged without an up direction.
pub fn upright(mesh: &TriMesh, up: Option<[f64; 3]>) -> TriMesh {
    match up {
        Some(u) => {
            let q = glam::DQuat::from_rotation_arc(DVec3::from_array(u).normalize(), DVec3::Y);
            mesh.map_positions(|p| q * p)
        }
        None => mesh.clone(),
    }
}
