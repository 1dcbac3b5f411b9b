//! The skull rows of the core in factored form, `M_v = g_v aᵀ` (an exact property of §5.1 data).
//!
//! In the training data of §5.1 every skull variant `a` is paired with every FSTT variant `b`,
//! and the skull part of sample `(a, b)` is skull `a` whatever `b` is. The skull rows of the
//! centred data tensor are therefore `D_v = d_v 1ᵀ`, and the skull rows of the core (Eq. 4) are
//! rank one with one right factor shared by all of them:
//! `M_v = U_skullᵀ D_v U_fstt = (U_skullᵀ d_v)(U_fsttᵀ 1)ᵀ = g_v aᵀ`. Eq. 5 on a skull coordinate
//! is then `X̄_v + (g_v · w_skull)(a · w_fstt)`: `r_skull` values are read per coordinate instead
//! of `r_skull · r_fstt` (at 64 × 32 the 69k-vertex Bielefeld skull's core rows are 1.7 GB, `g`
//! is 53 MB). That makes the skull output of a face fit, and every iteration of a skull fit, cheap.
//!
//! Model files store the core only: [`MultilinearModel::factor_skull`] finds the factor in it (two
//! passes over the skull rows) and leaves it out — the core is then used as before — when the
//! skull rows are not rank one with a shared `a` to within f32 rounding (a model whose skull
//! depends on the FSTT weights, a random test core). Results through the factor equal those
//! through the core up to that rounding.
//!
//! Entry points: [`SkullFactor`], [`MultilinearModel::factor_skull`]; `eval.rs` routes the
//! factored rows of every evaluation and contraction here.

use super::MultilinearModel;
use rayon::prelude::*;
use std::ops::Range;

/// Coordinates per parallel task.
const COORDS_PER_TASK: usize = 1024;

/// A skull row is accepted as `g aᵀ` when its residual is at most this times the largest row
/// norm (f32 rounding of the core and of `a` leaves ≈ 10⁻⁷).
const RELATIVE_TOLERANCE: f64 = 1e-6;

/// `M_v = g_v aᵀ` for the coordinates `first_row..d_vert` (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct SkullFactor {
    /// First factored coordinate (`3 · n_skin` for a full model).
    pub first_row: usize,
    /// `g`: one `r_skull` row per factored coordinate, row-major, f32.
    pub g: Vec<f32>,
    /// The shared right factor `a` (`r_fstt`, unit length).
    pub a: Vec<f64>,
}

fn dot(x: &[f32], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(&a, &b)| f64::from(a) * b).sum()
}

impl SkullFactor {
    /// The factor of `model`'s skull rows, or `None` when they are not rank one with a shared
    /// right factor (see the module doc) or the model has no skull rows.
    pub fn detect(model: &MultilinearModel) -> Option<SkullFactor> {
        let (rs, rf) = (model.r_skull, model.r_fstt);
        let first_row = 3 * model.n_skin;
        let rows = model.d_vert().checked_sub(first_row).filter(|&n| n > 0)?;
        if rs == 0 || rf == 0 || model.core.len() != model.d_vert() * rs * rf {
            return None;
        }
        let core = &model.core[first_row * rs * rf..];
        let norm2 = |row: &[f32]| row.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>();
        // Pass 1: the longest slab row (ties: the first) gives the direction of `a`.
        let (largest, index) = core
            .par_chunks(COORDS_PER_TASK * rs * rf)
            .enumerate()
            .map(|(task, chunk)| {
                chunk
                    .chunks_exact(rf)
                    .enumerate()
                    .fold((0.0f64, 0usize), |(best, at), (i, row)| {
                        let n = norm2(row);
                        if n > best {
                            (n, task * COORDS_PER_TASK * rs + i)
                        } else {
                            (best, at)
                        }
                    })
            })
            .reduce(
                || (0.0, 0),
                |x, y| {
                    if y.0 > x.0 || (y.0 == x.0 && y.1 < x.1) {
                        y
                    } else {
                        x
                    }
                },
            );
        if !largest.is_finite() {
            return None;
        }
        let a: Vec<f64> = if largest > 0.0 {
            let norm = largest.sqrt();
            core[index * rf..(index + 1) * rf]
                .iter()
                .map(|&x| f64::from(x) / norm)
                .collect()
        } else {
            (0..rf).map(|f| if f == 0 { 1.0 } else { 0.0 }).collect()
        };
        // Pass 2: `g = row · a` and the largest residual `|row − g a|`.
        let tolerance2 = (RELATIVE_TOLERANCE * largest.sqrt()).powi(2);
        let mut g = vec![0.0f32; rows * rs];
        let worst = g
            .par_chunks_mut(COORDS_PER_TASK * rs)
            .zip(core.par_chunks(COORDS_PER_TASK * rs * rf))
            .map(|(g, chunk)| {
                let mut worst = 0.0f64;
                for (g, row) in g.iter_mut().zip(chunk.chunks_exact(rf)) {
                    let projection = dot(row, &a);
                    let residual: f64 = row
                        .iter()
                        .zip(&a)
                        .map(|(&x, &af)| (f64::from(x) - projection * af).powi(2))
                        .sum();
                    // A NaN stays NaN (f64::max would drop it) and fails the test below.
                    worst = if residual.is_nan() || worst.is_nan() {
                        f64::NAN
                    } else {
                        worst.max(residual)
                    };
                    *g = projection as f32;
                }
                worst
            })
            .reduce(
                || 0.0,
                |x, y| {
                    if x.is_nan() || y.is_nan() {
                        f64::NAN
                    } else {
                        x.max(y)
                    }
                },
            );
        (worst <= tolerance2).then_some(SkullFactor { first_row, g, a })
    }

