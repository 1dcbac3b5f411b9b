//! Why a model cannot be built or evaluated from the given data.

/// Bad training data, bad options or a numerical failure while building or using a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// An array does not have the length its shape fields say.
    #[error("{what}: expected {expected} values, found {found}")]
    ShapeMismatch {
        what: String,
        expected: usize,
        found: usize,
    },
    /// A NaN or infinity in the data.
    #[error("{what}: non-finite value at index {index}")]
    NonFinite { what: String, index: usize },
    /// Nothing to build from (no samples, no vertices, no modes).
    #[error("empty: {0}")]
    Empty(String),
    /// An option outside its range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// The eigen-decomposition or SVD did not converge.
    #[error("{0}: decomposition did not converge")]
    Decomposition(&'static str),
    /// The design rows `[1, c]` of a mode do not determine an affine map (rank deficient).
    #[error("{mode} design is rank deficient ({rank} of {needed} independent columns)")]
    DegenerateDesign {
        mode: &'static str,
        rank: usize,
        needed: usize,
    },
    /// More σ coordinates than the mode has parameters.
    #[error("{mode}: {given} coordinates given, the model has {max}")]
    TooManyCoordinates {
        mode: &'static str,
        given: usize,
        max: usize,
    },
}
