//! Synthetic model bundles on given skin and skull meshes, for tests and benchmarks.
//!
//! - [`synthetic_model`]: a *trained* model. A data tensor of `d_skull × d_fstt` samples is
//!   generated from smooth random displacement fields (sums of Gaussian bumps) driven by design
//!   coordinates `c_skull`, `c_fstt` (σ units): a skull field moves skin and skull together, an
//!   FSTT field and a skull × FSTT interaction field move the skin only. The multilinear model is
//!   the real HOSVD of that tensor ([`MultilinearModel::from_data`]: real Eq. 7 priors and design
//!   maps) and the linear model the PCA of the same samples (Eq. 9). Deterministic for a seed.
//! - [`random_core_model`]: a model of any size with a random core in the Eq. 5 layout (skull
//!   rows rank one in the FSTT mode, as in every model of §5.1 data) and random orthonormal-ish
//!   priors — for timing only (its shapes are not meaningful).

use crate::linear::LinearModel;
use crate::mesh::{Aabb, TriMesh};
use crate::model::CranioModel;
use crate::multilinear::{DataTensor, HosvdOptions, ModelError, MultilinearModel};
use crate::pca::{Pca, PcaOptions};
use crate::rng::Rng;
use faer::Mat;
use glam::DVec3;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Options of [`synthetic_model`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SyntheticModelOptions {
    /// Design coordinates of the skull / FSTT variants (the HOSVD keeps `k + 1` modes each).
    pub k_skull: usize,
    pub k_fstt: usize,
    /// Number of skull / FSTT variants (`> k`).
    pub d_skull: usize,
    pub d_fstt: usize,
    /// Displacement of one field per σ (mm).
    pub amplitude: f64,
    /// Gaussian bumps per field and their width (fraction of the bounding-box diagonal).
    pub bumps: usize,
    pub width: f64,
    /// Weight of the skull × FSTT interaction fields.
    pub interaction: f64,
    /// Keep a linear model (Eq. 9) of the samples, with `r_skull + r_fstt` modes (§6).
    pub has_linear: bool,
    pub seed: u64,
}

impl Default for SyntheticModelOptions {
    fn default() -> Self {
        Self {
            k_skull: 3,
            k_fstt: 2,
            d_skull: 8,
            d_fstt: 6,
            amplitude: 2.0,
            bumps: 3,
            width: 0.3,
            interaction: 0.3,
            has_linear: true,
            seed: 1,
        }
    }
}

/// One smooth displacement field on `points` (`3 #V` values), zero on the points `is_zero`.
fn smooth_field(
    points: &[DVec3],
    is_zero: impl Fn(usize) -> bool + Sync,
    options: &SyntheticModelOptions,
    rng: &mut Rng,
) -> Vec<f64> {
    let bounds = Aabb::from_points(points);
    let h = options.width * bounds.diagonal();
    let bumps: Vec<(DVec3, DVec3)> = (0..options.bumps)
        .map(|_| {
            (
                rng.in_box(bounds.min, bounds.max),
                options.amplitude * rng.normal_vec3(),
            )
        })
        .collect();
    points
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, &p)| {
            if is_zero(i) {
                return [0.0; 3];
            }
            bumps
                .iter()
                .fold(DVec3::ZERO, |acc, (c, a)| {
                    acc + *a * (-(p - *c).length_squared() / (2.0 * h * h)).exp()
                })
                .to_array()
        })
        .collect()
}

