//! The model bundle that `cranio build` writes and every model-taking command reads: the
//! multilinear model, the linear baseline, the template topology and masks, the PCA models the
//! bundle was built from, and provenance. The file format is in `io::model_file` (safetensors) and
//! the authors' published folder format in `io::authors_model`.

#[cfg(test)]
mod tests;

use crate::io::IoError;
use crate::linear::LinearModel;
use crate::multilinear::MultilinearModel;
use crate::pca::Pca;
use std::collections::BTreeMap;
use std::path::Path;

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

impl CranioModel {
    /// Writes the bundle as a `.cranio` file (safetensors, `io::model_file`), atomically.
    ///
    /// # Errors
    /// An [`IoError`] naming `path` if it cannot be written; no file is then left there.
    pub fn save(&self, path: &Path) -> Result<(), IoError> {
        crate::io::model_file::write(path, self)
    }

    /// Reads a model: the authors' published folder format if `path` is a directory
    /// (`io::authors_model`), else a `.cranio` file (`io::model_file`).
    ///
    /// # Errors
    /// An [`IoError`] naming the offending file and the cause (missing, corrupt, inconsistent
    /// shapes, checksum mismatch, …).
    pub fn load(path: &Path) -> Result<CranioModel, IoError> {
        if path.is_dir() {
            crate::io::authors_model::read_authors_model(path)
        } else {
            crate::io::model_file::read(path)
        }
    }
}
