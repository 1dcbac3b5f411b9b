//! The dataset folder of DESIGN.md ("Files"), written by `cranio phantom`:
//!
//! ```text
//! dataset.json
//! template/{skull,skin}.ply, template/masks/<mask>.txt, template/{skull,skin}.landmarks.json
//! pairs/p<id>/{skull,skin}.ply (+ .landmarks.json)    CT pairs, one frame, 30 % without calvaria
//! heads/h<id>.ply (+ .landmarks.json)                 face scans (front only, any scale)
//! skulls/s<id>.ply (+ .landmarks.json)                surface skull scans
//! truth/<id>/{skull,skin}.ply                         truth in template topology and frame
//! truth/<id>/radii.txt                                true tissue thickness per skull vertex
//! truth/<id>/pose.json, head_pose.json, skull_pose.json   scan_from_truth of p/h/s<id>
//! truth/<id>/subject.json                             the subject's random parameters
//! ct/p<id>.nii.gz                                     with CT: volume in the pair's frame
//! ```
//!
//! Every subject `<id>` has one pair, one head and one skull scan. `dataset.json` also lists a
//! split: `test` holds the last `⌈test_fraction·N⌉` subjects (held out of model building: fit
//! their face scans), `train` the others. With [`Roles`] a training subject has one kind of scan
//! only (a pair, a skull scan or a head scan, as the paper's 39 pairs, 17 more skulls and 39
//! surface scans come from different people) and held-out subjects have all three. Subjects are generated in parallel; each depends only on
//! `(seed, index)`, so the output is byte-identical for a seed whatever the thread count.

use super::ct::{synthesize_ct, CtOptions};
use super::observe::{observe, LandmarkVertices, ObservationOptions, Scan};
use super::population::{Population, PopulationOptions, Subject};
use super::presets::PopulationPreset;
use super::{Landmark, PhantomError, TemplatePair};
use crate::io::volume::nifti::write_nifti;
use crate::io::{
    write_mesh, write_mesh_with, write_text_atomic, IoError, IoErrorKind, Precision, WriteOptions,
};
use crate::procrustes::Similarity;
use crate::rng::Rng;
use rayon::prelude::*;
use serde_json::{json, Value};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// What [`write_dataset`] writes.
#[derive(Clone, Debug)]
pub struct DatasetOptions {
    pub subjects: usize,
    pub seed: u64,
    pub population: PopulationOptions,
    pub observation: ObservationOptions,
    /// The preset `population` and `observation` came from, recorded in `dataset.json`
    /// (`generator.population`) unless it is the default.
    pub preset: PopulationPreset,
    /// Synthetic CT volumes (`ct/`), or none.
    pub ct: Option<CtOptions>,
    /// Fraction of subjects listed as `test` in the split (without `roles`).
    pub test_fraction: f64,
    /// One kind of scan per training subject; `subjects` and `test_fraction` are then ignored.
    pub roles: Option<Roles>,
}

/// How many subjects give each kind of training scan, and how many are held out (in this order
/// of subject ids).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Roles {
    pub pairs: usize,
    pub skull_scans: usize,
    pub head_scans: usize,
    pub held_out: usize,
}

impl Roles {
    /// Every subject.
    pub fn subjects(&self) -> usize {
        self.pairs + self.skull_scans + self.head_scans + self.held_out
    }

    /// The scans subject `index` has: `[pair, head, skull scan]`.
    fn scans_of(&self, index: usize) -> [bool; 3] {
        let is_held_out = index >= self.subjects() - self.held_out;
        let is_pair = index < self.pairs;
        let is_skull = (self.pairs..self.pairs + self.skull_scans).contains(&index);
        let is_head = !is_held_out && !is_pair && !is_skull;
        [
            is_pair || is_held_out,
            is_head || is_held_out,
            is_skull || is_held_out,
        ]
    }
}

