//! The models as "linear in each weight block": `X = X̄ + J_b(w_other) w_b` on a range of
//! coordinate rows (the fitted part), with the prior `(w̄_b, σ_b)` of each block.
//!
//! MLM (Eq. 5): block 0 = `w_skull` with `J = A(w_fstt) = M ×_fstt w_fstt`, block 1 = `w_fstt` with
//! `J = B(w_skull) = M ×_skull w_skull`; the contractions run over the part's rows of the core
//! only (contiguous: skin rows first), both in one pass over the core
//! ([`MultilinearModel::contract_both_rows`]: the fit is bound by reading the core). Along a
//! step `δ` the model is exact to second order, `X(w + tδ) = X + t Σ_b J_b δ_b + t² M ×_s δ_s ×_f δ_f`,
//! and the Jacobians move linearly, `A(w_f + tδ_f) = A + t M ×_f δ_f` (likewise `B`): one more
//! pass ([`StepTerms`]) gives both, so a fit that only takes joint steps reads the core once per
//! iteration.
//! LM (Eq. 9): one block, `J = U`, `w̄ = 0`, `σ² =` eigenvalues.

use crate::linear::LinearModel;
use crate::multilinear::MultilinearModel;
use rayon::prelude::*;
use std::ops::Range;

/// Rows per parallel task of the contractions.
const ROW_CHUNK: usize = 512;

/// A model that is linear in each weight block given the others.
pub(crate) trait BlockModel: Sync + Send {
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
    /// Every block's `J_b` at `weights` on `rows`.
    fn jacobians(&self, weights: &[Vec<f64>], rows: Range<usize>) -> Vec<Vec<f64>> {
        (0..self.block_count())
            .map(|b| self.jacobian(b, weights, rows.clone()))
            .collect()
    }
    /// The non-linear terms along a step `δ` on `rows` (`None`: the model is linear).
    fn step_terms(&self, delta: &[Vec<f64>], rows: Range<usize>) -> Option<StepTerms>;
}

/// `X(w + tδ) = X(w) + t Σ_b J_b δ_b + t² second` and `J_b(w + tδ) = J_b(w) + t jacobian_changes[b]`.
pub(crate) struct StepTerms {
    pub second: Vec<f64>,
    pub jacobian_changes: Vec<Vec<f64>>,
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
        let (a, b) = self.contract_both_rows(rows, &weights[1], &weights[0]);
        if block == 0 {
            a
        } else {
            b
        }
    }

    fn jacobians(&self, weights: &[Vec<f64>], rows: Range<usize>) -> Vec<Vec<f64>> {
        let (a, b) = self.contract_both_rows(rows, &weights[1], &weights[0]);
        vec![a, b]
    }

    fn prior(&self, block: usize) -> (Vec<f64>, Vec<f64>) {
        if block == 0 {
            (self.w_mean_skull.clone(), self.w_sd_skull.clone())
        } else {
            (self.w_mean_fstt.clone(), self.w_sd_fstt.clone())
        }
    }

    /// `second = M ×_skull δ_skull ×_fstt δ_fstt`, `ΔA = M ×_fstt δ_fstt`, `ΔB = M ×_skull δ_skull`.
    fn step_terms(&self, delta: &[Vec<f64>], rows: Range<usize>) -> Option<StepTerms> {
        let (change_a, change_b) = self.contract_both_rows(rows, &delta[1], &delta[0]);
        Some(step_terms(change_a, change_b, &delta[1]))
    }

    fn step(&self, block: usize) -> super::Step {
        if block == 0 {
            super::Step::SkullWeights
        } else {
            super::Step::FsttWeights
        }
    }
}

/// The MLM on a subset of its vertices (the coarse stage, [`super::CoarseStage`]): Eq. 5 at
/// those vertices, as the rows `3i..3i + 3` of the `i`-th, read from the model's core in place
/// (a copy would be `3 · 2048` values per vertex of a 64 × 32 model: 150 MB for 6000 vertices).
pub(crate) struct MultilinearSubset<'a> {
    pub model: &'a MultilinearModel,
    pub vertices: Vec<usize>,
}

