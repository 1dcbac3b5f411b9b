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
    strided_indices, ScanHint, TargetSurface, TemplateSurface, TrianglePoint, DEFAULT_MAX_SAMPLES,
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

/// The distance bound of one direction from its raw distances (see [`CorrespondenceOptions`]),
/// counting `beyond` more queries as infinitely far (those a capped search did not reach).
pub(crate) fn distance_bound(
    distances: &mut [f64],
    beyond: usize,
    options: &CorrespondenceOptions,
) -> f64 {
    let n = distances.len();
    let total = n + beyond;
    if total == 0 {
        return 0.0;
    }
    let mut order_statistic = |k: usize| {
        if k < n {
            *distances.select_nth_unstable_by(k, f64::total_cmp).1
        } else {
            f64::INFINITY
        }
    };
    let median = order_statistic(total / 2);
    let mut bound = options
        .max_distance
        .min((options.median_factor * median).max(options.min_distance));
    let keep =
        ((options.keep_fraction.clamp(0.0, 1.0) * total as f64).ceil() as usize).clamp(1, total);
    if keep < total {
        bound = bound.min(order_statistic(keep - 1));
    }
    bound
}

/// Drops the pairs beyond their direction's distance bound ([`distance_bound`]); returns it.
fn prune<P>(
    pairs: &mut Vec<P>,
    distance: impl Fn(&P) -> f64,
    beyond: usize,
    options: &CorrespondenceOptions,
) -> f64 {
    let mut distances: Vec<f64> = pairs.iter().map(&distance).collect();
    let bound = distance_bound(&mut distances, beyond, options);
    pairs.retain(|p| distance(p) <= bound);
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
    let (forward_hints, backward_hints, bounds) = match hints {
        Some(hints) => (
            Some(&mut hints.forward),
            Some(&mut hints.backward),
            hints.cap_factor.map(|factor| (factor, &mut hints.bounds)),
        ),
        None => (None, None, None),
    };
    let caps = bounds.as_ref().and_then(|(factor, bounds)| {
        bounds.map(|(forward, backward)| (factor * forward, factor * backward))
    });
    let (forward_cap, backward_cap) = (caps.map(|c| c.0), caps.map(|c| c.1));
    let forward_options = CorrespondenceOptions {
        min_distance: options.forward_min_distance.unwrap_or(options.min_distance),
        ..*options
    };
    let (forward, forward_bound) = pruned_direction(
        |hints, cap| {
            forward_pairs(
                template,
                target,
                target_from_template,
                template_samples,
                options,
                hints,
                cap,
            )
        },
        forward_hints,
        forward_cap,
        |p| p.distance,
        &forward_options,
    );
    let (backward, backward_bound) = pruned_direction(
        |hints, cap| {
            backward_pairs(
                template,
                target,
                target_from_template,
                scan_samples,
                options,
                hints,
                cap,
            )
        },
        backward_hints,
        backward_cap,
        |p| p.distance,
        options,
    );
    if let Some((_, bounds)) = bounds {
        *bounds = Some((forward_bound, backward_bound));
    }
    Correspondences { forward, backward }
}

/// One direction's pairs pruned by their distance bound, and the bound: `pairs_of(hints, cap)`
/// (the pairs and the number of queries beyond the cap) within `cap` first, again in full when
/// the bound comes out beyond it (the median moved far).
fn pruned_direction<P, H>(
    mut pairs_of: impl FnMut(Option<&mut H>, Option<f64>) -> (Vec<P>, usize),
    mut hints: Option<&mut H>,
    cap: Option<f64>,
    distance: impl Fn(&P) -> f64 + Copy,
    options: &CorrespondenceOptions,
) -> (Vec<P>, f64) {
    let (mut pairs, beyond) = pairs_of(hints.as_deref_mut(), cap);
    let mut bound = prune(&mut pairs, distance, beyond, options);
    if cap.is_some_and(|cap| bound > cap) {
        (pairs, _) = pairs_of(hints, None);
        bound = prune(&mut pairs, distance, 0, options);
    }
    (pairs, bound)
}

/// The closest points of a previous correspondence search, which bound the next one with the
/// same samples, options and scan ([`find_correspondences_near`]): per template sample its
/// point on the scan (scan frame) or, for a query a capped search did not reach, the ball
/// around it that holds no scan point ([`ScanHint`]); per scan sample its point on the template
/// (triangle, barycentric; read at the template's positions of the next search). Any point on
/// a surface bounds the distance to it, so the answers are those of an unbounded search
/// whatever moved in between (the template, its positions, the similarity); the bound only
/// makes them faster to find when little did — ICP iterations. A ball without scan points
/// skips the capped searches that could not reach the scan either (the same answers).
#[derive(Clone, Debug, Default)]
pub struct CorrespondenceHints {
    forward: Vec<Option<ScanHint>>,
    backward: Vec<Option<TrianglePoint>>,
    /// See [`CorrespondenceHints::capped`].
    cap_factor: Option<f64>,
    /// The distance bounds (forward, backward; template frame) of the previous search.
    bounds: Option<(f64, f64)>,
}

