//! HOSVD of the centred data tensor (§5.2, Eq. 3–4) through the mode Gram matrices.
//!
//! The unfoldings `T_skull` (`d_skull × d_vert·d_fstt`) and `T_fstt` are never formed: their left
//! singular vectors are the eigenvectors of the Gram matrices
//! `G_skull = T_skull T_skullᵀ = Σ_{v,b} D[v,·,b] D[v,·,b]ᵀ` (`d_skull × d_skull`) and
//! `G_fstt = Σ_{v,a} D[v,a,·] D[v,a,·]ᵀ` (`d_fstt × d_fstt`), whose eigenvalues are the squared
//! singular values. Both are accumulated in f64 over fixed chunks of coordinates (rayon over
//! chunks, partial Grams summed in chunk order: bit-identical for any thread count). The core
//! `M_v = U_skullᵀ D_v U_fstt` (`r_skull × r_fstt` per coordinate `v`, Eq. 4) and the
//! reconstruction error of every training sample come from a second pass over the same chunks.

use super::params::{column_moments, fit_design};
use super::{DataTensor, ModelError, MultilinearModel};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par, Side};
use rayon::prelude::*;

/// Coordinates per chunk (a multiple of 3, so that a chunk holds whole vertices).
const CHUNK_COORDS: usize = 3 * 64;

/// How many modes [`MultilinearModel::from_data`] keeps. Per mode, the rank is the smallest `r`
/// whose leading eigenvalues hold at least `*_energy` of the mode's total, capped by `max_*_rank`;
/// `None` everywhere (the default) keeps every mode (`r = d`, an exact decomposition).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HosvdOptions {
    /// Retained fraction of `Σ λ_skull`, in `(0, 1]`.
    pub skull_energy: Option<f64>,
    /// Retained fraction of `Σ λ_fstt`, in `(0, 1]`.
    pub fstt_energy: Option<f64>,
    pub max_skull_rank: Option<usize>,
    pub max_fstt_rank: Option<usize>,
}

/// What the decomposition found and how well the truncated model reproduces its training set.
#[derive(Clone, Debug, PartialEq)]
pub struct HosvdReport {
    /// All `d_skull` / `d_fstt` mode eigenvalues (squared singular values of the unfoldings),
    /// descending.
    pub eigenvalues_skull: Vec<f64>,
    pub eigenvalues_fstt: Vec<f64>,
    /// Retained ranks and the fraction of each mode's eigenvalue sum they hold.
    pub r_skull: usize,
    pub r_fstt: usize,
    pub retained_energy_skull: f64,
    pub retained_energy_fstt: f64,
    /// Vertex distance between each training sample and Eq. 5 at its weights (rows of U), over
    /// all samples and vertices, in mm (computed in f64, before the core is rounded to f32).
    pub max_error_mm: f64,
    pub rms_error_mm: f64,
}

impl MultilinearModel {
    /// Builds the model from the training set: HOSVD (Eq. 3–4) of `data` centred by `data.mean`,
    /// truncated by `options`, with the Eq. 7 priors and the affine design maps `c → w`.
    ///
    /// # Errors
    /// [`ModelError`] for inconsistent shapes, non-finite values, invalid options, a
    /// rank-deficient design or a failed eigen-decomposition.
    pub fn from_data(
        data: &DataTensor,
        options: &HosvdOptions,
    ) -> Result<MultilinearModel, ModelError> {
        Self::from_data_with_report(data, options).map(|(model, _)| model)
    }

