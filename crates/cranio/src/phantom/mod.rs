//! Phantom population: a built-in template pair, synthetic subjects with known truth,
//! scanner-like observations and the dataset folder (`cranio phantom`).
//!
//! No CT database ships with cranio, so cranio makes its own data, as CT physics has the
//! Shepp–Logan phantom; the same generator enriches a user's template pair into a population, as
//! the paper enriches measured data (§5.1).
//!
//! Entry points:
//! - [`built_in_template`] ([`TemplateOptions`]) → [`TemplatePair`]: skull and skin meshed from
//!   signed distance functions ([`anatomy`], [`sdf`]), masks and landmarks by construction;
//!   [`TemplatePair::from_meshes`] for a user's pair (masks derived from geometry).
//! - [`Population`] / [`generate_subject`] ([`PopulationOptions`]) → [`Subject`]: truth meshes in
//!   template topology, true tissue thickness.
//!
//! Frame: mm, +y up, +z anterior (the face looks toward +z), +x the subject's left.

pub mod anatomy;
pub mod ct;
pub mod dataset;
pub mod field;
pub mod meshing;
pub mod observe;
pub mod population;
pub mod presets;
pub mod remesh;
pub mod sdf;
pub mod template;
pub mod user_template;

pub use ct::CtOptions;
pub use dataset::{write_dataset, DatasetOptions, DatasetSummary, Roles};
pub use observe::{observe, LandmarkVertices, ObservationOptions, Observations, Scan};
pub use population::{
    generate_subject, Deformation, Population, PopulationOptions, Subject, SubjectParameters, Warp,
};
pub use presets::PopulationPreset;
pub use template::{built_in_template, TemplateOptions};

/// Errors of the phantom generator.
#[derive(Debug, thiserror::Error)]
pub enum PhantomError {
    #[error(transparent)]
    Io(#[from] crate::io::IoError),
    #[error("{file}: {cause}")]
    BadTemplate { file: String, cause: String },
}

use crate::mesh::TriMesh;
use glam::DVec3;
use std::collections::BTreeMap;

/// A named point.
#[derive(Clone, Debug, PartialEq)]
pub struct Landmark {
    pub name: String,
    pub position: DVec3,
}

/// The mandible's motion: per skull vertex weights and the hinge (condyle) axis.
#[derive(Clone, Debug, PartialEq)]
pub struct Mandible {
    /// `#V_skull` weights in `[0, 1]` (1: moves with the mandible).
    pub skull_weights: Vec<f64>,
    /// A point on the hinge axis.
    pub hinge_point: DVec3,
    /// Direction of the hinge axis (opening = positive rotation about it).
    pub hinge_axis: DVec3,
}

/// A skull–skin template pair with its masks and landmarks.
#[derive(Clone, Debug)]
pub struct TemplatePair {
    pub skull: TriMesh,
    pub skin: TriMesh,
    /// Masks by name (`skull_outer`, `skin_nose`, …): ascending vertex indices into the skull
    /// (`skull_*`) or skin (`skin_*`).
    pub masks: BTreeMap<String, Vec<u32>>,
    pub skull_landmarks: Vec<Landmark>,
    pub skin_landmarks: Vec<Landmark>,
    /// The mandible's motion, if the template has a recognisable mandible.
    pub mandible: Option<Mandible>,
}

#[cfg(test)]
mod tests;
