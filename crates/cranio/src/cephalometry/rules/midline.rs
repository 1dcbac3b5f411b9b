//! The skull's midsagittal landmarks (rules in the module docs of [`super`]).

use super::{height, Found, Frame, GLABELLA_BONE, STEP, TIE, UPPER_INCISOR};
use crate::cephalometry::names;
use crate::cephalometry::section::{Profile, Section};
use crate::cephalometry::{Surface, SurfacePoint};
use glam::DVec3;

pub(super) fn skull_midline(frame: &Frame, midline: &Section, found: &mut Found) {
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
pub(super) fn sella(frame: &Frame, midline: &Section, found: &mut Found) {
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