    /// [`Self::from_data`] plus the [`HosvdReport`] (eigenvalues, retained energy, training-set
    /// reconstruction error).
    pub fn from_data_with_report(
        data: &DataTensor,
        options: &HosvdOptions,
    ) -> Result<(MultilinearModel, HosvdReport), ModelError> {
        validate(data, options)?;
        let (gram_skull, gram_fstt) = mode_grams(data);
        let (eigenvalues_skull, basis_skull) = sorted_eigen(&gram_skull, "skull Gram matrix")?;
        let (eigenvalues_fstt, basis_fstt) = sorted_eigen(&gram_fstt, "FSTT Gram matrix")?;
        let r_skull = rank(
            &eigenvalues_skull,
            options.skull_energy,
            options.max_skull_rank,
        );
        let r_fstt = rank(
            &eigenvalues_fstt,
            options.fstt_energy,
            options.max_fstt_rank,
        );
        let u_skull = basis_skull.subcols(0, r_skull).to_owned();
        let u_fstt = basis_fstt.subcols(0, r_fstt).to_owned();
        let (core, max_error_mm, rms_error_mm) = core_and_error(data, &u_skull, &u_fstt);

        let (w_mean_skull, w_sd_skull) = column_moments(u_skull.as_ref());
        let (w_mean_fstt, w_sd_fstt) = column_moments(u_fstt.as_ref());
        let design_skull = fit_design(&data.c_skull, data.k_skull, u_skull.as_ref(), "skull")?;
        let design_fstt = fit_design(&data.c_fstt, data.k_fstt, u_fstt.as_ref(), "FSTT")?;
        let report = HosvdReport {
            retained_energy_skull: energy_fraction(&eigenvalues_skull, r_skull),
            retained_energy_fstt: energy_fraction(&eigenvalues_fstt, r_fstt),
            eigenvalues_skull,
            eigenvalues_fstt,
            r_skull,
            r_fstt,
            max_error_mm,
            rms_error_mm,
        };
        let model = MultilinearModel {
            n_skin: data.n_skin,
            n_skull: data.n_skull,
            r_skull,
            r_fstt,
            mean: data.mean.clone(),
            core,
            u_skull,
            u_fstt,
            w_mean_skull,
            w_mean_fstt,
            w_sd_skull,
            w_sd_fstt,
            design_skull: Some(design_skull),
            design_fstt: Some(design_fstt),
            skull_factor: None,
        }
        .with_factored_skull();
        Ok((model, report))
    }
}

fn validate(data: &DataTensor, options: &HosvdOptions) -> Result<(), ModelError> {
    let d_vert = data.d_vert();
    if d_vert == 0 || data.d_skull == 0 || data.d_fstt == 0 {
        return Err(ModelError::Empty(format!(
            "data tensor {d_vert} × {} × {}",
            data.d_skull, data.d_fstt
        )));
    }
    let shapes = [
        ("mean", d_vert, data.mean.len()),
        (
            "samples",
            d_vert * data.d_skull * data.d_fstt,
            data.samples.len(),
        ),
        ("c_skull", data.d_skull * data.k_skull, data.c_skull.len()),
        ("c_fstt", data.d_fstt * data.k_fstt, data.c_fstt.len()),
    ];
    for (what, expected, found) in shapes {
        if expected != found {
            return Err(ModelError::ShapeMismatch {
                what: what.to_owned(),
                expected,
                found,
            });
        }
    }
    check_finite("mean", data.mean.iter().map(|&x| x as f64))?;
    check_finite("samples", data.samples.iter().map(|&x| x as f64))?;
    check_finite("c_skull", data.c_skull.iter().copied())?;
    check_finite("c_fstt", data.c_fstt.iter().copied())?;
    for (name, energy) in [
        ("skull_energy", options.skull_energy),
        ("fstt_energy", options.fstt_energy),
    ] {
        if let Some(e) = energy {
            if !(e > 0.0 && e <= 1.0) {
                return Err(ModelError::InvalidOption(format!(
                    "{name} must be in (0, 1], got {e}"
                )));
            }
        }
    }
    for (name, max) in [
        ("max_skull_rank", options.max_skull_rank),
        ("max_fstt_rank", options.max_fstt_rank),
    ] {
        if max == Some(0) {
            return Err(ModelError::InvalidOption(format!("{name} must be ≥ 1")));
        }
    }
    Ok(())
}

/// The index of the first non-finite value, as an error.
pub(crate) fn check_finite(
    what: &str,
    values: impl Iterator<Item = f64>,
) -> Result<(), ModelError> {
    let mut values = values;
    match values.position(|x| !x.is_finite()) {
        Some(index) => Err(ModelError::NonFinite {
            what: what.to_owned(),
            index,
        }),
        None => Ok(()),
    }
}