    /// The factored part of `rows`: `max(rows.start, first_row)..rows.end` (may be empty).
    pub(crate) fn part(&self, rows: &Range<usize>) -> Range<usize> {
        rows.start.max(self.first_row).min(rows.end)..rows.end
    }

    fn g_rows(&self, rows: &Range<usize>, rs: usize) -> &[f32] {
        &self.g[(rows.start - self.first_row) * rs..(rows.end - self.first_row) * rs]
    }

    /// Eq. 5 on the factored `rows`: `X̄_v + (g_v · w_skull)(a · w_fstt)`.
    pub(crate) fn evaluate(
        &self,
        rows: Range<usize>,
        mean: &[f32],
        w_skull: &[f64],
        w_fstt: &[f64],
    ) -> Vec<f32> {
        let scale = self.a.iter().zip(w_fstt).map(|(a, w)| a * w).sum::<f64>();
        let rs = w_skull.len();
        let g = self.g_rows(&rows, rs);
        let mut out = vec![0.0f32; rows.len()];
        out.par_chunks_mut(COORDS_PER_TASK)
            .zip(mean[rows].par_chunks(COORDS_PER_TASK))
            .zip(g.par_chunks(COORDS_PER_TASK * rs))
            .for_each(|((out, mean), g)| {
                for ((x, &m), g) in out.iter_mut().zip(mean).zip(g.chunks_exact(rs)) {
                    *x = (f64::from(m) + scale * dot(g, w_skull)) as f32;
                }
            });
        out
    }

    /// [`MultilinearModel::contract_both_rows`] on the factored `rows`:
    /// `A_v = (a · u) g_v`, `B_v = (g_v · v) a`.
    pub(crate) fn contract_both(
        &self,
        rows: Range<usize>,
        u_fstt: &[f64],
        v_skull: &[f64],
    ) -> (Vec<f64>, Vec<f64>) {
        let (rs, rf) = (v_skull.len(), u_fstt.len());
        let (mut a, mut b) = (vec![0.0; rows.len() * rs], vec![0.0; rows.len() * rf]);
        a.par_chunks_mut(COORDS_PER_TASK * rs)
            .zip(b.par_chunks_mut(COORDS_PER_TASK * rf))
            .enumerate()
            .for_each(|(task, (a, b))| {
                let start = rows.start + task * COORDS_PER_TASK;
                let end = (start + COORDS_PER_TASK).min(rows.end);
                self.contract_both_into(start..end, u_fstt, v_skull, a, b);
            });
        (a, b)
    }

    /// [`Self::contract_both`] on a few factored `rows`, sequentially, into `a` (`rows.len() ×
    /// r_skull`) and `b` (`rows.len() × r_fstt`).
    pub(crate) fn contract_both_into(
        &self,
        rows: Range<usize>,
        u_fstt: &[f64],
        v_skull: &[f64],
        a: &mut [f64],
        b: &mut [f64],
    ) {
        let (rs, rf) = (v_skull.len(), u_fstt.len());
        let scale = self.a.iter().zip(u_fstt).map(|(a, u)| a * u).sum::<f64>();
        for ((a, b), g) in a
            .chunks_exact_mut(rs)
            .zip(b.chunks_exact_mut(rf))
            .zip(self.g_rows(&rows, rs).chunks_exact(rs))
        {
            a.iter_mut()
                .zip(g)
                .for_each(|(x, &gs)| *x = scale * f64::from(gs));
            let along = dot(g, v_skull);
            b.iter_mut()
                .zip(&self.a)
                .for_each(|(x, &af)| *x = along * af);
        }
    }

    /// The factor of the coordinates `rows` (factored ones, in order) as rows `first_row..` of
    /// another model.
    pub(crate) fn gather(
        &self,
        rows: impl Iterator<Item = usize>,
        rs: usize,
        first_row: usize,
    ) -> SkullFactor {
        let g = rows
            .flat_map(|r| {
                let i = r - self.first_row;
                self.g[i * rs..(i + 1) * rs].iter().copied()
            })
            .collect();
        SkullFactor {
            first_row,
            g,
            a: self.a.clone(),
        }
    }
}

impl MultilinearModel {
    /// Finds the factored form of the skull rows ([`SkullFactor::detect`]) and uses it from now
    /// on; call again after changing `core` (the factor is derived from it, never stored).
    pub fn factor_skull(&mut self) {
        self.skull_factor = SkullFactor::detect(self);
    }

    /// `self` with the factor found ([`Self::factor_skull`]).
    pub fn with_factored_skull(mut self) -> Self {
        self.factor_skull();
        self
    }
}
