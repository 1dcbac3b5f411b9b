//! Registration of the dataset's CT pairs, skull scans and head scans for model building (§3),
//! with the pairs' FSTT radii (§4.2). Results are cached in the work folder (`pairs/<id>.json`): a re-run of a
//! killed build does not register a pair twice.

use super::{BuildEvent, BuildOptions, Template, TrainingError};
use crate::fit::CancelFlag;
use crate::fstt::{estimate_radii, FsttOptions};
use crate::io::dataset::{PairEntry, ScanEntry};
use crate::io::{read_mesh, write_text_atomic, IoError, IoErrorKind};
use crate::mesh::TriMesh;
use crate::procrustes::Similarity;
use crate::registration::{
    register, InitialAlignment, NonrigidOptions, RegisterOptions, Registration, RegistrationError,
};
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A pair in template topology and the template frame (the skull's inverse rigid alignment).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegisteredPair {
    pub id: String,
    pub subject: String,
    pub skull: Vec<DVec3>,
    pub skin: Vec<DVec3>,
    /// `#V_skull` FSTT radii (`NaN` off the outer region; JSON `null`).
    #[serde(with = "nan_as_null")]
    pub radii: Vec<f64>,
    /// `scan_from_template` of the skull registration.
    pub scan_from_template: Similarity,
    /// Symmetric RMS distances of the skull and skin registrations (mm).
    pub skull_rms: f64,
    pub skin_rms: f64,
}

/// A skull scan in template topology and the template frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegisteredSkull {
    pub id: String,
    pub skull: Vec<DVec3>,
    pub rms: f64,
}

/// A head scan in template topology and the template frame, at the template's size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegisteredHead {
    pub id: String,
    pub skin: Vec<DVec3>,
    /// `#V`: the vertex ended within [`SEEN_DISTANCE_MM`] of the scan (a face scan leaves the
    /// back of the head to the registration's smooth deformation).
    pub is_seen: Vec<bool>,
    /// Symmetric RMS distance of the registration, in template units.
    pub rms: f64,
}

mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(values: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(values.iter().map(|v| v.is_finite().then_some(*v)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let values: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(values.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
    }
}

/// `Err(Cancelled)` once `cancel` is set ([`BuildOptions::cancel`]).
pub(crate) fn check_cancel(cancel: Option<&CancelFlag>) -> Result<(), TrainingError> {
    match cancel {
        Some(flag) if flag.is_cancelled() => Err(TrainingError::Cancelled),
        _ => Ok(()),
    }
}

/// Registration options of a build: defaults, or fewer iterations when `is_fast`; the build's
/// cancel flag.
pub(crate) fn register_options(initial: InitialAlignment, build: &BuildOptions) -> RegisterOptions {
    let is_fast = build.is_fast;
    let mut options = RegisterOptions {
        initial,
        cancel: build.cancel.clone(),
        ..RegisterOptions::default()
    };
    if is_fast {
        options.icp.iterations = 15;
        if let Some(nonrigid) = options.nonrigid.as_mut() {
            quicken(nonrigid);
        }
    }
    options
}

/// The `--quick` nonrigid schedule: `k = 10, 1, 0.2`, then any softer steps of `nonrigid`, two
/// iterations each.
pub(crate) fn quicken(nonrigid: &mut NonrigidOptions) {
    let softer: Vec<f64> = nonrigid
        .stiffness
        .iter()
        .copied()
        .filter(|&k| k < 0.2)
        .collect();
    nonrigid.stiffness = [10.0, 1.0, 0.2].into_iter().chain(softer).collect();
    nonrigid.iterations_per_step = 2;
}

fn fit(
    id: &str,
    template: &TriMesh,
    scan: &TriMesh,
    is_excluded: Option<&[bool]>,
    options: &RegisterOptions,
) -> Result<Registration, TrainingError> {
    register(template, scan, is_excluded, None, options, &mut |_| {}).map_err(|source| match source
    {
        RegistrationError::Cancelled => TrainingError::Cancelled,
        source => TrainingError::Registration {
            id: id.to_owned(),
            source,
        },
    })
}

fn symmetric_rms(r: &Registration) -> f64 {
    let d = r.distances;
    (0.5 * (d.target_to_registered_rms.powi(2) + d.registered_to_target_rms.powi(2))).sqrt()
}

/// Cache file of an item; its content is only trusted when `key` matches.
#[derive(Serialize, Deserialize)]
struct Cached<T> {
    key: String,
    value: T,
}

fn cache_path(work_dir: &Path, kind: &str, id: &str) -> PathBuf {
    work_dir.join(kind).join(format!("{id}.json"))
}

/// Reads a cached item whose key matches.
fn read_cached<T: for<'de> Deserialize<'de>>(path: &Path, key: &str) -> Option<T> {
    let text = std::fs::read_to_string(path).ok()?;
    let cached: Cached<T> = serde_json::from_str(&text).ok()?;
    (cached.key == key).then_some(cached.value)
}

fn write_cached<T: Serialize>(path: &Path, key: &str, value: T) -> Result<(), IoError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| IoError::new(dir.display().to_string(), IoErrorKind::Os(e)))?;
    }
    let text = serde_json::to_string(&Cached {
        key: key.to_owned(),
        value,
    })
    .map_err(|e| {
        IoError::new(
            path.display().to_string(),
            IoErrorKind::Malformed(e.to_string()),
        )
    })?;
    write_text_atomic(path, &text)
}