/// The data tensor of [`synthetic_model`] (module docs).
pub fn synthetic_data(
    skin: &TriMesh,
    skull: &TriMesh,
    options: &SyntheticModelOptions,
) -> DataTensor {
    let mut rng = Rng::new(options.seed);
    let n_skin = skin.vertex_count();
    let points: Vec<DVec3> = skin
        .positions
        .iter()
        .chain(&skull.positions)
        .copied()
        .collect();
    let (ks, kf) = (options.k_skull, options.k_fstt);
    let skull_fields: Vec<Vec<f64>> = (0..ks)
        .map(|_| smooth_field(&points, |_| false, options, &mut rng))
        .collect();
    let skin_only = |i: usize| i >= n_skin;
    let fstt_fields: Vec<Vec<f64>> = (0..kf)
        .map(|_| smooth_field(&points, skin_only, options, &mut rng))
        .collect();
    let interaction_fields: Vec<Vec<f64>> = (0..ks * kf)
        .map(|_| smooth_field(&points, skin_only, options, &mut rng))
        .collect();
    let c_skull: Vec<f64> = (0..options.d_skull * ks).map(|_| rng.normal()).collect();
    let c_fstt: Vec<f64> = (0..options.d_fstt * kf).map(|_| rng.normal()).collect();
    let d_vert = 3 * points.len();
    let base: Vec<f64> = points.iter().flat_map(|p| p.to_array()).collect();
    let mut samples = vec![0.0f32; d_vert * options.d_skull * options.d_fstt];
    let mut sum = vec![0.0f64; d_vert];
    for a in 0..options.d_skull {
        for b in 0..options.d_fstt {
            let mut x = base.clone();
            let cs = &c_skull[a * ks..(a + 1) * ks];
            let cf = &c_fstt[b * kf..(b + 1) * kf];
            let mut add = |field: &[f64], c: f64| {
                x.iter_mut().zip(field).for_each(|(x, f)| *x += c * f);
            };
            for j in 0..ks {
                add(&skull_fields[j], cs[j]);
                for l in 0..kf {
                    add(
                        &interaction_fields[j * kf + l],
                        options.interaction * cs[j] * cf[l],
                    );
                }
            }
            for l in 0..kf {
                add(&fstt_fields[l], cf[l]);
            }
            let start = (a * options.d_fstt + b) * d_vert;
            for (i, &v) in x.iter().enumerate() {
                samples[start + i] = v as f32;
                sum[i] += v;
            }
        }
    }
    let count = (options.d_skull * options.d_fstt) as f64;
    DataTensor {
        n_skin,
        n_skull: skull.vertex_count(),
        d_skull: options.d_skull,
        d_fstt: options.d_fstt,
        mean: sum.iter().map(|&s| (s / count) as f32).collect(),
        samples,
        c_skull,
        k_skull: ks,
        c_fstt,
        k_fstt: kf,
    }
}

/// A trained model bundle on `skin` and `skull` (template faces; module docs).
///
/// # Errors
/// [`ModelError`] from the HOSVD (e.g. `d ≤ k`: a degenerate design).
pub fn synthetic_model(
    skin: &TriMesh,
    skull: &TriMesh,
    options: &SyntheticModelOptions,
) -> Result<CranioModel, ModelError> {
    let data = synthetic_data(skin, skull, options);
    let hosvd = HosvdOptions {
        max_skull_rank: Some(options.k_skull + 1),
        max_fstt_rank: Some(options.k_fstt + 1),
        ..Default::default()
    };
    let multilinear = MultilinearModel::from_data(&data, &hosvd)?;
    let linear = if options.has_linear {
        let d = data.d_vert();
        let samples: Vec<Vec<f64>> = data
            .samples
            .chunks_exact(d)
            .map(|s| s.iter().map(|&v| v as f64).collect())
            .collect();
        let pca = Pca::fit(
            &samples,
            &PcaOptions {
                // §6: as many modes as the MLM has (`d = d_skull + d_fstt`).
                max_modes: multilinear.r_skull + multilinear.r_fstt,
                relative_tolerance: 1e-8,
            },
        )
        .map_err(|e| ModelError::InvalidOption(format!("linear model PCA: {e}")))?;
        Some(LinearModel {
            n_skin: data.n_skin,
            n_skull: data.n_skull,
            mean: pca.mean.iter().map(|&v| v as f32).collect(),
            basis: (0..pca.modes())
                .flat_map(|k| (0..d).map(move |i| (k, i)))
                .map(|(k, i)| pca.basis[(i, k)] as f32)
                .collect(),
            variances: pca.variances,
        })
    } else {
        None
    };
    Ok(bundle(multilinear, linear, skin, skull))
}

fn bundle(
    multilinear: MultilinearModel,
    linear: Option<LinearModel>,
    skin: &TriMesh,
    skull: &TriMesh,
) -> CranioModel {
    CranioModel {
        multilinear,
        linear,
        skin_faces: skin.faces.clone(),
        skull_faces: skull.faces.clone(),
        masks: BTreeMap::new(),
        pca_skull: None,
        pca_head: None,
        pca_fstt: None,
        metadata: serde_json::Map::new(),
    }
}

