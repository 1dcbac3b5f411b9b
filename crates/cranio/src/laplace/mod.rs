//! Discrete Laplace operators on triangle meshes: the cotangent Laplacian, mixed Voronoi areas
//! and the uniform (graph) Laplacian (Meyer, Desbrun, Schröder, Barr 2003, *Discrete
//! differential-geometry operators for triangulated 2-manifolds*).
//!
//! Entry points:
//! - [`cotangent_laplacian`]: `#V×#V` weak (unnormalised) cotangent Laplacian `L`;
//! - [`mixed_voronoi_areas`] / [`mass_matrix`]: the `#V` mixed Voronoi areas `A` and `M = diag(A)`,
//!   so `M⁻¹L` is the pointwise Laplace–Beltrami operator;
//! - [`uniform_laplacian`]: the graph Laplacian, a robust fallback on badly shaped meshes;
//! - [`cotangent_weights`] / [`laplacian_triplets`]: the per-corner weights and the triplets of `L`,
//!   for assembling larger systems (e.g. `L ⊗ I₃` or stacked blocks in [`crate::solve`]).
//!
//! Conventions (those of pmp-library and libigl): `L` is sparse, symmetric and negative
//! semi-definite, `L·1 = 0`, and for a function `f` sampled at the vertices `(L f)_i ≈ A_i Δf(x_i)`.
//! The matrices use faer's `SparseColMat<usize, f64>` (`usize` indices: no overflow worries at
//! any mesh size this crate meets, and the type [`crate::solve`] factors).
//!
//! Degenerate triangles: a face with a corner whose two edges are (numerically) parallel or of
//! zero length has no meaningful cotangents; it contributes nothing (weights 0). On a needle or
//! cap face whose largest `|cot|` exceeds [`COTANGENT_BOUND`] (`cot 1°`), the face's three
//! cotangents are scaled down together to that bound, so one bad face cannot produce a huge weight
//! and `L` stays negative semi-definite. Both guards are relative to the edge lengths (scale
//! invariant) and leave faces with all angles in [1°, 179°] untouched.

use crate::mesh::TriMesh;
use crate::solve::{sparse_diagonal, sparse_from_triplets, Entry};
use faer::sparse::SparseColMat;
use glam::DVec3;

#[cfg(test)]
mod tests;

/// Largest magnitude of a cotangent used by [`cotangent_laplacian`]: `cot(1°) ≈ 57.29`.
pub const COTANGENT_BOUND: f64 = 57.289_961_630_759_43;

/// A corner is treated as degenerate when `|e₁ × e₂| ≤ DEGENERATE_SINE · |e₁| |e₂|`, i.e. the sine
/// of its angle is below this (about 0.6 µ°).
pub const DEGENERATE_SINE: f64 = 1e-8;

/// Cotangent of the angle between `e1` and `e2`, or `None` for a degenerate corner.
#[inline]
fn cotangent(e1: DVec3, e2: DVec3) -> Option<f64> {
    let cross = e1.cross(e2).length();
    let scale = e1.length() * e2.length();
    // Written with `partial_cmp` so that NaN (and zero-length edges) count as degenerate.
    if cross.partial_cmp(&(DEGENERATE_SINE * scale)) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    Some(e1.dot(e2) / cross)
}

/// `#F×3` half-cotangent weights: entry `[f][c]` is `½ cot θ` of the angle at corner `c` of face
/// `f`, the weight that face gives to the opposite edge `(faces[f][c+1], faces[f][c+2])`.
///
/// Guards (see the module docs): a face with a degenerate corner gets `[0; 3]`; a face whose
/// largest `|cot|` exceeds [`COTANGENT_BOUND`] has its three cotangents scaled down together to
/// that bound. Scaling all three by one factor keeps `cot α cot β + cot β cot γ + cot γ cot α > 0`,
/// i.e. keeps the face's contribution negative semi-definite (clamping each one separately would
/// not, on a cap triangle with an angle near 180°).
pub fn cotangent_weights(mesh: &TriMesh) -> Vec<[f64; 3]> {
    (0..mesh.faces.len())
        .map(|f| {
            let p = mesh.triangle(f);
            let corner = |c: usize| {
                let o = p[c];
                cotangent(p[(c + 1) % 3] - o, p[(c + 2) % 3] - o)
            };
            let (Some(c0), Some(c1), Some(c2)) = (corner(0), corner(1), corner(2)) else {
                return [0.0; 3];
            };
            let largest = c0.abs().max(c1.abs()).max(c2.abs());
            let scale = if largest > COTANGENT_BOUND {
                COTANGENT_BOUND / largest
            } else {
                1.0
            };
            [c0, c1, c2].map(|c| 0.5 * scale * c)
        })
        .collect()
}

/// The triplets `(row, column, value)` of [`cotangent_laplacian`], duplicates not yet summed
/// (12 per face: 4 per edge). Summing them in order gives exactly that matrix.
pub fn laplacian_triplets(mesh: &TriMesh) -> Vec<Entry> {
    let weights = cotangent_weights(mesh);
    let mut triplets = Vec::with_capacity(12 * mesh.faces.len());
    for (face, w) in mesh.faces.iter().zip(&weights) {
        for c in 0..3 {
            let (i, j) = (face[(c + 1) % 3] as usize, face[(c + 2) % 3] as usize);
            let w = w[c];
            triplets.extend([(i, j, w), (j, i, w), (i, i, -w), (j, j, -w)]);
        }
    }
    triplets
}

