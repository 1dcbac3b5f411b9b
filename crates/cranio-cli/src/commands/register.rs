//! `cranio register --template T --target S --out R [--landmarks L --template-landmarks TL]
//! [--exclude M] [--model MODEL] [--similarity-only | --no-affine] [--reach MM] [--part P]
//! [--first-step-iterations N] [--normal-offset N] [--guide G --guide-template GT]`: fits the
//! template to a scan (§3, §4.3) and writes R (template topology, the scan's frame) and
//! `R.transform.json` (target_from_template, DESIGN.md).

use crate::report;
use anyhow::{bail, Context, Result};
use cranio::io::landmarks::{match_landmarks, read_landmarks};
use cranio::mesh::TriMesh;
use cranio::registration::{
    self, FitState, InitialAlignment, LinearShapeModel, NonrigidOptions, RegisterOptions, Stage,
};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct RegisterArgs {
    /// Template mesh (template frame, mm).
    #[arg(long)]
    pub template: PathBuf,
    /// Scan to fit (any pose, units and topology).
    #[arg(long)]
    pub target: PathBuf,
    /// Output mesh (template topology, the scan's frame).
    #[arg(long)]
    pub out: PathBuf,
    /// Landmarks on the scan (.json, .mrk.json, .pp); needs --template-landmarks.
    #[arg(long, requires = "template_landmarks")]
    pub landmarks: Option<PathBuf>,
    /// Landmarks on the template, matched to --landmarks by name.
    #[arg(long, requires = "landmarks")]
    pub template_landmarks: Option<PathBuf>,
    /// Text file of template vertex indices (one per line) left out of the correspondences.
    #[arg(long)]
    pub exclude: Vec<PathBuf>,
    /// A model bundle (`cranio build` output) whose skull or head PCA matches the template
    /// (same vertex count): adds the PCA-model fit before the nonrigid stage.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Stop after the similarity fit (no nonrigid deformation).
    #[arg(long)]
    pub similarity_only: bool,
    /// No affine iterations before the nonrigid schedule (for a scan with much more than the
    /// template, such as a bust for a head template, which the affine fit would follow).
    #[arg(long, conflicts_with = "similarity_only")]
    pub no_affine: bool,
    /// Keep template → scan pairs up to MM (template frame, mm) whatever the median rule's
    /// bound, so that a template region starting far from the scan is still pulled; 10 suits a
    /// head template (under the chin and at the throat a subject's skin can lie 5–10 mm away).
    #[arg(long, value_name = "MM", conflicts_with = "similarity_only")]
    pub reach: Option<f64>,
    /// Text file of template vertex indices (one per line) of a part that moves rigidly relative
    /// to the rest, such as the mandible: its rigid motion is fitted after the affine
    /// iterations. The weights are the mask smoothed by 15 neighbour-averaging passes over the
    /// template (a separate component, such as a mandible of its own, stays rigid).
    #[arg(long, value_name = "P", conflicts_with_all = ["similarity_only", "no_affine"])]
    pub part: Option<PathBuf>,
    /// Iterations of the stiffest nonrigid step (default 3), where the template slides along
    /// the scan as a whole, a fraction of the remaining way per iteration; 10 suits a head
    /// template, whose cheeks, cranium and neck leave the later steps nothing to place the
    /// vertices by (closer vertex correspondence, 7 more iterations).
    #[arg(long, value_name = "N", conflicts_with = "similarity_only")]
    pub first_step_iterations: Option<usize>,
    /// Up to N normal-offset iterations before the nonrigid schedule (default 0: none): the
    /// template first moves along its normals by a smooth, nearly even offset (soft tissue
    /// thicker or thinner than the template's), and its bending is measured from there; 5 suits
    /// a head template (closer vertex correspondence on the phantom skins, the distance to a real
    /// bust unchanged).
    #[arg(long, value_name = "N", conflicts_with = "similarity_only")]
    pub normal_offset: Option<usize>,
    /// The registration of the same CT's skull (template topology, the scan's frame: `cranio
    /// register --template GT` output) that places a head template: the template starts where
    /// the smooth extension of that skull's deformation takes it, with the subject's
    /// proportions, jaw and skull shape in correspondence, and the similarity ICP and the affine
    /// iterations are skipped (closer vertex correspondence on the phantom skins). The template
    /// and GT must share their frame (a template pair).
    #[arg(
        long,
        value_name = "G",
        requires = "guide_template",
        conflicts_with_all = ["landmarks", "model", "part", "no_affine"]
    )]
    pub guide: Option<PathBuf>,
    /// The template of --guide (the skull of the template pair).
    #[arg(long, value_name = "GT", requires = "guide")]
    pub guide_template: Option<PathBuf>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The skull or head PCA of the model bundle at `path` whose vertex count is the template's.
