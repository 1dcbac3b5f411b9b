//! The landmark rules: each landmark of [`super::names`] found on a template pair by a
//! geometric rule, so that any template in the frame of the module docs (mm, `+y` up, `+z`
//! anterior, `+x` left) gets them without hand placement.
//!
//! Reference quantities: the midsagittal plane `x = x₀`, where `x₀` makes the skull most nearly
//! mirror-symmetric (the mean distance of the mirrored vertices to the skull is least); `H`, the
//! skull's height from Menton to its top; `L` and `W`, its bounding-box length (z) and width
//! (x); `z_c`, the box's centre z. The *anterior profile* of a section is, at each height, its
//! most anterior crossing (sampled every 0.25 mm); a flat extreme is placed at its middle.
//!
//! Skull, on the midsagittal section:
//! - Menton: the lowest section point in front of `z_c`.
//! - (helper) nasal tip: the most anterior profile point between `0.45 H` and `0.70 H` above
//!   Menton.
//! - Nasion: the most posterior profile point from the nasal tip up to `0.15 H` above it (the
//!   frontonasal concavity).
//! - ANS: below the nasal tip the profile falls more than `0.1 H` behind it (the piriform
//!   aperture); ANS is the most anterior profile point within 1 mm below where it comes forward
//!   again (the front of the nasal floor).
//! - (helper) upper incisor: the most anterior profile point from 2 mm to `0.15 H` below ANS.
//! - A-point: the profile point between ANS and the upper incisor farthest behind their chord.
//! - Pogonion: the most anterior profile point up to `0.12 H` above Menton.
//! - (helper) lower incisor: the most anterior profile point from `0.05 H` above Pogonion to
//!   2 mm below the upper incisor.
//! - B-point: the profile point between the lower incisor and Pogonion farthest behind their
//!   chord.
//! - Gnathion: the section point between Menton and Pogonion (in height) farthest along the
//!   outward normal of their chord.
//! - PNS: from ANS backward through the section points within `0.05 H` below and `0.02 H`
//!   above it, the last one before a gap of more than 5 mm in z (the back of the hard palate).
//! - Sella (the fossa's centre, module docs of [`super`]): the cranial base's upper contour is
//!   the third crossing from the top of each vertical line (outer table, inner table, cranial
//!   base) within `0.15 L` of `z_c`; the floor is its point deepest below the lower of the two
//!   highest contour points within 10 mm in front of and behind it (the dorsum and the
//!   tuberculum sellae). A fossa shallower than 1 mm (a skull without a cranial base) is
//!   reported missing.
//!
//! Skull, bilateral (side `s = ±1`, `+1` the left; "lateral" means `s·(x − x₀) > 0.2 W`):
//! - Gonion: the lateral vertices farthest along `(0, −1, −1)/√2` (down and back) among those
//!   more than 30 % of the way from ANS down to Menton and in front of `z_c − 0.05 L` (the
//!   mandibular angle; the height bound leaves out the mastoid process).
//! - Condylion: the highest vertices within `0.05 W` of Gonion's x, from `0.05 L` behind to
//!   `0.1 L` in front of it and up to `0.3 H` above it (the condyle's head; where the mesh fuses
//!   condyle and fossa, the height bound ends the search).
//! - Articulare (surrogate for the radiographic crossing of the ramus and the cranial base): on
//!   the parasagittal section through Gonion, the most posterior crossing (not more than
//!   `0.07 L` behind Gonion) one tenth of the way from Condylion down to Gonion.
//! - Porion (surrogate: the top of the external acoustic meatus): on horizontal sections from
//!   `0.05 H` below to `0.08 H` above Condylion and from `0.15 L` behind Condylion to it
//!   (sampled every 0.5 mm), the cells where the lateral outline lies more than 4 mm inside
//!   the region's median lateral extent (the meatus); from their centroid up, the first point
//!   where the outline comes within 2 mm of the median.
//! - Orbitale: on the parasagittal sections `s·(x − x₀) ∈ [0.12 W, 0.32 W]` (1 mm apart), the
//!   orbit is the tallest run of anterior-profile points more than 10 mm behind the profile's
//!   most anterior point between `0.15 H` below and `0.05 H` above Nasion, and its rim the
//!   profile point just below it; Orbitale is the lowest rim among the sections whose run is
//!   at least half the tallest (the lowest point of the infraorbital margin).
//!
//! Skin, on the skin's section by the skull's midsagittal plane:
//! - Glabella, Soft-tissue Nasion: the anterior skin profile at the height of the skull's
//!   glabella (its most anterior profile point up to `0.1 H` above Nasion) and of Nasion.
//! - Pronasale: the most anterior skin profile point between the heights of ANS and Nasion.
//! - Labrale superius: the most anterior skin profile point from the upper incisor's height to
//!   `0.03 H` below ANS; Labrale inferius: the most anterior from B-point's height to `0.01 H`
//!   below the upper incisor; Stomion: the most posterior between the two labralia, of the
//!   profile points at most [`MOUTH_DEPTH`] behind the less prominent lip (an open mouth's hole
//!   is skipped).
//! - Subnasale: the skin profile point between Pronasale and Labrale superius farthest behind
//!   their chord.
//! - Soft-tissue Pogonion: the most anterior skin profile point between the heights of Menton
//!   and B-point; Soft-tissue Menton: the lowest skin section point not behind Menton.

