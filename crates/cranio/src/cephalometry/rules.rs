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
use super::section::{plane_section, Profile, Section};
use super::{Landmark, LandmarkSet, Location, Surface, SurfacePoint};
use crate::mesh::TriMesh;
use crate::spatial::{Bvh, KdTree};
use glam::DVec3;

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

fn skull_midline(frame: &Frame, midline: &Section, found: &mut Found) {
    let z_c = frame.z_centre;
    let menton = midline.extreme_point(-DVec3::Y, TIE, |p, _| p.z > z_c);
    let Some(me) = found.put(
        names::MENTON,
        Surface::Skull,
        menton,
        "the midsagittal section is empty in front of the skull's centre",
    ) else {
        return;
    };
    let h = height(frame, me.position);
    let me_y = me.position.y;
    let profile = Profile::new(midline, DVec3::Y, DVec3::Z, [me_y, frame.top], STEP);
    let Some(nasal_tip) = profile.extreme(me_y + 0.45 * h, me_y + 0.70 * h, 1.0, TIE) else {
        found
            .missing
            .push((names::NASION.into(), "no nasal bones on the midline".into()));
        return;
    };
    let tip = nasal_tip.position;
    let nasion = profile.extreme(tip.y, tip.y + 0.15 * h, -1.0, TIE);
    let nasion = found.put(
        names::NASION,
        Surface::Skull,
        nasion,
        "no profile above the nasal bones",
    );
    if let Some(n) = nasion {
        let y = n.position.y;
        found.helper(GLABELLA_BONE, profile.extreme(y, y + 0.1 * h, 1.0, TIE));
    }
    let ans = nasal_floor_front(&profile, tip, h, me_y);
    let ans = found.put(
        names::ANS,
        Surface::Skull,
        ans,
        "no piriform aperture below the nasal bones",
    );
    let pogonion = profile.extreme(me_y, me_y + 0.12 * h, 1.0, TIE);
    let pog = found.put(names::POGONION, Surface::Skull, pogonion, "no chin profile");
    if let Some(pog) = pog {
        let chord = pog.position - me.position;
        let outward = DVec3::new(0.0, -chord.z, chord.y).normalize_or_zero();
        let (lo, hi) = (me_y, pog.position.y);
        let gnathion =
            midline.extreme_point(outward, TIE, |p, _| p.y >= lo && p.y <= hi && p.z > z_c);
        found.put(
            names::GNATHION,
            Surface::Skull,
            gnathion,
            "no chin between Menton and Pogonion",
        );
    }
    let Some(ans) = ans else { return };
    let ans_y = ans.position.y;
    let upper_incisor = profile.extreme(ans_y - 0.15 * h, ans_y - 2.0, 1.0, TIE);
    found.helper(UPPER_INCISOR, upper_incisor);
    let a_point =
        upper_incisor.and_then(|u| profile.deepest_below_chord(ans_y, u.position.y, DVec3::Y));
    found.put(
        names::A_POINT,
        Surface::Skull,
        a_point,
        "no alveolar profile below ANS",
    );
    if let (Some(u), Some(pog)) = (upper_incisor, pog) {
        let lower_incisor =
            profile.extreme(pog.position.y + 0.05 * h, u.position.y - 2.0, 1.0, TIE);
        let b_point = lower_incisor
            .and_then(|l| profile.deepest_below_chord(l.position.y, pog.position.y, DVec3::Y));
        found.put(
            names::B_POINT,
            Surface::Skull,
            b_point,
            "no alveolar profile above Pogonion",
        );
    } else {
        found
            .missing
            .push((names::B_POINT.into(), "no incisor or Pogonion".into()));
    }
    let (lo, hi) = (ans_y - 0.05 * h, ans_y + 0.02 * h);
    let pns = palate_end(midline, ans, lo, hi);
    found.put(names::PNS, Surface::Skull, pns, "no palate behind ANS");
}

