//! `E_fit` of fixed pairs as a quadratic form in the model's vertex positions, so that the
//! normal equations of every weight solve cost `O(#active vertices · r²)` instead of
//! `O(#pairs · r²)` (§5.3; a Bielefeld-size fit has ≈ 114k pairs on ≈ 24k skin vertices).
//!
//! For fixed pairs `x_i = Σ_c β_ic X_{v_ic}`, weights `ω_i` (`W = Σ ω_i`) and metrics `M_i`
//! (`weights.rs`), `E_fit(X) = Σ_{a,b} X_aᵀ H_ab X_b − 2 Σ_a X_aᵀ g_a + const` with the
//! symmetric block-sparse `H_ab = Σ_i ω_i β_ia β_ib M_i / W` (3 × 3 blocks, nonzero where two
//! vertices share a pair's triangle). For a linear parametrisation `X = X_0 + J δ` the
//! Gauss–Newton normal equations are then exactly
//!
//! `(Jᵀ H J) δ = Jᵀ h`, `h_a = Σ_i ω_i β_ia M_i (y_i − x_i) / W` (`x_i` at `X_0`),
//!
//! and a per-pair term (the pose columns `K_i` of the joint step) couples through
//! `C_a = Σ_i ω_i β_ia M_i K_i / W`. Only the *active* vertices (those some pair touches) enter.
//!
//! Entry points: [`Quadratic::new`], [`Quadratic::gather`], [`Quadratic::apply`],
//! [`Quadratic::residual`], [`Quadratic::scatter_pairs`], [`chunked_gram`]. Every sum runs over
//! fixed chunks added in order: results are bit-identical for any thread count.

use super::weights::Pairs;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use glam::DMat3;
use rayon::prelude::*;

/// Rows per chunk of the Gram sums.
const ROW_CHUNK: usize = 1536;

/// Marks a part vertex that no pair touches.
const INACTIVE: u32 = u32::MAX;

/// `H` on the active vertices of a pair set (module docs).
pub(crate) struct Quadratic {
    /// Active part-local vertices, ascending.
    pub active: Vec<u32>,
    /// Part vertex → index in `active` (or [`INACTIVE`]).
    index: Vec<u32>,
    /// CSR over active indices: row `a` holds `(column b, H_ab)` for
    /// `row_start[a]..row_start[a + 1]`, columns ascending.
    row_start: Vec<usize>,
    columns: Vec<u32>,
    blocks: Vec<DMat3>,
    /// `W = Σ ω_i`.
    pub total_weight: f64,
}

/// `M_i` of pair `i` (`weights.rs`; the identity for point-to-point pairs).
fn metric(pairs: &Pairs, i: usize) -> DMat3 {
    match pairs.normals.get(i) {
        Some(&n) if pairs.tangential < 1.0 => {
            let mu = pairs.tangential.max(0.0);
            DMat3::from_cols(n * n.x, n * n.y, n * n.z) * (1.0 - mu) + DMat3::IDENTITY * mu
        }
        _ => DMat3::IDENTITY,
    }
}

impl Quadratic {
    /// `H` of `pairs` (corners are part-local vertices `< n_part`).
    pub fn new(pairs: &Pairs, n_part: usize) -> Self {
        let mut index = vec![INACTIVE; n_part];
        for (v, b) in &pairs.corners {
            for c in 0..3 {
                if b[c] != 0.0 {
                    index[v[c] as usize] = 0;
                }
            }
        }
        let mut active = Vec::new();
        for (v, slot) in index.iter_mut().enumerate() {
            if *slot != INACTIVE {
                *slot = active.len() as u32;
                active.push(v as u32);
            }
        }
        let total_weight = pairs.weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
        // Every (a, b, block) of every pair, bucketed by row (counting sort), then each row's
        // entries sorted by column and merged.
        let nonzero = |b: &[f64; 3]| b.iter().filter(|&&b| b != 0.0).count();
        let mut count = vec![0usize; active.len() + 1];
        for (v, b) in &pairs.corners {
            let k = nonzero(b);
            for c in 0..3 {
                if b[c] != 0.0 {
                    count[index[v[c] as usize] as usize + 1] += k;
                }
            }
        }
        for a in 0..active.len() {
            count[a + 1] += count[a];
        }
        let mut fill = count.clone();
        let mut raw: Vec<(u32, DMat3)> = vec![(0, DMat3::ZERO); count[active.len()]];
        for (i, (v, b)) in pairs.corners.iter().enumerate() {
            let m = metric(pairs, i) * (pairs.weights[i] / total_weight);
            for p in 0..3 {
                if b[p] == 0.0 {
                    continue;
                }
                let a = index[v[p] as usize] as usize;
                for q in 0..3 {
                    if b[q] != 0.0 {
                        raw[fill[a]] = (index[v[q] as usize], m * (b[p] * b[q]));
                        fill[a] += 1;
                    }
                }
            }
        }
        let rows: Vec<Vec<(u32, DMat3)>> = (0..active.len())
            .into_par_iter()
            .map(|a| {
                let mut row = raw[count[a]..count[a + 1]].to_vec();
                row.sort_by_key(|e| e.0);
                let mut merged: Vec<(u32, DMat3)> = Vec::with_capacity(row.len().min(16));
                for (column, block) in row {
                    match merged.last_mut() {
                        Some(last) if last.0 == column => last.1 += block,
                        _ => merged.push((column, block)),
                    }
                }
                merged
            })
            .collect();
        let mut row_start = Vec::with_capacity(active.len() + 1);
        let mut columns = Vec::with_capacity(raw.len() / 4);
        let mut blocks = Vec::with_capacity(raw.len() / 4);
        row_start.push(0);
        for row in rows {
            for (column, block) in row {
                columns.push(column);
                blocks.push(block);
            }
            row_start.push(columns.len());
        }
        Self {
            active,
            index,
            row_start,
            columns,
            blocks,
            total_weight,
        }
    }