impl MultilinearSubset<'_> {
    /// The vertices of the subset's (vertex-aligned) `rows`.
    #[track_caller]
    fn vertices_of(&self, rows: &Range<usize>) -> &[usize] {
        assert!(rows.start % 3 == 0 && rows.end % 3 == 0, "whole vertices");
        &self.vertices[rows.start / 3..rows.end / 3]
    }
}

impl BlockModel for MultilinearSubset<'_> {
    fn block_count(&self) -> usize {
        2
    }

    fn mean(&self, rows: Range<usize>) -> Vec<f64> {
        self.vertices_of(&rows)
            .iter()
            .flat_map(|&v| {
                self.model.mean[3 * v..3 * v + 3]
                    .iter()
                    .map(|&m| f64::from(m))
            })
            .collect()
    }

    fn jacobian(&self, block: usize, weights: &[Vec<f64>], rows: Range<usize>) -> Vec<f64> {
        self.jacobians(weights, rows).swap_remove(block)
    }

    fn jacobians(&self, weights: &[Vec<f64>], rows: Range<usize>) -> Vec<Vec<f64>> {
        let (a, b) =
            self.model
                .contract_both_vertices(self.vertices_of(&rows), &weights[1], &weights[0]);
        vec![a, b]
    }

    fn prior(&self, block: usize) -> (Vec<f64>, Vec<f64>) {
        self.model.prior(block)
    }

    fn step(&self, block: usize) -> super::Step {
        self.model.step(block)
    }

    fn step_terms(&self, delta: &[Vec<f64>], rows: Range<usize>) -> Option<StepTerms> {
        let (change_a, change_b) =
            self.model
                .contract_both_vertices(self.vertices_of(&rows), &delta[1], &delta[0]);
        Some(step_terms(change_a, change_b, &delta[1]))
    }
}

/// [`StepTerms`] from `ΔA = M ×_fstt δ_fstt` and `ΔB = M ×_skull δ_skull`: `second = ΔB δ_fstt`.
fn step_terms(change_a: Vec<f64>, change_b: Vec<f64>, delta_fstt: &[f64]) -> StepTerms {
    let second = change_b
        .par_chunks_exact(delta_fstt.len().max(1))
        .map(|row| row.iter().zip(delta_fstt).map(|(c, d)| c * d).sum())
        .collect();
    StepTerms {
        second,
        jacobian_changes: vec![change_a, change_b],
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

    fn step_terms(&self, _delta: &[Vec<f64>], _rows: Range<usize>) -> Option<StepTerms> {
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
        // Along a step: X(w + tδ) = X + t Σ J_b δ_b + t² second, J_b(w + tδ) = J_b + t ΔJ_b.
        let delta = vec![
            (0..mlm.r_skull).map(|_| rng.normal()).collect::<Vec<_>>(),
            (0..mlm.r_fstt).map(|_| rng.normal()).collect::<Vec<_>>(),
        ];
        let t = 0.37;
        let moved: Vec<Vec<f64>> = w
            .iter()
            .zip(&delta)
            .map(|(w, d)| w.iter().zip(d).map(|(w, d)| w + t * d).collect())
            .collect();
        let jacobians = mlm.jacobians(&w, rows.clone());
        let terms = mlm.step_terms(&delta, rows.clone()).unwrap();
        let at_moved = mlm.jacobians(&moved, rows.clone());
        for b in 0..2 {
            for ((j, c), m) in jacobians[b]
                .iter()
                .zip(&terms.jacobian_changes[b])
                .zip(&at_moved[b])
            {
                assert!(
                    (j + t * c - m).abs() < 1e-4,
                    "block {b}: {j} + t {c} vs {m}"
                );
            }
        }
        let x = affine_rows(&mean, &jacobians[0], &w[0]);
        let full_moved = mlm.evaluate(&moved[0], &moved[1]);
        let zeros = vec![0.0; rows.len()];
        let first: Vec<f64> = (0..2)
            .map(|b| affine_rows(&zeros, &jacobians[b], &delta[b]))
            .fold(zeros.clone(), |acc, v| {
                acc.iter().zip(&v).map(|(a, b)| a + b).collect()
            });
        for (i, row) in rows.clone().enumerate() {
            let predicted = x[i] + t * first[i] + t * t * terms.second[i];
            assert!(
                (predicted - full_moved[row] as f64).abs() < 1e-4,
                "row {row}: {predicted} vs {}",
                full_moved[row]
            );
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