/// PNS: from ANS backward through the section points with heights in `[lo, hi]`, the last one
/// before a gap of more than [`PALATE_GAP`] in z (the palate's back end; curves of the palate
/// that touch without sharing edges count as one).
fn palate_end(midline: &Section, ans: SurfacePoint, lo: f64, hi: f64) -> Option<SurfacePoint> {
    let mut band: Vec<SurfacePoint> = midline
        .segments
        .iter()
        .flat_map(|s| [s.point(0.0), s.point(1.0)])
        .filter(|p| {
            let q = p.position;
            q.y >= lo && q.y <= hi && q.z <= ans.position.z
        })
        .collect();
    band.sort_by(|a, b| b.position.z.total_cmp(&a.position.z));
    let mut end = ans;
    for p in band {
        if p.position.z < end.position.z - PALATE_GAP {
            break;
        }
        end = p;
    }
    (end.position.z < ans.position.z).then_some(end)
}

/// The gap in z that ends the palate behind ANS, mm.
const PALATE_GAP: f64 = 5.0;

/// ANS by the aperture rule of the module docs.
fn nasal_floor_front(profile: &Profile, tip: DVec3, h: f64, me_y: f64) -> Option<SurfacePoint> {
    let deep = tip.z - 0.1 * h;
    let mut in_aperture = false;
    for i in profile.indices(me_y + 0.3 * h, tip.y).rev() {
        let Some(value) = profile.value(i) else {
            in_aperture = true;
            continue;
        };
        if value < deep {
            in_aperture = true;
        } else if in_aperture {
            let floor = profile.heights[i];
            return profile.extreme(floor - 1.0, floor, 1.0, TIE);
        }
    }
    None
}

/// Sella's three surface points by the fossa rule of the module docs.
fn sella(frame: &Frame, midline: &Section, found: &mut Found) {
    let half = 0.15 * frame.length;
    let n = (2.0 * half / STEP) as usize + 1;
    let contour: Vec<Option<SurfacePoint>> = (0..n)
        .map(|i| {
            let z = frame.z_centre - half + i as f64 * STEP;
            let mut crossings = midline.crossings(DVec3::Z, z);
            crossings.sort_by(|a, b| b.0.position.y.total_cmp(&a.0.position.y));
            crossings.get(2).map(|(p, _)| *p)
        })
        .collect();
    let reach = (10.0 / STEP) as usize;
    let highest = |range: std::ops::Range<usize>| {
        range
            .filter_map(|j| contour[j])
            .max_by(|a, b| a.position.y.total_cmp(&b.position.y))
    };
    let mut best: Option<(f64, usize)> = None;
    for (i, point) in contour.iter().enumerate() {
        let Some(point) = point else { continue };
        let behind = highest(i.saturating_sub(reach)..i);
        let ahead = highest(i + 1..(i + 1 + reach).min(n));
        let (Some(behind), Some(ahead)) = (behind, ahead) else {
            continue;
        };
        let depth = behind.position.y.min(ahead.position.y) - point.position.y;
        if best.is_none_or(|(d, _)| depth > d + 1e-9) {
            best = Some((depth, i));
        }
    }
    let Some((depth, i)) = best.filter(|(d, _)| *d >= 1.0) else {
        for name in [
            names::SELLA_FLOOR,
            names::DORSUM_SELLAE,
            names::TUBERCULUM_SELLAE,
        ] {
            found
                .missing
                .push((name.into(), "no fossa on the cranial base's midline".into()));
        }
        return;
    };
    // The middle of a flat floor.
    let floor_y = contour[i].map_or(0.0, |p| p.position.y);
    let within = |j: usize| contour[j].is_some_and(|p| p.position.y <= floor_y + 0.05 * depth);
    let (mut first, mut last) = (i, i);
    while first > 0 && within(first - 1) {
        first -= 1;
    }
    while last + 1 < n && within(last + 1) {
        last += 1;
    }
    found.put(
        names::SELLA_FLOOR,
        Surface::Skull,
        contour[(first + last) / 2],
        "",
    );
    found.put(
        names::DORSUM_SELLAE,
        Surface::Skull,
        highest(first.saturating_sub(reach)..first),
        "",
    );
    found.put(
        names::TUBERCULUM_SELLAE,
        Surface::Skull,
        highest(last + 1..(last + 1 + reach).min(n)),
        "",
    );
}