/// The cache key of an input: its files' sizes and modification times and the options.
fn input_key(template: &Template, files: &[&Path], is_fast: bool) -> String {
    let mut key = format!(
        "v1 fast={is_fast} template={}+{}",
        template.skull.vertex_count(),
        template.skin.vertex_count()
    );
    for f in files {
        key.push(' ');
        key.push_str(&file_stamp(f));
    }
    key
}

/// `path:size:modification time (ns)` of a file (`0` for what cannot be read): the part of a
/// cache key that changes when an input file does.
pub fn file_stamp(path: &Path) -> String {
    let meta = std::fs::metadata(path).ok();
    let len = meta.as_ref().map_or(0, |m| m.len());
    let modified = meta
        .and_then(|m| m.modified().ok())
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    format!("{}:{len}:{modified}", path.display())
}

/// Registers one pair: skull (landmarks when given), skin (the skin landmarks, or the skull's
/// alignment), both mapped into the template frame by the skull's inverse rigid part; radii on
/// the template's `skull_outer`, undefined where the registered skull is > 2 mm from the pair's
/// own skull.
fn register_pair(
    template: &Template,
    entry: &PairEntry,
    is_outer: &[bool],
    skin_excluded: &[bool],
    options: &BuildOptions,
) -> Result<RegisteredPair, TrainingError> {
    let skull_scan = read_mesh(&entry.skull)?;
    let skin_scan = read_mesh(&entry.skin)?;
    let initial = InitialAlignment::from_landmark_file(
        template.skull_landmarks.as_deref(),
        entry.skull_landmarks.as_deref(),
    )?;
    let skull = fit(
        &format!("{} skull", entry.id),
        &template.skull,
        &skull_scan,
        None,
        &register_options(initial, options),
    )?;
    let skin_initial = match InitialAlignment::from_landmark_file(
        template.skin_landmarks.as_deref(),
        entry.skin_landmarks.as_deref(),
    )? {
        InitialAlignment::Automatic => InitialAlignment::Given(skull.target_from_template),
        landmarks => landmarks,
    };
    let skin = fit(
        &format!("{} skin", entry.id),
        &template.skin,
        &skin_scan,
        Some(skin_excluded),
        &register_options(skin_initial, options),
    )?;
    // Radii in the scan frame (mm), where the pair's own surfaces are.
    let radii = estimate_radii(
        &skull.mesh,
        &skin_scan,
        Some(&skull_scan),
        Some(is_outer),
        &FsttOptions::default(),
    )
    .map_err(|source| TrainingError::Fstt {
        id: entry.id.clone(),
        source,
    })?;
    let template_from_scan = skull.target_from_template.rigid_part().inverse();
    Ok(RegisteredPair {
        id: entry.id.clone(),
        subject: entry.subject.clone(),
        skull: map_positions(&skull.mesh, &template_from_scan),
        skin: map_positions(&skin.mesh, &template_from_scan),
        radii: radii.radii,
        scan_from_template: skull.target_from_template,
        skull_rms: symmetric_rms(&skull),
        skin_rms: symmetric_rms(&skin),
    })
}

