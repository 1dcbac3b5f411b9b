//! Template masks derived from geometry, for a template pair that brings none (DESIGN.md
//! "Files": for a user template cranio derives `skull_outer` and `skull_eval` from geometry and
//! treats a missing pruning mask as empty). One set of rules for every caller: `cranio phantom
//! --template-*` ([`crate::phantom::TemplatePair::from_meshes`]), `cranio build` on a dataset
//! whose template has no masks ([`crate::training::Template::read`]) and the authors' model
//! format ([`crate::io::authors_model`]).
//!
//! The template pair shares one frame in mm with `+y` up and `+z` anterior (the built-in
//! template's and the Bielefeld mean meshes' frame).
//! - `skull_outer`: [`crate::fstt::outer_region`] — the ray from the vertex along its normal
//!   reaches the skin before any other bone (drops the inner table, the orbit backs and the
//!   teeth roots). A mutual-nearest rule (the skin point nearest to `v` sees `v` back within
//!   2 mm) misses the cheeks, maxilla and mandible, where thick tissue over a concave bone maps
//!   many vertices to one skin point.
//! - `skull_eval` (the evaluation mask of Fig. 9): `skull_outer` in the front half (`z >` the
//!   skull's bounding-box centre) below the top fifth of the skull.
//!
//! Entry points: [`derive_missing`] (the derived masks a template lacks, by name) and
//! [`PRUNING_MASKS`] (the masks a fit prunes by default, empty when missing).

use crate::mesh::TriMesh;
use std::collections::BTreeMap;

/// The masks a fit or the head fit prunes when the template has them (§4.3, §5.3); a template
/// without them prunes nothing there.
pub const PRUNING_MASKS: [&str; 7] = [
    "skull_teeth",
    "skull_inner",
    "skin_eyes",
    "skin_ears",
    "skin_hair",
    "skin_nose",
    "skin_lips",
];

/// Fraction of the skull's height above which `skull_eval` ends (the calvaria, §6.2).
const EVAL_TOP_FRACTION: f64 = 0.2;

/// `skull_outer` by the ray rule (module docs).
pub fn outer_mask(skull: &TriMesh, skin: &TriMesh) -> Vec<u32> {
    let is_outer = crate::fstt::outer_region(skull, skin, &Default::default());
    (0..skull.vertex_count() as u32)
        .filter(|&v| is_outer[v as usize])
        .collect()
}

/// `skull_eval` from `outer` (module docs).
pub fn eval_mask(skull: &TriMesh, outer: &[u32]) -> Vec<u32> {
    let bounds = skull.bounding_box();
    let top = bounds.max.y - EVAL_TOP_FRACTION * bounds.extent().y;
    outer
        .iter()
        .copied()
        .filter(|&v| {
            let p = skull.positions[v as usize];
            p.z > bounds.center().z && p.y < top
        })
        .collect()
}

/// The masks among `skull_outer` and `skull_eval` that `given` lacks, derived from the pair's
/// geometry (module docs); `given` is not repeated in the result.
pub fn derive_missing(
    skull: &TriMesh,
    skin: &TriMesh,
    given: &BTreeMap<String, Vec<u32>>,
) -> BTreeMap<String, Vec<u32>> {
    let mut derived = BTreeMap::new();
    let outer = match given.get("skull_outer") {
        Some(outer) => outer.clone(),
        None => {
            let outer = outer_mask(skull, skin);
            derived.insert("skull_outer".to_owned(), outer.clone());
            outer
        }
    };
    if !given.contains_key("skull_eval") {
        derived.insert("skull_eval".to_owned(), eval_mask(skull, &outer));
    }
    derived
}

/// The pruning masks of [`PRUNING_MASKS`] that `masks` lacks (they count as empty).
pub fn missing_pruning_masks(masks: &BTreeMap<String, Vec<u32>>) -> Vec<&'static str> {
    PRUNING_MASKS
        .into_iter()
        .filter(|name| !masks.contains_key(*name))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::icosphere;
    use glam::DVec3;

    /// A skull sphere inside a skin sphere: every skull vertex faces the skin (outer), and the
    /// evaluation mask is the front half below the top fifth.
    #[test]
    fn nested_spheres_give_an_outer_skull_and_a_front_evaluation_mask() {
        let skull = icosphere(DVec3::ZERO, 70.0, 3);
        let skin = icosphere(DVec3::ZERO, 85.0, 3);
        let derived = derive_missing(&skull, &skin, &BTreeMap::new());
        let outer = &derived["skull_outer"];
        assert_eq!(outer.len(), skull.vertex_count());
        let eval = &derived["skull_eval"];
        assert!(!eval.is_empty());
        for &v in eval {
            let p = skull.positions[v as usize];
            assert!(p.z > 0.0 && p.y < 70.0 - 0.2 * 140.0, "vertex {v} at {p}");
        }
        let expected = skull
            .positions
            .iter()
            .filter(|p| p.z > 0.0 && p.y < 70.0 - 0.2 * 140.0)
            .count();
        assert_eq!(eval.len(), expected);
    }

    #[test]
    fn given_masks_are_kept_and_not_derived_again() {
        let skull = icosphere(DVec3::ZERO, 70.0, 2);
        let skin = icosphere(DVec3::ZERO, 85.0, 2);
        let given = BTreeMap::from([("skull_outer".to_owned(), vec![0u32, 1, 2])]);
        let derived = derive_missing(&skull, &skin, &given);
        assert!(!derived.contains_key("skull_outer"));
        assert!(derived["skull_eval"].iter().all(|v| [0, 1, 2].contains(v)));
        assert_eq!(missing_pruning_masks(&given).len(), PRUNING_MASKS.len());
    }
}
