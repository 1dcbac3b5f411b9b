//! The dataset folder of DESIGN.md ("Files"): `dataset.json` and the paths it names, as
//! `cranio phantom` writes it and `cranio build` / `cranio evaluate` / `cranio demo` read it.
//!
//! Entry points: [`Dataset::read`] (parses and checks that every named file exists),
//! [`read_mask`], [`read_radii`], [`read_similarity`].
//!
//! Every path is resolved against the dataset folder. `units`, `masks`, every `landmarks` and
//! `id` are optional (ids default to the file stem); an entry may be a bare path string. The
//! phantom's extra keys (`split`, `truth`, `skull_landmarks` / `skin_landmarks`, `has_calvaria`,
//! `subject`) are read when present.

use super::{IoError, IoErrorKind};
use crate::procrustes::Similarity;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The template pair of a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetTemplate {
    pub skull: PathBuf,
    pub skin: PathBuf,
    /// Mask name (`skull_outer`, `skin_eyes`, …) → index file.
    pub masks: BTreeMap<String, PathBuf>,
    pub skull_landmarks: Option<PathBuf>,
    pub skin_landmarks: Option<PathBuf>,
}

/// One scan (a skull or a head): a mesh and optional landmarks.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanEntry {
    pub id: String,
    pub mesh: PathBuf,
    pub landmarks: Option<PathBuf>,
    /// The subject the scan belongs to (phantom datasets), else the id.
    pub subject: String,
}

/// A CT pair: skull and skin in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PairEntry {
    pub id: String,
    pub skull: PathBuf,
    pub skin: PathBuf,
    pub skull_landmarks: Option<PathBuf>,
    pub skin_landmarks: Option<PathBuf>,
    pub subject: String,
    /// `false` where the CT stops below the vertex (the phantom says so; unknown → `true`).
    pub has_calvaria: bool,
}

/// Ground truth of one phantom subject (template topology, template frame).
#[derive(Clone, Debug, PartialEq)]
pub struct TruthEntry {
    pub subject: String,
    pub skull: PathBuf,
    pub skin: PathBuf,
    pub radii: Option<PathBuf>,
    /// `scan_from_truth` of the pair.
    pub pose: Option<PathBuf>,
    pub head_pose: Option<PathBuf>,
    pub skull_pose: Option<PathBuf>,
    /// Ids of this subject's pair, head scan and skull scan.
    pub pair: Option<String>,
    pub head: Option<String>,
    pub skull_scan: Option<String>,
}

/// A parsed `dataset.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub root: PathBuf,
    pub units: String,
    pub template: DatasetTemplate,
    pub skulls: Vec<ScanEntry>,
    pub heads: Vec<ScanEntry>,
    pub pairs: Vec<PairEntry>,
    pub truth: Vec<TruthEntry>,
    /// Subject ids of the train / test split (empty when the dataset has none).
    pub train: Vec<String>,
    pub test: Vec<String>,
}

fn invalid(file: &Path, message: impl Into<String>) -> IoError {
    IoError::new(
        file.display().to_string(),
        IoErrorKind::Malformed(message.into()),
    )
}

/// File stem of a relative path (the default id).
fn stem(path: &str) -> String {
    Path::new(path)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.to_owned())
}

/// How [`Dataset::read_with`] checks the paths a `dataset.json` names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DatasetOptions {
    /// Accept files outside the dataset folder (absolute paths, `..`, symlinks pointing out).
    pub allow_outside_paths: bool,
}

/// Whether `id` is one plain path component: not empty, not `.` or `..`, no path separator
/// (`/` or `\`), no NUL, so that joining it to a folder names an entry of that folder.
fn is_plain_component(id: &str) -> bool {
    let mut components = Path::new(id).components();
    let is_normal = matches!(
        (components.next(), components.next()),
        (Some(std::path::Component::Normal(name)), None) if name == id
    );
    is_normal && !id.contains(['/', '\\', '\0'])
}

struct Reader<'a> {
    file: &'a Path,
    root: &'a Path,
    /// The dataset folder with symlinks resolved; `None` when outside paths are allowed.
    canonical_root: Option<PathBuf>,
}