impl Default for DatasetOptions {
    fn default() -> Self {
        Self {
            subjects: 40,
            seed: 1,
            population: PopulationOptions::default(),
            observation: ObservationOptions::default(),
            preset: PopulationPreset::Default,
            ct: None,
            test_fraction: 0.5,
            roles: None,
        }
    }
}

impl DatasetOptions {
    /// How many subjects are written.
    pub fn subject_count(&self) -> usize {
        self.roles.map_or(self.subjects, |r| r.subjects())
    }

    /// How many of them are held out (the last ones).
    fn test_count(&self) -> usize {
        let n = self.subject_count();
        match self.roles {
            Some(roles) => roles.held_out,
            None => ((self.test_fraction * n as f64).ceil() as usize).min(n),
        }
    }

    /// The default options with the population and observations of `preset`.
    pub fn with_preset(preset: PopulationPreset) -> Self {
        Self {
            population: preset.population(),
            observation: preset.observation(),
            preset,
            ..Self::default()
        }
    }
}

/// What was written, with the population's spread.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DatasetSummary {
    pub subjects: usize,
    pub seed: u64,
    pub template_skull_vertices: usize,
    pub template_skin_vertices: usize,
    /// Mean and standard deviation over subjects of the truth skull's bounding-box extent, mm.
    pub skull_extent_mean: [f64; 3],
    pub skull_extent_sd: [f64; 3],
    /// Per region: `(name, mean, sd)` over subjects of the regional mean tissue thickness, mm.
    pub thickness_by_region: Vec<(String, f64, f64)>,
    pub pairs_without_calvaria: usize,
}

fn dir_error(path: &Path, e: std::io::Error) -> PhantomError {
    PhantomError::Io(IoError::new(path.display().to_string(), IoErrorKind::Os(e)))
}

/// Creates a folder (the dataset's sub-folders; files themselves go through `io`).
fn create_dir(path: &Path) -> Result<(), PhantomError> {
    std::fs::create_dir_all(path).map_err(|e| dir_error(path, e))
}

fn landmarks_json(landmarks: &[Landmark]) -> String {
    let list: Vec<Value> = landmarks
        .iter()
        .map(|l| json!({"name": l.name, "position": [l.position.x, l.position.y, l.position.z]}))
        .collect();
    let mut text = serde_json::to_string_pretty(&json!({ "landmarks": list })).unwrap_or_default();
    text.push('\n');
    text
}

fn pose_json(pose: &Similarity) -> String {
    let mut text = serde_json::to_string_pretty(pose).unwrap_or_default();
    text.push('\n');
    text
}

fn lines<T: std::fmt::Display>(values: impl IntoIterator<Item = T>) -> String {
    let mut text = String::new();
    for v in values {
        text.push_str(&v.to_string());
        text.push('\n');
    }
    text
}

/// Radii as text: `nan` where undefined, else 6 decimals.
pub fn radii_text(radii: &[f64]) -> String {
    lines(radii.iter().map(|r| {
        if r.is_nan() {
            "nan".to_string()
        } else {
            format!("{r:.6}")
        }
    }))
}

/// Writes the template pair (meshes, masks, landmarks) under `dir/template/`.
pub fn write_template(dir: &Path, template: &TemplatePair) -> Result<Value, PhantomError> {
    create_dir(&dir.join("template/masks"))?;
    write_mesh(&dir.join("template/skull.ply"), &template.skull)?;
    write_mesh(&dir.join("template/skin.ply"), &template.skin)?;
    let mut masks = serde_json::Map::new();
    for (name, indices) in &template.masks {
        let relative = format!("template/masks/{name}.txt");
        write_text_atomic(&dir.join(&relative), &lines(indices))?;
        masks.insert(name.clone(), json!(relative));
    }
    let skull_landmarks = write_landmarks(
        dir,
        "template/skull.landmarks.json",
        &template.skull_landmarks,
    )?;
    let skin_landmarks = write_landmarks(
        dir,
        "template/skin.landmarks.json",
        &template.skin_landmarks,
    )?;
    Ok(json!({
        "skull": "template/skull.ply",
        "skin": "template/skin.ply",
        "masks": masks,
        "skull_landmarks": skull_landmarks,
        "skin_landmarks": skin_landmarks,
    }))
}

