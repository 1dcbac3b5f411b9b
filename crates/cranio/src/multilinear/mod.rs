//! The multilinear model of skull shape × FSTT (§5.2, Eq. 3–5 of the paper).
//!
//! Training data (§5.1) form the data tensor `D ∈ R^{d_vert × d_skull × d_fstt}`: sample `(a, b)` is
//! skull variant `a` with FSTT variant `b`, its stacked skin-then-skull vertex coordinates centred by
//! the mean/mean sample `X̄`. HOSVD gives `D = M ×_skull U_skull ×_fstt U_fstt` (Eq. 3), and the model
//! evaluates `X(w_skull, w_fstt) = X̄ + M ×_skull w_skull ×_fstt w_fstt` (Eq. 5).
//!
//! Layout (shared with the model file and the authors' `mlm_tensor.tensor`): the core tensor is
//! `d_vert × r_skull × r_fstt`, f32, with element `(v, s, f)` at `(v · r_skull + s) · r_fstt + f`;
//! coordinates are skin vertices first, then skull vertices, xyz interleaved, in mm.
//!
//! Entry points: [`DataTensor`] (the training set as HOSVD input), [`MultilinearModel`]
//! ([`MultilinearModel::from_data`] with [`HosvdOptions`] / [`HosvdReport`] in `hosvd.rs`;
//! [`MultilinearModel::evaluate`], the partial contractions, [`SkullCache`] and [`FsttCache`] in `eval.rs`;
//! `weights_*` / `coordinates_*` between σ coordinates and weights in `params.rs`),
//! [`ModelError`].

mod error;
mod eval;
mod factor;
mod hosvd;
mod params;
#[cfg(test)]
pub(crate) mod tests;

pub use error::ModelError;
pub use eval::{FsttCache, SkullCache};
pub use factor::SkullFactor;
pub use hosvd::{HosvdOptions, HosvdReport};

use faer::Mat;

/// The training set of §5.1 as HOSVD input (see the module doc for the layout).
#[derive(Clone, Debug, PartialEq)]
pub struct DataTensor {
    /// Template skin vertex count `N`.
    pub n_skin: usize,
    /// Template skull vertex count `M`.
    pub n_skull: usize,
    /// Number of skull variants `d_skull` (rows of the design).
    pub d_skull: usize,
    /// Number of FSTT variants `d_fstt`.
    pub d_fstt: usize,
    /// The mean/mean sample `X̄` (`d_vert = 3(N + M)` values, skin first, mm).
    pub mean: Vec<f32>,
    /// The `d_skull · d_fstt` samples, *not* centred, sample `(a, b)` contiguous at
    /// `(a · d_fstt + b) · d_vert`.
    pub samples: Vec<f32>,
    /// Design of the skull variants: `d_skull × k_skull` PCA coordinates (σ units) that generated
    /// them, row-major.
    pub c_skull: Vec<f64>,
    /// Number of skull-PCA modes sampled `k_skull`.
    pub k_skull: usize,
    /// Design of the FSTT variants: `d_fstt × k_fstt`, row-major.
    pub c_fstt: Vec<f64>,
    /// Number of FSTT-PCA modes sampled `k_fstt`.
    pub k_fstt: usize,
}

impl DataTensor {
    /// `d_vert = 3(N + M)`.
    pub fn d_vert(&self) -> usize {
        3 * (self.n_skin + self.n_skull)
    }

    /// Sample `(a, b)`, not centred.
    pub fn sample(&self, a: usize, b: usize) -> &[f32] {
        let d = self.d_vert();
        let start = (a * self.d_fstt + b) * d;
        &self.samples[start..start + d]
    }
}

/// The affine map from user-facing PCA coordinates `c` (σ units) to model weights:
/// `w(c) = offset + matrix · c` (DESIGN.md "Model parameters").
#[derive(Clone, Debug, PartialEq)]
pub struct DesignMap {
    /// `r` values (the weights at `c = 0`).
    pub offset: Vec<f64>,
    /// `r × k`.
    pub matrix: Mat<f64>,
}

/// The multilinear model (Eq. 5) with the priors of Eq. 7 and the parameter maps.
#[derive(Clone, Debug, PartialEq)]
pub struct MultilinearModel {
    pub n_skin: usize,
    pub n_skull: usize,
    /// Retained skull / FSTT modes of the core.
    pub r_skull: usize,
    pub r_fstt: usize,
    /// `X̄`, `d_vert` values (skin first, mm).
    pub mean: Vec<f32>,
    /// `d_vert × r_skull × r_fstt` (layout in the module doc).
    pub core: Vec<f32>,
    /// `d_skull × r_skull`: row `a` = weights of skull variant `a`.
    pub u_skull: Mat<f64>,
    /// `d_fstt × r_fstt`.
    pub u_fstt: Mat<f64>,
    /// Prior mean `w̄` (column means of `U`) and spread (column standard deviations), Eq. 7.
    pub w_mean_skull: Vec<f64>,
    pub w_mean_fstt: Vec<f64>,
    pub w_sd_skull: Vec<f64>,
    pub w_sd_fstt: Vec<f64>,
    /// `c_skull → w_skull` and `c_fstt → w_fstt`; `None` for models without a stored design
    /// (the authors' published models).
    pub design_skull: Option<DesignMap>,
    pub design_fstt: Option<DesignMap>,
    /// The skull rows of `core` in factored form, when they have it (`factor.rs`; derived from
    /// `core` by [`MultilinearModel::factor_skull`], not stored in files).
    pub skull_factor: Option<SkullFactor>,
}