/// Registers every pair (in parallel), reading finished ones from the work folder.
///
/// # Errors
/// The first pair that fails, by id.
pub fn register_pairs(
    template: &Template,
    entries: &[&PairEntry],
    options: &BuildOptions,
    progress: &(dyn Fn(BuildEvent) + Sync),
) -> Result<Vec<RegisteredPair>, TrainingError> {
    progress(BuildEvent::Stage {
        name: "registering pairs",
        total: entries.len(),
    });
    let is_outer = template.flags(&["skull_outer"], template.skull.vertex_count());
    // Hair and ears are where CT skins and the template disagree most (DESIGN.md masks).
    let skin_excluded = template.flags(&["skin_hair", "skin_ears"], template.skin.vertex_count());
    entries
        .par_iter()
        .map(|entry| {
            check_cancel(options.cancel.as_ref())?;
            let mut files = vec![entry.skull.as_path(), entry.skin.as_path()];
            files.extend(entry.skull_landmarks.as_deref());
            files.extend(entry.skin_landmarks.as_deref());
            let key = input_key(template, &files, options.is_fast);
            let path = cache_path(&options.work_dir, "pairs", &entry.id);
            if let Some(pair) = read_cached::<RegisteredPair>(&path, &key) {
                progress(BuildEvent::Item {
                    id: entry.id.clone(),
                    cached: true,
                });
                return Ok(pair);
            }
            let pair = register_pair(template, entry, &is_outer, &skin_excluded, options)?;
            write_cached(&path, &key, &pair)?;
            progress(BuildEvent::Item {
                id: entry.id.clone(),
                cached: false,
            });
            Ok(pair)
        })
        .collect()
}

/// Registers skull scans for the skull PCA (template frame by the inverse rigid alignment).
///
/// # Errors
/// The first scan that fails, by id.
pub fn register_skull_scans(
    template: &Template,
    entries: &[&ScanEntry],
    options: &BuildOptions,
    progress: &(dyn Fn(BuildEvent) + Sync),
) -> Result<Vec<RegisteredSkull>, TrainingError> {
    let kind = ScanKind {
        stage: "registering skull scans",
        cache: "skulls",
        mesh: &template.skull,
        landmarks: template.skull_landmarks.as_deref(),
        excluded: None,
    };
    register_scans(template, &kind, entries, options, progress, |id, r| {
        let template_from_scan = r.target_from_template.rigid_part().inverse();
        RegisteredSkull {
            id: id.to_owned(),
            skull: map_positions(&r.mesh, &template_from_scan),
            rms: symmetric_rms(r),
        }
    })
}

/// Registers head (face or head surface) scans for the head PCA (§3: the paper's head model is
/// CT skins and surface scans). A head scan comes in any units and its own pose, so it is mapped
/// into the template frame by the inverse of the whole similarity: it keeps its shape and takes
/// the template's size ([`place_heads`] then gives it the pairs' size). Hair and ears are
/// excluded from the correspondences, as for the pairs' skins.
///
/// # Errors
/// The first scan that fails, by id.
pub fn register_head_scans(
    template: &Template,
    entries: &[&ScanEntry],
    options: &BuildOptions,
    progress: &(dyn Fn(BuildEvent) + Sync),
) -> Result<Vec<RegisteredHead>, TrainingError> {
    let excluded = template.flags(&["skin_hair", "skin_ears"], template.skin.vertex_count());
    let kind = ScanKind {
        stage: "registering head scans",
        cache: "heads",
        mesh: &template.skin,
        landmarks: template.skin_landmarks.as_deref(),
        excluded: Some(&excluded),
    };
    register_scans(template, &kind, entries, options, progress, |id, r| {
        let template_from_scan = r.target_from_template.inverse();
        RegisteredHead {
            id: id.to_owned(),
            skin: map_positions(&r.mesh, &template_from_scan),
            is_seen: (r.vertex_distances.iter())
                .map(|&d| d <= SEEN_DISTANCE_MM)
                .collect(),
            rms: symmetric_rms(r) / r.target_from_template.scale,
        }
    })
}

