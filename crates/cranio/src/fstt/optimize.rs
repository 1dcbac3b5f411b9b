//! Eq. (2) of §4.2: FSTT radii fitted so that the sphere-mesh matches the skin.
//!
//! Alternates (i) correspondences skin vertex `pᵢ` → closest sphere-mesh point `sᵢ` on wedge `t`
//! at barycentrics `αᵢ` (through the wedge BVH), pruned by the five rules of §4.2
//! ([`PruningRules`]), and (ii) the sparse linear solve of
//!
//! `E(R) = 1/|C| Σ_C (‖pᵢ − cᵢ‖ − αᵢ·r_t)² + 0.1/m Σ_j (r_j − r̄_j)² + λ/m Σ_j (Δr_j − Δr̄_j)²`
//!
//! (`cᵢ = αᵢ·c_t` is fixed because the skull does not move, so every residual is linear in the
//! radii; `Δ = M⁻¹L` is the cotangent Laplace–Beltrami operator with mixed Voronoi areas on the
//! FSTT region, so `Δr` is in mm⁻¹ and the weights do not depend on the mesh resolution).
//! The normal matrix `(1/|C|) AᵀA + (0.1/m) I + (λ/m) ΔᵀΔ` keeps one sparsity pattern (that of
//! `ΔᵀΔ`, which contains every wedge's corner pairs), so its symbolic Cholesky analysis is done
//! once. For each `λ` of [`OptimizeOptions::lambda_schedule`] (1 → 0.1) the two steps repeat until
//! the energy decrease is below the tolerance; when `λ` decreases the target `Δr̄` becomes the
//! current `Δr`. After each solve radii are kept at or above the floor so that the energy of the
//! fixed correspondence set never increases (clamp, or the longest feasible step towards the
//! unconstrained minimiser, whichever is lower; both are ≤ the previous energy by convexity).
//!
//! Speed (same correspondences as an unbounded search): the sphere-mesh search is bounded
//! ([`SphereMesh::closest_within`], warm-started from the previous round's primitive of each skin
//! vertex), and rule 4's skin query is bounded by `‖p − s‖` (`p` is on the skin). Skin vertices
//! that provably cannot come within rule 1's distance are not searched: Eq. (1) is 1-Lipschitz in
//! the radii (each wedge's distance moves by at most the largest change of its corner radii), so
//! `|dist(p)|` at the new radii is at least its value at the last search minus the largest radius
//! change since. The search runs with a band `SEARCH_SLACK` wider than rule 1 so that vertices
//! just outside it get a useful bound.

use super::{outer_faces, FsttError};
use crate::laplace::{laplacian_triplets, mixed_voronoi_areas};
use crate::mesh::{clean::submesh, TriMesh};
use crate::solve::{sparse_from_triplets, CholeskyOptions, Entry, SparseCholesky};
use crate::spatial::Bvh;
use crate::sphere_mesh::{SphereMesh, SphereMeshOptions};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::Mat;
use glam::DVec3;
use rayon::prelude::*;
use std::collections::HashMap;

/// The sphere-mesh search band beyond rule 1's distance (mm): a skin vertex found farther than rule
/// 1 but within this band, or not found, is skipped until the radii have moved by that much.
const SEARCH_SLACK: f64 = 2.0;

/// The five correspondence pruning rules of §4.2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PruningRules {
    /// Drop when `‖p − s‖` exceeds this (mm).
    pub max_distance: f64,
    /// Drop when the angle between `n(p)` and `n(s)` exceeds this (degrees).
    pub max_normal_angle: f64,
    /// Drop when the angle between `n(s)` and the skeleton triangle's normal exceeds this (degrees).
    pub max_skeleton_angle: f64,
    /// Drop when the skin point closest to `s` is farther than this from `p` (mm).
    pub max_symmetric_distance: f64,
    /// Drop correspondences on a wedge's edge whose neighbouring wedge has none.
    pub has_boundary_rule: bool,
}

impl Default for PruningRules {
    fn default() -> Self {
        Self {
            max_distance: 1.0,
            max_normal_angle: 20.0,
            max_skeleton_angle: 45.0,
            max_symmetric_distance: 0.5,
            has_boundary_rule: true,
        }
    }
}

/// Options of [`optimize_radii`].
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizeOptions {
    /// `λ_reg` per outer stage (the paper: from 1 down to 0.1).
    pub lambda_schedule: Vec<f64>,
    /// Weight of `E_init` (0.1 in Eq. 2).
    pub init_weight: f64,
    /// Correspondence/solve rounds per stage at most.
    pub max_iterations: usize,
    /// A stage ends when a round's energy after its solve differs from the previous round's by
    /// less than this fraction (correspondences change between rounds, so this is the
    /// alternation's convergence test).
    pub tolerance: f64,
    pub pruning: PruningRules,
    /// Radii floor (mm).
    pub radius_floor: f64,
}

