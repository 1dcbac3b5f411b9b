//! User-facing parameters ↔ model weights (DESIGN.md "Model parameters").
//!
//! - Priors of Eq. 7: `w̄` = column means of `U` over the training rows, `σ` = column standard
//!   deviations (population, `1/d`).
//! - Models with a design: the affine least-squares map `w(c) = offset + B c` fitted on the
//!   training design rows (`c` of variant `a` → row `a` of `U`); exact where the rows of `U` are
//!   affine in `c`, as for a full factorial ±2σ design of a (bi)linear generator.
//!   [`MultilinearModel::coordinates_skull`] is its least-squares inverse (pseudo-inverse of `B`).
//! - Models without a design (the authors'): `c_k` moves along the `k`-th *non-constant* column
//!   of `U` by `c_k σ_col` from `w̄`. A column is constant when its mean dominates its spread
//!   (`|mean| ≥ σ`; the centred unfoldings have an almost constant leading column `≈ 1/√d`).

use super::{DesignMap, ModelError, MultilinearModel};
use faer::{Mat, MatRef};

/// Relative singular-value cut-off of the pseudo-inverses.
const RANK_TOLERANCE: f64 = 1e-10;

/// Column means and population standard deviations of `u` (`d × r`).
pub(crate) fn column_moments(u: MatRef<'_, f64>) -> (Vec<f64>, Vec<f64>) {
    let d = u.nrows().max(1) as f64;
    (0..u.ncols())
        .map(|k| {
            let column = u.col(k);
            let mean = column.iter().sum::<f64>() / d;
            let var = column.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / d;
            (mean, var.sqrt())
        })
        .unzip()
}

/// Pseudo-inverse of `a` (`m × n` → `n × m`) and its numerical rank.
pub(crate) fn pseudo_inverse(
    a: MatRef<'_, f64>,
    what: &'static str,
) -> Result<(Mat<f64>, usize), ModelError> {
    let (m, n) = (a.nrows(), a.ncols());
    if m == 0 || n == 0 {
        return Ok((Mat::zeros(n, m), 0));
    }
    let svd = a.thin_svd().map_err(|_| ModelError::Decomposition(what))?;
    let s = svd.S().column_vector();
    let largest = (0..s.nrows()).map(|i| s[i]).fold(0.0f64, f64::max);
    let keep: Vec<usize> = (0..s.nrows())
        .filter(|&i| s[i] > RANK_TOLERANCE * largest && s[i] > 0.0)
        .collect();
    let (u, v) = (svd.U(), svd.V());
    let pinv = Mat::from_fn(n, m, |i, j| {
        keep.iter().map(|&k| v[(i, k)] * u[(j, k)] / s[k]).sum()
    });
    Ok((pinv, keep.len()))
}

/// The affine least-squares map from the design `c` (`d × k`, row-major) to the rows of `u`
/// (`d × r`): `[offset; Bᵀ] = [1 c]⁺ u`.
pub(crate) fn fit_design(
    c: &[f64],
    k: usize,
    u: MatRef<'_, f64>,
    mode: &'static str,
) -> Result<DesignMap, ModelError> {
    let (d, r) = (u.nrows(), u.ncols());
    let design = Mat::from_fn(d, 1 + k, |a, j| if j == 0 { 1.0 } else { c[a * k + j - 1] });
    let (pinv, rank) = pseudo_inverse(design.as_ref(), "design least squares")?;
    if rank < 1 + k {
        return Err(ModelError::DegenerateDesign {
            mode,
            rank,
            needed: 1 + k,
        });
    }
    let solution = &pinv * u; // (1 + k) × r
    Ok(DesignMap {
        offset: (0..r).map(|j| solution[(0, j)]).collect(),
        matrix: Mat::from_fn(r, k, |i, j| solution[(1 + j, i)]),
    })
}

impl DesignMap {
    /// Number of user-facing coordinates `k`.
    pub fn coordinates(&self) -> usize {
        self.matrix.ncols()
    }

    /// `offset + B c`, `c` padded with zeros to `k`.
    ///
    /// # Errors
    /// [`ModelError::TooManyCoordinates`] if `c` is longer than `k`.
    pub fn weights(&self, c: &[f64], mode: &'static str) -> Result<Vec<f64>, ModelError> {
        let k = self.coordinates();
        if c.len() > k {
            return Err(ModelError::TooManyCoordinates {
                mode,
                given: c.len(),
                max: k,
            });
        }
        Ok((0..self.offset.len())
            .map(|i| {
                self.offset[i]
                    + (0..c.len())
                        .map(|j| self.matrix[(i, j)] * c[j])
                        .sum::<f64>()
            })
            .collect())
    }

    /// Least-squares inverse: `c = B⁺ (w − offset)` (`k` values).
    ///
    /// # Panics
    /// If `w` is not `r` long.
    #[track_caller]
    pub fn coordinates_of(&self, w: &[f64]) -> Vec<f64> {
        assert_eq!(w.len(), self.offset.len(), "one weight per retained mode");
        let delta = Mat::from_fn(w.len(), 1, |i, _| w[i] - self.offset[i]);
        match pseudo_inverse(self.matrix.as_ref(), "design inverse") {
            Ok((pinv, _)) => {
                let c = &pinv * &delta;
                (0..c.nrows()).map(|i| c[(i, 0)]).collect()
            }
            // An SVD of a small finite matrix does not fail in practice; report "no change".
            Err(_) => vec![0.0; self.coordinates()],
        }
    }
}

/// The columns that σ units move along in a model without a design: non-constant columns
/// (`|mean| < σ`) in order.
pub(crate) fn free_columns(w_mean: &[f64], w_sd: &[f64]) -> Vec<usize> {
    (0..w_mean.len())
        .filter(|&k| w_sd[k] > 0.0 && w_mean[k].abs() < w_sd[k])
        .collect()
}