    /// Number of active vertices.
    pub fn len(&self) -> usize {
        self.active.len()
    }

    /// The selected `columns` of a part Jacobian (`3 n_part × r`, row-major) on the active
    /// vertices: `3 n_active × columns.len()`, row-major.
    pub fn gather(&self, jacobian: &[f64], r: usize, columns: &[usize]) -> Vec<f64> {
        let c = columns.len();
        let mut out = vec![0.0; 3 * self.len() * c];
        out.par_chunks_mut((3 * c).max(1))
            .zip(&self.active)
            .for_each(|(out, &v)| {
                for k in 0..3 {
                    let source = &jacobian[(3 * v as usize + k) * r..(3 * v as usize + k + 1) * r];
                    for (o, &column) in out[k * c..(k + 1) * c].iter_mut().zip(columns) {
                        *o = source[column];
                    }
                }
            });
        out
    }

    /// `H G` for `G` (`3 n_active × c`, row-major).
    pub fn apply(&self, g: &[f64], c: usize) -> Vec<f64> {
        let mut out = vec![0.0; g.len()];
        out.par_chunks_mut((3 * c).max(1))
            .enumerate()
            .for_each(|(a, out)| {
                for e in self.row_start[a]..self.row_start[a + 1] {
                    let b = self.columns[e] as usize;
                    let block = self.blocks[e];
                    let source = &g[3 * b * c..3 * (b + 1) * c];
                    for row in 0..3 {
                        let coefficients = block.row(row);
                        let out = &mut out[row * c..(row + 1) * c];
                        for col in 0..3 {
                            let m = coefficients[col];
                            if m == 0.0 {
                                continue;
                            }
                            let s = &source[col * c..(col + 1) * c];
                            out.iter_mut().zip(s).for_each(|(o, &s)| *o += m * s);
                        }
                    }
                }
            });
        out
    }

    /// `Σ_i ω_i β_ia M_i F_i / W` per active vertex `a` for per-pair `3 × c` matrices `F_i`
    /// (`f(i, k, row)` writes row `k` of `F_i`): `3 n_active × c`, row-major. Sequential over
    /// pairs (deterministic).
    pub fn scatter_pairs(
        &self,
        pairs: &Pairs,
        c: usize,
        f: &dyn Fn(usize, usize, &mut [f64]),
    ) -> Vec<f64> {
        let mut out = vec![0.0; 3 * self.len() * c];
        let mut raw = vec![0.0; 3 * c];
        for (i, (v, b)) in pairs.corners.iter().enumerate() {
            if b.iter().all(|&b| b == 0.0) {
                continue;
            }
            raw.iter_mut().for_each(|r| *r = 0.0);
            for k in 0..3 {
                f(i, k, &mut raw[k * c..(k + 1) * c]);
            }
            let m = metric(pairs, i) * (pairs.weights[i] / self.total_weight);
            for p in 0..3 {
                if b[p] == 0.0 {
                    continue;
                }
                let a = self.index[v[p] as usize] as usize;
                let out = &mut out[3 * a * c..3 * (a + 1) * c];
                for row in 0..3 {
                    let coefficients = m.row(row) * b[p];
                    for col in 0..3 {
                        let s = coefficients[col];
                        if s == 0.0 {
                            continue;
                        }
                        out[row * c..(row + 1) * c]
                            .iter_mut()
                            .zip(&raw[col * c..(col + 1) * c])
                            .for_each(|(o, &r)| *o += s * r);
                    }
                }
            }
        }
        out
    }

