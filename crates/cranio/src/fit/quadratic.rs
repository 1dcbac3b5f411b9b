//! The normal equations of the fit (§5.3) summed over the model's vertices instead of the pairs.
//!
//! For fixed pairs `x_i = Σ_c β_ic X_{v_ic}` with normalised weights `ω̃_i = ω_i / Σ ω` and a
//! linear parametrisation `X = X₀ + J δ` (`J`: `3 n × m`, the weight blocks of one step), each pair
//! row is `P_ik = Σ_c β_ic J_{3 v_ic + k}` and the least-squares system is
//! `Σ_i ω̃_i Σ_k P_ikᵀ P_ik δ = Σ_i ω̃_i Σ_k P_ikᵀ r_ik` (`r_i = y_i − x_i(X₀)`). Grouping by vertex,
//!
//! `Σ_i ω̃_i P_ikᵀ P_ik = Σ_{v, v'} Q_{v v'} J_{3v+k}ᵀ J_{3v'+k}`, `Q = Σ_i ω̃_i β_i β_iᵀ`,
//! `Σ_i ω̃_i P_ikᵀ r_ik = Σ_v J_{3v+k}ᵀ ρ_{vk}`, `ρ_v = Σ_{i ∋ v} ω̃_i β_iv r_i`,
//!
//! where `Q` is a sparse vertex matrix (its pattern is the template's triangles). The Gram is
//! then one product over the touched vertices' rows, `3 n m²`, instead of one over the pairs',
//! `3 #pairs m²` — 4–5× less for ≈ 100k scan points on a 24.5k-vertex skin, and independent of
//! the number of pairs. Columns that act per pair rather than per vertex (the similarity of the
//! joint step moves the targets: `D_ik = ∂(−Γ(y_i))_k / ∂pose`) couple through per-vertex sums
//! `E_{vk} = Σ_{i ∋ v} ω̃_i β_iv D_ik` and their own `Σ_i ω̃_i D_ikᵀ D_ik`.
//!
//! Entry point: [`VertexQuadratic::new`] (per set of pairs) and
//! [`VertexQuadratic::normal_equations`]. The products run over fixed chunks of vertices, summed
//! in order: bit-identical for any thread count.

use super::weights::Pairs;
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::{Accum, Mat, MatRef, Par};
use glam::DVec3;
use rayon::prelude::*;

/// Pairs per chunk of the pose sums.
const PAIR_CHUNK: usize = 8192;
/// Touched vertices per chunk of the Gram products.
const VERTEX_CHUNK: usize = 1024;

/// The columns of one weight block in a system: its Jacobian on the part rows (`3 n × rank`,
/// row-major) and which of its columns are unknowns.
pub(crate) struct BlockColumns<'a> {
    pub jacobian: &'a [f64],
    pub rank: usize,
    pub columns: &'a [usize],
}

/// A chunk of rows of `Q` as built: their entries' columns and blocks, and each row's length.
type RowChunk = (Vec<u32>, Vec<[f64; 9]>, Vec<usize>);

/// `Q` of the module docs over the vertices the pairs touch.
pub(crate) struct VertexQuadratic {
    /// Touched part-local vertices, ascending; row `a` of `Q` is vertex `vertices[a]`.
    vertices: Vec<u32>,
    /// Part vertex → row of `Q` (`u32::MAX`: untouched).
    row_of: Vec<u32>,
    /// CSR rows of `Q` (columns are rows of `Q` too); each value a row-major 3 × 3 block
    /// (`q I` for point-to-point pairs, `is_isotropic`, stored as its `q` in entry 0).
    offsets: Vec<usize>,
    columns: Vec<u32>,
    values: Vec<[f64; 9]>,
    is_isotropic: bool,
    /// `Σ ω`.
    total: f64,
}

/// Row `k` of `D_i` (the similarity columns `[δt, δω, δs]` of the joint step about `center`).
pub(crate) fn pose_row(y: DVec3, center: DVec3, k: usize) -> [f64; 7] {
    let u = y - center;
    let cross = match k {
        0 => [0.0, -u.z, u.y],
        1 => [u.z, 0.0, -u.x],
        _ => [-u.y, u.x, 0.0],
    };
    let mut row = [0.0; 7];
    row[k] = -1.0;
    row[3..6].copy_from_slice(&cross);
    row[6] = -u[k];
    row
}

