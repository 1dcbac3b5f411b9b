//! Mutation fuzzing of cranio's readers on stable Rust (issue #30).
//!
//! Entry points:
//! - [`Target`]: one reader under test (mesh formats, landmark formats, `dataset.json`, the model
//!   file, the authors' folder, NIfTI, DICOM) and [`Target::run`], which feeds it one input;
//! - [`bundle`]: the several files of a folder target (authors' model, DICOM series,
//!   `dataset.json` with its mesh files) packed into one input;
//! - [`mutate`]: structure-aware mutations (byte flips, splices, length fields, header edits, text
//!   tokens, the model file resealed after an edit) and [`seeds`]: small seed inputs written by
//!   cranio's own writers.
//!
//! The runner (`cargo run --release -p cranio-fuzz -- TARGET --minutes N`, `src/main.rs`) loops
//! mutate → run, with a panic, a run over a second or an allocation over 1 GB counted as a
//! crash; the corpus and crash inputs it saves live in
//! `crates/cranio/tests/fixtures/fuzz/<target>/` and `tests/replay.rs` runs them all through
//! the readers.

pub mod alloc;
pub mod bundle;
pub mod mutate;
pub mod seeds;

use cranio::io::landmarks::{parse_landmarks, LandmarkFormat};
use cranio::io::Format;
use std::path::{Path, PathBuf};

/// A reader under test.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    Ply,
    Obj,
    Stl,
    Off,
    OffBinary,
    LandmarksJson,
    LandmarksSlicer,
    LandmarksPp,
    Dataset,
    Model,
    Authors,
    Nifti,
    Dicom,
}

impl Target {
    /// Every target, in the order the runner's `all` goes through them.
    pub const ALL: [Target; 13] = [
        Target::Ply,
        Target::Obj,
        Target::Stl,
        Target::Off,
        Target::OffBinary,
        Target::LandmarksJson,
        Target::LandmarksSlicer,
        Target::LandmarksPp,
        Target::Dataset,
        Target::Model,
        Target::Authors,
        Target::Nifti,
        Target::Dicom,
    ];

    /// The target's name on the command line and its fixture folder.
    pub fn name(self) -> &'static str {
        match self {
            Target::Ply => "ply",
            Target::Obj => "obj",
            Target::Stl => "stl",
            Target::Off => "off",
            Target::OffBinary => "off_binary",
            Target::LandmarksJson => "landmarks_json",
            Target::LandmarksSlicer => "landmarks_slicer",
            Target::LandmarksPp => "landmarks_pp",
            Target::Dataset => "dataset",
            Target::Model => "model",
            Target::Authors => "authors",
            Target::Nifti => "nifti",
            Target::Dicom => "dicom",
        }
    }

    /// The target called `name`.
    pub fn from_name(name: &str) -> Option<Target> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Whether an input is a [`bundle`] of files rather than one file's bytes.
    pub fn is_bundle(self) -> bool {
        matches!(self, Target::Dataset | Target::Authors | Target::Dicom)
    }

    /// The kind of bytes a (bundle member's) file holds, which picks the mutations.
    pub fn kind(self) -> mutate::Kind {
        match self {
            Target::Ply | Target::Obj | Target::Off => mutate::Kind::Text,
            Target::LandmarksJson | Target::LandmarksSlicer | Target::LandmarksPp => {
                mutate::Kind::Text
            }
            Target::Stl | Target::OffBinary => mutate::Kind::Binary,
            Target::Model => mutate::Kind::Model,
            Target::Nifti => mutate::Kind::Nifti,
            Target::Dataset | Target::Authors | Target::Dicom => mutate::Kind::Bundle,
        }
    }

    /// Runs the reader on `input`. Readers that take a path get files written under `scratch`
    /// (a folder this target owns; its previous content is replaced). `Err` is the reader's
    /// one-line error message.
    ///
    /// # Panics
    /// When `scratch` cannot be written (not the reader's fault), or when the reader panics.
    pub fn run(self, input: &[u8], scratch: &Path) -> Result<(), String> {
        let text = |e: &dyn std::fmt::Display| e.to_string();
        match self {
            Target::Ply => mesh(Format::Ply, input, "fuzz.ply"),
            Target::Obj => mesh(Format::Obj, input, "fuzz.obj"),
            Target::Stl => mesh(Format::Stl, input, "fuzz.stl"),
            Target::Off | Target::OffBinary => mesh(Format::Off, input, "fuzz.off"),
            Target::LandmarksJson => landmarks(input, LandmarkFormat::Json),
            Target::LandmarksSlicer => landmarks(input, LandmarkFormat::SlicerMarkups),
            Target::LandmarksPp => landmarks(input, LandmarkFormat::MeshLabPickedPoints),
            Target::Model => cranio::io::model_file::parse(input, "fuzz.cranio")
                .map(drop)
                .map_err(|e| text(&e)),
            Target::Nifti => {
                let path = scratch.join("fuzz.nii.gz");
                std::fs::write(&path, input).expect("scratch folder is writable");
                cranio::io::volume::read_volume(&path)
                    .map(drop)
                    .map_err(|e| text(&e))
            }
            Target::Dataset => {
                let dir = fresh_folder(scratch, "dataset", input);
                cranio::io::dataset::Dataset::read(&dir.join("dataset.json"))
                    .map(drop)
                    .map_err(|e| text(&e))
            }
            Target::Authors => {
                let dir = fresh_folder(scratch, "authors", input);
                cranio::io::authors_model::read_authors_model(&dir)
                    .map(drop)
                    .map_err(|e| text(&e))
            }
            Target::Dicom => {
                let dir = fresh_folder(scratch, "dicom", input);
                cranio::io::volume::dicom::read_dicom_series(&dir)
                    .map(drop)
                    .map_err(|e| text(&e))
            }
        }
    }
}