/// The centred chunk `D[v0..v0+len, ·, ·]` as `(len·d_skull) × d_fstt` (rows `(v, a)`).
fn chunk_by_fstt(data: &DataTensor, v0: usize, len: usize) -> Mat<f64> {
    let (ds, df, dv) = (data.d_skull, data.d_fstt, data.d_vert());
    let mut t = Mat::<f64>::zeros(len * ds, df);
    for a in 0..ds {
        for b in 0..df {
            let start = (a * df + b) * dv + v0;
            let sample = &data.samples[start..start + len];
            let mean = &data.mean[v0..v0 + len];
            let mut column = t.col_mut(b);
            for (i, (&x, &m)) in sample.iter().zip(mean).enumerate() {
                column[i * ds + a] = x as f64 - m as f64;
            }
        }
    }
    t
}

/// `(len·d_fstt) × d_skull` (rows `(v, b)`) from the `(v, a) × b` layout.
fn regroup_by_skull(by_fstt: MatRef<'_, f64>, len: usize, ds: usize, df: usize) -> Mat<f64> {
    Mat::from_fn(len * df, ds, |row, a| {
        let (v, b) = (row / df, row % df);
        by_fstt[(v * ds + a, b)]
    })
}

/// `Tᵀ T` into `out` (sequential: the caller parallelises over chunks).
fn add_gram(out: &mut Mat<f64>, t: MatRef<'_, f64>) {
    matmul(out.as_mut(), Accum::Add, t.transpose(), t, 1.0, Par::Seq);
}

/// `(G_skull, G_fstt)`, accumulated per chunk and summed in chunk order.
fn mode_grams(data: &DataTensor) -> (Mat<f64>, Mat<f64>) {
    let (ds, df, dv) = (data.d_skull, data.d_fstt, data.d_vert());
    let chunks: Vec<usize> = (0..dv).step_by(CHUNK_COORDS).collect();
    let partials: Vec<(Mat<f64>, Mat<f64>)> = chunks
        .par_iter()
        .map(|&v0| {
            let len = CHUNK_COORDS.min(dv - v0);
            let by_fstt = chunk_by_fstt(data, v0, len);
            let by_skull = regroup_by_skull(by_fstt.as_ref(), len, ds, df);
            let mut gram_skull = Mat::zeros(ds, ds);
            let mut gram_fstt = Mat::zeros(df, df);
            add_gram(&mut gram_skull, by_skull.as_ref());
            add_gram(&mut gram_fstt, by_fstt.as_ref());
            (gram_skull, gram_fstt)
        })
        .collect();
    let mut gram_skull = Mat::zeros(ds, ds);
    let mut gram_fstt = Mat::zeros(df, df);
    for (s, f) in &partials {
        gram_skull += s;
        gram_fstt += f;
    }
    (gram_skull, gram_fstt)
}

/// Eigenvalues (descending, clamped at 0) and unit eigenvectors (columns, same order) of a
/// symmetric matrix; each eigenvector's largest-magnitude entry is made positive so that the
/// result does not depend on the solver's sign choice.
pub(crate) fn sorted_eigen(
    gram: &Mat<f64>,
    what: &'static str,
) -> Result<(Vec<f64>, Mat<f64>), ModelError> {
    let n = gram.nrows();
    let eigen = gram
        .self_adjoint_eigen(Side::Lower)
        .map_err(|_| ModelError::Decomposition(what))?;
    let (values, vectors) = (eigen.S().column_vector(), eigen.U());
    let order: Vec<usize> = (0..n).rev().collect(); // faer sorts ascending
    let eigenvalues = order.iter().map(|&k| values[k].max(0.0)).collect();
    let basis = Mat::from_fn(n, n, |i, j| {
        let column = vectors.col(order[j]);
        let pivot = (0..n)
            .max_by(|&p, &q| column[p].abs().total_cmp(&column[q].abs()).then(q.cmp(&p)))
            .unwrap_or(0);
        if column[pivot] < 0.0 {
            -column[i]
        } else {
            column[i]
        }
    });
    Ok((eigenvalues, basis))
}