impl VertexQuadratic {
    /// `Q` for `pairs` on a part of `n_vertices` vertices.
    pub fn new(pairs: &Pairs, n_vertices: usize) -> Self {
        let total: f64 = pairs.weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
        let mut row_of = vec![u32::MAX; n_vertices];
        for (v, b) in &pairs.corners {
            for c in 0..3 {
                if b[c] != 0.0 {
                    row_of[v[c] as usize] = 0;
                }
            }
        }
        let vertices: Vec<u32> = (0..n_vertices as u32)
            .filter(|&v| row_of[v as usize] == 0)
            .collect();
        for (a, &v) in vertices.iter().enumerate() {
            row_of[v as usize] = a as u32;
        }
        // The pairs' corners grouped by row of `Q`, in pair order (a counting sort): row `a` is
        // then built from its own corners alone, rows in parallel, each entry summed in the
        // same order as a pass over the pairs would (bit-identical for any thread count).
        let mut starts = vec![0usize; vertices.len() + 1];
        for (v, b) in &pairs.corners {
            for c in 0..3 {
                if b[c] != 0.0 {
                    starts[row_of[v[c] as usize] as usize + 1] += 1;
                }
            }
        }
        for a in 0..vertices.len() {
            starts[a + 1] += starts[a];
        }
        let mut corners = vec![(0u32, 0u8); starts[vertices.len()]];
        let mut next = starts.clone();
        for (i, (v, b)) in pairs.corners.iter().enumerate() {
            for c in 0..3 {
                if b[c] != 0.0 {
                    let a = row_of[v[c] as usize] as usize;
                    corners[next[a]] = (i as u32, c as u8);
                    next[a] += 1;
                }
            }
        }
        let is_isotropic = !pairs.is_point_to_plane();
        let chunks: Vec<RowChunk> = (0..vertices.len())
            .into_par_iter()
            .step_by(VERTEX_CHUNK)
            .map(|first| {
                let last = (first + VERTEX_CHUNK).min(vertices.len());
                let (mut columns, mut values) = (Vec::new(), Vec::new());
                let mut lengths = Vec::with_capacity(last - first);
                for a in first..last {
                    let row_start = columns.len();
                    for &(i, c) in &corners[starts[a]..starts[a + 1]] {
                        let (i, c) = (i as usize, c as usize);
                        let (v, b) = &pairs.corners[i];
                        let w = pairs.weights[i] / total;
                        // `P_i` row-major (unused for point-to-point pairs: `q I` is stored
                        // as `q`).
                        let metric: [f64; 9] = if is_isotropic {
                            [0.0; 9]
                        } else {
                            let columns =
                                [DVec3::X, DVec3::Y, DVec3::Z].map(|e| pairs.apply_metric(i, e));
                            std::array::from_fn(|e| columns[e % 3][e / 3])
                        };
                        for d in 0..3 {
                            if b[d] == 0.0 {
                                continue;
                            }
                            let column = row_of[v[d] as usize];
                            let scale = w * b[c] * b[d];
                            let at = match columns[row_start..].iter().position(|&j| j == column) {
                                Some(at) => row_start + at,
                                None => {
                                    columns.push(column);
                                    values.push([0.0; 9]);
                                    columns.len() - 1
                                }
                            };
                            let entry = &mut values[at];
                            if is_isotropic {
                                entry[0] += scale;
                            } else {
                                entry
                                    .iter_mut()
                                    .zip(&metric)
                                    .for_each(|(e, m)| *e += scale * m);
                            }
                        }
                    }
                    lengths.push(columns.len() - row_start);
                }
                (columns, values, lengths)
            })
            .collect();
        let mut offsets = Vec::with_capacity(vertices.len() + 1);
        offsets.push(0);
        let entries: usize = chunks.iter().map(|(c, _, _)| c.len()).sum();
        let (mut columns, mut values) = (Vec::with_capacity(entries), Vec::with_capacity(entries));
        for (chunk_columns, chunk_values, lengths) in chunks {
            for length in lengths {
                offsets.push(offsets.last().copied().unwrap_or(0) + length);
            }
            columns.extend_from_slice(&chunk_columns);
            values.extend_from_slice(&chunk_values);
        }
        Self {
            vertices,
            row_of,
            offsets,
            columns,
            values,
            is_isotropic,
            total,
        }
    }