    /// `h` of the module docs for part coordinates `x` (`3 n_part`): `3 n_active × 1`.
    pub fn residual(&self, pairs: &Pairs, x: &[f64]) -> Vec<f64> {
        let points = pairs.model_points(x);
        self.scatter_pairs(pairs, 1, &|i, k, row| {
            row[0] = pairs.targets[i][k] - points[i][k];
        })
    }
}

/// `Lᵀ R` for row-major `L` (`rows × a`) and `R` (`rows × b`), summed over fixed chunks of rows
/// in order (faer matmul per chunk): bit-identical for any thread count.
pub(crate) fn chunked_gram(left: &[f64], a: usize, right: &[f64], b: usize) -> Mat<f64> {
    let rows = left.len().checked_div(a).unwrap_or(0);
    debug_assert_eq!(right.len(), rows * b);
    let chunks: Vec<Mat<f64>> = (0..rows)
        .into_par_iter()
        .step_by(ROW_CHUNK)
        .map(|start| {
            let end = (start + ROW_CHUNK).min(rows);
            let l = MatRef::from_row_major_slice(&left[start * a..end * a], end - start, a);
            let r = MatRef::from_row_major_slice(&right[start * b..end * b], end - start, b);
            let mut out = Mat::<f64>::zeros(a, b);
            matmul(&mut out, Accum::Replace, l.transpose(), r, 1.0, Par::Seq);
            out
        })
        .collect();
    let mut out = Mat::<f64>::zeros(a, b);
    for chunk in &chunks {
        out += chunk;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use glam::DVec3;

    /// Random pairs on `n` vertices (forward and barycentric), with normals and `μ`.
    fn random_pairs(n: usize, count: usize, tangential: f64, rng: &mut Rng) -> Pairs {
        let mut pairs = Pairs {
            tangential,
            ..Default::default()
        };
        for i in 0..count {
            let v = [0, 1, 2].map(|_| (rng.uniform() * n as f64) as u32 % n as u32);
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
            pairs
                .targets
                .push(DVec3::new(rng.normal(), rng.normal(), rng.normal()));
            pairs.weights.push(0.5 + rng.uniform());
            pairs.normals.push(
                DVec3::new(rng.normal(), rng.normal(), rng.normal())
                    .try_normalize()
                    .unwrap_or(DVec3::Z),
            );
        }
        pairs
    }

    /// `Jᵀ H J δ = Jᵀ h` equals the per-pair normal equations, and `E_fit(X_0 + J δ)` matches
    /// the quadratic form, for point-to-point and point-to-plane metrics.
    #[test]
    fn quadratic_form_matches_the_pair_energy() {
        let mut rng = Rng::new(11);
        let (n, r) = (40, 5);
        for tangential in [1.0, 0.1] {
            let pairs = random_pairs(n, 150, tangential, &mut rng);
            let q = Quadratic::new(&pairs, n);
            let x0: Vec<f64> = (0..3 * n).map(|_| rng.normal()).collect();
            let jacobian: Vec<f64> = (0..3 * n * r).map(|_| rng.normal()).collect();
            let delta: Vec<f64> = (0..r).map(|_| rng.normal()).collect();
            let x1: Vec<f64> = (0..3 * n)
                .map(|i| x0[i] + (0..r).map(|k| jacobian[i * r + k] * delta[k]).sum::<f64>())
                .collect();
            // E(x1) − E(x0) = δᵀ (Jᵀ H J) δ − 2 δᵀ Jᵀ h.
            let columns: Vec<usize> = (0..r).collect();
            let j = q.gather(&jacobian, r, &columns);
            let hj = q.apply(&j, r);
            let gram = chunked_gram(&j, r, &hj, r);
            let h = q.residual(&pairs, &x0);
            let rhs = chunked_gram(&j, r, &h, 1);
            let mut predicted = 0.0;
            for a in 0..r {
                predicted -= 2.0 * delta[a] * rhs[(a, 0)];
                for b in 0..r {
                    predicted += delta[a] * gram[(a, b)] * delta[b];
                }
            }
            let actual = pairs.fit_energy(&x1) - pairs.fit_energy(&x0);
            assert!(
                (predicted - actual).abs() < 1e-9 * actual.abs().max(1.0),
                "μ {tangential}: {predicted} vs {actual}"
            );
            // Symmetry of Jᵀ H J.
            for a in 0..r {
                for b in 0..r {
                    assert!((gram[(a, b)] - gram[(b, a)]).abs() < 1e-9);
                }
            }
        }
    }
}
