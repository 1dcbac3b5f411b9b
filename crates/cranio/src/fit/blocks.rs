//! The models as "linear in each weight block": `X = X̄ + J_b(w_other) w_b` on a range of
//! coordinate rows (the fitted part), with the prior `(w̄_b, σ_b)` of each block.
//!
//! MLM (Eq. 5): block 0 = `w_skull` with `J = A(w_fstt) = M ×_fstt w_fstt`, block 1 = `w_fstt` with
//! `J = B(w_skull) = M ×_skull w_skull`; the contractions run over the part's rows of the core
//! only (contiguous: skin rows first; `MultilinearModel::contract_*_rows`, f32 SIMD lanes,
//! deterministic).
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
    fn second_order(&self, delta: &[Vec<f64>], rows: Range<usize>) -> Option<SecondOrder>;
}

/// The bilinear term of a step `δ`, with the block-0 Jacobian along it.
pub(crate) struct SecondOrder {
    /// `X(w + δ) − X(w) − Σ_b J_b δ_b` (`t²` times this at `w + tδ`).
    pub term: Vec<f64>,
    /// `J_0(δ)`: `J_0` is linear in the other blocks' weights, so `J_0(w + tδ) = J_0(w) + t ·
    /// this` (the next iteration's first block Jacobian without another pass over the core).
    pub jacobian0_step: Vec<f64>,
}

/// Each block's Jacobian at the other blocks' weights it was computed for: a block whose
/// Jacobian does not depend on the changed weights (the LM's `U`; `A(w_fstt)` after a `w_skull`
/// step) is not recomputed (a pass over the core's part rows each).
pub(crate) struct JacobianCache {
    entries: Vec<Option<CachedJacobian>>,
}

/// The other blocks' weights and the Jacobian computed at them.
type CachedJacobian = (Vec<Vec<f64>>, Vec<f64>);

impl JacobianCache {
    pub fn new(blocks: usize) -> Self {
        Self {
            entries: (0..blocks).map(|_| None).collect(),
        }
    }

    fn key(block: usize, weights: &[Vec<f64>]) -> Vec<Vec<f64>> {
        weights
            .iter()
            .enumerate()
            .filter(|&(b, _)| b != block)
            .map(|(_, w)| w.clone())
            .collect()
    }

    /// Computes `J_block` at `weights` unless it is cached.
    pub fn ensure(
        &mut self,
        model: &dyn BlockModel,
        block: usize,
        weights: &[Vec<f64>],
        rows: Range<usize>,
    ) {
        let key = Self::key(block, weights);
        if self.entries[block].as_ref().is_some_and(|(k, _)| *k == key) {
            return;
        }
        self.entries[block] = Some((key, model.jacobian(block, weights, rows)));
    }

    /// `J_block` (after [`JacobianCache::ensure`]).
    pub fn get(&self, block: usize) -> &[f64] {
        self.entries[block]
            .as_ref()
            .map_or(&[], |(_, j)| j.as_slice())
    }

    /// Stores `J_block` known to hold at `weights`.
    pub fn insert(&mut self, block: usize, weights: &[Vec<f64>], jacobian: Vec<f64>) {
        self.entries[block] = Some((Self::key(block, weights), jacobian));
    }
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
        if block == 0 {
            self.contract_fstt_rows(rows, &weights[1])
        } else {
            self.contract_skull_rows(rows, &weights[0])
        }
    }

    fn prior(&self, block: usize) -> (Vec<f64>, Vec<f64>) {
        if block == 0 {
            (self.w_mean_skull.clone(), self.w_sd_skull.clone())
        } else {
            (self.w_mean_fstt.clone(), self.w_sd_fstt.clone())
        }
    }

    /// `M ×_skull δ_skull ×_fstt δ_fstt = A(δ_fstt) δ_skull`.
    fn second_order(&self, delta: &[Vec<f64>], rows: Range<usize>) -> Option<SecondOrder> {
        let zeros = vec![0.0; rows.len()];
        let jacobian0_step = self.jacobian(0, delta, rows);
        Some(SecondOrder {
            term: affine_rows(&zeros, &jacobian0_step, &delta[0]),
            jacobian0_step,
        })
    }

    fn step(&self, block: usize) -> super::Step {
        if block == 0 {
            super::Step::SkullWeights
        } else {
            super::Step::FsttWeights
        }
    }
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

    fn second_order(&self, _delta: &[Vec<f64>], _rows: Range<usize>) -> Option<SecondOrder> {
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
