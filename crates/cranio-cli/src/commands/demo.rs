//! `cranio demo [--out DIR] [--quick] [--template-skull F --template-skin F]`: the whole pipeline on
//! the built-in phantom (or a population made on any template pair) — a population
//! with known truth, a model built from the training half (registration, PCA, §5.1 training set,
//! HOSVD, linear model), then skull-from-face and face-from-skull for every held-out subject with
//! the multilinear model, the linear model and the mean aligned by similarity; prints the accuracy
//! table (RMS on the evaluation masks, paired 95 % intervals) and writes meshes and pictures.

use super::build::{BuildProgress, TrainingArgs};
use super::phantom::{PopulationArg, TemplatePairArgs};
use crate::report;
use anyhow::{bail, Context, Result};
use cranio::eval::distance_colors;
use cranio::eval::reconstruction::{
    evaluate_subject, summarize, Estimate, Method, SubjectResult, TemplateLandmarks,
};
use cranio::io::dataset::Dataset;
use cranio::mesh::TriMesh;
use cranio::model::CranioModel;
use cranio::phantom::{write_dataset, DatasetOptions, PopulationPreset, Roles, TemplatePair};
use cranio::render::{render, Image, RenderOptions};
use cranio::training::{build_model, BuildOptions, Template};
use rayon::prelude::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Output folder (phantom dataset, model, reconstructions, pictures, report.json).
    #[arg(long, default_value = "cranio-demo")]
    pub out: PathBuf,
    /// A smaller run (16 subjects, 8 held out) for a first look.
    #[arg(long)]
    pub quick: bool,
    /// Phantom subjects (half are held out of the model).
    #[arg(long)]
    pub subjects: Option<usize>,
    /// Phantom seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub template: TemplatePairArgs,
    /// Population family of the phantom (see `cranio phantom --help`).
    #[arg(long, value_enum, default_value_t = PopulationArg::Default)]
    pub population: PopulationArg,
    #[command(flatten)]
    pub training: TrainingArgs,
    #[command(flatten)]
    pub size: DemoSizeArgs,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The population's make-up and the model's size; without these, half of `--subjects` give a
/// pair, a skull and a head scan each, and the model is a `--quick` build.
#[derive(clap::Args, Debug, Default)]
pub struct DemoSizeArgs {
    /// Training subjects with a CT pair, each training subject giving one kind of scan (with
    /// `--skull-scans`, `--head-scans`, `--held-out`; the paper's data: 39, 17, 39, and 5).
    #[arg(long, conflicts_with = "subjects")]
    pub pairs: Option<usize>,
    /// Training subjects with a surface skull scan only (they join the skull PCA).
    #[arg(long, default_value_t = 0, requires = "pairs")]
    pub skull_scans: usize,
    /// Training subjects with a face scan only (they join the head PCA).
    #[arg(long, default_value_t = 0, requires = "pairs")]
    pub head_scans: usize,
    /// Held-out subjects, who have all three (default: as many as `--pairs`).
    #[arg(long, requires = "pairs")]
    pub held_out: Option<usize>,
    /// Skull-PCA modes sampled at ±2σ (default 3; the paper: 6).
    #[arg(long)]
    pub skull_modes: Option<usize>,
    /// FSTT-PCA modes sampled at ±2σ (default 2; the paper: 5).
    #[arg(long)]
    pub fstt_modes: Option<usize>,
    /// The build's full registrations, not the fast ones of `--quick` builds.
    #[arg(long)]
    pub full_registration: bool,
}

impl DemoSizeArgs {
    /// The roles of `--pairs` … (none without `--pairs`).
    fn roles(&self) -> Option<Roles> {
        self.pairs.map(|pairs| Roles {
            pairs,
            skull_scans: self.skull_scans,
            head_scans: self.head_scans,
            held_out: self.held_out.unwrap_or(pairs),
        })
    }

    /// The build options of the demo's model, working in `work_dir`.
    fn build_options(&self, work_dir: PathBuf) -> BuildOptions {
        let mut options = BuildOptions::quick(work_dir);
        options.skull_modes = self.skull_modes.unwrap_or(options.skull_modes);
        options.fstt_modes = self.fstt_modes.unwrap_or(options.fstt_modes);
        options.is_fast = !self.full_registration;
        options.use_skull_scans = self.skull_scans > 0;
        options.use_head_scans = self.head_scans > 0;
        options
    }
}

/// Two images side by side (same height).
fn side_by_side(a: &Image, b: &Image) -> Image {
    let height = a.height.max(b.height);
    let width = a.width + b.width;
    let mut pixels = vec![[255, 255, 255]; (width * height) as usize];
    for (image, x0) in [(a, 0), (b, a.width)] {
        for y in 0..image.height {
            for x in 0..image.width {
                pixels[(y * width + x0 + x) as usize] = image.pixel(x, y);
            }
        }
    }
    Image {
        width,
        height,
        pixels,
    }
}

