//! Closest-point correspondences between the template (template frame) and the scan, in both
//! directions, with pruning (§3, §5.3): by distance (absolute bound, a multiple of the median, and
//! trimming to the best fraction), by normal angle, at the scan's boundary, and on masked template
//! vertices.
//!
//! Every distance is measured in the template frame: scan points are mapped by the inverse of the
//! current `target_from_template` similarity, so the result does not depend on the scan's units.
//!
//! Entry points: [`find_correspondences`], and [`find_correspondences_near`] for ICP loops, whose
//! searches are bounded by the previous iteration's closest points ([`CorrespondenceHints`]; the
//! same pairs, found faster).

use super::surface::{
    strided_indices, TargetSurface, TemplateSurface, TrianglePoint, DEFAULT_MAX_SAMPLES,
};
use crate::procrustes::Similarity;
use glam::DVec3;

/// Which correspondence directions are used.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Directions {
    /// Template → scan and scan → template (the default; keeps the fit from shrinking or sliding).
    #[default]
    Both,
    /// Only template vertices → closest scan points.
    TemplateToTarget,
    /// Only scan points → closest template surface points (a partial scan whose missing parts
    /// must not pull the template).
    TargetToTemplate,
}

/// Pruning and sampling of correspondences.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorrespondenceOptions {
    pub directions: Directions,
    /// Pairs farther apart than this (mm, template frame) are dropped.
    pub max_distance: f64,
    /// Pairs farther apart than this multiple of the median distance (per direction) are dropped
    /// — but never below `min_distance`.
    pub median_factor: f64,
    /// Distance below which no pair is dropped by `median_factor` (mm).
    pub min_distance: f64,
    /// `min_distance` of the template → scan pairs when given (a target whose parts the
    /// template cannot reach at once, such as an FSTT offset beside masked regions: its template
    /// vertices must still be pulled, while scan points there must not pull the template).
    pub forward_min_distance: Option<f64>,
    /// Keep only this fraction (0, 1] of the closest pairs per direction.
    pub keep_fraction: f64,
    /// Pairs whose normals differ by more than this angle (degrees) are dropped.
    pub max_normal_angle_degrees: f64,
    /// At most this many template vertices and scan points are used per direction.
    pub max_samples: usize,
}

impl Default for CorrespondenceOptions {
    fn default() -> Self {
        Self {
            directions: Directions::Both,
            max_distance: f64::INFINITY,
            median_factor: 4.0,
            min_distance: 1.0,
            forward_min_distance: None,
            keep_fraction: 0.95,
            max_normal_angle_degrees: 60.0,
            max_samples: DEFAULT_MAX_SAMPLES,
        }
    }
}

/// `Q v` for the point-to-plane metric `Q = μ I + (1 − μ) n nᵀ` of a pair with unit normal `n`
/// and tangential weight `μ` (1: point-to-point), shared by the similarity ICP, the affine
/// iterations' energy and the model fit (§5.3).
#[inline]
pub fn point_to_plane(v: DVec3, n: DVec3, mu: f64) -> DVec3 {
    mu * v + (1.0 - mu) * v.dot(n) * n
}

/// Template vertex `vertex` ↔ scan point `target` (template frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForwardPair {
    pub vertex: u32,
    pub target: DVec3,
    pub distance: f64,
}

/// Scan point `target` (template frame) ↔ its closest template surface point `template` on
/// triangle `triangle` at barycentrics `barycentric`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BackwardPair {
    pub triangle: u32,
    pub barycentric: [f64; 3],
    pub template: DVec3,
    pub target: DVec3,
    pub distance: f64,
    /// Area weight of the scan sample relative to the mean (so dense scan regions do not dominate).
    pub weight: f64,
}

/// The kept correspondences of one ICP iteration.
#[derive(Clone, Debug, Default)]
pub struct Correspondences {
    pub forward: Vec<ForwardPair>,
    pub backward: Vec<BackwardPair>,
}

