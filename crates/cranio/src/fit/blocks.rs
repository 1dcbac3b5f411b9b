//! The models as "linear in each weight block": `X = X̄ + J_b(w_other) w_b` on a range of
//! coordinate rows (the fitted part), with the prior `(w̄_b, σ_b)` of each block.
//!
//! MLM (Eq. 5): block 0 = `w_skull` with `J = A(w_fstt) = M ×_fstt w_fstt`, block 1 = `w_fstt` with
//! `J = B(w_skull) = M ×_skull w_skull`; the contractions run over the part's rows of the core
//! only (contiguous: skin rows first), in parallel, one row per task chunk (deterministic).
//! LM (Eq. 9): one block, `J = U`, `w̄ = 0`, `σ² =` eigenvalues.

use crate::linear::LinearModel;
use crate::multilinear::MultilinearModel;
use rayon::prelude::*;
use std::ops::Range;

/// Rows per parallel task of the contractions.
const ROW_CHUNK: usize = 512;

/// A model that is linear in each weight block given the others.
pub(crate) trait BlockModel: Sync {
    /// Number of weight blocks.
    fn block_count(&self) -> usize;
    /// `X̄` on `rows` (f64).
    fn mean(&self, rows: Range<usize>) -> Vec<f64>;
    /// `J_b` on `rows` given all blocks' `weights`: `rows.len() × r_b`, row-major.
    fn jacobian(&self, block: usize, weights: &[Vec<f64>], rows: Range<usize>) -> Vec<f64>;
    /// Prior mean `w̄_b` and spread `σ_b` of block `b`.
    fn prior(&self, block: usize) -> (Vec<f64>, Vec<f64>);
    /// The step name of block `b`.
    fn step(&self, block: usize) -> super::Step;
    /// The part of `X(w + δ) − X(w)` that is not linear in `δ`, on `rows` (`None`: linear).
    fn second_order(&self, delta: &[Vec<f64>], rows: Range<usize>) -> Option<Vec<f64>>;
}

/// `X̄ + J w` (`J`: `n × r` row-major).
pub(crate) fn affine_rows(mean: &[f64], jacobian: &[f64], w: &[f64]) -> Vec<f64> {
    let r = w.len();
    if r == 0 {
        return mean.to_vec();
    }
    mean.par_iter()
        .zip(jacobian.par_chunks_exact(r))
        .map(|(&m, row)| m + row.iter().zip(w).map(|(a, b)| a * b).sum::<f64>())
        .collect()
}

impl BlockModel for MultilinearModel {
    fn block_count(&self) -> usize {
        2
    }

    fn mean(&self, rows: Range<usize>) -> Vec<f64> {
        self.mean[rows].iter().map(|&m| m as f64).collect()
    }

    fn jacobian(&self, block: usize, weights: &[Vec<f64>], rows: Range<usize>) -> Vec<f64> {
        let (rs, rf) = (self.r_skull, self.r_fstt);
        let slab = rs * rf;
        let core = &self.core[rows.start * slab..rows.end * slab];
        if block == 0 {
            contract_fstt_rows(core, rs, rf, &weights[1])
        } else {
            contract_skull_rows(core, rs, rf, &weights[0])
        }
    }

    fn prior(&self, block: usize) -> (Vec<f64>, Vec<f64>) {
        if block == 0 {
            (self.w_mean_skull.clone(), self.w_sd_skull.clone())
        } else {
            (self.w_mean_fstt.clone(), self.w_sd_fstt.clone())
        }
    }

    /// `M ×_skull δ_skull ×_fstt δ_fstt`.
    fn second_order(&self, delta: &[Vec<f64>], rows: Range<usize>) -> Option<Vec<f64>> {
        let zeros = vec![0.0; rows.len()];
        Some(affine_rows(
            &zeros,
            &self.jacobian(1, delta, rows),
            &delta[1],
        ))
    }

    fn step(&self, block: usize) -> super::Step {
        if block == 0 {
            super::Step::SkullWeights
        } else {
            super::Step::FsttWeights
        }
    }
}

/// `A = core ×_fstt w_fstt` on the given core rows (`n · r_s · r_f` values): `n × r_s`.
fn contract_fstt_rows(core: &[f32], rs: usize, rf: usize, w_fstt: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; core.len() / rf.max(1)];
    if rf == 0 {
        return out;
    }
    out.par_chunks_mut(ROW_CHUNK * rs)
        .zip(core.par_chunks(ROW_CHUNK * rs * rf))
        .for_each(|(out, core)| {
            for (o, row) in out.iter_mut().zip(core.chunks_exact(rf)) {
                *o = dot(row, w_fstt);
            }
        });
    out
}