/// The estimate coloured by its distance to the truth (blue 0 → red ≥ 3 mm; grey off the mask)
/// beside the truth, as one PNG.
fn picture(estimate: &Estimate, truth: &TriMesh, mask: Option<&[bool]>, path: &Path) -> Result<()> {
    let mut coloured = estimate.mesh.clone();
    let mut colors = distance_colors(&estimate.distances, 3.0);
    if let Some(mask) = mask {
        colors
            .iter_mut()
            .zip(mask)
            .filter(|(_, &inside)| !inside)
            .for_each(|(c, _)| *c = [200, 200, 200]);
    }
    coloured.colors = Some(colors);
    let options = RenderOptions::default();
    let image = side_by_side(&render(&coloured, &options), &render(truth, &options));
    cranio::io::write_png(path, &image)?;
    cranio::io::write_mesh(&path.with_extension("ply"), &coloured)?;
    Ok(())
}

fn mask_flags(model: &CranioModel, name: &str, n: usize) -> Option<Vec<bool>> {
    model.masks.get(name).map(|list| {
        let mut f = vec![false; n];
        list.iter().for_each(|&v| f[v as usize] = true);
        f
    })
}

/// Writes the phantom population into `dir` unless it already holds the same one (stage 1).
fn write_phantom(
    dir: &Path,
    template: &TemplatePair,
    preset: PopulationPreset,
    seed: u64,
    (subjects, roles): (usize, Option<Roles>),
) -> Result<()> {
    if same_phantom(dir, seed, (subjects, roles), preset, template) {
        eprintln!(
            "      reusing the phantom already there (same seed, size, population and template)"
        );
    } else {
        let options = DatasetOptions {
            subjects,
            seed,
            test_fraction: 0.5,
            roles,
            ..DatasetOptions::with_preset(preset)
        };
        let bar = indicatif::ProgressBar::new(subjects as u64);
        write_dataset(dir, template, &options, |done| {
            bar.set_position(done as u64)
        })
        .with_context(|| format!("{}", dir.display()))?;
        bar.finish_and_clear();
    }
    Ok(())
}

/// The pictures of the first held-out subject: each estimate coloured by its distance to the
/// truth, beside the truth (`face_to_skull_<method>.png`, `skull_to_face_<method>.png`).
fn write_pictures(
    model: &CranioModel,
    dataset: &Dataset,
    first: &SubjectResult,
    face_mask: &[bool],
    out: &Path,
) -> Result<()> {
    let eval_mask = mask_flags(model, "skull_eval", model.multilinear.n_skull);
    let truth = dataset
        .truth_of(&first.subject)
        .context("the first held-out subject has no truth")?;
    let truth_skull = cranio::io::read_mesh(&truth.skull)?;
    let truth_skin = cranio::io::read_mesh(&truth.skin)?;
    for (estimates, truth_mesh, mask, stem) in [
        (
            &first.face_to_skull,
            &truth_skull,
            eval_mask.as_deref(),
            "face_to_skull",
        ),
        (
            &first.skull_to_face,
            &truth_skin,
            Some(face_mask),
            "skull_to_face",
        ),
    ] {
        for e in estimates {
            let tag = match e.method {
                Method::Multilinear => "mlm",
                Method::Linear => "lm",
                Method::Mean => "mean",
            };
            picture(e, truth_mesh, mask, &out.join(format!("{stem}_{tag}.png")))?;
        }
    }
    Ok(())
}