/// The cap of the vertices `keep` accepts that lie within [`CAP`] of the farthest along
/// `direction`: its centroid, projected onto the mesh.
fn extreme_vertex_cap(
    mesh: &TriMesh,
    bvh: &Bvh,
    direction: DVec3,
    keep: impl Fn(DVec3) -> bool,
) -> Option<SurfacePoint> {
    let kept: Vec<DVec3> = mesh
        .positions
        .iter()
        .copied()
        .filter(|&p| keep(p))
        .collect();
    let top = kept
        .iter()
        .map(|p| p.dot(direction))
        .fold(f64::NEG_INFINITY, f64::max);
    let cap: Vec<DVec3> = kept
        .into_iter()
        .filter(|p| p.dot(direction) >= top - CAP)
        .collect();
    if cap.is_empty() {
        return None;
    }
    let centroid = cap.iter().sum::<DVec3>() / cap.len() as f64;
    let hit = bvh.closest_point(centroid)?;
    Some(SurfacePoint {
        triangle: hit.triangle,
        barycentric: hit.barycentric,
        position: hit.point,
    })
}

fn skull_bilateral(skull: &TriMesh, frame: &Frame, side: f64, found: &mut Found) {
    let pick = |pair: [&'static str; 2]| if side > 0.0 { pair[0] } else { pair[1] };
    let (Some(me), Some(ans)) = (found.get(names::MENTON), found.get(names::ANS)) else {
        for pair in [
            names::GONION,
            names::CONDYLION,
            names::ARTICULARE,
            names::PORION,
            names::ORBITALE,
        ] {
            found
                .missing
                .push((pick(pair).into(), "needs Menton and ANS".into()));
        }
        return;
    };
    let h = height(frame, me);
    let x0 = frame.x0;
    let lateral = move |p: DVec3| side * (p.x - x0) > 0.2 * frame.width;
    let bvh = Bvh::new(skull);
    let back = frame.z_centre - 0.05 * frame.length;
    let down_back = DVec3::new(0.0, -1.0, -1.0).normalize();
    let below = ans.y - 0.3 * (ans.y - me.y);
    let gonion = extreme_vertex_cap(skull, &bvh, down_back, |p| {
        lateral(p) && p.y < below && p.z > back
    });
    let gonion = found.put(
        pick(names::GONION),
        Surface::Skull,
        gonion,
        "no mandibular angle",
    );
    if let Some(go) = gonion {
        ramus(skull, frame, side, go, h, found);
    }
    orbitale(skull, frame, side, h, found);
}

/// Condylion, Articulare and Porion on one side (module docs).
fn ramus(skull: &TriMesh, frame: &Frame, side: f64, go: SurfacePoint, h: f64, found: &mut Found) {
    let pick = |pair: [&'static str; 2]| if side > 0.0 { pair[0] } else { pair[1] };
    let g = go.position;
    let section = plane_section(skull, g, DVec3::X);
    let (z_lo, z_hi) = (g.z - 0.05 * frame.length, g.z + 0.1 * frame.length);
    let (x, half_width) = (g.x, 0.05 * frame.width);
    let bvh = Bvh::new(skull);
    let condylion = extreme_vertex_cap(skull, &bvh, DVec3::Y, |p| {
        (p.x - x).abs() < half_width && p.z >= z_lo && p.z <= z_hi && p.y <= g.y + 0.3 * h
    });
    let Some(co) = found.put(
        pick(names::CONDYLION),
        Surface::Skull,
        condylion,
        "no ramus above Gonion",
    ) else {
        found
            .missing
            .push((pick(names::ARTICULARE).into(), "needs Condylion".into()));
        found
            .missing
            .push((pick(names::PORION).into(), "needs Condylion".into()));
        return;
    };
    let c = co.position;
    let level = c.y - 0.1 * (c.y - g.y);
    let articulare = section
        .crossings(DVec3::Y, level)
        .into_iter()
        .filter(|(p, _)| p.position.z >= g.z - 0.07 * frame.length)
        .map(|(p, _)| p)
        .min_by(|a, b| a.position.z.total_cmp(&b.position.z));
    found.put(
        pick(names::ARTICULARE),
        Surface::Skull,
        articulare,
        "no posterior ramus border below Condylion",
    );
    let porion = meatus_top(skull, frame, side, c, h);
    found.put(
        pick(names::PORION),
        Surface::Skull,
        porion,
        "no meatus behind the condyle",
    );
}

/// Porion by the lateral-outline rule of the module docs.
fn meatus_top(
    skull: &TriMesh,
    frame: &Frame,
    side: f64,
    condylion: DVec3,
    h: f64,
) -> Option<SurfacePoint> {
    let outward = DVec3::new(side, 0.0, 0.0);
    let (y_lo, y_hi) = (condylion.y - 0.05 * h, condylion.y + 0.08 * h);
    let (z_lo, z_hi) = (condylion.z - 0.15 * frame.length, condylion.z);
    let rows = ((y_hi - y_lo) / 0.5) as usize + 1;
    let cols = ((z_hi - z_lo) / 0.5) as usize + 1;
    let mut grid: Vec<Vec<Option<SurfacePoint>>> = Vec::with_capacity(rows);
    for r in 0..rows {
        let y = y_lo + r as f64 * 0.5;
        let section = plane_section(skull, DVec3::new(0.0, y, 0.0), DVec3::Y);
        grid.push(
            (0..cols)
                .map(|c| section.extreme_at_height(DVec3::Z, z_lo + c as f64 * 0.5, outward, None))
                .collect(),
        );
    }
    let extent = |p: &SurfacePoint| side * (p.position.x - frame.x0);
    let mut all: Vec<f64> = grid.iter().flatten().flatten().map(extent).collect();
    if all.is_empty() {
        return None;
    }
    all.sort_by(f64::total_cmp);
    let median = all[all.len() / 2];
    // The meatus: the cells more than 4 mm inside the median; their centroid's column, from
    // their centroid's row up.
    let deep: Vec<(usize, usize)> = (0..rows)
        .flat_map(|r| (0..cols).map(move |c| (r, c)))
        .filter(|&(r, c)| {
            grid[r][c]
                .as_ref()
                .is_some_and(|p| extent(p) < median - 4.0)
        })
        .collect();
    if deep.is_empty() {
        return None;
    }
    let count = deep.len() as f64;
    let r0 = (deep.iter().map(|&(r, _)| r as f64).sum::<f64>() / count).round() as usize;
    let c0 = (deep.iter().map(|&(_, c)| c as f64).sum::<f64>() / count).round() as usize;
    (r0..rows)
        .filter_map(|r| grid[r][c0])
        .find(|p| extent(p) >= median - 2.0)
}

/// Orbitale by the orbit-run rule of the module docs.
fn orbitale(skull: &TriMesh, frame: &Frame, side: f64, h: f64, found: &mut Found) {
    let name = if side > 0.0 {
        names::ORBITALE[0]
    } else {
        names::ORBITALE[1]
    };
    let Some(nasion) = found.get(names::NASION) else {
        found.missing.push((name.into(), "needs Nasion".into()));
        return;
    };
    let (lo, hi) = (nasion.y - 0.15 * h, nasion.y + 0.05 * h);
    // Per parasagittal section, the tallest deep run and the rim sample below it.
    let mut rims: Vec<(usize, SurfacePoint)> = Vec::new();
    let mut offset = 0.12 * frame.width;
    while offset <= 0.32 * frame.width {
        let x = frame.x0 + side * offset;
        offset += 1.0;
        let section = plane_section(skull, DVec3::new(x, 0.0, 0.0), DVec3::X);
        let profile = Profile::new(&section, DVec3::Y, DVec3::Z, [lo, hi], STEP);
        let front = profile
            .indices(lo, hi)
            .filter_map(|i| profile.value(i))
            .fold(f64::NEG_INFINITY, f64::max);
        let mut run = 0usize;
        let mut tallest: Option<(usize, SurfacePoint)> = None;
        for i in profile.indices(lo, hi).rev() {
            if profile.value(i).is_none_or(|v| v < front - 10.0) {
                run += 1;
                continue;
            }
            if run > 0 && tallest.as_ref().is_none_or(|(r, _)| run > *r) {
                tallest = profile.points[i].map(|p| (run, p));
            }
            run = 0;
        }
        rims.extend(tallest);
    }
    let tallest = rims.iter().map(|(r, _)| *r).max().unwrap_or(0);
    let best = rims
        .into_iter()
        .filter(|(r, _)| 2 * r >= tallest)
        .min_by(|a, b| a.1.position.y.total_cmp(&b.1.position.y));
    found.put(
        name,
        Surface::Skull,
        best.map(|(_, p)| p),
        "no orbit opening below Nasion's height",
    );
}

fn skin_midline(skin: &TriMesh, frame: &Frame, found: &mut Found) {
    let need = [
        names::NASION,
        names::ANS,
        names::MENTON,
        names::A_POINT,
        names::B_POINT,
    ];
    let positions: Vec<Option<DVec3>> = need.iter().map(|n| found.get(n)).collect();
    let [Some(n), Some(ans), Some(me), Some(_), Some(b)] = positions[..] else {
        for name in [
            names::GLABELLA,
            names::SOFT_NASION,
            names::PRONASALE,
            names::SUBNASALE,
            names::LABRALE_SUPERIUS,
            names::LABRALE_INFERIUS,
            names::STOMION,
            names::SOFT_POGONION,
            names::SOFT_MENTON,
        ] {
            found.missing.push((
                name.into(),
                "needs the skull's Nasion, ANS, A-point, B-point and Menton".into(),
            ));
        }
        return;
    };
    let h = height(frame, me);
    let section = plane_section(skin, DVec3::new(frame.x0, 0.0, 0.0), DVec3::X);
    let profile = Profile::new(
        &section,
        DVec3::Y,
        DVec3::Z,
        [me.y - 0.1 * h, n.y + 0.15 * h],
        STEP,
    );
    let at = |y: f64| section.extreme_at_height(DVec3::Y, y, DVec3::Z, None);
    let glabella_height = found.get(GLABELLA_BONE).map(|g| g.y);
    found.put(
        names::GLABELLA,
        Surface::Skin,
        glabella_height.and_then(at),
        "no skin in front of the glabella",
    );
    found.put(
        names::SOFT_NASION,
        Surface::Skin,
        at(n.y),
        "no skin in front of Nasion",
    );
    let prn = found.put(
        names::PRONASALE,
        Surface::Skin,
        profile.extreme(ans.y, n.y, 1.0, TIE),
        "no nose on the skin's midline",
    );
    let upper_incisor = found.get(UPPER_INCISOR).map_or(ans.y - 0.1 * h, |u| u.y);
    let ls = found.put(
        names::LABRALE_SUPERIUS,
        Surface::Skin,
        profile.extreme(upper_incisor, ans.y - 0.03 * h, 1.0, TIE),
        "no upper lip",
    );
    let li = found.put(
        names::LABRALE_INFERIUS,
        Surface::Skin,
        profile.extreme(b.y, upper_incisor - 0.01 * h, 1.0, TIE),
        "no lower lip",
    );
    if let (Some(ls), Some(li)) = (ls, li) {
        // Only the lips' own surface: where the midline passes through an open mouth (a hole
        // in the mesh), the profile's crossing at that height is the back of the head.
        let front = ls.position.z.min(li.position.z) - MOUTH_DEPTH;
        found.put(
            names::STOMION,
            Surface::Skin,
            profile.extreme_where(li.position.y, ls.position.y, -1.0, TIE, |z| z >= front),
            "no mouth between the lips",
        );
    }
    if let (Some(prn), Some(ls)) = (prn, ls) {
        found.put(
            names::SUBNASALE,
            Surface::Skin,
            profile.deepest_below_chord(prn.position.y, ls.position.y, DVec3::Y),
            "no profile between nose and lip",
        );
    }
    found.put(
        names::SOFT_POGONION,
        Surface::Skin,
        profile.extreme(me.y, b.y, 1.0, TIE),
        "no soft-tissue chin",
    );
    let soft_menton = section.extreme_point(-DVec3::Y, TIE, |p, _| p.z >= me.z && p.y < b.y);
    found.put(
        names::SOFT_MENTON,
        Surface::Skin,
        soft_menton,
        "no skin below Menton",
    );
}

/// How far behind the less prominent lip Stomion may lie (mm): more than the lips are thick.
const MOUTH_DEPTH: f64 = 15.0;

/// Internal helper landmarks (not in the output set).
const GLABELLA_BONE: &str = "glabella (bone)";
const UPPER_INCISOR: &str = "upper incisor";
