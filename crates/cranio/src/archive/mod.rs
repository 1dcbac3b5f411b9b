//! A CT archive → the CTs of a dataset (`cranio dataset`): discovery of NIfTI files and DICOM
//! series under a folder, one series per patient, and the quality checks of an extraction
//! ([`qc`]).
//!
//! Discovery ([`discover`]): every file under the folder, recursively and in sorted order; hidden
//! files and `DICOMDIR` are skipped. `.nii` / `.nii.gz` files are one CT each, their own patient
//! (NIfTI carries no patient identity). Any other file starting with the DICOM preamble (`DICM`
//! at byte 128) is read up to its pixel data; files are grouped by SeriesInstanceUID (a folder may
//! hold several series, and a series may span folders), series by PatientID. Files that are
//! neither are counted, not read.
//!
//! Selection ([`select`]), so that folds never split a patient: per patient, localizers (ImageType
//! containing `LOCALIZER`, or fewer than [`MIN_SLICES`] slices) are skipped; among the rest, axial
//! series (slice normal within 10° of the patient's z axis) are preferred, then the most slices,
//! then the thinnest slice spacing, then the smaller SeriesInstanceUID (a stable tie-break).
//! Every series not chosen is reported with the reason.

pub mod qc;

use crate::io::volume::VolumeError;
use dicom_dictionary_std::tags;
use glam::DVec3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A series with fewer slices than this is not a head CT (a localizer or a single image).
pub const MIN_SLICES: usize = 10;

/// Cosine of the largest angle between a series' slice normal and the patient z axis for the
/// series to count as axial (10°).
const AXIAL_COS: f64 = 0.984_807_753;

/// Where a CT's voxels are.
#[derive(Clone, Debug, PartialEq)]
pub enum CtSource {
    Nifti(PathBuf),
    /// The slice files of one DICOM series, sorted by path.
    Dicom {
        series_uid: String,
        files: Vec<PathBuf>,
    },
}

/// One CT found in the archive.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Patient identity: PatientID for DICOM (`unknown` when absent), the file stem for NIfTI.
    pub patient: String,
    pub source: CtSource,
    /// A path naming the CT in messages: the NIfTI file or the series' first file's folder.
    pub path: PathBuf,
    /// Slices (DICOM files in the series; NIfTI: 0, not read at discovery).
    pub slices: usize,
    /// Smallest gap between consecutive slice positions along the slice normal (mm; DICOM only).
    pub spacing_mm: Option<f64>,
    pub is_localizer: bool,
    pub is_axial: bool,
}

impl Series {
    /// The series' identifier in reports: the NIfTI file name or the SeriesInstanceUID.
    pub fn name(&self) -> String {
        match &self.source {
            CtSource::Nifti(path) => path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            CtSource::Dicom { series_uid, .. } => series_uid.clone(),
        }
    }

    /// Reads the volume.
    ///
    /// # Errors
    /// [`VolumeError`] naming the file.
    pub fn read(&self) -> Result<crate::ct::Volume, VolumeError> {
        match &self.source {
            CtSource::Nifti(path) => crate::io::volume::nifti::read_nifti(path),
            CtSource::Dicom { files, .. } => {
                crate::io::volume::dicom::read_dicom_files(&self.path, files)
            }
        }
    }

    /// The files the CT is read from.
    pub fn files(&self) -> Vec<&Path> {
        match &self.source {
            CtSource::Nifti(path) => vec![path.as_path()],
            CtSource::Dicom { files, .. } => files.iter().map(PathBuf::as_path).collect(),
        }
    }
}

/// What [`discover`] found.
#[derive(Clone, Debug, Default)]
pub struct Discovery {
    pub series: Vec<Series>,
    /// Files that are neither NIfTI nor DICOM (not read).
    pub ignored_files: usize,
}

/// Why discovery failed.
#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
}

fn is_nifti(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    name.ends_with(".nii") || name.ends_with(".nii.gz")
}

/// The file stem of a NIfTI file (`a.nii.gz` → `a`).
pub fn nifti_stem(path: &Path) -> String {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let lower = name.to_ascii_lowercase();
    for suffix in [".nii.gz", ".nii"] {
        if lower.ends_with(suffix) {
            return name[..name.len() - suffix.len()].to_owned();
        }
    }
    name
}

fn has_dicom_preamble(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 132];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|()| &head[128..] == b"DICM")
}

/// The header fields of one DICOM file that discovery and selection use.
#[derive(Clone, Debug)]
struct Header {
    path: PathBuf,
    series_uid: String,
    patient: String,
    is_localizer: bool,
    normal: Option<DVec3>,
    position: Option<DVec3>,
}