fn shape_model(path: &Path, vertices: usize) -> Result<LinearShapeModel> {
    let model = cranio::model::CranioModel::load(path)?;
    let dimension = |pca: &Option<cranio::pca::Pca>| pca.as_ref().map(|p| p.dimension() / 3);
    let found = [&model.pca_skull, &model.pca_head]
        .into_iter()
        .flatten()
        .find(|pca| pca.dimension() == 3 * vertices)
        .map(LinearShapeModel::from_pca);
    found.with_context(|| {
        format!(
            "{}: no PCA of the model has the template's {vertices} vertices (skull PCA: {:?}, \
             head PCA: {:?})",
            path.display(),
            dimension(&model.pca_skull),
            dimension(&model.pca_head)
        )
    })
}

/// `R.transform.json` beside `R`.
fn transform_path(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".transform.json");
    PathBuf::from(name)
}

/// The start of the registration: by the landmarks both files share (at least 3), else guided
/// by a registration of another surface of the same subject, else automatic.
fn initial_alignment(args: &RegisterArgs, template: &TriMesh) -> Result<InitialAlignment> {
    if let (Some(target_path), Some(template_path)) = (&args.landmarks, &args.template_landmarks) {
        let on_target = read_landmarks(target_path)?;
        let on_template = read_landmarks(template_path)?;
        return InitialAlignment::from_landmarks(&on_template, &on_target).with_context(|| {
            format!(
                "{}: only {} landmark name(s) match {}; at least 3 are needed",
                target_path.display(),
                match_landmarks(&on_template, &on_target).0.len(),
                template_path.display()
            )
        });
    }
    let (Some(guide_path), Some(guide_template_path)) = (&args.guide, &args.guide_template) else {
        return Ok(InitialAlignment::Automatic);
    };
    let guide_template = cranio::io::read_mesh(guide_template_path)?;
    let guide = cranio::io::read_mesh(guide_path)?;
    if guide.vertex_count() != guide_template.vertex_count() {
        bail!(
            "{}: {} vertices, but its template {} has {}: not a registration of it",
            guide_path.display(),
            guide.vertex_count(),
            guide_template_path.display(),
            guide_template.vertex_count()
        );
    }
    let start = registration::guided_start(
        &guide_template,
        &guide.positions,
        template,
        &Default::default(),
    )
    .with_context(|| format!("{}: no guided start", guide_path.display()))?;
    Ok(InitialAlignment::Guided(start))
}

/// The default nonrigid stage with the command's `--reach`, `--part`, `--first-step-iterations`,
/// `--normal-offset` and `--no-affine`.
fn nonrigid_options(args: &RegisterArgs, part_weights: Option<Vec<f64>>) -> NonrigidOptions {
    let n = NonrigidOptions::default();
    let n = match args.reach {
        Some(reach) => n.with_reach(reach),
        None => n,
    };
    NonrigidOptions {
        part_weights,
        first_step_iterations: args.first_step_iterations,
        normal_offset_iterations: args.normal_offset.unwrap_or(0),
        affine_iterations: if args.no_affine {
            0
        } else {
            n.affine_iterations
        },
        ..n
    }
}