impl Reader<'_> {
    /// A path field resolved against the root; the file must exist and, unless outside paths
    /// are allowed, lie inside the dataset folder once symlinks are resolved.
    fn path(&self, value: &Value, what: &str) -> Result<PathBuf, IoError> {
        let Some(relative) = value.as_str() else {
            return Err(invalid(
                self.file,
                format!("{what}: expected a path string"),
            ));
        };
        let path = self.root.join(relative);
        if !path.exists() {
            return Err(invalid(
                self.file,
                format!("{what}: {} does not exist", path.display()),
            ));
        }
        if let Some(root) = &self.canonical_root {
            let resolved = path
                .canonicalize()
                .map_err(|e| invalid(self.file, format!("{what}: {}: {e}", path.display())))?;
            if !resolved.starts_with(root) {
                return Err(invalid(
                    self.file,
                    format!(
                        "{what}: {relative:?} resolves to {}, outside the dataset folder {} \
                         (paths must stay inside it unless outside paths are allowed, \
                         --allow-outside-paths)",
                        resolved.display(),
                        root.display()
                    ),
                ));
            }
        }
        Ok(path)
    }

    /// `id` of the entry `what`, checked to be one plain path component (ids name files and
    /// folders in work folders).
    fn checked_id(&self, id: String, what: &str, key: &str) -> Result<String, IoError> {
        if is_plain_component(&id) {
            Ok(id)
        } else {
            Err(invalid(
                self.file,
                format!(
                    "{what}: {key} {id:?} is not a plain name (ids must be one path component: \
                     no '/', '\\', '.', '..' or empty)"
                ),
            ))
        }
    }

    fn optional_path(
        &self,
        object: &Value,
        key: &str,
        what: &str,
    ) -> Result<Option<PathBuf>, IoError> {
        match object.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(v) => self.path(v, &format!("{what}.{key}")).map(Some),
        }
    }

    fn required_path(&self, object: &Value, key: &str, what: &str) -> Result<PathBuf, IoError> {
        match object.get(key) {
            None | Some(Value::Null) => Err(invalid(self.file, format!("{what}: no \"{key}\""))),
            Some(v) => self.path(v, &format!("{what}.{key}")),
        }
    }

    fn string(object: &Value, key: &str) -> Option<String> {
        object.get(key).and_then(Value::as_str).map(str::to_owned)
    }

    fn array<'v>(&self, dataset: &'v Value, key: &str) -> Result<&'v [Value], IoError> {
        match dataset.get(key) {
            None | Some(Value::Null) => Ok(&[]),
            Some(Value::Array(a)) => Ok(a),
            Some(_) => Err(invalid(self.file, format!("\"{key}\" must be an array"))),
        }
    }

    fn scan(&self, entry: &Value, what: &str) -> Result<ScanEntry, IoError> {
        let (mesh, id, landmarks) = match entry {
            Value::String(s) => (self.path(entry, what)?, stem(s), None),
            Value::Object(_) => {
                let mesh = self.required_path(entry, "mesh", what)?;
                let id = Self::string(entry, "id")
                    .unwrap_or_else(|| stem(entry["mesh"].as_str().unwrap_or_default()));
                (mesh, id, self.optional_path(entry, "landmarks", what)?)
            }
            _ => {
                return Err(invalid(
                    self.file,
                    format!("{what}: expected a path or an object"),
                ))
            }
        };
        let id = self.checked_id(id, what, "id")?;
        let subject = Self::string(entry, "subject").unwrap_or_else(|| id.clone());
        let subject = self.checked_id(subject, what, "subject")?;
        Ok(ScanEntry {
            id,
            mesh,
            landmarks,
            subject,
        })
    }

    fn pair(&self, entry: &Value, what: &str) -> Result<PairEntry, IoError> {
        if !entry.is_object() {
            return Err(invalid(self.file, format!("{what}: expected an object")));
        }
        let skull = self.required_path(entry, "skull", what)?;
        let skin = self.required_path(entry, "skin", what)?;
        let id = Self::string(entry, "id").unwrap_or_else(|| {
            let dir = entry["skull"].as_str().unwrap_or_default();
            Path::new(dir)
                .parent()
                .and_then(Path::file_name)
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| stem(dir))
        });
        let id = self.checked_id(id, what, "id")?;
        let subject = Self::string(entry, "subject").unwrap_or_else(|| id.clone());
        Ok(PairEntry {
            subject: self.checked_id(subject, what, "subject")?,
            id,
            skull,
            skin,
            skull_landmarks: self.optional_path(entry, "skull_landmarks", what)?,
            skin_landmarks: self.optional_path(entry, "skin_landmarks", what)?,
            has_calvaria: entry
                .get("has_calvaria")
                .and_then(Value::as_bool)
                .unwrap_or(true),
        })
    }

    fn truth(&self, entry: &Value, what: &str) -> Result<TruthEntry, IoError> {
        let Some(subject) = Self::string(entry, "id") else {
            return Err(invalid(self.file, format!("{what}: no \"id\"")));
        };
        let subject = self.checked_id(subject, what, "id")?;
        Ok(TruthEntry {
            skull: self.required_path(entry, "skull", what)?,
            skin: self.required_path(entry, "skin", what)?,
            radii: self.optional_path(entry, "radii", what)?,
            pose: self.optional_path(entry, "pose", what)?,
            head_pose: self.optional_path(entry, "head_pose", what)?,
            skull_pose: self.optional_path(entry, "skull_pose", what)?,
            pair: Self::string(entry, "pair"),
            head: Self::string(entry, "head"),
            skull_scan: Self::string(entry, "skull_scan"),
            subject,
        })
    }
}