impl MultilinearModel {
    /// A model from its mean (`d_vert`), core (`d_vert × r_skull × r_fstt`, module layout) and
    /// mode matrices (`d × r`), without a design (σ units along U's columns, as for the authors'
    /// models), with the priors of U (`priors_from_u`); the skull factor is not looked for.
    ///
    /// # Panics
    /// If the lengths do not match `n_skin`, `n_skull` and the ranks of `u_skull`, `u_fstt`.
    #[track_caller]
    pub fn without_design(
        n_skin: usize,
        n_skull: usize,
        mean: Vec<f32>,
        core: Vec<f32>,
        u_skull: Mat<f64>,
        u_fstt: Mat<f64>,
    ) -> Self {
        let (r_skull, r_fstt) = (u_skull.ncols(), u_fstt.ncols());
        let d_vert = 3 * (n_skin + n_skull);
        assert_eq!(mean.len(), d_vert, "one mean value per coordinate");
        assert_eq!(
            core.len(),
            d_vert * r_skull * r_fstt,
            "a d_vert × r_skull × r_fstt core"
        );
        let mut model = MultilinearModel {
            n_skin,
            n_skull,
            r_skull,
            r_fstt,
            mean,
            core,
            u_skull,
            u_fstt,
            w_mean_skull: Vec::new(),
            w_mean_fstt: Vec::new(),
            w_sd_skull: Vec::new(),
            w_sd_fstt: Vec::new(),
            design_skull: None,
            design_fstt: None,
            skull_factor: None,
        };
        model.priors_from_u();
        model
    }

    /// `d_vert = 3(N + M)`.
    pub fn d_vert(&self) -> usize {
        3 * (self.n_skin + self.n_skull)
    }

    /// The model restricted to `vertices` (indices into skin-then-skull, any order): Eq. 5 of
    /// the result is Eq. 5 of `self` at those vertices, as a skin-only model of
    /// `vertices.len()` vertices (the priors and design maps are copied).
    ///
    /// # Panics
    /// If a vertex is out of range.
    #[track_caller]
    pub fn select_vertices(&self, vertices: &[usize]) -> MultilinearModel {
        let n = self.n_skin + self.n_skull;
        assert!(vertices.iter().all(|&v| v < n), "vertex out of range");
        let row = self.r_skull * self.r_fstt;
        let mut mean = Vec::with_capacity(3 * vertices.len());
        let mut core = Vec::with_capacity(3 * vertices.len() * row);
        for &v in vertices {
            mean.extend_from_slice(&self.mean[3 * v..3 * v + 3]);
            core.extend_from_slice(&self.core[3 * v * row..(3 * v + 3) * row]);
        }
        // The factored rows stay factored when they end the selection (the skull vertices of a
        // skin-then-skull list).
        let skull_factor = self.skull_factor.as_ref().and_then(|factor| {
            let first = vertices
                .iter()
                .rposition(|&v| 3 * v < factor.first_row)
                .map_or(0, |i| i + 1);
            (first < vertices.len()).then(|| {
                let rows = vertices[first..].iter().flat_map(|&v| 3 * v..3 * v + 3);
                factor.gather(rows, self.r_skull, 3 * first)
            })
        });
        MultilinearModel {
            n_skin: vertices.len(),
            n_skull: 0,
            mean,
            core,
            skull_factor,
            ..self.clone_without_rows()
        }
    }

    /// `self` with empty `mean` and `core` (everything but the per-row data).
    fn clone_without_rows(&self) -> MultilinearModel {
        MultilinearModel {
            n_skin: 0,
            n_skull: 0,
            r_skull: self.r_skull,
            r_fstt: self.r_fstt,
            mean: Vec::new(),
            core: Vec::new(),
            u_skull: self.u_skull.clone(),
            u_fstt: self.u_fstt.clone(),
            w_mean_skull: self.w_mean_skull.clone(),
            w_mean_fstt: self.w_mean_fstt.clone(),
            w_sd_skull: self.w_sd_skull.clone(),
            w_sd_fstt: self.w_sd_fstt.clone(),
            design_skull: self.design_skull.clone(),
            design_fstt: self.design_fstt.clone(),
            skull_factor: None,
        }
    }
}