impl Default for OptimizeOptions {
    fn default() -> Self {
        Self {
            lambda_schedule: vec![1.0, 0.3, 0.1],
            init_weight: 0.1,
            // The paper converges in 4–6 iterations overall. Here the energy after a solve varies
            // from round to round with the correspondence set, so more rounds do not lower it:
            // 2 per stage (6 in all) at half the time of 4 (docs/benchmarks.md, `fstt` bench).
            max_iterations: 2,
            tolerance: 0.02,
            pruning: PruningRules::default(),
            radius_floor: crate::sphere_mesh::RADIUS_FLOOR,
        }
    }
}

/// One correspondence/solve round.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitState {
    /// Outer stage (index into the λ schedule).
    pub stage: usize,
    pub lambda: f64,
    /// Round within the stage.
    pub iteration: usize,
    /// Correspondences kept after pruning.
    pub correspondences: usize,
    /// Eq. (2) for this round's correspondences at the radii before the solve.
    pub energy_before: f64,
    /// … and after the solve.
    pub energy: f64,
    /// RMS of the kept correspondences' residuals after the solve (mm).
    pub fit_rms: f64,
}

/// One linear residual `a·r_t − b` of `E_fit`: unknown indices, coefficients, target.
#[derive(Clone, Copy, Debug)]
struct Row {
    unknowns: [usize; 3],
    coefficients: [f64; 3],
    target: f64,
}

/// The region's unknowns, `Δ` and the prepared pattern of the normal matrix.
struct System {
    /// Skull vertex of each unknown.
    vertex_of: Vec<u32>,
    /// Unknown of each skull vertex (`usize::MAX` outside the region).
    unknown_of: Vec<usize>,
    /// Rows of `Δ = M⁻¹L` (`m×m`), as (column, value).
    delta: Vec<Vec<(usize, f64)>>,
    pattern: SymbolicSparseColMat<usize>,
    /// `ΔᵀΔ` values in `pattern`.
    delta_gram: Vec<f64>,
    diagonal_slots: Vec<usize>,
    cholesky: SparseCholesky,
}

impl System {
    fn new(skull: &TriMesh, in_region: &[bool]) -> Result<Self, FsttError> {
        let (region, vertex_of) = submesh(skull, in_region);
        let m = vertex_of.len();
        let mut unknown_of = vec![usize::MAX; skull.vertex_count()];
        for (u, &v) in vertex_of.iter().enumerate() {
            unknown_of[v as usize] = u;
        }
        let areas = mixed_voronoi_areas(&region);
        let mean_area = areas.iter().sum::<f64>() / m.max(1) as f64;
        let laplacian = sparse_from_triplets(m, m, &laplacian_triplets(&region));
        let delta: Vec<Vec<(usize, f64)>> = (0..m)
            .map(|j| {
                // L is symmetric: column j is row j.
                let area = if areas[j] > 1e-12 * mean_area {
                    areas[j]
                } else {
                    mean_area
                };
                let rows = laplacian.symbolic().row_idx_of_col_raw(j);
                rows.iter()
                    .zip(laplacian.val_of_col(j))
                    .map(|(&i, &v)| (i, v / area))
                    .collect()
            })
            .collect();
        let mut triplets: Vec<Entry> = Vec::new();
        for row in &delta {
            for &(i, a) in row {
                for &(k, b) in row {
                    triplets.push((i, k, a * b));
                }
            }
        }
        for u in 0..m {
            triplets.push((u, u, 0.0));
        }
        for face in &region.faces {
            for a in face {
                for b in face {
                    triplets.push((*a as usize, *b as usize, 0.0));
                }
            }
        }
        let gram = sparse_from_triplets(m, m, &triplets);
        let pattern = gram
            .symbolic()
            .to_owned()
            .map_err(|e| FsttError::Solve(faer_error(e)))?;
        let delta_gram = gram.val().to_vec();
        let mut system = Self {
            vertex_of,
            unknown_of,
            delta,
            cholesky: SparseCholesky::analyze(
                pattern.as_ref(),
                CholeskyOptions::default(),
                "FSTT radii (Eq. 2)",
            )?,
            pattern,
            delta_gram,
            diagonal_slots: Vec::new(),
        };
        system.diagonal_slots = (0..m).map(|u| system.slot(u, u)).collect();
        Ok(system)
    }