fn read_header(path: &Path) -> Option<Header> {
    let object = dicom_object::OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .open_file(path)
        .ok()?;
    let text = |tag| {
        object.element(tag).ok().and_then(|e| {
            e.to_str()
                .ok()
                .map(|s| s.trim_end_matches('\0').trim().to_owned())
        })
    };
    let floats = |tag| {
        object
            .element(tag)
            .ok()
            .and_then(|e| e.to_multi_float64().ok())
    };
    let series_uid = text(tags::SERIES_INSTANCE_UID)?;
    let patient = text(tags::PATIENT_ID)
        .filter(|p| !p.is_empty())
        .unwrap_or_else(|| "unknown".to_owned());
    let is_localizer =
        text(tags::IMAGE_TYPE).is_some_and(|t| t.to_ascii_uppercase().contains("LOCALIZER"));
    let normal = floats(tags::IMAGE_ORIENTATION_PATIENT)
        .filter(|o| o.len() == 6)
        .map(|o| DVec3::new(o[0], o[1], o[2]).cross(DVec3::new(o[3], o[4], o[5])))
        .filter(|n| n.length() > 0.5)
        .map(DVec3::normalize);
    let position = floats(tags::IMAGE_POSITION_PATIENT)
        .filter(|p| p.len() == 3)
        .map(|p| DVec3::from_slice(&p));
    Some(Header {
        path: path.to_path_buf(),
        series_uid,
        patient,
        is_localizer,
        normal,
        position,
    })
}

fn walk(dir: &Path, files: &mut Vec<PathBuf>) -> Result<(), ArchiveError> {
    let io = |cause| ArchiveError::Io {
        path: dir.to_path_buf(),
        cause,
    };
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .map_err(io)?
        .collect::<Result<_, _>>()
        .map_err(io)?;
    entries.sort_by_key(|e| e.file_name());
    for entry in entries {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') || name.eq_ignore_ascii_case("DICOMDIR") {
            continue;
        }
        let path = entry.path();
        if path.is_dir() {
            walk(&path, files)?;
        } else if path.is_file() {
            files.push(path);
        }
    }
    Ok(())
}

/// Finds every CT under `dir` (see the module docs), NIfTI files first then DICOM series, each in
/// path order.
///
/// # Errors
/// [`ArchiveError::Io`] when a folder cannot be listed.
pub fn discover(dir: &Path) -> Result<Discovery, ArchiveError> {
    use rayon::prelude::*;
    let mut files = Vec::new();
    walk(dir, &mut files)?;
    let mut discovery = Discovery::default();
    let mut candidates = Vec::new();
    for path in files {
        if is_nifti(&path) {
            discovery.series.push(Series {
                patient: nifti_stem(&path),
                source: CtSource::Nifti(path.clone()),
                path,
                slices: 0,
                spacing_mm: None,
                is_localizer: false,
                is_axial: true,
            });
        } else {
            candidates.push(path);
        }
    }
    let headers: Vec<Option<Header>> = candidates
        .par_iter()
        .map(|p| has_dicom_preamble(p).then(|| read_header(p)).flatten())
        .collect();
    let mut groups: BTreeMap<String, Vec<Header>> = BTreeMap::new();
    for header in headers {
        match header {
            Some(h) => groups.entry(h.series_uid.clone()).or_default().push(h),
            None => discovery.ignored_files += 1,
        }
    }
    let mut dicom: Vec<Series> = groups.into_values().map(series_of).collect();
    dicom.sort_by(|a, b| a.path.cmp(&b.path).then_with(|| a.name().cmp(&b.name())));
    discovery.series.extend(dicom);
    Ok(discovery)
}

fn series_of(mut headers: Vec<Header>) -> Series {
    headers.sort_by(|a, b| a.path.cmp(&b.path));
    let first = &headers[0];
    let normal = first.normal;
    let is_axial = normal.is_some_and(|n| n.z.abs() >= AXIAL_COS);
    let spacing_mm = normal.and_then(|n| {
        let mut along: Vec<f64> = headers
            .iter()
            .filter_map(|h| h.position.map(|p| p.dot(n)))
            .collect();
        along.sort_by(f64::total_cmp);
        along
            .windows(2)
            .map(|w| w[1] - w[0])
            .filter(|&g| g > 1e-6)
            .min_by(f64::total_cmp)
    });
    Series {
        patient: first.patient.clone(),
        path: first
            .path
            .parent()
            .map_or_else(|| first.path.clone(), Path::to_path_buf),
        slices: headers.len(),
        spacing_mm,
        is_localizer: headers.iter().any(|h| h.is_localizer) || headers.len() < MIN_SLICES,
        is_axial,
        source: CtSource::Dicom {
            series_uid: first.series_uid.clone(),
            files: headers.iter().map(|h| h.path.clone()).collect(),
        },
    }
}

