//! A user's template pair (e.g. the Bielefeld mean skull and skin): masks derived from geometry
//! where the pair brings none, and the mandible found by a documented rule.
//!
//! - `skull_outer`, `skull_eval`: [`crate::template_masks`] (the rules every template without
//!   masks gets).
//! - Mandible: if the skull has two or more components, the component with the lowest centroid
//!   that holds at least 5 % of the vertices; its hinge axis runs through the mean of the top 2 %
//!   (highest y) of its vertices on each side (x < 0 and x > 0). One component: no mandible motion.
//! - `skull_mandible`: that component's vertices (unless given).
//! - Other masks are empty unless given.

use super::{Landmark, Mandible, TemplatePair};
use crate::mesh::{topology::connected_components, TriMesh};
use glam::DVec3;
use std::collections::BTreeMap;

impl TemplatePair {
    /// A template from a user's skull and skin (same frame, mm), with derived masks (see the
    /// module docs) merged under the `masks` given.
    pub fn from_meshes(
        skull: TriMesh,
        skin: TriMesh,
        masks: BTreeMap<String, Vec<u32>>,
        skull_landmarks: Vec<Landmark>,
        skin_landmarks: Vec<Landmark>,
    ) -> TemplatePair {
        let mut derived = crate::template_masks::derive_missing(&skull, &skin, &masks);
        let mandible = mandible_by_components(&skull);
        if let Some(m) = &mandible {
            let jaw = (0u32..).zip(&m.skull_weights).filter(|(_, &w)| w >= 0.5);
            derived.insert("skull_mandible".to_string(), jaw.map(|(v, _)| v).collect());
        }
        derived.extend(masks);
        TemplatePair {
            skull,
            skin,
            masks: derived,
            skull_landmarks,
            skin_landmarks,
            mandible,
        }
    }
}

fn mandible_by_components(skull: &TriMesh) -> Option<Mandible> {
    let (ids, count) = connected_components(skull);
    if count < 2 {
        return None;
    }
    let mut sums = vec![(DVec3::ZERO, 0usize); count];
    for (p, &c) in skull.positions.iter().zip(&ids) {
        sums[c as usize].0 += *p;
        sums[c as usize].1 += 1;
    }
    let min_size = skull.vertex_count() / 20;
    let jaw = (0..count)
        .filter(|&c| sums[c].1 >= min_size)
        .min_by(|&a, &b| {
            let ya = sums[a].0.y / sums[a].1 as f64;
            let yb = sums[b].0.y / sums[b].1 as f64;
            ya.total_cmp(&yb)
        })? as u32;
    // The jaw must not be the only big component.
    if (0..count).filter(|&c| sums[c].1 >= min_size).count() < 2 {
        return None;
    }
    let side_top = |left: bool| -> Option<DVec3> {
        let mut side: Vec<DVec3> = skull
            .positions
            .iter()
            .zip(&ids)
            .filter(|(p, &c)| c == jaw && (p.x > 0.0) == left)
            .map(|(p, _)| *p)
            .collect();
        if side.is_empty() {
            return None;
        }
        side.sort_by(|a, b| b.y.total_cmp(&a.y));
        let n = (side.len() / 50).max(1);
        Some(side[..n].iter().sum::<DVec3>() / n as f64)
    };
    let (left, right) = (side_top(true)?, side_top(false)?);
    let axis = (left - right).normalize_or_zero();
    if axis == DVec3::ZERO {
        return None;
    }
    Some(Mandible {
        skull_weights: ids
            .iter()
            .map(|&c| if c == jaw { 1.0 } else { 0.0 })
            .collect(),
        hinge_point: 0.5 * (left + right),
        hinge_axis: axis,
    })
}