/// The `#V×#V` cotangent Laplacian: `L_ij = ½(cot α_ij + cot β_ij)` for an interior edge `(i, j)`
/// (the angles opposite the edge in its two faces; a boundary edge has the single `½ cot α_ij`,
/// a non-manifold edge the sum over its faces), `L_ii = −Σ_{j≠i} L_ij`, 0 elsewhere.
///
/// Sparse, symmetric, negative semi-definite (pmp/libigl convention): `xᵀLx = −Σ_edges L_ij
/// (x_i − x_j)²`, which equals `−∫|∇x|²` of the piecewise-linear interpolant: a sum of per-face
/// terms that are ≥ 0 for every triangle, obtuse ones included (individual edge weights may be
/// negative). Its null space contains the functions constant on each connected component.
/// Invariant under rigid motions and uniform scaling. Degenerate faces are guarded as in the
/// module docs; isolated vertices give zero rows.
pub fn cotangent_laplacian(mesh: &TriMesh) -> SparseColMat<usize, f64> {
    let n = mesh.vertex_count();
    sparse_from_triplets(n, n, &laplacian_triplets(mesh))
}

/// `#V` mixed Voronoi areas (Meyer et al. 2003, Fig. 4): each non-obtuse triangle gives vertex
/// `P` its Voronoi part `(|PR|² cot Q + |PQ|² cot R) / 8`; an obtuse triangle gives half its area
/// to the obtuse corner and a quarter to each other corner. The areas sum to the total mesh
/// area (open or closed); isolated vertices and degenerate faces get 0. Scale by `s²` under
/// scaling by `s`.
pub fn mixed_voronoi_areas(mesh: &TriMesh) -> Vec<f64> {
    let mut areas = vec![0.0; mesh.vertex_count()];
    for (f, face) in mesh.faces.iter().enumerate() {
        for (v, a) in face.iter().zip(triangle_mixed_areas(mesh.triangle(f))) {
            areas[*v as usize] += a;
        }
    }
    areas
}

/// The mixed-area shares of the three corners of one triangle (they sum to its area).
fn triangle_mixed_areas(p: [DVec3; 3]) -> [f64; 3] {
    let double_area = (p[1] - p[0]).cross(p[2] - p[0]).length();
    let area = 0.5 * double_area;
    if !area.is_finite() || area <= 0.0 {
        return [0.0; 3];
    }
    // Corner c: edges to the other two corners; the angle is obtuse iff the dot product is < 0.
    let dot = |c: usize| (p[(c + 1) % 3] - p[c]).dot(p[(c + 2) % 3] - p[c]);
    if let Some(obtuse) = (0..3).find(|&c| dot(c) < 0.0) {
        return std::array::from_fn(|c| if c == obtuse { 0.5 * area } else { 0.25 * area });
    }
    // Non-obtuse: cot of corner c = dot(c) / (2·area); the Voronoi part of P = p[c] uses the
    // cotangents at Q = p[c+1] (opposite edge PR) and R = p[c+2] (opposite edge PQ).
    let cot = |c: usize| dot(c) / double_area;
    std::array::from_fn(|c| {
        let (q, r) = ((c + 1) % 3, (c + 2) % 3);
        (p[c].distance_squared(p[r]) * cot(q) + p[c].distance_squared(p[q]) * cot(r)) / 8.0
    })
}

/// The `#V×#V` lumped mass matrix `M = diag(`[`mixed_voronoi_areas`]`)`.
pub fn mass_matrix(mesh: &TriMesh) -> SparseColMat<usize, f64> {
    sparse_diagonal(&mixed_voronoi_areas(mesh))
}

/// The `#V×#V` uniform (graph) Laplacian: `L_ij = 1` for every mesh edge `(i, j)`,
/// `L_ii = −deg(i)`. Sparse, symmetric, negative semi-definite (always, independent of the
/// geometry), `L·1 = 0`. Unlike pmp's uniform Laplacian it is not divided by the valence, so it
/// stays symmetric; divide row `i` by `deg(i)` for the averaging operator.
pub fn uniform_laplacian(mesh: &TriMesh) -> SparseColMat<usize, f64> {
    let n = mesh.vertex_count();
    let mut edges: Vec<(usize, usize)> = mesh
        .faces
        .iter()
        .flat_map(|f| {
            (0..3).map(move |c| {
                let (a, b) = (f[c] as usize, f[(c + 1) % 3] as usize);
                (a.min(b), a.max(b))
            })
        })
        .filter(|(a, b)| a != b)
        .collect();
    edges.sort_unstable();
    edges.dedup();
    let mut triplets = Vec::with_capacity(4 * edges.len());
    for (i, j) in edges {
        triplets.extend([(i, j, 1.0), (j, i, 1.0), (i, i, -1.0), (j, j, -1.0)]);
    }
    sparse_from_triplets(n, n, &triplets)
}