/// The decision of [`select`] for one series.
#[derive(Clone, Debug, PartialEq)]
pub enum Choice {
    Chosen,
    /// Not used, with the reason (one line).
    Skipped(String),
}

/// Picks one series per patient (the rule of the module docs); `choices[i]` belongs to
/// `series[i]`.
pub fn select(series: &[Series]) -> Vec<Choice> {
    let mut by_patient: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, s) in series.iter().enumerate() {
        by_patient.entry(&s.patient).or_default().push(i);
    }
    let mut choices = vec![Choice::Chosen; series.len()];
    for indices in by_patient.values() {
        let mut usable = Vec::new();
        for &i in indices {
            if series[i].is_localizer {
                choices[i] = Choice::Skipped(format!(
                    "localizer ({} slice(s) or ImageType LOCALIZER)",
                    series[i].slices
                ));
            } else {
                usable.push(i);
            }
        }
        let best = usable.iter().copied().min_by(|&a, &b| {
            let (sa, sb) = (&series[a], &series[b]);
            sb.is_axial
                .cmp(&sa.is_axial)
                .then(sb.slices.cmp(&sa.slices))
                .then(
                    sa.spacing_mm
                        .unwrap_or(f64::INFINITY)
                        .total_cmp(&sb.spacing_mm.unwrap_or(f64::INFINITY)),
                )
                .then_with(|| sa.name().cmp(&sb.name()))
        });
        if let Some(best) = best {
            for &i in &usable {
                if i != best {
                    choices[i] = Choice::Skipped(format!(
                        "patient {}: series {} chosen (axial first, then most slices, then \
                         thinnest spacing)",
                        series[i].patient,
                        series[best].name()
                    ));
                }
            }
        }
    }
    choices
}

/// A file-name-safe id: ASCII letters, digits, `-`, `_` and `.` kept, anything else `_`.
pub fn safe_id(text: &str) -> String {
    let id: String = text
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    let id = id.trim_start_matches('.').to_owned();
    if id.is_empty() {
        "ct".to_owned()
    } else {
        id
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dicom(patient: &str, uid: &str, slices: usize, spacing: f64, axial: bool) -> Series {
        Series {
            patient: patient.into(),
            source: CtSource::Dicom {
                series_uid: uid.into(),
                files: Vec::new(),
            },
            path: PathBuf::from(uid),
            slices,
            spacing_mm: Some(spacing),
            is_localizer: slices < MIN_SLICES,
            is_axial: axial,
        }
    }

    #[test]
    fn one_series_per_patient_by_the_documented_rule() {
        let series = vec![
            dicom("A", "1.1", 3, 1.0, true),     // localizer
            dicom("A", "1.2", 200, 1.0, true),   // fewer slices than 1.3
            dicom("A", "1.3", 300, 2.0, true),   // chosen: most slices
            dicom("A", "1.4", 400, 0.5, false),  // more slices but not axial
            dicom("B", "2.1", 300, 1.0, true),   // thicker than 2.2
            dicom("B", "2.2", 300, 0.625, true), // chosen: thinnest at equal slices
            dicom("C", "3.1", 2, 1.0, true),     // only a localizer: nothing chosen
        ];
        let choices = select(&series);
        let chosen: Vec<&str> = series
            .iter()
            .zip(&choices)
            .filter(|(_, c)| **c == Choice::Chosen)
            .map(|(s, _)| s.patient.as_str())
            .collect();
        assert_eq!(chosen, ["A", "B"]);
        assert_eq!(choices[2], Choice::Chosen);
        assert_eq!(choices[5], Choice::Chosen);
        for i in [0, 6] {
            assert!(matches!(&choices[i], Choice::Skipped(r) if r.starts_with("localizer")));
        }
        for i in [1, 3] {
            assert!(matches!(&choices[i], Choice::Skipped(r) if r.contains("series 1.3 chosen")));
        }
        assert!(matches!(&choices[4], Choice::Skipped(r) if r.contains("series 2.2 chosen")));
    }

    #[test]
    fn ids_are_file_name_safe() {
        assert_eq!(safe_id("PAT 01/ä"), "PAT_01__");
        assert_eq!(safe_id("..x"), "x");
        assert_eq!(safe_id(""), "ct");
        assert_eq!(nifti_stem(Path::new("/a/b.c.NII.gz")), "b.c");
    }
}