/// Writes a landmark file unless there are none (a user template without landmarks: the
/// dataset then says `null` and registration aligns automatically).
fn write_landmarks(
    dir: &Path,
    relative: &str,
    landmarks: &[Landmark],
) -> Result<Option<String>, PhantomError> {
    if landmarks.is_empty() {
        return Ok(None);
    }
    write_text_atomic(&dir.join(relative), &landmarks_json(landmarks))?;
    Ok(Some(relative.to_owned()))
}

/// The dataset entries and statistics of one written subject.
struct Written {
    /// The subject's pair, head, skull-scan and truth entries (none for a scan it lacks).
    entries: [Option<Value>; 4],
    extent: glam::DVec3,
    regional: Vec<f64>,
    has_calvaria_cut: bool,
}

/// Writes a scan (PLY with f32 coordinates, as scanners do) and its landmarks (if any).
fn write_scan(dir: &Path, mesh_path: &str, scan: &Scan) -> Result<Option<String>, PhantomError> {
    let single = WriteOptions {
        precision: Precision::F32,
        ..WriteOptions::default()
    };
    write_mesh_with(&dir.join(mesh_path), &scan.mesh, &single)?;
    write_landmarks(
        dir,
        &mesh_path.replace(".ply", ".landmarks.json"),
        &scan.landmarks,
    )
}

/// Regions for the spread report: name and template-frame point (built-in frame); each region is
/// the `skull_outer` vertices within 12 mm of the outer vertex nearest to the point.
const REGIONS: [(&str, [f64; 3]); 6] = [
    ("forehead", [0.0, 40.0, 80.0]),
    ("nasion", [0.0, -13.0, 88.0]),
    ("cheek_left", [50.0, -70.0, 62.0]),
    ("cheek_right", [-50.0, -70.0, 62.0]),
    ("chin", [0.0, -124.0, 94.0]),
    ("vault", [0.0, 90.0, -12.0]),
];

fn region_vertices(template: &TemplatePair) -> Vec<Vec<usize>> {
    let outer: Vec<usize> = template
        .masks
        .get("skull_outer")
        .map(|m| m.iter().map(|&v| v as usize).collect())
        .unwrap_or_default();
    let p = &template.skull.positions;
    REGIONS
        .iter()
        .map(|(_, c)| {
            let c = glam::DVec3::from_array(*c);
            let Some(&seed) = outer
                .iter()
                .min_by(|&&a, &&b| p[a].distance(c).total_cmp(&p[b].distance(c)))
            else {
                return Vec::new();
            };
            outer
                .iter()
                .copied()
                .filter(|&v| p[v].distance(p[seed]) < 12.0)
                .collect()
        })
        .collect()
}