/// Whether `dir` already holds the phantom of this seed, size, population preset and template (a
/// re-run reuses it, and with it the build's cached registrations and samples). A dataset.json
/// without `generator.population` holds the default preset.
fn same_phantom(
    dir: &Path,
    seed: u64,
    (subjects, roles): (usize, Option<Roles>),
    preset: PopulationPreset,
    template: &TemplatePair,
) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join("dataset.json")) else {
        return false;
    };
    let Ok(json) = serde_json::from_str::<serde_json::Value>(&text) else {
        return false;
    };
    let generator = &json["generator"];
    let written_preset = match generator.get("population") {
        None => Some(PopulationPreset::Default),
        Some(name) => name.as_str().and_then(PopulationPreset::from_name),
    };
    generator["name"] == "cranio phantom"
        && written_preset == Some(preset)
        && generator["seed"] == seed
        && generator["subjects"] == subjects
        && generator.get("roles") == roles.map(|r| json!(r)).as_ref()
        && Dataset::read(dir).is_ok_and(|dataset| {
            cranio::io::read_mesh(&dataset.template.skull)
                .is_ok_and(|skull| skull.positions == template.skull.positions)
        })
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let started = Instant::now();
    let roles = args.size.roles();
    let subjects = match roles {
        Some(roles) => {
            if roles.pairs < 2 || roles.held_out < 1 {
                bail!("--pairs: at least 2, and at least 1 held out");
            }
            roles.subjects()
        }
        None => args.subjects.unwrap_or(if args.quick { 16 } else { 40 }),
    };
    if roles.is_none() && subjects < 6 {
        bail!("--subjects: at least 6 (half are held out), got {subjects}");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create the folder", args.out.display()))?;
    let mut seconds = serde_json::Map::new();
    let mut lap = |name: &str, clock: &mut Instant| {
        seconds.insert(name.into(), clock.elapsed().as_secs_f64().into());
        *clock = Instant::now();
    };
    let mut clock = Instant::now();

    // 1. The phantom population.
    let data_dir = args.out.join("phantom");
    eprintln!(
        "[1/4] phantom: {subjects} subjects → {}",
        data_dir.display()
    );
    let template = args.template.read()?;
    let preset = PopulationPreset::from(args.population);
    write_phantom(&data_dir, &template, preset, args.seed, (subjects, roles))?;
    let dataset = Dataset::read(&data_dir)?;
    lap("phantom", &mut clock);

    // 2. The model, from the training split only.
    let model_path = args.out.join("model.cranio");
    let mut build = args.size.build_options(args.out.join("model.cranio.work"));
    args.training.apply(&mut build);
    build.subjects = Some(dataset.train.clone());
    let in_training = |subject: &String| dataset.train.contains(subject);
    let count = |subjects: Vec<&String>| subjects.into_iter().filter(|s| in_training(s)).count();
    eprintln!(
        "[2/4] build: {} training pairs, {} skull scans, {} head scans → {}",
        count(dataset.pairs.iter().map(|p| &p.subject).collect()),
        count(dataset.skulls.iter().map(|s| &s.subject).collect())
            * usize::from(build.use_skull_scans),
        count(dataset.heads.iter().map(|s| &s.subject).collect())
            * usize::from(build.use_head_scans),
        model_path.display()
    );
    let progress = BuildProgress::new(args.json);
    let (model, build_report) = build_model(&dataset, &build, &|e| progress.event(e))
        .with_context(|| format!("{}", data_dir.display()))?;
    progress.finish();
    model.save(&model_path)?;
    lap("build", &mut clock);

    // 3. Reconstructions of the held-out subjects, both ways.
    eprintln!(
        "[3/4] reconstruct: {} held-out subjects, face → skull and skull → face, MLM / LM / mean",
        dataset.test.len()
    );
    let template_files = Template::read(&dataset)?;
    let landmarks = TemplateLandmarks {
        skull: template_files.skull_landmarks.clone(),
        skin: template_files.skin_landmarks.clone(),
    };
    let bar = if args.json {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(dataset.test.len() as u64)
    };
    let outcomes: Vec<_> = dataset
        .test
        .par_iter()
        .map(|subject| {
            let r = evaluate_subject(&model, &dataset, subject, &landmarks);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    let (results, failures): (Vec<SubjectResult>, _) = report::successes_and_failures(outcomes);
    if results.is_empty() {
        bail!(
            "{}: every held-out subject failed (first: {})",
            data_dir.display(),
            failures.first().map_or("", String::as_str)
        );
    }
    lap("reconstruct", &mut clock);

    // 4. Table, meshes, pictures.
    eprintln!("[4/4] report → {}", args.out.display());
    let summary = summarize(&results);
    let face_mask = cranio::eval::reconstruction::face_mask(&model);
    if let Some(first) = results.first() {
        write_pictures(&model, &dataset, first, &face_mask, &args.out)?;
    }
    let table = summary.table();
    let floor = skull_to_face_floor(&template, preset, args.seed, &results, &face_mask)?;
    lap("report", &mut clock);
    let total = started.elapsed().as_secs_f64();
    let value = json!({
        "out": args.out.display().to_string(),
        "subjects": subjects,
        "held_out": dataset.test,
        "build": build_report,
        "summary": summary,
        "subjects_detail": results,
        "failed": failures,
        "skull_to_face_floor": floor,
        "seconds": seconds,
        "total_seconds": total,
    });
    cranio::io::write_text_atomic(
        &args.out.join("report.json"),
        &format!("{}\n", serde_json::to_string_pretty(&value)?),
    )?;
    report::emit(args.json, &value, || {
        println!(
            "model: {} training pairs, {} samples, MLM {}×{} / LM {} modes, reproduction max \
             {:.1e} mm",
            build_report.pairs,
            build_report.samples,
            build_report.r_skull,
            build_report.r_fstt,
            build_report.linear_modes,
            build_report.reconstruction_max_mm
        );
        print!("{table}");
        println!(
            "  floor: the truth skull's skin without its tissue change is {:.3}±{:.3} mm from \
             the truth ({:.3} × the mean skin): tissue the skull does not determine",
            floor.rms_mean, floor.rms_sd, floor.ratio_to_mean
        );
        if !failures.is_empty() {
            println!(
                "{} of {} held-out subjects failed and are left out of the table (report.json \
                 \"failed\")",
                failures.len(),
                dataset.test.len()
            );
        }
        println!(
            "pictures: {}/face_to_skull_mlm.png, skull_to_face_mlm.png (estimate coloured blue \
             0 mm → red ≥ 3 mm, beside the truth); report.json; total {:.0} s",
            args.out.display(),
            total
        );
    });
    Ok(())
}

/// The skull → face error that no estimate from the skull alone avoids on this phantom: per
/// held-out subject, the RMS (face mask) of its skin regenerated without tissue-thickness change
/// ([`cranio::phantom::PopulationOptions::without_tissue_change`]) against its true skin;
/// `ratio_to_mean` divides the mean by the mean-skin baseline's mean over the same subjects.
#[derive(Clone, Debug, serde::Serialize)]
struct SkullToFaceFloor {
    rms_mean: f64,
    rms_sd: f64,
    ratio_to_mean: f64,
    per_subject: Vec<(String, f64)>,
}

fn skull_to_face_floor(
    template: &TemplatePair,
    preset: PopulationPreset,
    seed: u64,
    results: &[SubjectResult],
    face_mask: &[bool],
) -> Result<SkullToFaceFloor> {
    let options = preset.population().without_tissue_change();
    let population = cranio::phantom::population::Population::new(template, &options);
    let truth = cranio::phantom::population::Population::new(template, &preset.population());
    let per_subject = results
        .par_iter()
        .map(|r| {
            let index = r
                .subject
                .parse::<usize>()
                .ok()
                .and_then(|n| n.checked_sub(1))
                .with_context(|| format!("phantom subject id {:?} is not a number", r.subject))?;
            let floor = population.subject(seed, index).skin;
            let skin = truth.subject(seed, index).skin;
            let distances = cranio::eval::surface_distances(&skin, &floor.positions);
            let stats = cranio::eval::DistanceStats::from_distances(&distances, Some(face_mask))
                .context("the face mask is empty")?;
            Ok((r.subject.clone(), stats.rms))
        })
        .collect::<Result<Vec<_>>>()?;
    let n = per_subject.len().max(1) as f64;
    let rms_mean = per_subject.iter().map(|(_, r)| r).sum::<f64>() / n;
    let rms_sd = (per_subject
        .iter()
        .map(|(_, r)| (r - rms_mean).powi(2))
        .sum::<f64>()
        / (n - 1.0).max(1.0))
    .sqrt();
    let mean_skin = results
        .iter()
        .flat_map(|r| &r.skull_to_face)
        .filter(|e| e.method == Method::Mean)
        .map(|e| e.stats.rms)
        .sum::<f64>()
        / n;
    Ok(SkullToFaceFloor {
        rms_mean,
        rms_sd,
        ratio_to_mean: rms_mean / mean_skin,
        per_subject,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cranio::phantom::{built_in_template, TemplateOptions};

    #[test]
    fn a_phantom_of_another_population_is_not_reused() {
        let template = built_in_template(&TemplateOptions::coarse());
        let write = |preset: PopulationPreset| {
            let dir = tempfile::tempdir().unwrap();
            let options = DatasetOptions {
                subjects: 1,
                seed: 4,
                ..DatasetOptions::with_preset(preset)
            };
            write_dataset(dir.path(), &template, &options, |_| {}).unwrap();
            dir
        };
        let scattered = write(PopulationPreset::ScatteredRbf);
        let default = write(PopulationPreset::Default);
        let text = std::fs::read_to_string(default.path().join("dataset.json")).unwrap();
        assert!(!text.contains("\"population\""), "default files unchanged");
        for preset in PopulationPreset::ALL {
            for (dir, written) in [
                (&scattered, PopulationPreset::ScatteredRbf),
                (&default, PopulationPreset::Default),
            ] {
                assert_eq!(
                    same_phantom(dir.path(), 4, (1, None), preset, &template),
                    preset == written,
                    "{} read as {}",
                    written.name(),
                    preset.name()
                );
            }
        }
        assert!(!same_phantom(
            scattered.path(),
            5,
            (1, None),
            PopulationPreset::ScatteredRbf,
            &template
        ));
    }
}
