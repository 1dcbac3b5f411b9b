//! Reading CT volumes: NIfTI-1 files and DICOM series, into [`Volume`] in world RAS+ mm.
//!
//! Entry points:
//! - [`read_volume`]: a `.nii` / `.nii.gz` file, or a folder of DICOM slices;
//! - [`nifti::read_nifti`], [`nifti::write_nifti`] (NIfTI-1, own small codec, see [`nifti`]);
//! - [`dicom::read_dicom_series`] (one series of single-frame slices, see [`dicom`]).
//!
//! Every error is a [`VolumeError`] whose message is one line, `<file>: <cause>`.

pub mod dicom;
mod dicom_scan;
pub mod nifti;

use std::path::{Path, PathBuf};

use crate::ct::Volume;

/// Why a volume could not be read. Display: `<file>: <cause>`.
#[derive(Debug, thiserror::Error)]
pub enum VolumeError {
    /// The file or folder could not be opened or read.
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// The bytes are not a valid file of the expected format (bad magic, truncated, bad header).
    #[error("{}: {reason}", path.display())]
    Malformed { path: PathBuf, reason: String },
    /// A valid file using a feature cranio does not read (datatype, transfer syntax, 4-D, …).
    #[error("{}: unsupported: {reason}", path.display())]
    Unsupported { path: PathBuf, reason: String },
    /// The slices of a DICOM folder do not form one regular volume (mixed series, missing or
    /// unevenly spaced slices, a single slice, differing sizes).
    #[error("{}: {reason}", path.display())]
    InconsistentSeries { path: PathBuf, reason: String },
}

impl VolumeError {
    pub(crate) fn malformed(path: &Path, reason: impl Into<String>) -> Self {
        Self::Malformed {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub(crate) fn unsupported(path: &Path, reason: impl Into<String>) -> Self {
        Self::Unsupported {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub(crate) fn inconsistent(path: &Path, reason: impl Into<String>) -> Self {
        Self::InconsistentSeries {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    pub(crate) fn io(path: &Path, cause: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            cause,
        }
    }
}

/// Reads a CT volume: a folder is read as a DICOM series, a `.nii` / `.nii.gz` file as NIfTI-1,
/// any other file is tried as NIfTI-1 (gzip detected by its magic bytes).
///
/// # Errors
/// [`VolumeError`] naming the offending file.
pub fn read_volume(path: &Path) -> Result<Volume, VolumeError> {
    if path.is_dir() {
        dicom::read_dicom_series(path)
    } else {
        nifti::read_nifti(path)
    }
}