    fn slot(&self, row: usize, column: usize) -> usize {
        let start = self.pattern.col_ptr()[column];
        let rows = &self.pattern.row_idx()[start..self.pattern.col_ptr()[column + 1]];
        start
            + rows
                .binary_search(&row)
                .expect("entry in the Eq. 2 pattern")
    }

    fn apply_delta(&self, r: &[f64]) -> Vec<f64> {
        self.delta
            .iter()
            .map(|row| row.iter().map(|&(i, a)| a * r[i]).sum())
            .collect()
    }

    /// Eq. (2) at `r` for `rows` with weights `(λ, init_weight)`.
    fn energy(
        &self,
        rows: &[Row],
        r: &[f64],
        initial: &[f64],
        target: &[f64],
        lambda: f64,
        init_weight: f64,
    ) -> f64 {
        let m = r.len() as f64;
        let fit: f64 =
            rows.iter().map(|row| residual(row, r).powi(2)).sum::<f64>() / rows.len().max(1) as f64;
        let init: f64 = r
            .iter()
            .zip(initial)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / m;
        let reg: f64 = self
            .apply_delta(r)
            .iter()
            .zip(target)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / m;
        fit + init_weight * init + lambda * reg
    }

    /// The unconstrained minimiser of Eq. (2) for `rows`.
    fn solve(
        &mut self,
        rows: &[Row],
        initial: &[f64],
        target: &[f64],
        lambda: f64,
        init_weight: f64,
    ) -> Result<Vec<f64>, FsttError> {
        let m = initial.len();
        let fit_weight = 1.0 / rows.len().max(1) as f64;
        let (w_init, w_reg) = (init_weight / m as f64, lambda / m as f64);
        let mut values: Vec<f64> = self.delta_gram.iter().map(|v| w_reg * v).collect();
        for &s in &self.diagonal_slots {
            values[s] += w_init;
        }
        let mut rhs = vec![0.0; m];
        for row in rows {
            for a in 0..3 {
                rhs[row.unknowns[a]] += fit_weight * row.coefficients[a] * row.target;
                for b in 0..3 {
                    let s = self.slot(row.unknowns[a], row.unknowns[b]);
                    values[s] += fit_weight * row.coefficients[a] * row.coefficients[b];
                }
            }
        }
        for (j, row) in self.delta.iter().enumerate() {
            for &(i, a) in row {
                rhs[i] += w_reg * a * target[j];
            }
        }
        for (u, r) in rhs.iter_mut().enumerate() {
            *r += w_init * initial[u];
        }
        let matrix = SparseColMat::new(self.pattern.clone(), values);
        self.cholesky.factor(matrix.as_ref())?;
        let x = self
            .cholesky
            .solve(Mat::from_fn(m, 1, |i, _| rhs[i]).as_ref());
        Ok((0..m).map(|i| x[(i, 0)]).collect())
    }
}

fn faer_error(e: impl std::fmt::Debug) -> crate::solve::SolveError {
    crate::solve::SolveError::Faer {
        what: "FSTT radii (Eq. 2)",
        cause: format!("{e:?}"),
    }
}

#[inline]
fn residual(row: &Row, r: &[f64]) -> f64 {
    (0..3)
        .map(|k| row.coefficients[k] * r[row.unknowns[k]])
        .sum::<f64>()
        - row.target
}

/// Radii after [`optimize_radii`].
#[derive(Clone, Debug)]
pub struct OptimizedRadii {
    /// `#V` radii (`NaN` outside the region, as the input).
    pub radii: Vec<f64>,
    /// One state per round, in order.
    pub states: Vec<FitState>,
}