impl Correspondences {
    pub fn len(&self) -> usize {
        self.forward.len() + self.backward.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `(template point, scan point, weight)` of every pair, forward first (template frame).
    pub fn point_pairs(&self, template: &TemplateSurface) -> (Vec<DVec3>, Vec<DVec3>, Vec<f64>) {
        let n = self.len();
        let mut source = Vec::with_capacity(n);
        let mut target = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        for p in &self.forward {
            source.push(template.mesh.positions[p.vertex as usize]);
            target.push(p.target);
            weights.push(1.0);
        }
        for p in &self.backward {
            source.push(p.template);
            target.push(p.target);
            weights.push(p.weight);
        }
        (source, target, weights)
    }

    /// Root mean square of the kept pairs' distances (mm, template frame).
    pub fn rms(&self) -> f64 {
        let n = self.len();
        if n == 0 {
            return f64::NAN;
        }
        let sum: f64 = self
            .forward
            .iter()
            .map(|p| p.distance * p.distance)
            .chain(self.backward.iter().map(|p| p.distance * p.distance))
            .sum();
        (sum / n as f64).sqrt()
    }
}

/// The scan samples used for scan → template pairs: strided vertex indices.
pub fn target_samples(target: &TargetSurface, max_samples: usize) -> Vec<u32> {
    strided_indices(target.mesh.vertex_count(), max_samples)
}

/// The distance bound of one direction from its raw distances (see [`CorrespondenceOptions`]).
fn distance_bound(distances: &mut [f64], options: &CorrespondenceOptions) -> f64 {
    if distances.is_empty() {
        return 0.0;
    }
    let n = distances.len();
    let mid = n / 2;
    let median = *distances.select_nth_unstable_by(mid, f64::total_cmp).1;
    let mut bound = options
        .max_distance
        .min((options.median_factor * median).max(options.min_distance));
    let keep = ((options.keep_fraction.clamp(0.0, 1.0) * n as f64).ceil() as usize).clamp(1, n);
    if keep < n {
        let quantile = *distances.select_nth_unstable_by(keep - 1, f64::total_cmp).1;
        bound = bound.min(quantile);
    }
    bound
}

/// Correspondences between `template` (template frame) and `target` (scan frame, mapped by
/// `target_from_template`). `template_samples` / `scan_samples` select the template vertices and
/// scan vertices queried.
pub fn find_correspondences(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    template_samples: &[u32],
    scan_samples: &[u32],
    options: &CorrespondenceOptions,
) -> Correspondences {
    search(
        template,
        target,
        target_from_template,
        template_samples,
        scan_samples,
        options,
        None,
    )
}

/// Both directions' pairs, pruned; bounded by (and updating) `hints` when given.
fn search(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    template_samples: &[u32],
    scan_samples: &[u32],
    options: &CorrespondenceOptions,
    hints: Option<&mut CorrespondenceHints>,
) -> Correspondences {
    let (forward_hints, backward_hints) = match hints {
        Some(hints) => (Some(&mut hints.forward), Some(&mut hints.backward)),
        None => (None, None),
    };
    let mut result = Correspondences {
        forward: forward_pairs(
            template,
            target,
            target_from_template,
            template_samples,
            options,
            forward_hints,
        ),
        backward: backward_pairs(
            template,
            target,
            target_from_template,
            scan_samples,
            options,
            backward_hints,
        ),
    };
    prune_by_distance(&mut result, options);
    result
}

/// The closest points of a previous correspondence search, which bound the next one with the
/// same samples and options ([`find_correspondences_near`]): per template sample its point on
/// the scan (scan frame), per scan sample its point on the template (triangle, barycentric; read
/// at the template's positions of the next search). Any point on a surface bounds the distance
/// to it, so the answers are those of an unbounded search whatever moved in between (the
/// template, its positions, the similarity); the bound only makes them faster to find when
/// little did — ICP iterations.
#[derive(Clone, Debug, Default)]
pub struct CorrespondenceHints {
    forward: Vec<Option<DVec3>>,
    backward: Vec<Option<TrianglePoint>>,
}

/// [`find_correspondences`] bounded by, and updating, the `hints` of the previous search (empty
/// at first): the same pairs, found faster.
pub fn find_correspondences_near(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    template_samples: &[u32],
    scan_samples: &[u32],
    options: &CorrespondenceOptions,
    hints: &mut CorrespondenceHints,
) -> Correspondences {
    search(
        template,
        target,
        target_from_template,
        template_samples,
        scan_samples,
        options,
        Some(hints),
    )
}

/// The template → scan pairs of [`find_correspondences`] before the distance pruning. Reads the
/// template's positions, vertex normals and mask only (not its BVH). `hints`: the closest scan
/// points (scan frame) of the previous call with the same samples and mask (empty at first),
/// which bound the searches ([`TargetSurface::closest_points_near`]); updated in place.
fn forward_pairs(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    template_samples: &[u32],
    options: &CorrespondenceOptions,
    hints: Option<&mut Vec<Option<DVec3>>>,
) -> Vec<ForwardPair> {
    if options.directions == Directions::TargetToTemplate {
        return Vec::new();
    }
    let template_from_target = target_from_template.inverse();
    let rotation_back = template_from_target.rotation;
    let min_cos = options.max_normal_angle_degrees.to_radians().cos();
    let vertices: Vec<u32> = template_samples
        .iter()
        .copied()
        .filter(|&v| !template.is_excluded[v as usize])
        .collect();
    let queries: Vec<DVec3> = vertices
        .iter()
        .map(|&v| target_from_template.apply(template.mesh.positions[v as usize]))
        .collect();
    let hits = match hints {
        Some(hints) => {
            let hits = if hints.len() == queries.len() {
                target.closest_points_near(&queries, hints)
            } else {
                target.closest_points(&queries)
            };
            *hints = hits.iter().map(|h| h.map(|h| h.point)).collect();
            hits
        }
        None => target.closest_points(&queries),
    };
    let mut forward = Vec::with_capacity(vertices.len());
    for (&v, hit) in vertices.iter().zip(hits) {
        let Some(hit) = hit else { continue };
        if hit.is_on_boundary {
            continue;
        }
        let normal = rotation_back * hit.normal;
        if normal != DVec3::ZERO && normal.dot(template.vertex_normals[v as usize]) < min_cos {
            continue;
        }
        let y = template_from_target.apply(hit.point);
        let distance = y.distance(template.mesh.positions[v as usize]);
        forward.push(ForwardPair {
            vertex: v,
            target: y,
            distance,
        });
    }
    forward
}

/// The scan → template pairs of [`find_correspondences`] before the distance pruning. `hints`:
/// the closest template points (triangle, barycentric) of the previous call with the same
/// samples (empty at first), which bound the searches
/// ([`TemplateSurface::closest_points_near`]); updated in place.
fn backward_pairs(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    scan_samples: &[u32],
    options: &CorrespondenceOptions,
    hints: Option<&mut Vec<Option<TrianglePoint>>>,
) -> Vec<BackwardPair> {
    if options.directions == Directions::TemplateToTarget {
        return Vec::new();
    }
    let template_from_target = target_from_template.inverse();
    let rotation_back = template_from_target.rotation;
    let min_cos = options.max_normal_angle_degrees.to_radians().cos();
    let mean_area = {
        let total: f64 = scan_samples
            .iter()
            .map(|&i| target.vertex_areas[i as usize])
            .sum();
        (total / scan_samples.len().max(1) as f64).max(f64::MIN_POSITIVE)
    };
    let queries: Vec<DVec3> = scan_samples
        .iter()
        .map(|&i| template_from_target.apply(target.mesh.positions[i as usize]))
        .collect();
    let hits = match hints {
        Some(hints) => {
            let hits = if hints.len() == queries.len() {
                template.closest_points_near(&queries, hints)
            } else {
                template.bvh.closest_points(&queries, None)
            };
            *hints = hits
                .iter()
                .map(|h| h.as_ref().map(|h| (h.triangle, h.barycentric)))
                .collect();
            hits
        }
        None => template.bvh.closest_points(&queries, None),
    };
    let mut backward = Vec::with_capacity(queries.len());
    for ((&i, y), hit) in scan_samples.iter().zip(&queries).zip(hits) {
        let Some(hit) = hit else { continue };
        let face = template.mesh.faces[hit.triangle as usize];
        if face.iter().any(|&v| template.is_excluded[v as usize]) {
            continue;
        }
        let normal = rotation_back * target.vertex_normals[i as usize];
        if normal != DVec3::ZERO
            && normal.dot(template.face_normals[hit.triangle as usize]) < min_cos
        {
            continue;
        }
        backward.push(BackwardPair {
            triangle: hit.triangle,
            barycentric: hit.barycentric,
            template: hit.point,
            target: *y,
            distance: hit.distance,
            weight: (target.vertex_areas[i as usize] / mean_area).min(4.0),
        });
    }
    backward
}

/// Drops the pairs beyond each direction's distance bound (see [`CorrespondenceOptions`]).
fn prune_by_distance(pairs: &mut Correspondences, options: &CorrespondenceOptions) {
    let mut forward_distances: Vec<f64> = pairs.forward.iter().map(|p| p.distance).collect();
    let forward_options = CorrespondenceOptions {
        min_distance: options.forward_min_distance.unwrap_or(options.min_distance),
        ..*options
    };
    let bound = distance_bound(&mut forward_distances, &forward_options);
    pairs.forward.retain(|p| p.distance <= bound);
    let mut backward_distances: Vec<f64> = pairs.backward.iter().map(|p| p.distance).collect();
    let bound = distance_bound(&mut backward_distances, options);
    pairs.backward.retain(|p| p.distance <= bound);
}
