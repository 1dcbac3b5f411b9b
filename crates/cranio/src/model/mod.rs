//! The model bundle that `cranio build` writes and every model-taking command reads: the
//! multilinear model, the linear baseline, the template topology and masks, the PCA models the
//! bundle was built from, and provenance. The file format is in `io::model_file` (safetensors) and
//! the authors' published folder format in `io::authors_model`.

use crate::linear::LinearModel;
use crate::multilinear::MultilinearModel;
use crate::pca::Pca;
use std::collections::BTreeMap;

/// Everything a reconstruction needs.
#[derive(Clone, Debug, PartialEq)]
pub struct CranioModel {
    pub multilinear: MultilinearModel,
    /// The Eq. 9 baseline; `None` for the authors' published models.
    pub linear: Option<LinearModel>,
    /// Template skin / skull triangles (indices into the skin / skull vertices).
    pub skin_faces: Vec<[u32; 3]>,
    pub skull_faces: Vec<[u32; 3]>,
    /// Template masks by name (`skull_outer`, `skull_eval`, `skin_eyes`, …; DESIGN.md "Masks").
    pub masks: BTreeMap<String, Vec<u32>>,
    /// The PCA models the bundle was built from (`skull`: skull vertices, `head`: skin vertices,
    /// `fstt`: outer-skull radii), when known.
    pub pca_skull: Option<Pca>,
    pub pca_head: Option<Pca>,
    pub pca_fstt: Option<Pca>,
    /// Provenance: build command, inputs, licence of the template data, … (free-form JSON object).
    pub metadata: serde_json::Map<String, serde_json::Value>,
}