/// Eq. (2): radii of the FSTT region (the finite entries of `initial`, `#V`) fitted to `skin`.
///
/// # Errors
/// [`FsttError`] for a wrong length, an empty region or skin, or a failed solve.
pub fn optimize_radii(
    skull: &TriMesh,
    skin: &TriMesh,
    initial: &[f64],
    options: &OptimizeOptions,
) -> Result<OptimizedRadii, FsttError> {
    if initial.len() != skull.vertex_count() {
        return Err(FsttError::MaskLength {
            mask: initial.len(),
            vertices: skull.vertex_count(),
        });
    }
    if skin.faces.is_empty() {
        return Err(FsttError::EmptySkin);
    }
    let is_outer: Vec<bool> = initial.iter().map(|r| r.is_finite()).collect();
    let (face_in, in_region) = outer_faces(skull, &is_outer);
    if !in_region.iter().any(|&b| b) {
        return Err(FsttError::EmptyRegion);
    }
    let mut system = System::new(skull, &in_region)?;
    let initial_unknowns: Vec<f64> = system
        .vertex_of
        .iter()
        .map(|&v| initial[v as usize])
        .collect();
    let context = Context::new(skull, skin, &face_in);
    let mut r = initial_unknowns.clone();
    let mut target = system.apply_delta(&initial_unknowns);
    let mut states = Vec::new();
    // Previous round's closest primitive per skin vertex: a warm start for the next search.
    let mut hints = vec![None; skin.vertex_count()];
    // Lower bounds of each skin vertex's |Eq. (1)| at the radii of the last search (0: unknown).
    let mut bounds = vec![0.0; skin.vertex_count()];
    let mut searched: Option<Vec<f64>> = None;
    for (stage, &lambda) in options.lambda_schedule.iter().enumerate() {
        if stage > 0 {
            target = system.apply_delta(&r);
        }
        let mut previous = None;
        for iteration in 0..options.max_iterations {
            let full = system.full_radii(&r, skull.vertex_count());
            if let Some(last) = &searched {
                let moved = last
                    .iter()
                    .zip(&full)
                    .filter(|(a, _)| a.is_finite())
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                bounds.iter_mut().for_each(|b| *b -= moved);
            }
            let rows = context.correspondences(
                &mut hints,
                &mut bounds,
                &full,
                &system.unknown_of,
                options,
            )?;
            searched = Some(full);
            let energy_of = |system: &System, x: &[f64]| {
                system.energy(
                    &rows,
                    x,
                    &initial_unknowns,
                    &target,
                    lambda,
                    options.init_weight,
                )
            };
            let energy_before = energy_of(&system, &r);
            let optimum = system.solve(
                &rows,
                &initial_unknowns,
                &target,
                lambda,
                options.init_weight,
            )?;
            let clamped: Vec<f64> = optimum
                .iter()
                .map(|x| x.max(options.radius_floor))
                .collect();
            let mut next = clamped;
            let mut energy = energy_of(&system, &next);
            if energy > energy_before {
                let step = r.iter().zip(&optimum).fold(1.0f64, |t, (&a, &b)| {
                    if b < options.radius_floor {
                        t.min((a - options.radius_floor) / (a - b))
                    } else {
                        t
                    }
                });
                let stepped: Vec<f64> = r
                    .iter()
                    .zip(&optimum)
                    .map(|(&a, &b)| (a + step * (b - a)).max(options.radius_floor))
                    .collect();
                let e = energy_of(&system, &stepped);
                if e < energy {
                    (next, energy) = (stepped, e);
                }
            }
            let fit_rms = (rows
                .iter()
                .map(|row| residual(row, &next).powi(2))
                .sum::<f64>()
                / rows.len().max(1) as f64)
                .sqrt();
            states.push(FitState {
                stage,
                lambda,
                iteration,
                correspondences: rows.len(),
                energy_before,
                energy,
                fit_rms,
            });
            r = next;
            if previous.is_some_and(|p: f64| (p - energy).abs() <= options.tolerance * p) {
                break;
            }
            previous = Some(energy);
        }
    }
    Ok(OptimizedRadii {
        radii: system.full_radii(&r, skull.vertex_count()),
        states,
    })
}

impl System {
    fn full_radii(&self, r: &[f64], vertices: usize) -> Vec<f64> {
        let mut full = vec![f64::NAN; vertices];
        for (&v, &x) in self.vertex_of.iter().zip(r) {
            full[v as usize] = x;
        }
        full
    }
}

/// What the correspondence search needs besides the radii.
struct Context<'a> {
    skull: &'a TriMesh,
    skin: &'a TriMesh,
    skin_bvh: Bvh,
    skin_normals: Vec<DVec3>,
    face_normals: Vec<DVec3>,
    /// For each skull face and corner k: the face across the edge opposite corner k, if it is
    /// in the region.
    neighbours: Vec<[Option<u32>; 3]>,
}