/// Parses a mesh and, when it reads, writes it back (the writers check what they are given).
fn mesh(format: Format, input: &[u8], name: &str) -> Result<(), String> {
    let mesh = format.parse(input, name).map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    format
        .write(&mut out, &mesh, &cranio::io::WriteOptions::default())
        .map_err(|e| format!("{name}: writing back: {e}"))
}

fn landmarks(input: &[u8], format: LandmarkFormat) -> Result<(), String> {
    parse_landmarks(input, format, "fuzz.landmarks")
        .map(drop)
        .map_err(|e| e.to_string())
}

/// `scratch/<name>` emptied and filled with the files of bundle `input`.
fn fresh_folder(scratch: &Path, name: &str, input: &[u8]) -> PathBuf {
    let dir = scratch.join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("scratch folder is removable");
    }
    std::fs::create_dir_all(&dir).expect("scratch folder is writable");
    for (path, bytes) in bundle::decode(input) {
        // A member whose path runs through another member's file (`a` and `a/b`) is left out.
        let path = dir.join(path);
        let folder = path.parent().expect("member has a folder");
        if std::fs::create_dir_all(folder).is_ok() && !path.is_dir() {
            std::fs::write(path, bytes).expect("scratch folder is writable");
        }
    }
    dir
}

/// The class of an outcome, for keeping one corpus input per class: `ok`, or the error message
/// with the file path removed, digit runs as `#` and text quoted in `"` or `` ` `` (Rust `Debug`
/// escapes included) left out, at most 96 characters.
pub fn signature(outcome: &Result<(), String>, scratch: &Path) -> String {
    let message = match outcome {
        Ok(()) => return "ok".into(),
        Err(message) => message.replace(&scratch.display().to_string(), ""),
    };
    let mut unquoted = String::new();
    let mut open: Option<char> = None;
    let mut chars = message.chars();
    while let Some(c) = chars.next() {
        match (open, c) {
            (Some('"'), '\\') => {
                chars.next();
            }
            (Some(quote), _) if quote == c => {
                open = None;
                unquoted.push(c);
            }
            (Some(_), _) => {}
            (None, '"' | '`') => {
                open = Some(c);
                unquoted.push(c);
            }
            (None, _) => unquoted.push(c),
        }
    }
    // Words holding a digit (numbers, hex digests) become `#`.
    let mut out = String::new();
    for word in unquoted.split_inclusive(|c: char| !c.is_ascii_alphanumeric()) {
        let (body, end) = word.split_at(word.len() - word.chars().last().map_or(0, char::len_utf8));
        let (body, end) = if end.chars().all(|c| c.is_ascii_alphanumeric()) {
            (word, "")
        } else {
            (body, end)
        };
        if body.bytes().any(|b| b.is_ascii_digit()) {
            out.push('#');
        } else {
            out.push_str(body);
        }
        out.push_str(end);
        if out.len() >= 96 {
            break;
        }
    }
    out
}

/// The fixture folder of saved corpus and crash inputs, `crates/cranio/tests/fixtures/fuzz`.
pub fn fixture_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../cranio/tests/fixtures/fuzz")
}