use super::names;
use super::section::plane_section;
use super::{Landmark, LandmarkSet, Location, Surface, SurfacePoint};
use crate::mesh::TriMesh;
use crate::spatial::KdTree;
use glam::DVec3;

mod bilateral;
mod midline;
mod skin;

use bilateral::skull_bilateral;
use midline::{sella, skull_midline};
use skin::skin_midline;

/// Sampling step of the profiles, mm.
const STEP: f64 = 0.25;
/// Profile values within this of an extreme count as the same extreme (its middle is taken).
const TIE: f64 = 0.2;
/// Depth of the vertex cap whose centroid places an extreme of the vertices, mm.
const CAP: f64 = 0.5;

/// The landmarks the rules placed, and those they could not, with the reason.
#[derive(Clone, Debug, Default)]
pub struct Placement {
    pub landmarks: LandmarkSet,
    pub missing: Vec<(String, String)>,
}

/// Places the landmark set on a template pair by the rules of the module docs; skin landmarks
/// only when `skin` is given.
pub fn place_landmarks(skull: &TriMesh, skin: Option<&TriMesh>) -> Placement {
    let mut placement = Placement::default();
    if skull.faces.is_empty() {
        placement
            .missing
            .push(("all".into(), "the skull mesh has no triangles".into()));
        return placement;
    }
    let frame = Frame::new(skull);
    let midline = plane_section(skull, DVec3::new(frame.x0, 0.0, 0.0), DVec3::X);
    let mut found = Found::default();
    skull_midline(&frame, &midline, &mut found);
    sella(&frame, &midline, &mut found);
    for side in [1.0, -1.0] {
        skull_bilateral(skull, &frame, side, &mut found);
    }
    if let Some(skin) = skin {
        skin_midline(skin, &frame, &mut found);
    }
    placement.missing = found.missing;
    let mut landmarks: Vec<Landmark> = found
        .points
        .into_iter()
        .map(|(name, surface, point)| Landmark {
            name: name.to_owned(),
            surface,
            location: Location::Surface(point),
        })
        .collect();
    let has = |n: &str| landmarks.iter().any(|l| l.name == n);
    if has(names::SELLA_FLOOR) && has(names::DORSUM_SELLAE) && has(names::TUBERCULUM_SELLAE) {
        landmarks.insert(
            0,
            Landmark {
                name: names::SELLA.into(),
                surface: Surface::Skull,
                location: Location::Combination(vec![
                    (names::SELLA_FLOOR.into(), 0.5),
                    (names::DORSUM_SELLAE.into(), 0.25),
                    (names::TUBERCULUM_SELLAE.into(), 0.25),
                ]),
            },
        );
    } else {
        placement.missing.push((
            names::SELLA.into(),
            "the hypophyseal fossa was not found".into(),
        ));
    }
    placement.landmarks = LandmarkSet { landmarks };
    placement
}