/// `Σ a_k b_k` with four independent accumulators (vectorisable).
fn dot(a: &[f32], b: &[f64]) -> f64 {
    let mut sums = [0.0f64; 4];
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (a4.remainder(), b4.remainder());
    for (a, b) in a4.zip(b4) {
        for k in 0..4 {
            sums[k] += a[k] as f64 * b[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(&a, &b)| a as f64 * b).sum();
    (sums[0] + sums[1]) + (sums[2] + sums[3]) + tail
}

/// `B = core ×_skull w_skull` on the given core rows: `n × r_f`.
fn contract_skull_rows(core: &[f32], rs: usize, rf: usize, w_skull: &[f64]) -> Vec<f64> {
    let slab = rs * rf;
    if slab == 0 {
        // A rank-0 model (rejected by the fit's model check): nothing to contract.
        return Vec::new();
    }
    let mut out = vec![0.0; core.len() / rs];
    out.par_chunks_mut(ROW_CHUNK * rf)
        .zip(core.par_chunks(ROW_CHUNK * slab))
        .for_each(|(out, core)| {
            for (o, slab) in out.chunks_exact_mut(rf).zip(core.chunks_exact(rs * rf)) {
                for (row, &w) in slab.chunks_exact(rf).zip(w_skull) {
                    o.iter_mut().zip(row).for_each(|(o, &c)| *o += w * c as f64);
                }
            }
        });
    out
}

impl BlockModel for LinearModel {
    fn block_count(&self) -> usize {
        1
    }

    fn mean(&self, rows: Range<usize>) -> Vec<f64> {
        self.mean[rows].iter().map(|&m| m as f64).collect()
    }

    fn jacobian(&self, _block: usize, _weights: &[Vec<f64>], rows: Range<usize>) -> Vec<f64> {
        let (d, k) = (self.d_vert(), self.modes());
        let mut out = vec![0.0; rows.len() * k];
        out.par_chunks_mut(ROW_CHUNK * k.max(1))
            .enumerate()
            .for_each(|(chunk, out)| {
                let first = rows.start + chunk * ROW_CHUNK;
                for (i, row) in out.chunks_exact_mut(k.max(1)).enumerate() {
                    for (m, value) in row.iter_mut().enumerate().take(k) {
                        *value = self.basis[m * d + first + i] as f64;
                    }
                }
            });
        out
    }

    fn prior(&self, _block: usize) -> (Vec<f64>, Vec<f64>) {
        (
            vec![0.0; self.modes()],
            self.variances.iter().map(|v| v.max(0.0).sqrt()).collect(),
        )
    }

    fn step(&self, _block: usize) -> super::Step {
        super::Step::Weights
    }

    fn second_order(&self, _delta: &[Vec<f64>], _rows: Range<usize>) -> Option<Vec<f64>> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::synthetic::{synthetic_model, SyntheticModelOptions};
    use crate::rng::Rng;
    use crate::shapes::icosphere;
    use glam::DVec3;

    /// `X̄ + A(w_f) w_s` and `X̄ + B(w_s) w_f` on a row range equal Eq. 5 (`evaluate`).
    #[test]
    fn block_jacobians_reproduce_evaluate() {
        let skin = icosphere(DVec3::ZERO, 80.0, 1);
        let skull = icosphere(DVec3::ZERO, 60.0, 1);
        let model = synthetic_model(&skin, &skull, &SyntheticModelOptions::default()).unwrap();
        let mlm = &model.multilinear;
        let mut rng = Rng::new(3);
        let w = vec![
            (0..mlm.r_skull).map(|_| rng.normal()).collect::<Vec<_>>(),
            (0..mlm.r_fstt).map(|_| rng.normal()).collect::<Vec<_>>(),
        ];
        let full = mlm.evaluate(&w[0], &w[1]);
        let rows = 30..mlm.d_vert() - 6;
        let mean = mlm.mean(rows.clone());
        for block in 0..2 {
            let x = affine_rows(&mean, &mlm.jacobian(block, &w, rows.clone()), &w[block]);
            for (i, value) in rows.clone().zip(&x) {
                assert!(
                    (full[i] as f64 - value).abs() < 1e-4,
                    "block {block} row {i}"
                );
            }
        }
        let linear = model.linear.as_ref().unwrap();
        let w: Vec<f64> = (0..linear.modes()).map(|_| rng.normal()).collect();
        let full = linear.evaluate(&w);
        let x = affine_rows(
            &linear.mean(rows.clone()),
            &linear.jacobian(0, std::slice::from_ref(&w), rows.clone()),
            &w,
        );
        for (i, value) in rows.zip(&x) {
            assert!((full[i] as f64 - value).abs() < 1e-4, "linear row {i}");
        }
    }
}