/// `w̄ + Σ_k c_k σ_{col k} e_{col k}` over the free columns (see the module doc).
fn weights_without_design(
    c: &[f64],
    w_mean: &[f64],
    w_sd: &[f64],
    mode: &'static str,
) -> Result<Vec<f64>, ModelError> {
    let columns = free_columns(w_mean, w_sd);
    if c.len() > columns.len() {
        return Err(ModelError::TooManyCoordinates {
            mode,
            given: c.len(),
            max: columns.len(),
        });
    }
    let mut w = w_mean.to_vec();
    for (&ck, &column) in c.iter().zip(&columns) {
        w[column] += ck * w_sd[column];
    }
    Ok(w)
}

/// Inverse of [`weights_without_design`]: `(w − w̄)/σ` on the free columns.
fn coordinates_without_design(w: &[f64], w_mean: &[f64], w_sd: &[f64]) -> Vec<f64> {
    free_columns(w_mean, w_sd)
        .into_iter()
        .map(|k| (w[k] - w_mean[k]) / w_sd[k])
        .collect()
}

impl MultilinearModel {
    /// `w_skull(c_skull)`: the design map if the model has one, else σ steps along the
    /// non-constant columns of `U_skull` (module doc). `c` may be shorter than the number of
    /// coordinates (missing ones are 0); `c = []` gives the mean weights.
    ///
    /// # Errors
    /// [`ModelError::TooManyCoordinates`] if `c` is too long.
    pub fn weights_skull(&self, c: &[f64]) -> Result<Vec<f64>, ModelError> {
        match &self.design_skull {
            Some(design) => design.weights(c, "skull"),
            None => weights_without_design(c, &self.w_mean_skull, &self.w_sd_skull, "skull"),
        }
    }

    /// `w_fstt(c_fstt)`, as [`Self::weights_skull`].
    pub fn weights_fstt(&self, c: &[f64]) -> Result<Vec<f64>, ModelError> {
        match &self.design_fstt {
            Some(design) => design.weights(c, "FSTT"),
            None => weights_without_design(c, &self.w_mean_fstt, &self.w_sd_fstt, "FSTT"),
        }
    }

    /// `w_skull(e_k) − w_skull(0)`: the weight change of one σ along skull coordinate `k` (both
    /// maps are affine, so a weight `w` moved by `δ` σ along `k` is `w + δ · step`, and `δ = 0`
    /// keeps `w` even where it lies off the map's image, as a fitted `w` does).
    ///
    /// # Errors
    /// [`ModelError::TooManyCoordinates`] if `k` is not a coordinate.
    pub fn skull_step(&self, k: usize) -> Result<Vec<f64>, ModelError> {
        step(|c| self.weights_skull(c), k)
    }

    /// `w_fstt(e_k) − w_fstt(0)`, as [`Self::skull_step`] (the §6.3 weight change along `k`).
    ///
    /// # Errors
    /// [`ModelError::TooManyCoordinates`] if `k` is not a coordinate.
    pub fn fstt_step(&self, k: usize) -> Result<Vec<f64>, ModelError> {
        step(|c| self.weights_fstt(c), k)
    }

    /// `c_skull(w_skull)`: the least-squares inverse of [`Self::weights_skull`] (for
    /// `params.json`).
    ///
    /// # Panics
    /// If `w` is not `r_skull` long.
    #[track_caller]
    pub fn coordinates_skull(&self, w: &[f64]) -> Vec<f64> {
        assert_eq!(w.len(), self.r_skull, "one skull weight per retained mode");
        match &self.design_skull {
            Some(design) => design.coordinates_of(w),
            None => coordinates_without_design(w, &self.w_mean_skull, &self.w_sd_skull),
        }
    }

    /// `c_fstt(w_fstt)`, as [`Self::coordinates_skull`].
    #[track_caller]
    pub fn coordinates_fstt(&self, w: &[f64]) -> Vec<f64> {
        assert_eq!(w.len(), self.r_fstt, "one FSTT weight per retained mode");
        match &self.design_fstt {
            Some(design) => design.coordinates_of(w),
            None => coordinates_without_design(w, &self.w_mean_fstt, &self.w_sd_fstt),
        }
    }

    /// Number of user-facing skull coordinates (design columns, or free columns of `U_skull`).
    pub fn skull_coordinates(&self) -> usize {
        match &self.design_skull {
            Some(design) => design.coordinates(),
            None => free_columns(&self.w_mean_skull, &self.w_sd_skull).len(),
        }
    }

    /// Number of user-facing FSTT coordinates.
    pub fn fstt_coordinates(&self) -> usize {
        match &self.design_fstt {
            Some(design) => design.coordinates(),
            None => free_columns(&self.w_mean_fstt, &self.w_sd_fstt).len(),
        }
    }

    /// Builds the prior fields from `u_skull`/`u_fstt` (for readers of models that store only U,
    /// such as the authors' format).
    pub fn priors_from_u(&mut self) {
        (self.w_mean_skull, self.w_sd_skull) = column_moments(self.u_skull.as_ref());
        (self.w_mean_fstt, self.w_sd_fstt) = column_moments(self.u_fstt.as_ref());
    }
}

/// `weights(e_k) − weights(0)`.
fn step(
    weights: impl Fn(&[f64]) -> Result<Vec<f64>, ModelError>,
    k: usize,
) -> Result<Vec<f64>, ModelError> {
    let mut unit = vec![0.0; k + 1];
    unit[k] = 1.0;
    let (one, zero) = (weights(&unit)?, weights(&[])?);
    Ok(one.iter().zip(&zero).map(|(a, b)| a - b).collect())
}