/// The reference quantities of the module docs.
struct Frame {
    x0: f64,
    width: f64,
    length: f64,
    z_centre: f64,
    /// Top of the skull (max y).
    top: f64,
}

impl Frame {
    fn new(skull: &TriMesh) -> Self {
        let bounds = skull.bounding_box();
        Frame {
            x0: symmetry_plane_x(skull),
            width: bounds.extent().x,
            length: bounds.extent().z,
            z_centre: bounds.center().z,
            top: bounds.max.y,
        }
    }
}

/// The `x₀` whose mirror `x ↦ 2x₀ − x` maps the skull's vertices (a subsample) closest to its
/// vertices on average: a grid over ±10 % of the width around the box centre, then a golden
/// section search in the best cell.
fn symmetry_plane_x(skull: &TriMesh) -> f64 {
    let bounds = skull.bounding_box();
    let tree = KdTree::new(&skull.positions);
    let stride = (skull.vertex_count() / 4000).max(1);
    let sample: Vec<DVec3> = skull.positions.iter().step_by(stride).copied().collect();
    let cost = |x0: f64| -> f64 {
        let sum: f64 = sample
            .iter()
            .map(|p| {
                let mirrored = DVec3::new(2.0 * x0 - p.x, p.y, p.z);
                tree.nearest(mirrored).map_or(0.0, |(_, d)| d)
            })
            .sum();
        sum / sample.len().max(1) as f64
    };
    let centre = bounds.center().x;
    let half = 0.1 * bounds.extent().x;
    let cells = 20;
    let cell = 2.0 * half / cells as f64;
    let best = (0..=cells)
        .map(|i| centre - half + i as f64 * cell)
        .min_by(|&a, &b| cost(a).total_cmp(&cost(b)))
        .unwrap_or(centre);
    let (mut lo, mut hi) = (best - cell, best + cell);
    let ratio = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..20 {
        let a = hi - ratio * (hi - lo);
        let b = lo + ratio * (hi - lo);
        if cost(a) < cost(b) {
            hi = b;
        } else {
            lo = a;
        }
    }
    0.5 * (lo + hi)
}

#[derive(Default)]
struct Found {
    points: Vec<(&'static str, Surface, SurfacePoint)>,
    /// Helper points of the rules, not in the output set.
    helpers: Vec<(&'static str, DVec3)>,
    missing: Vec<(String, String)>,
}

impl Found {
    /// Records `point` as `name`, or `reason` as why it is missing; returns the point.
    fn put(
        &mut self,
        name: &'static str,
        surface: Surface,
        point: Option<SurfacePoint>,
        reason: &str,
    ) -> Option<SurfacePoint> {
        match point {
            Some(p) => self.points.push((name, surface, p)),
            None => self.missing.push((name.into(), reason.into())),
        }
        point
    }

    fn get(&self, name: &str) -> Option<DVec3> {
        let point = self.points.iter().find(|(n, ..)| *n == name);
        let helper = self.helpers.iter().find(|(n, _)| *n == name);
        point.map(|(.., p)| p.position).or(helper.map(|(_, p)| *p))
    }

    fn helper(&mut self, name: &'static str, point: Option<SurfacePoint>) {
        if let Some(p) = point {
            self.helpers.push((name, p.position));
        }
    }
}

/// Skull height `H` (Menton to top), once Menton is known.
fn height(frame: &Frame, menton: DVec3) -> f64 {
    frame.top - menton.y
}

/// How far behind the less prominent lip Stomion may lie (mm): more than the lips are thick.
const MOUTH_DEPTH: f64 = 15.0;

/// Internal helper landmarks (not in the output set).
const GLABELLA_BONE: &str = "glabella (bone)";
const UPPER_INCISOR: &str = "upper incisor";
