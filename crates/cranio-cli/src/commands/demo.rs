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
use cranio::phantom::{write_dataset, DatasetOptions, PopulationPreset, TemplatePair};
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
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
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

/// Whether `dir` already holds the phantom of this seed, size, population preset and template (a
/// re-run reuses it, and with it the build's cached registrations and samples). A dataset.json
/// without `generator.population` holds the default preset.
fn same_phantom(
    dir: &Path,
    seed: u64,
    subjects: usize,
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
        && Dataset::read(dir).is_ok_and(|dataset| {
            cranio::io::read_mesh(&dataset.template.skull)
                .is_ok_and(|skull| skull.positions == template.skull.positions)
        })
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let started = Instant::now();
    let subjects = args.subjects.unwrap_or(if args.quick { 16 } else { 40 });
    if subjects < 6 {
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
    if same_phantom(&data_dir, args.seed, subjects, preset, &template) {
        eprintln!(
            "      reusing the phantom already there (same seed, size, population and template)"
        );
    } else {
        let options = DatasetOptions {
            subjects,
            seed: args.seed,
            test_fraction: 0.5,
            ..DatasetOptions::with_preset(preset)
        };
        let bar = indicatif::ProgressBar::new(subjects as u64);
        write_dataset(&data_dir, &template, &options, |done| {
            bar.set_position(done as u64)
        })
        .with_context(|| format!("{}", data_dir.display()))?;
        bar.finish_and_clear();
    }
    let dataset = Dataset::read(&data_dir)?;
    lap("phantom", &mut clock);

    // 2. The model, from the training split only.
    let model_path = args.out.join("model.cranio");
    eprintln!(
        "[2/4] build: {} training pairs → {}",
        dataset.train.len(),
        model_path.display()
    );
    let mut build = BuildOptions::quick(args.out.join("model.cranio.work"));
    args.training.apply(&mut build);
    build.subjects = Some(dataset.train.clone());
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
    let n_skull = model.multilinear.n_skull;
    let eval_mask = mask_flags(&model, "skull_eval", n_skull);
    let face_mask = cranio::eval::reconstruction::face_mask(&model);
    if let Some(first) = results.first() {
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
                Some(face_mask.as_slice()),
                "skull_to_face",
            ),
        ] {
            for e in estimates {
                let tag = match e.method {
                    Method::Multilinear => "mlm",
                    Method::Linear => "lm",
                    Method::Mean => "mean",
                };
                picture(
                    e,
                    truth_mesh,
                    mask,
                    &args.out.join(format!("{stem}_{tag}.png")),
                )?;
            }
        }
    }
    let table = summary.table();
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
                    same_phantom(dir.path(), 4, 1, preset, &template),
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
            1,
            PopulationPreset::ScatteredRbf,
            &template
        ));
    }
}
