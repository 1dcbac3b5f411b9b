//! `cranio phantom`: writes a synthetic dataset (built-in or user template pair) in the layout of
//! DESIGN.md ("Files").

use anyhow::Context;
use cranio::phantom::{
    self, CtOptions, DatasetOptions, PopulationPreset, TemplateOptions, TemplatePair,
};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Write a synthetic dataset: template, CT pairs, face scans, skull scans and ground truth.
#[derive(clap::Args, Debug)]
pub struct PhantomArgs {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of subjects.
    #[arg(long, default_value_t = 40)]
    pub subjects: usize,
    /// Random seed: the same seed gives byte-identical files.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub template: TemplatePairArgs,
    /// Population family (its variation and its scans; PopulationPreset in the library).
    #[arg(long, value_enum, default_value_t = PopulationArg::Default)]
    pub population: PopulationArg,
    /// Also write synthetic CT volumes ct/<id>.nii.gz (1 mm voxels).
    #[arg(long)]
    pub ct: bool,
    /// Scanner noise along the normals, standard deviation in mm [default: the population's, 0.1
    /// for `default`].
    #[arg(long, value_name = "MM")]
    pub noise: Option<f64>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `--population`: the named families of [`PopulationPreset`].
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PopulationArg {
    /// Today's phantom population.
    Default,
    /// Issue #28's variation: scale ±3.5 %, 12 scattered Gaussian RBFs (25–60 mm), tissue ±18 %
    /// global / ±12 % regional, scans re-meshed to ~45 % with 0.15 mm noise in random poses.
    ScatteredRbf,
    /// Mandible rotation, stronger regional tissue change, partial scans and cut calvariae.
    Articulated,
    /// Issue #28's variation with plane-wave displacements instead of Gaussian RBFs.
    PlaneWaves,
}

impl From<PopulationArg> for PopulationPreset {
    fn from(arg: PopulationArg) -> Self {
        match arg {
            PopulationArg::Default => Self::Default,
            PopulationArg::ScatteredRbf => Self::ScatteredRbf,
            PopulationArg::Articulated => Self::Articulated,
            PopulationArg::PlaneWaves => Self::PlaneWaves,
        }
    }
}

/// A user's template pair for a synthetic population (`phantom`, `demo`).
#[derive(clap::Args, Debug)]
pub struct TemplatePairArgs {
    /// Template skull mesh (instead of the built-in template, e.g. the authors' published mean
    /// skull); needs --template-skin.
    #[arg(long, requires = "template_skin")]
    pub template_skull: Option<PathBuf>,
    /// Template skin mesh (same frame as the skull, mm); needs --template-skull.
    #[arg(long, requires = "template_skull")]
    pub template_skin: Option<PathBuf>,
}

impl TemplatePairArgs {
    /// The user's pair (same frame, mm; masks derived from geometry), else the built-in one.
    pub fn read(&self) -> anyhow::Result<TemplatePair> {
        let (Some(skull), Some(skin)) = (&self.template_skull, &self.template_skin) else {
            return Ok(phantom::built_in_template(&TemplateOptions::default()));
        };
        let skull = read_template(skull)?;
        let skin = read_template(skin)?;
        Ok(TemplatePair::from_meshes(
            skull,
            skin,
            BTreeMap::new(),
            Vec::new(),
            Vec::new(),
        ))
    }
}

/// The largest bounding-box extent a head-sized template has, in mm (a skull or a bust is
/// about 150–300 mm; the range leaves room for a whole-body cut-out and a child's skull).
const TEMPLATE_EXTENT_MM: std::ops::RangeInclusive<f64> = 50.0..=1000.0;

/// A template mesh, refused unless it is a surface around a volume (at least 4 faces, extent
/// along every axis) of head size in mm: a single triangle or a file in metres would give a
/// population that no tissue thickness in mm fits.
fn read_template(path: &std::path::Path) -> anyhow::Result<cranio::mesh::TriMesh> {
    let mesh = cranio::io::read_mesh(path)?;
    let size = mesh.bounding_box().max - mesh.bounding_box().min;
    let largest = size.max_element();
    if mesh.faces.len() < 4 || size.min_element() <= 1e-3 * largest {
        anyhow::bail!(
            "{}: a template must be a surface around a volume; this one has {} faces and a \
             bounding box of {:.4} × {:.4} × {:.4}",
            path.display(),
            mesh.faces.len(),
            size.x,
            size.y,
            size.z
        );
    }
    if !TEMPLATE_EXTENT_MM.contains(&largest) {
        anyhow::bail!(
            "{}: a template is in mm and head-sized (largest extent {}–{} mm); this one spans \
             {largest:.4} (a file in metres or another unit? scale it to mm)",
            path.display(),
            TEMPLATE_EXTENT_MM.start(),
            TEMPLATE_EXTENT_MM.end()
        );
    }
    Ok(mesh)
}

pub fn run(args: &PhantomArgs) -> anyhow::Result<()> {
    if let Some(noise) = args.noise {
        if !(noise >= 0.0 && noise.is_finite()) {
            anyhow::bail!("--noise: must be a non-negative number of mm, got {noise}");
        }
    }
    let template = args.template.read()?;
    let mut options = DatasetOptions {
        subjects: args.subjects,
        seed: args.seed,
        ct: args.ct.then(CtOptions::default),
        ..DatasetOptions::with_preset(args.population.into())
    };
    if let Some(noise) = args.noise {
        options.observation.noise_sigma = noise;
    }
    let bar = indicatif::ProgressBar::new(args.subjects as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("phantom {bar:40} {pos}/{len} subjects {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let start = std::time::Instant::now();
    let summary = phantom::write_dataset(&args.out, &template, &options, |done| {
        bar.set_position(done as u64)
    })
    .with_context(|| format!("{}", args.out.display()))?;
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    if args.json {
        let mut value = serde_json::to_value(&summary)?;
        value["seconds"] = serde_json::json!(seconds);
        value["out"] = serde_json::json!(args.out.display().to_string());
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        eprintln!(
            "wrote {} subjects to {} in {:.1} s (template: {} skull, {} skin vertices)",
            summary.subjects,
            args.out.display(),
            seconds,
            summary.template_skull_vertices,
            summary.template_skin_vertices
        );
    }
    Ok(())
}