    /// The system and right-hand side of `min Σ_i ω̃_i Σ_k (P_ik δ_w + D_ik δ_pose − r_ik)²` with
    /// `r_i = y_i − x_i(x0)`: unknowns are the `columns` of each block in order, then the seven
    /// similarity parameters when `pose` is the centre `c` of the joint step (module docs).
    pub fn normal_equations(
        &self,
        pairs: &Pairs,
        x0: &[f64],
        blocks: &[BlockColumns<'_>],
        pose: Option<DVec3>,
    ) -> (Mat<f64>, Vec<f64>) {
        let n_w: usize = blocks.iter().map(|b| b.columns.len()).sum();
        let n_pose = if pose.is_some() { 7 } else { 0 };
        let n = n_w + n_pose;
        let m = self.vertices.len();
        // Per-vertex sums: ρ (3 per vertex) and E (3 × 7 per vertex), and the pose-only terms.
        let mut rho = vec![0.0; 3 * m];
        let mut coupling = vec![0.0; 3 * m * n_pose];
        let points = pairs.model_points(x0);
        // `P r` and, with the pose, the rows `D_i` and `P D_i` (rows k of the 3 × 7 matrices).
        let terms = |i: usize| {
            let y = pairs.targets[i];
            let pr = pairs.apply_metric(i, y - points[i]);
            let rows = pose.map(|center| {
                let rows = [0, 1, 2].map(|k| pose_row(y, center, k));
                let mut metric_rows = [[0.0; 7]; 3];
                for p in 0..7 {
                    let column = DVec3::new(rows[0][p], rows[1][p], rows[2][p]);
                    let mapped = pairs.apply_metric(i, column);
                    (0..3).for_each(|k| metric_rows[k][p] = mapped[k]);
                }
                (rows, metric_rows)
            });
            (pr, rows)
        };
        for (i, ((v, b), &w)) in pairs.corners.iter().zip(&pairs.weights).enumerate() {
            let w = w / self.total;
            let (pr, rows) = terms(i);
            for c in 0..3 {
                if b[c] == 0.0 {
                    continue;
                }
                let a = self.row_of[v[c] as usize] as usize;
                let wb = w * b[c];
                for k in 0..3 {
                    rho[3 * a + k] += wb * pr[k];
                    if let Some((_, metric_rows)) = &rows {
                        let e = &mut coupling[(3 * a + k) * 7..(3 * a + k + 1) * 7];
                        e.iter_mut()
                            .zip(&metric_rows[k])
                            .for_each(|(e, d)| *e += wb * d);
                    }
                }
            }
        }
        // The pose-only sums `Σ ω̃ Dᵀ P D` (upper triangle) and `Σ ω̃ Dᵀ P r`, over fixed chunks
        // of pairs in parallel, added in chunk order. `terms` is recomputed here rather than
        // stored from the scatter above: 24 values per pair would be ≈ 20 MB at 100k pairs,
        // and recomputing costs a fraction of the 7 × 7 products.
        let (pose_gram, pose_rhs) = if pose.is_some() {
            (0..pairs.len())
                .into_par_iter()
                .step_by(PAIR_CHUNK)
                .map(|start| {
                    let mut gram = [[0.0f64; 7]; 7];
                    let mut rhs = [0.0f64; 7];
                    for i in start..(start + PAIR_CHUNK).min(pairs.len()) {
                        let w = pairs.weights[i] / self.total;
                        let (pr, rows) = terms(i);
                        let Some((rows, metric_rows)) = rows else {
                            continue;
                        };
                        for k in 0..3 {
                            for p in 0..7 {
                                let wr = w * rows[k][p];
                                rhs[p] += wr * pr[k];
                                for q in p..7 {
                                    gram[p][q] += wr * metric_rows[k][q];
                                }
                            }
                        }
                    }
                    (gram, rhs)
                })
                .collect::<Vec<_>>()
                .into_iter()
                .fold(
                    ([[0.0f64; 7]; 7], [0.0f64; 7]),
                    |(mut g, mut r), (cg, cr)| {
                        for p in 0..7 {
                            r[p] += cr[p];
                            for q in p..7 {
                                g[p][q] += cg[p][q];
                            }
                        }
                        (g, r)
                    },
                )
        } else {
            ([[0.0f64; 7]; 7], [0.0f64; 7])
        };
        // Per chunk of vertices: J_c (3·chunk × n_w) and K_c = [(Q J)_c | E_c | ρ_c], then
        // J_cᵀ K_c, added in chunk order.
        let width = n_w + n_pose + 1;
        // Blocks whose unknowns are all their columns are copied row by row.
        let is_whole: Vec<bool> = blocks
            .iter()
            .map(|b| {
                b.columns.len() == b.rank && b.columns.iter().enumerate().all(|(i, &c)| i == c)
            })
            .collect();
        let gather = |a: usize, k: usize, out: &mut [f64]| {
            let row = 3 * self.vertices[a] as usize + k;
            let mut at = 0;
            for (block, &is_whole) in blocks.iter().zip(&is_whole) {
                let source = &block.jacobian[row * block.rank..(row + 1) * block.rank];
                if is_whole {
                    out[at..at + block.rank].copy_from_slice(source);
                    at += block.rank;
                    continue;
                }
                for &column in block.columns {
                    out[at] = source[column];
                    at += 1;
                }
            }
        };
        // The chunk buffers are reused within each rayon job (fresh 2–3 MB buffers per chunk
        // would be first-touch page faults every time).
        let chunks: Vec<Mat<f64>> = (0..m)
            .into_par_iter()
            .step_by(VERTEX_CHUNK)
            .map_init(
                || (Vec::new(), Vec::new()),
                |(j, kq): &mut (Vec<f64>, Vec<f64>), start| {
                    let end = (start + VERTEX_CHUNK).min(m);
                    let count = 3 * (end - start);
                    // Every entry of `j` is written by `gather`; `kq` is summed into.
                    j.resize(count * n_w, 0.0);
                    kq.clear();
                    kq.resize(count * width, 0.0);
                    for a in start..end {
                        for k in 0..3 {
                            let i = 3 * (a - start) + k;
                            gather(a, k, &mut j[i * n_w..(i + 1) * n_w]);
                        }
                    }
                    let mut neighbour = vec![0.0; 3 * n_w];
                    for a in start..end {
                        for e in self.offsets[a]..self.offsets[a + 1] {
                            let (b, q) = (self.columns[e] as usize, &self.values[e]);
                            if self.is_isotropic {
                                for k in 0..3 {
                                    gather(b, k, &mut neighbour[..n_w]);
                                    let i = 3 * (a - start) + k;
                                    kq[i * width..i * width + n_w]
                                        .iter_mut()
                                        .zip(&neighbour[..n_w])
                                        .for_each(|(o, &x)| *o += q[0] * x);
                                }
                                continue;
                            }
                            for l in 0..3 {
                                gather(b, l, &mut neighbour[l * n_w..(l + 1) * n_w]);
                            }
                            for k in 0..3 {
                                let i = 3 * (a - start) + k;
                                let out = &mut kq[i * width..i * width + n_w];
                                for l in 0..3 {
                                    let value = q[3 * k + l];
                                    if value == 0.0 {
                                        continue;
                                    }
                                    out.iter_mut()
                                        .zip(&neighbour[l * n_w..(l + 1) * n_w])
                                        .for_each(|(o, &x)| *o += value * x);
                                }
                            }
                        }
                        for k in 0..3 {
                            let i = 3 * (a - start) + k;
                            let row = &mut kq[i * width..(i + 1) * width];
                            if n_pose > 0 {
                                row[n_w..n_w + 7].copy_from_slice(
                                    &coupling[(3 * a + k) * 7..(3 * a + k + 1) * 7],
                                );
                            }
                            row[width - 1] = rho[3 * a + k];
                        }
                    }
                    let j = MatRef::from_row_major_slice(&j[..count * n_w], count, n_w);
                    let kq = MatRef::from_row_major_slice(&kq[..count * width], count, width);
                    // The weight block of the sum over chunks is symmetric: its lower triangle is
                    // the sum of the chunks' lower triangles (half the products).
                    let mut out = Mat::<f64>::zeros(n_w, width);
                    triangular::matmul(
                        out.as_mut().subcols_mut(0, n_w),
                        BlockStructure::TriangularLower,
                        Accum::Replace,
                        j.transpose(),
                        BlockStructure::Rectangular,
                        kq.subcols(0, n_w),
                        BlockStructure::Rectangular,
                        1.0,
                        Par::Seq,
                    );
                    matmul(
                        out.as_mut().subcols_mut(n_w, width - n_w),
                        Accum::Replace,
                        j.transpose(),
                        kq.subcols(n_w, width - n_w),
                        1.0,
                        Par::Seq,
                    );
                    out
                },
            )
            .collect();
        let mut products = Mat::<f64>::zeros(n_w, width);
        for chunk in &chunks {
            products += chunk;
        }
        let mut system = Mat::<f64>::zeros(n, n);
        let mut rhs = vec![0.0; n];
        for a in 0..n_w {
            for b in 0..n_w + n_pose {
                // Weight × weight from the lower triangle (the upper one was not computed).
                let value = if b < n_w {
                    products[(a.max(b), a.min(b))]
                } else {
                    products[(a, b)]
                };
                system[(a, b)] = value;
                if b >= n_w {
                    system[(b, a)] = value;
                }
            }
            rhs[a] = products[(a, width - 1)];
        }
        for p in 0..n_pose {
            for q in 0..n_pose {
                // The upper triangle was summed.
                system[(n_w + p, n_w + q)] = pose_gram[p.min(q)][p.max(q)];
            }
            rhs[n_w + p] = pose_rhs[p];
        }
        (system, rhs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The vertex-summed system equals the direct per-pair sum, with and without the pose
    /// columns, for random pairs (vertices and barycentric points, some corners unused).
    #[test]
    #[allow(clippy::needless_range_loop)] // the reference sum reads best with indices
    fn vertex_sums_equal_the_pair_sums() {
        let mut rng = Rng::new(11);
        let n_vertices = 40;
        let mut pairs = Pairs::default();
        for i in 0..300 {
            let v = [0, 1, 2].map(|_| (rng.uniform() * n_vertices as f64) as u32 % 30);
            let b = if i % 3 == 0 {
                [1.0, 0.0, 0.0]
            } else {
                let (s, t) = (rng.uniform(), rng.uniform());
                let (s, t) = if s + t > 1.0 {
                    (1.0 - s, 1.0 - t)
                } else {
                    (s, t)
                };
                [1.0 - s - t, s, t]
            };
            pairs.corners.push((v, b));
            pairs.targets.push(DVec3::new(
                rng.normal() * 10.0,
                rng.normal() * 10.0,
                rng.normal() * 10.0,
            ));
            pairs.weights.push(0.2 + rng.uniform());
        }
        let x0: Vec<f64> = (0..3 * n_vertices).map(|_| rng.normal() * 10.0).collect();
        let (r0, r1) = (5, 3);
        let j0: Vec<f64> = (0..3 * n_vertices * r0).map(|_| rng.normal()).collect();
        let j1: Vec<f64> = (0..3 * n_vertices * r1).map(|_| rng.normal()).collect();
        let (c0, c1) = (vec![0, 2, 3, 4], vec![0, 1, 2]);
        let blocks = [
            BlockColumns {
                jacobian: &j0,
                rank: r0,
                columns: &c0,
            },
            BlockColumns {
                jacobian: &j1,
                rank: r1,
                columns: &c1,
            },
        ];
        let center = DVec3::new(1.0, -2.0, 0.5);
        let mut planes = pairs.clone();
        planes.normals = (0..pairs.len())
            .map(|_| rng.normal_vec3().normalize())
            .collect();
        planes.tangential = 0.1;
        for (pairs, pose) in [
            (&pairs, None),
            (&pairs, Some(center)),
            (&planes, None),
            (&planes, Some(center)),
        ] {
            let quadratic = VertexQuadratic::new(pairs, n_vertices);
            let (system, rhs) = quadratic.normal_equations(pairs, &x0, &blocks, pose);
            let n = rhs.len();
            let mut expected = vec![vec![0.0; n]; n];
            let mut expected_rhs = vec![0.0; n];
            let total: f64 = pairs.weights.iter().sum();
            let points = pairs.model_points(&x0);
            for i in 0..pairs.len() {
                let (v, b) = pairs.corners[i];
                let w = pairs.weights[i] / total;
                // The pair's 3 × n rows `R` and residual `r`; it adds `w Rᵀ P R` and `w Rᵀ P r`.
                let mut rows = vec![vec![0.0; n]; 3];
                for (k, row) in rows.iter_mut().enumerate() {
                    let mut at = 0;
                    for block in &blocks {
                        for &column in block.columns {
                            row[at] = (0..3)
                                .map(|c| {
                                    b[c] * block.jacobian
                                        [(3 * v[c] as usize + k) * block.rank + column]
                                })
                                .sum();
                            at += 1;
                        }
                    }
                    if let Some(center) = pose {
                        row[at..].copy_from_slice(&pose_row(pairs.targets[i], center, k));
                    }
                }
                let r = pairs.targets[i] - points[i];
                for a in 0..n {
                    let column = DVec3::new(rows[0][a], rows[1][a], rows[2][a]);
                    let p_column = pairs.apply_metric(i, column);
                    expected_rhs[a] += w * p_column.dot(r);
                    for c in 0..n {
                        let other = DVec3::new(rows[0][c], rows[1][c], rows[2][c]);
                        expected[a][c] += w * p_column.dot(other);
                    }
                }
            }
            for a in 0..n {
                assert!((rhs[a] - expected_rhs[a]).abs() < 1e-9, "rhs {a}");
                for c in 0..n {
                    assert!(
                        (system[(a, c)] - expected[a][c]).abs() < 1e-9,
                        "system ({a}, {c}) pose {} planes {}",
                        pose.is_some(),
                        pairs.is_point_to_plane()
                    );
                }
            }
        }
    }
}