pub fn run(args: &RegisterArgs) -> Result<()> {
    if let Some(reach) = args.reach {
        if !(reach.is_finite() && reach > 0.0) {
            bail!("--reach {reach}: the reach must be a positive distance in mm");
        }
    }
    if args.first_step_iterations == Some(0) {
        bail!("--first-step-iterations 0: the first step needs at least one iteration");
    }
    let template = cranio::io::read_mesh(&args.template)?;
    let shape_model = match &args.model {
        Some(path) => Some(shape_model(path, template.vertex_count())?),
        None => None,
    };
    let target = cranio::io::read_mesh(&args.target)?;
    if template.is_point_cloud() {
        bail!("{}: the template has no triangles", args.template.display());
    }
    let mut mask = vec![false; template.vertex_count()];
    for path in &args.exclude {
        for (m, e) in mask.iter_mut().zip(cranio::io::dataset::read_mask_flags(
            path,
            template.vertex_count(),
        )?) {
            *m |= e;
        }
    }
    let part_weights = match &args.part {
        Some(path) => {
            let flags = cranio::io::dataset::read_mask_flags(path, template.vertex_count())?;
            if !flags.iter().any(|&f| f) {
                bail!("{}: the part mask holds no vertex", path.display());
            }
            Some(registration::smoothed_part_weights(&template, &flags))
        }
        None => None,
    };
    let options = RegisterOptions {
        initial: initial_alignment(args, &template)?,
        nonrigid: (!args.similarity_only).then(|| nonrigid_options(args, part_weights)),
        ..Default::default()
    };
    let progress = indicatif::ProgressBar::new_spinner();
    progress.set_draw_target(indicatif::ProgressDrawTarget::stderr());
    let started = std::time::Instant::now();
    let mut on_state = |state: &FitState| {
        let stage = match state.stage {
            Stage::Alignment => "alignment".to_owned(),
            Stage::Similarity => "similarity".to_owned(),
            Stage::Model => "model".to_owned(),
            Stage::Affine => "affine".to_owned(),
            Stage::NormalOffset => "normal offset".to_owned(),
            Stage::Nonrigid { stiffness, .. } => format!("nonrigid k={stiffness}"),
        };
        progress.set_message(format!(
            "{stage} iteration {}: rms {:.3} mm",
            state.iteration, state.rms
        ));
        progress.tick();
    };
    let masked = mask.iter().any(|&m| m);
    let result = registration::register(
        &template,
        &target,
        masked.then_some(mask.as_slice()),
        shape_model.as_ref(),
        &options,
        &mut on_state,
    )
    .with_context(|| format!("{}: registration failed", args.target.display()))?;
    progress.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();

    cranio::io::write_mesh(&args.out, &result.mesh)?;
    let transform_file = transform_path(&args.out);
    let transform = serde_json::to_string_pretty(&result.target_from_template)
        .expect("a similarity always serialises");
    cranio::io::write_text_atomic(&transform_file, &(transform + "\n"))?;

    let summary = json!({
        "template": args.template.display().to_string(),
        "target": args.target.display().to_string(),
        "out": args.out.display().to_string(),
        "transform": transform_file.display().to_string(),
        "target_from_template": result.target_from_template,
        "stages": result.stages,
        "distances_mm": result.distances,
        "seconds": seconds,
    });
    report::emit(args.json, &summary, || {
        for stage in &result.stages {
            println!(
                "{}: {} iterations, rms {:.3} mm, {:.2} s",
                stage.stage, stage.iterations, stage.rms, stage.seconds
            );
        }
        println!(
            "{} → {}: scan→registered RMS {:.3} mm, registered→scan RMS {:.3} mm, scale {:.6}",
            args.target.display(),
            args.out.display(),
            result.distances.target_to_registered_rms,
            result.distances.registered_to_target_rms,
            result.target_from_template.scale
        );
    });
    Ok(())
}