/// The retained rank of a mode (see [`HosvdOptions`]); at least 1.
pub(crate) fn rank(eigenvalues: &[f64], energy: Option<f64>, max_rank: Option<usize>) -> usize {
    let d = eigenvalues.len();
    let by_energy = match energy {
        None => d,
        Some(fraction) => {
            let total: f64 = eigenvalues.iter().sum();
            let mut sum = 0.0;
            eigenvalues
                .iter()
                .position(|&l| {
                    sum += l;
                    sum >= fraction * total
                })
                .map_or(d, |k| k + 1)
        }
    };
    by_energy.min(max_rank.unwrap_or(d)).clamp(1, d.max(1))
}

/// `Σ_{k<r} λ_k / Σ λ_k` (1 for an all-zero spectrum).
pub(crate) fn energy_fraction(eigenvalues: &[f64], r: usize) -> f64 {
    let total: f64 = eigenvalues.iter().sum();
    if total > 0.0 {
        eigenvalues[..r].iter().sum::<f64>() / total
    } else {
        1.0
    }
}

/// Eq. 4 core in the module layout (f32), and the (max, RMS) vertex distance between every
/// training sample and its reconstruction `U_skull M_v U_fsttᵀ`.
fn core_and_error(
    data: &DataTensor,
    u_skull: &Mat<f64>,
    u_fstt: &Mat<f64>,
) -> (Vec<f32>, f64, f64) {
    let (ds, df, dv) = (data.d_skull, data.d_fstt, data.d_vert());
    let (rs, rf) = (u_skull.ncols(), u_fstt.ncols());
    let mut core = vec![0.0f32; dv * rs * rf];
    // (max distance, Σ distance²) per chunk, reduced in chunk order.
    let partials: Vec<(f64, f64)> = core
        .par_chunks_mut(CHUNK_COORDS * rs * rf)
        .enumerate()
        .map(|(chunk, out)| {
            let v0 = chunk * CHUNK_COORDS;
            let len = CHUNK_COORDS.min(dv - v0);
            let by_fstt = chunk_by_fstt(data, v0, len);
            let mut projected = Mat::<f64>::zeros(len * ds, rf); // rows (v, a): D_v U_fstt
            matmul(
                projected.as_mut(),
                Accum::Replace,
                by_fstt.as_ref(),
                u_fstt.as_ref(),
                1.0,
                Par::Seq,
            );
            let mut m_v = Mat::<f64>::zeros(rs, rf);
            let mut left = Mat::<f64>::zeros(ds, rf);
            let mut rebuilt = Mat::<f64>::zeros(ds, df);
            let mut squared = vec![0.0f64; ds * df]; // per sample, summed over xyz
            let (mut max_sq, mut sum_sq) = (0.0f64, 0.0f64);
            for v in 0..len {
                let q_v = projected.as_ref().subrows(v * ds, ds);
                matmul(
                    m_v.as_mut(),
                    Accum::Replace,
                    u_skull.transpose(),
                    q_v,
                    1.0,
                    Par::Seq,
                );
                let slab = &mut out[v * rs * rf..(v + 1) * rs * rf];
                for s in 0..rs {
                    for f in 0..rf {
                        slab[s * rf + f] = m_v[(s, f)] as f32;
                    }
                }
                matmul(
                    left.as_mut(),
                    Accum::Replace,
                    u_skull,
                    m_v.as_ref(),
                    1.0,
                    Par::Seq,
                );
                matmul(
                    rebuilt.as_mut(),
                    Accum::Replace,
                    left.as_ref(),
                    u_fstt.transpose(),
                    1.0,
                    Par::Seq,
                );
                let d_v = by_fstt.as_ref().subrows(v * ds, ds);
                for a in 0..ds {
                    for b in 0..df {
                        let e = rebuilt[(a, b)] - d_v[(a, b)];
                        squared[a * df + b] += e * e;
                    }
                }
                if (v0 + v) % 3 == 2 {
                    for sq in squared.iter_mut() {
                        max_sq = max_sq.max(*sq);
                        sum_sq += *sq;
                        *sq = 0.0;
                    }
                }
            }
            (max_sq, sum_sq)
        })
        .collect();
    let (mut max_sq, mut sum_sq) = (0.0f64, 0.0f64);
    for (m, s) in partials {
        max_sq = max_sq.max(m);
        sum_sq += s;
    }
    let count = (dv / 3 * ds * df).max(1) as f64;
    (core, max_sq.sqrt(), (sum_sq / count).sqrt())
}