/// Writes the whole dataset folder; `progress(k)` is called with the number of subjects done.
///
/// # Errors
/// [`PhantomError::Io`] naming the file that could not be written.
pub fn write_dataset(
    dir: &Path,
    template: &TemplatePair,
    options: &DatasetOptions,
    progress: impl Fn(usize) + Sync,
) -> Result<DatasetSummary, PhantomError> {
    for sub in ["pairs", "heads", "skulls", "truth"] {
        create_dir(&dir.join(sub))?;
    }
    if options.ct.is_some() {
        create_dir(&dir.join("ct"))?;
    }
    let template_entry = write_template(dir, template)?;
    let population = Population::new(template, &options.population);
    let landmarks = LandmarkVertices::new(template);
    let regions = region_vertices(template);
    let subjects = options.subject_count();
    let width = subjects.to_string().len().max(3);
    let done = AtomicUsize::new(0);
    let written: Vec<Written> = (0..subjects)
        .into_par_iter()
        .map(|index| {
            let id = format!("{:0width$}", index + 1);
            let subject = population.subject(options.seed, index);
            let result = write_subject(dir, &id, &subject, &landmarks, &regions, options, index);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            result
        })
        .collect::<Result<_, _>>()?;

    let column = |k: usize| -> Vec<Value> {
        written
            .iter()
            .filter_map(|w| w.entries[k].clone())
            .collect()
    };
    let ids: Vec<String> = (0..subjects)
        .map(|i| format!("{:0width$}", i + 1))
        .collect();
    let (train, test) = ids.split_at(subjects - options.test_count());
    let mut generator =
        json!({"name": "cranio phantom", "seed": options.seed, "subjects": subjects});
    if options.preset != PopulationPreset::Default {
        generator["population"] = json!(options.preset.name());
    }
    if let Some(roles) = options.roles {
        generator["roles"] = json!(roles);
    }
    let dataset = json!({
        "units": "mm",
        "generator": generator,
        "template": template_entry,
        "pairs": column(0),
        "heads": column(1),
        "skulls": column(2),
        "truth": column(3),
        "split": {"train": train, "test": test},
    });
    let mut text = serde_json::to_string_pretty(&dataset).unwrap_or_default();
    text.push('\n');
    write_text_atomic(&dir.join("dataset.json"), &text)?;
    Ok(summary(template, options, &written))
}

fn write_subject(
    dir: &Path,
    id: &str,
    subject: &Subject,
    landmarks: &LandmarkVertices,
    regions: &[Vec<usize>],
    options: &DatasetOptions,
    index: usize,
) -> Result<Written, PhantomError> {
    let seen = observe(
        subject,
        landmarks,
        &options.observation,
        options.seed,
        index,
    );
    let truth = format!("truth/{id}");
    create_dir(&dir.join(&truth))?;
    write_mesh(&dir.join(format!("{truth}/skull.ply")), &subject.skull)?;
    write_mesh(&dir.join(format!("{truth}/skin.ply")), &subject.skin)?;
    write_text_atomic(
        &dir.join(format!("{truth}/radii.txt")),
        &radii_text(&subject.radii),
    )?;
    write_text_atomic(
        &dir.join(format!("{truth}/pose.json")),
        &pose_json(&seen.pair_skull.scan_from_truth),
    )?;
    write_text_atomic(
        &dir.join(format!("{truth}/head_pose.json")),
        &pose_json(&seen.head.scan_from_truth),
    )?;
    write_text_atomic(
        &dir.join(format!("{truth}/skull_pose.json")),
        &pose_json(&seen.skull.scan_from_truth),
    )?;
    let p = &subject.parameters;
    let parameters = json!({
        "index": p.index,
        "seed": options.seed,
        "scale": [p.scale.x, p.scale.y, p.scale.z],
        "mandible_degrees": p.mandible_degrees,
        "weight_factor": p.weight_factor,
        "has_calvaria_cut": seen.has_calvaria_cut,
        "head_scale": seen.head.scan_from_truth.scale,
    });
    write_text_atomic(
        &dir.join(format!("{truth}/subject.json")),
        &(serde_json::to_string_pretty(&parameters).unwrap_or_default() + "\n"),
    )?;

    let [has_pair, has_head, has_skull] = options
        .roles
        .map_or([true; 3], |roles| roles.scans_of(index));
    let pair = if has_pair {
        Some(write_pair(dir, id, subject, &seen, options, index)?)
    } else {
        None
    };
    let head = format!("heads/h{id}.ply");
    let head = if has_head {
        let landmarks = write_scan(dir, &head, &seen.head)?;
        Some(json!({"id": format!("h{id}"), "subject": id, "mesh": head, "landmarks": landmarks}))
    } else {
        None
    };
    let skull = format!("skulls/s{id}.ply");
    let skull = if has_skull {
        let landmarks = write_scan(dir, &skull, &seen.skull)?;
        Some(json!({"id": format!("s{id}"), "subject": id, "mesh": skull, "landmarks": landmarks}))
    } else {
        None
    };
    let truth_entry = json!({
        "id": id, "pair": format!("p{id}"), "head": format!("h{id}"), "skull_scan": format!("s{id}"),
        "skull": format!("{truth}/skull.ply"), "skin": format!("{truth}/skin.ply"),
        "radii": format!("{truth}/radii.txt"), "pose": format!("{truth}/pose.json"),
        "head_pose": format!("{truth}/head_pose.json"), "skull_pose": format!("{truth}/skull_pose.json"),
        "parameters": format!("{truth}/subject.json"),
    });
    let regional = regions
        .iter()
        .map(|vs| {
            let values: Vec<f64> = vs
                .iter()
                .map(|&v| subject.radii[v])
                .filter(|r| r.is_finite())
                .collect();
            values.iter().sum::<f64>() / values.len().max(1) as f64
        })
        .collect();
    Ok(Written {
        entries: [pair, head, skull, Some(truth_entry)],
        extent: subject.skull.bounding_box().extent(),
        regional,
        has_calvaria_cut: has_pair && seen.has_calvaria_cut,
    })
}