impl Dataset {
    /// Reads `path` (a `dataset.json` or the folder holding one) with the default
    /// [`DatasetOptions`]: every file it names must exist inside the dataset folder.
    ///
    /// # Errors
    /// As [`Dataset::read_with`].
    pub fn read(path: &Path) -> Result<Dataset, IoError> {
        Self::read_with(path, &DatasetOptions::default())
    }

    /// Reads `path` (a `dataset.json` or the folder holding one) and checks that every file it
    /// names exists (and, unless [`DatasetOptions::allow_outside_paths`], lies inside the
    /// dataset folder after resolving symlinks) and that every id is one plain path component.
    ///
    /// # Errors
    /// [`IoError`] naming `dataset.json` and the entry that is wrong (bad JSON, missing field,
    /// missing file, a path outside the folder, an id that is not a plain name, duplicate id).
    pub fn read_with(path: &Path, options: &DatasetOptions) -> Result<Dataset, IoError> {
        let file = if path.is_dir() {
            path.join("dataset.json")
        } else {
            path.to_path_buf()
        };
        let root = file.parent().unwrap_or(Path::new(".")).to_path_buf();
        let text = std::fs::read_to_string(&file)
            .map_err(|e| IoError::new(file.display().to_string(), IoErrorKind::Os(e)))?;
        let json: Value = serde_json::from_str(&text)
            .map_err(|e| invalid(&file, format!("not valid JSON: {e}")))?;
        let canonical_root = if options.allow_outside_paths {
            None
        } else {
            let folder = if root.as_os_str().is_empty() {
                Path::new(".")
            } else {
                root.as_path()
            };
            Some(
                folder
                    .canonicalize()
                    .map_err(|e| IoError::new(file.display().to_string(), IoErrorKind::Os(e)))?,
            )
        };
        let reader = Reader {
            file: &file,
            root: &root,
            canonical_root,
        };
        let template_json = json
            .get("template")
            .ok_or_else(|| invalid(&file, "no \"template\""))?;
        let mut masks = BTreeMap::new();
        if let Some(object) = template_json.get("masks").and_then(Value::as_object) {
            for (name, value) in object {
                masks.insert(
                    name.clone(),
                    reader.path(value, &format!("template.masks.{name}"))?,
                );
            }
        }
        let landmarks = |key: &str| reader.optional_path(template_json, key, "template");
        let template = DatasetTemplate {
            skull: reader.required_path(template_json, "skull", "template")?,
            skin: reader.required_path(template_json, "skin", "template")?,
            masks,
            skull_landmarks: landmarks("skull_landmarks")?.or(landmarks("landmarks")?),
            skin_landmarks: landmarks("skin_landmarks")?,
        };
        let scans = |key: &str| -> Result<Vec<ScanEntry>, IoError> {
            reader
                .array(&json, key)?
                .iter()
                .enumerate()
                .map(|(i, e)| reader.scan(e, &format!("{key}[{i}]")))
                .collect()
        };
        let skulls = scans("skulls")?;
        let heads = scans("heads")?;
        let pairs: Vec<PairEntry> = reader
            .array(&json, "pairs")?
            .iter()
            .enumerate()
            .map(|(i, e)| reader.pair(e, &format!("pairs[{i}]")))
            .collect::<Result<_, _>>()?;
        let truth: Vec<TruthEntry> = reader
            .array(&json, "truth")?
            .iter()
            .enumerate()
            .map(|(i, e)| reader.truth(e, &format!("truth[{i}]")))
            .collect::<Result<_, _>>()?;
        for (key, ids) in [
            ("skulls", skulls.iter().map(|e| &e.id).collect::<Vec<_>>()),
            ("heads", heads.iter().map(|e| &e.id).collect()),
            ("pairs", pairs.iter().map(|e| &e.id).collect()),
        ] {
            let mut seen = std::collections::BTreeSet::new();
            for id in ids {
                if !seen.insert(id) {
                    return Err(invalid(&file, format!("{key}: duplicate id {id:?}")));
                }
            }
        }
        let split = |key: &str| -> Vec<String> {
            json.get("split")
                .and_then(|s| s.get(key))
                .and_then(Value::as_array)
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_str().map(str::to_owned))
                        .collect()
                })
                .unwrap_or_default()
        };
        Ok(Dataset {
            units: json
                .get("units")
                .and_then(Value::as_str)
                .unwrap_or("mm")
                .to_owned(),
            template,
            skulls,
            heads,
            pairs,
            truth,
            train: split("train"),
            test: split("test"),
            root,
        })
    }

    /// The truth entry of a subject.
    pub fn truth_of(&self, subject: &str) -> Option<&TruthEntry> {
        self.truth.iter().find(|t| t.subject == subject)
    }

    /// The pair of a subject.
    pub fn pair_of(&self, subject: &str) -> Option<&PairEntry> {
        self.pairs.iter().find(|p| p.subject == subject)
    }

    /// The head scan of a subject.
    pub fn head_of(&self, subject: &str) -> Option<&ScanEntry> {
        self.heads.iter().find(|p| p.subject == subject)
    }

    /// The skull scan of a subject.
    pub fn skull_of(&self, subject: &str) -> Option<&ScanEntry> {
        self.skulls.iter().find(|p| p.subject == subject)
    }
}