/// A registered head vertex this close to its scan (template frame) was seen by the scan.
pub const SEEN_DISTANCE_MM: f64 = 2.0;

/// The registered heads placed onto the mean of the pairs' skins by the similarity fitted on
/// their seen vertices outside `is_excluded` (hair, ears): a head scan's units and size are
/// unknown, so it contributes its shape at the pairs' mean size and pose (a deviation from §3,
/// whose surface scans are in mm; decisions D22).
///
/// # Errors
/// [`TrainingError::Data`] naming a head with fewer than three usable seen vertices.
pub fn place_heads(
    heads: &[RegisteredHead],
    pair_skins: &[&[DVec3]],
    is_excluded: &[bool],
) -> Result<Vec<Vec<DVec3>>, TrainingError> {
    let Some(first) = pair_skins.first() else {
        return Ok(Vec::new());
    };
    let mut mean = vec![DVec3::ZERO; first.len()];
    for skin in pair_skins {
        for (m, &p) in mean.iter_mut().zip(skin.iter()) {
            *m += p / pair_skins.len() as f64;
        }
    }
    heads
        .iter()
        .map(|head| {
            let weights: Vec<f64> = (head.is_seen.iter().zip(is_excluded))
                .map(|(&seen, &excluded)| f64::from(u8::from(seen && !excluded)))
                .collect();
            let placement = crate::procrustes::fit_similarity(&head.skin, &mean, Some(&weights))
                .map_err(|e| {
                    TrainingError::Data(format!("head scan {}: cannot be placed: {e}", head.id))
                })?;
            Ok(head.skin.iter().map(|&p| placement.apply(p)).collect())
        })
        .collect()
}

/// What [`register_scans`] registers a kind of scan to.
struct ScanKind<'a> {
    stage: &'static str,
    /// Sub-folder of the work folder holding the cached results.
    cache: &'static str,
    mesh: &'a TriMesh,
    landmarks: Option<&'a [crate::io::landmarks::Landmark]>,
    excluded: Option<&'a [bool]>,
}

/// Registers `entries` to `kind.mesh` (a mesh of `template`) in parallel (landmark-initialised when both sides
/// have landmarks), each result made by `finish(id, registration)`; finished ones are read from
/// the work folder.
fn register_scans<T>(
    template: &Template,
    kind: &ScanKind<'_>,
    entries: &[&ScanEntry],
    options: &BuildOptions,
    progress: &(dyn Fn(BuildEvent) + Sync),
    finish: impl Fn(&str, &Registration) -> T + Sync,
) -> Result<Vec<T>, TrainingError>
where
    T: Serialize + for<'de> Deserialize<'de> + Send,
{
    if entries.is_empty() {
        return Ok(Vec::new());
    }
    progress(BuildEvent::Stage {
        name: kind.stage,
        total: entries.len(),
    });
    entries
        .par_iter()
        .map(|entry| {
            check_cancel(options.cancel.as_ref())?;
            let mut files = vec![entry.mesh.as_path()];
            files.extend(entry.landmarks.as_deref());
            let key = input_key(template, &files, options.is_fast);
            let path = cache_path(&options.work_dir, kind.cache, &entry.id);
            if let Some(done) = read_cached::<T>(&path, &key) {
                progress(BuildEvent::Item {
                    id: entry.id.clone(),
                    cached: true,
                });
                return Ok(done);
            }
            let scan = read_mesh(&entry.mesh)?;
            let initial =
                InitialAlignment::from_landmark_file(kind.landmarks, entry.landmarks.as_deref())?;
            let r = fit(
                &entry.id,
                kind.mesh,
                &scan,
                kind.excluded,
                &register_options(initial, options),
            )?;
            let done = finish(&entry.id, &r);
            write_cached(&path, &key, &done)?;
            progress(BuildEvent::Item {
                id: entry.id.clone(),
                cached: false,
            });
            Ok(done)
        })
        .collect()
}

fn map_positions(mesh: &TriMesh, transform: &Similarity) -> Vec<DVec3> {
    mesh.positions.iter().map(|&p| transform.apply(p)).collect()
}