/// Writes a subject's CT pair (and its CT volume when asked); its `dataset.json` entry.
fn write_pair(
    dir: &Path,
    id: &str,
    subject: &Subject,
    seen: &super::observe::Observations,
    options: &DatasetOptions,
    index: usize,
) -> Result<Value, PhantomError> {
    create_dir(&dir.join(format!("pairs/p{id}")))?;
    let pair_skull = format!("pairs/p{id}/skull.ply");
    let pair_skin = format!("pairs/p{id}/skin.ply");
    let pair_skull_landmarks = write_scan(dir, &pair_skull, &seen.pair_skull)?;
    let pair_skin_landmarks = write_scan(dir, &pair_skin, &seen.pair_skin)?;
    let mut pair = json!({
        "id": format!("p{id}"), "subject": id, "skull": pair_skull, "skin": pair_skin,
        "skull_landmarks": pair_skull_landmarks, "skin_landmarks": pair_skin_landmarks,
        "has_calvaria": !seen.has_calvaria_cut,
    });
    if let Some(ct) = &options.ct {
        let mut rng = Rng::new(options.seed ^ 0xC7_C7C7).fork(index as u64);
        let volume = synthesize_ct(
            &subject.skull,
            &subject.skin,
            &seen.pair_skull.scan_from_truth,
            ct,
            &mut rng,
        );
        let path = format!("ct/p{id}.nii.gz");
        write_nifti(&dir.join(&path), &volume)?;
        pair["ct"] = json!(path);
    }
    Ok(pair)
}

fn mean_sd(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = values.clone().count().max(1) as f64;
    let mean = values.clone().sum::<f64>() / n;
    let var = values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

fn summary(
    template: &TemplatePair,
    options: &DatasetOptions,
    written: &[Written],
) -> DatasetSummary {
    let mut skull_extent_mean = [0.0; 3];
    let mut skull_extent_sd = [0.0; 3];
    for axis in 0..3 {
        let (m, s) = mean_sd(written.iter().map(|w| w.extent[axis]));
        skull_extent_mean[axis] = m;
        skull_extent_sd[axis] = s;
    }
    let thickness_by_region = REGIONS
        .iter()
        .enumerate()
        .map(|(k, (name, _))| {
            let (m, s) = mean_sd(written.iter().map(|w| w.regional[k]));
            (name.to_string(), m, s)
        })
        .collect();
    DatasetSummary {
        subjects: options.subject_count(),
        seed: options.seed,
        template_skull_vertices: template.skull.vertex_count(),
        template_skin_vertices: template.skin.vertex_count(),
        skull_extent_mean,
        skull_extent_sd,
        thickness_by_region,
        pairs_without_calvaria: written.iter().filter(|w| w.has_calvaria_cut).count(),
    }
}
