//! The skin's midline landmarks (rules in the module docs of [`super`]).

use super::{height, Found, Frame, GLABELLA_BONE, MOUTH_DEPTH, STEP, TIE, UPPER_INCISOR};
use crate::cephalometry::names;
use crate::cephalometry::section::{plane_section, Profile};
use crate::cephalometry::Surface;
use crate::mesh::TriMesh;
use glam::DVec3;

pub(super) fn skin_midline(skin: &TriMesh, frame: &Frame, found: &mut Found) {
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
