//! The skull's bilateral landmarks (rules in the module docs of [`super`]).

use super::{height, Found, Frame, CAP, STEP};
use crate::cephalometry::names;
use crate::cephalometry::section::{plane_section, Profile};
use crate::cephalometry::{Surface, SurfacePoint};
use crate::mesh::TriMesh;
use crate::spatial::Bvh;
use glam::DVec3;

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

pub(super) fn skull_bilateral(skull: &TriMesh, frame: &Frame, side: f64, found: &mut Found) {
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