/// Numbers of a text file, one per line; blank lines and `#` comments skipped.
fn read_lines<T: std::str::FromStr>(path: &Path, what: &str) -> Result<Vec<T>, IoError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| IoError::new(path.display().to_string(), IoErrorKind::Os(e)))?;
    let mut values = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let value = line
            .parse()
            .map_err(|_| invalid(path, format!("line {}: {line:?} is not {what}", number + 1)))?;
        values.push(value);
    }
    Ok(values)
}

/// A mask file: template vertex indices, one per line, each `< vertex_count`.
///
/// # Errors
/// [`IoError`] for an unreadable file, a line that is not an index, or an index out of range.
pub fn read_mask(path: &Path, vertex_count: usize) -> Result<Vec<u32>, IoError> {
    let indices: Vec<u32> = read_lines(path, "a vertex index")?;
    if let Some(&bad) = indices.iter().find(|&&i| i as usize >= vertex_count) {
        return Err(invalid(
            path,
            format!("vertex {bad} out of range (the mesh has {vertex_count} vertices)"),
        ));
    }
    Ok(indices)
}

/// Flags (`vertex_count` long) of the vertices a mask file lists.
///
/// # Errors
/// As [`read_mask`].
pub fn read_mask_flags(path: &Path, vertex_count: usize) -> Result<Vec<bool>, IoError> {
    let mut flags = vec![false; vertex_count];
    for i in read_mask(path, vertex_count)? {
        flags[i as usize] = true;
    }
    Ok(flags)
}

/// A radii file: one number per vertex (`nan` where undefined); `expected` checks the count.
///
/// # Errors
/// [`IoError`] for an unreadable file, a line that is not a number, or a wrong count.
pub fn read_radii(path: &Path, expected: Option<usize>) -> Result<Vec<f64>, IoError> {
    let radii: Vec<f64> = read_lines(path, "a number")?;
    if let Some(n) = expected {
        if radii.len() != n {
            return Err(invalid(
                path,
                format!("{} radii for a skull of {n} vertices", radii.len()),
            ));
        }
    }
    Ok(radii)
}

/// A similarity JSON file (DESIGN.md: `scale`, row-major `rotation`, `translation`).
///
/// # Errors
/// [`IoError`] for an unreadable file or bad JSON.
pub fn read_similarity(path: &Path) -> Result<Similarity, IoError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| IoError::new(path.display().to_string(), IoErrorKind::Os(e)))?;
    serde_json::from_str(&text).map_err(|e| invalid(path, format!("not a similarity: {e}")))
}