impl<'a> Context<'a> {
    fn new(skull: &'a TriMesh, skin: &'a TriMesh, face_in: &[bool]) -> Self {
        let mut by_edge: HashMap<(u32, u32), Vec<u32>> = HashMap::new();
        for (f, face) in skull.faces.iter().enumerate().filter(|(f, _)| face_in[*f]) {
            for k in 0..3 {
                let (a, b) = (face[(k + 1) % 3], face[(k + 2) % 3]);
                by_edge
                    .entry((a.min(b), a.max(b)))
                    .or_default()
                    .push(f as u32);
            }
        }
        let neighbours = skull
            .faces
            .iter()
            .enumerate()
            .map(|(f, face)| {
                std::array::from_fn(|k| {
                    let (a, b) = (face[(k + 1) % 3], face[(k + 2) % 3]);
                    by_edge
                        .get(&(a.min(b), a.max(b)))
                        .and_then(|faces| faces.iter().copied().find(|&g| g != f as u32))
                })
            })
            .collect();
        Self {
            skull,
            skin,
            skin_bvh: Bvh::new(skin),
            skin_normals: skin
                .vertex_normals()
                .iter()
                .map(|n| n.normalize_or_zero())
                .collect(),
            face_normals: skull
                .face_normals()
                .iter()
                .map(|n| n.normalize_or_zero())
                .collect(),
            neighbours,
        }
    }

    /// Rule 4: the skin point closest to `s` is within `max` of the skin vertex `p`. The search is
    /// bounded by `‖p − s‖` (`p` itself is on the skin), which gives the same closest point.
    fn symmetric_ok(&self, p: DVec3, s: DVec3, max: f64) -> bool {
        let reach = (p - s).length() * (1.0 + 1e-9) + 1e-9;
        self.skin_bvh
            .closest_point_within(s, reach)
            .or_else(|| self.skin_bvh.closest_point(s))
            .is_some_and(|q| (q.point - p).length() <= max)
    }

    /// Pruned correspondences (rules 1–5 of §4.2) as linear rows, in skin-vertex order.
    fn correspondences(
        &self,
        hints: &mut [Option<u32>],
        bounds: &mut [f64],
        radii: &[f64],
        unknown_of: &[usize],
        options: &OptimizeOptions,
    ) -> Result<Vec<Row>, FsttError> {
        let sphere_mesh = SphereMesh::new(
            self.skull,
            radii,
            &SphereMeshOptions {
                radius_floor: options.radius_floor,
            },
        )?;
        let rules = options.pruning;
        let cos_normal = rules.max_normal_angle.to_radians().cos();
        let band = rules.max_distance + SEARCH_SLACK;
        // Rounding margin: Eq. (1) and the radii changes are exact to ~1e-12 mm.
        let skip_above = rules.max_distance * (1.0 + 1e-9) + 1e-9;
        let cos_skeleton = rules.max_skeleton_angle.to_radians().cos();
        let candidates: Vec<Option<(u32, [f64; 3], f64)>> = self
            .skin
            .positions
            .par_iter()
            .zip(self.skin_normals.par_iter())
            .zip(hints.par_iter_mut())
            .zip(bounds.par_iter_mut())
            .map(|(((&p, &n_p), hint), bound)| {
                // Rule 1 inside the search: provably farther vertices are skipped, only hits
                // within `band` are found.
                if *bound > skip_above {
                    *hint = None;
                    return None;
                }
                let hit = sphere_mesh.closest_within(p, band, *hint);
                *bound = hit.map_or(band, |h| (p - h.point).length());
                // The hint is the last rule-1 hit (as with a search bounded by rule 1).
                let hit = hit.filter(|h| (p - h.point).length() <= rules.max_distance);
                *hint = hit.map(|h| h.primitive);
                let hit = hit?;
                let face = hit.source as usize;
                let keep = (p - hit.point).length() <= rules.max_distance
                    && (n_p == DVec3::ZERO || n_p.dot(hit.normal) >= cos_normal)
                    && hit.normal.dot(self.face_normals[face]) >= cos_skeleton
                    && self.symmetric_ok(p, hit.point, rules.max_symmetric_distance);
                keep.then_some((
                    hit.source,
                    hit.hit.barycentric,
                    (p - hit.hit.center).length(),
                ))
            })
            .collect();
        let mut count = vec![0u32; self.skull.faces.len()];
        for (f, _, _) in candidates.iter().flatten() {
            count[*f as usize] += 1;
        }
        let on_edge = 1e-9;
        Ok(candidates
            .iter()
            .flatten()
            .filter(|(f, bary, _)| {
                !rules.has_boundary_rule
                    || (0..3).all(|k| {
                        bary[k] > on_edge
                            || self.neighbours[*f as usize][k]
                                .is_some_and(|g| count[g as usize] > 0)
                    })
            })
            .map(|&(f, bary, target)| {
                let face = self.skull.faces[f as usize];
                Row {
                    unknowns: face.map(|v| unknown_of[v as usize]),
                    coefficients: bary,
                    target,
                }
            })
            .collect())
    }
}