impl CorrespondenceHints {
    /// Hints that also cap each direction's searches at `factor` (> 1) times the distance bound
    /// of the previous search in that direction: the pairs beyond it would be dropped unless
    /// the median distance grew by that factor, and the far queries (template parts the scan
    /// lacks) are what makes a search slow. Unlike the plain hints this can change the pairs:
    /// the queries beyond the cap count as infinitely far in the median (an exact search may
    /// have dropped some of them for their normal or at the scan's boundary first, which
    /// lowers its median); a direction whose new bound exceeds its cap is searched again
    /// without it. The first search is not capped.
    pub fn capped(factor: f64) -> Self {
        Self {
            cap_factor: Some(factor),
            ..Self::default()
        }
    }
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

/// The closest points of `count` queries, and how many of them were beyond `cap`: with `hints`
/// of these queries, by `near` — bounded by them and the cap; with hints of another sample set
/// (or none yet), which are dropped, or without hints, by the batched search `full`, which must
/// apply the same cap (unbounded without one). The hints become `hint_of(query, answer, its
/// hint before)`.
fn hinted_search<H: Clone, R>(
    count: usize,
    hints: Option<&mut Vec<Option<H>>>,
    cap: Option<f64>,
    near: impl FnOnce(&[Option<H>]) -> Vec<Option<R>>,
    full: impl FnOnce() -> Vec<Option<R>>,
    hint_of: impl Fn(usize, Option<&R>, Option<H>) -> Option<H>,
) -> (Vec<Option<R>>, usize) {
    let hits = match hints {
        Some(hints) => {
            let hits = if hints.len() == count {
                near(hints)
            } else {
                hints.clear();
                full()
            };
            let before = |i: usize| hints.get(i).cloned().flatten();
            let updated = (hits.iter().enumerate())
                .map(|(i, h)| hint_of(i, h.as_ref(), before(i)))
                .collect();
            *hints = updated;
            hits
        }
        None => full(),
    };
    let beyond = if cap.is_some() {
        hits.iter().filter(|h| h.is_none()).count()
    } else {
        0
    };
    (hits, beyond)
}

/// The template → scan pairs of [`find_correspondences`] before the distance pruning. Reads the
/// template's positions, vertex normals and mask only (not its BVH). `hints`: what the
/// previous call with the same samples and mask found per query (empty at first), which bounds
/// the searches ([`TargetSurface::closest_points_near`]); updated in place.
fn forward_pairs(
    template: &TemplateSurface,
    target: &TargetSurface,
    target_from_template: &Similarity,
    template_samples: &[u32],
    options: &CorrespondenceOptions,
    hints: Option<&mut Vec<Option<ScanHint>>>,
    cap: Option<f64>,
) -> (Vec<ForwardPair>, usize) {
    if options.directions == Directions::TargetToTemplate {
        return (Vec::new(), 0);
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
    // The cap in the scan's units.
    let scan_cap = cap.map(|c| c * target_from_template.scale);
    let (hits, beyond) = hinted_search(
        queries.len(),
        hints,
        cap,
        |hints| target.closest_points_near(&queries, hints, scan_cap),
        || target.closest_points(&queries, scan_cap),
        |i, hit, before| {
            let cap = scan_cap.unwrap_or(f64::INFINITY);
            ScanHint::after(queries[i], cap, hit.map(|h| h.point), before)
        },
    );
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
    (forward, beyond)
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
    cap: Option<f64>,
) -> (Vec<BackwardPair>, usize) {
    if options.directions == Directions::TemplateToTarget {
        return (Vec::new(), 0);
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
    let (hits, beyond) = hinted_search(
        queries.len(),
        hints,
        cap,
        |hints| template.closest_points_near(&queries, hints, cap),
        || template.bvh.closest_points(&queries, cap),
        |_, hit, _| hit.map(|h| (h.triangle, h.barycentric)),
    );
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
    (backward, beyond)
}

/// Tangential weight `μ` of the affine fit's point-to-plane metric `n nᵀ + μ (I − n nᵀ)`.
const AFFINE_TANGENTIAL_WEIGHT: f64 = 0.1;

/// One pair of the nonrigid stage's affine and part fits: a template point (its rest position,
/// its current position and normal) and its scan point (template frame).
pub(super) struct AffinePair {
    pub(super) rest: DVec3,
    pub(super) current: DVec3,
    pub(super) target: DVec3,
    pub(super) normal: DVec3,
    pub(super) weight: f64,
}

impl AffinePair {
    /// Entry `(k, l)` of the metric `Q = (1 − μ) n nᵀ + μ I`.
    pub(super) fn metric(&self, k: usize, l: usize) -> f64 {
        let (n, mu) = (self.normal, AFFINE_TANGENTIAL_WEIGHT);
        (1.0 - mu) * n[k] * n[l] + if k == l { mu } else { 0.0 }
    }

    /// `rᵀ (n nᵀ + μ (I − n nᵀ)) r`.
    pub(super) fn metric_squared(&self, r: DVec3) -> f64 {
        let normal = r.dot(self.normal);
        AFFINE_TANGENTIAL_WEIGHT * r.length_squared()
            + (1.0 - AFFINE_TANGENTIAL_WEIGHT) * normal * normal
    }
}