/// `rows × cols` matrix with orthonormal-scaled random entries (`N(0, 1/rows)`), its column means
/// and standard deviations.
fn random_modes(rows: usize, cols: usize, rng: &mut Rng) -> (Mat<f64>, Vec<f64>, Vec<f64>) {
    let scale = 1.0 / (rows.max(1) as f64).sqrt();
    let u = Mat::from_fn(rows, cols, |_, _| scale * rng.normal());
    let n = rows.max(1) as f64;
    let mean: Vec<f64> = (0..cols)
        .map(|c| (0..rows).map(|r| u[(r, c)]).sum::<f64>() / n)
        .collect();
    let sd = (0..cols)
        .map(|c| {
            ((0..rows)
                .map(|r| (u[(r, c)] - mean[c]).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        })
        .collect();
    (u, mean, sd)
}

/// A model of ranks `r_skull × r_fstt` on `skin` and `skull` whose core is uniform noise of
/// `amplitude` mm per entry (Eq. 5 layout) on the skin rows, and on the skull rows the rank-one
/// slabs `g_v aᵀ` (noise `g_v`, one random `a` with entries in ±1) that every model built from
/// §5.1 data has (`multilinear/factor.rs`), with a linear model of `linear_modes` random modes
/// (not orthonormal; variances 1). For timing only (module docs).
pub fn random_core_model(
    skin: &TriMesh,
    skull: &TriMesh,
    r_skull: usize,
    r_fstt: usize,
    linear_modes: usize,
    amplitude: f64,
    seed: u64,
) -> CranioModel {
    let rng = Rng::new(seed);
    let points: Vec<DVec3> = skin
        .positions
        .iter()
        .chain(&skull.positions)
        .copied()
        .collect();
    let d_vert = 3 * points.len();
    let noise = |values: &mut [f32], stream: u64| {
        values
            .par_chunks_mut(1 << 16)
            .enumerate()
            .for_each(|(chunk, values)| {
                let mut rng = rng.fork(stream << 32 | chunk as u64);
                values
                    .iter_mut()
                    .for_each(|v| *v = (amplitude * rng.range(-1.0, 1.0)) as f32);
            });
    };
    let mut core = vec![0.0f32; d_vert * r_skull * r_fstt];
    noise(&mut core, 1);
    let mut a = vec![0.0f32; r_fstt];
    noise(&mut a, 4);
    a.iter_mut().for_each(|x| *x /= amplitude as f32);
    core[3 * skin.vertex_count() * r_skull * r_fstt..]
        .par_chunks_mut(r_fstt.max(1))
        .for_each(|row| {
            let g = row[0];
            row.iter_mut().zip(&a).for_each(|(x, &af)| *x = g * af);
        });
    let mut basis = vec![0.0f32; d_vert * linear_modes];
    noise(&mut basis, 2);
    let mut modes_rng = rng.fork(3);
    let (u_skull, w_mean_skull, w_sd_skull) = random_modes(2 * r_skull, r_skull, &mut modes_rng);
    let (u_fstt, w_mean_fstt, w_sd_fstt) = random_modes(2 * r_fstt, r_fstt, &mut modes_rng);
    let mean: Vec<f32> = points
        .iter()
        .flat_map(|p| p.to_array())
        .map(|v| v as f32)
        .collect();
    let linear = (linear_modes > 0).then(|| LinearModel {
        n_skin: skin.vertex_count(),
        n_skull: skull.vertex_count(),
        mean: mean.clone(),
        basis,
        variances: vec![1.0; linear_modes],
    });
    let multilinear = MultilinearModel {
        n_skin: skin.vertex_count(),
        n_skull: skull.vertex_count(),
        r_skull,
        r_fstt,
        mean,
        core,
        u_skull,
        u_fstt,
        w_mean_skull,
        w_mean_fstt,
        w_sd_skull,
        w_sd_fstt,
        design_skull: None,
        design_fstt: None,
        skull_factor: None,
    }
    .with_factored_skull();
    bundle(multilinear, linear, skin, skull)
}
