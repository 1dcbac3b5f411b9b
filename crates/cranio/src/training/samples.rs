//! The training set of §5.1: skull variants × FSTT variants at `±σ` along the first PCA modes,
//! each turned into a head by the sphere-mesh offset (§4.1) and the head-model fit (§4.3).
//!
//! Samples are stored one file each under `work_dir/samples-<key>/` as soon as they finish
//! (atomic write), where `<key>` hashes everything a sample depends on (PCA models, design,
//! options, template); a re-run reads finished samples and computes only the missing ones, so a
//! killed build loses only the samples in flight.

use super::{BuildEvent, Template, TrainingError};
use crate::fit::CancelFlag;
use crate::io::{write_atomic, IoError, IoErrorKind};
use crate::mesh::TriMesh;
use crate::pca::Pca;
use crate::procrustes::Similarity;
use crate::registration::{
    register, InitialAlignment, LinearShapeModel, NonrigidOptions, RegisterOptions,
    RegistrationError,
};
use crate::sphere_mesh::{offset_surface, OffsetOptions, SphereMesh, RADIUS_FLOOR};
use glam::DVec3;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The full factorial design: `2^k_skull` skull rows × `2^k_fstt` FSTT rows of PCA coordinates
/// (σ units), row `a` having `+σ` on mode `j` where bit `j` of `a` is set, else `−σ`.
#[derive(Clone, Debug, PartialEq)]
pub struct Design {
    pub skull: Vec<Vec<f64>>,
    pub fstt: Vec<Vec<f64>>,
}

fn factorial_rows(k: usize, sigma: f64) -> Vec<Vec<f64>> {
    (0..1usize << k)
        .map(|a| {
            (0..k)
                .map(|j| if a >> j & 1 == 1 { sigma } else { -sigma })
                .collect()
        })
        .collect()
}

impl Design {
    pub fn factorial(skull_modes: usize, fstt_modes: usize, sigma: f64) -> Self {
        Self {
            skull: factorial_rows(skull_modes, sigma),
            fstt: factorial_rows(fstt_modes, sigma),
        }
    }

    /// Number of samples including the mean/mean one.
    pub fn len(&self) -> usize {
        self.skull.len() * self.fstt.len() + 1
    }

    /// Never: the mean/mean sample is always part of the design.
    pub fn is_empty(&self) -> bool {
        false
    }
}

/// Options of the per-sample computation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleOptions {
    /// Marching-cubes grid spacing of the offset surface (mm; paper: 2).
    pub voxel: f64,
    /// Regularisation weight of the head PCA in the head fit.
    pub head_regularization: f64,
    pub head_fit: HeadFit,
}

impl Default for SampleOptions {
    fn default() -> Self {
        Self {
            voxel: 2.0,
            head_regularization: 1.0,
            head_fit: HeadFit::default(),
        }
    }
}

/// Template skin farther than this from the template skull (mm) has no bone to offset from.
pub const NO_BONE_DISTANCE: f64 = 25.0;

/// How closely the head model is fitted to the FSTT offset (§4.3) — the one choice of the
/// training set that trades the two reconstruction directions against each other.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum HeadFit {
    /// The registration defaults: template → offset pairs farther than 1 mm and 4× their median
    /// are pruned, so where the offset departs from a plausible head (the mouth, below the
    /// cheekbones, thin tissue over detailed bone) the head stays near the head PCA: the better
    /// skull → face accuracy (`docs/decisions.md`, "Head fit to the offset").
    #[default]
    Pruned,
    /// [`NonrigidOptions::offset_fit`]: template → offset pairs kept up to 10 mm and a softer
    /// last step, which follows the offset closely (as the paper's 0.51 mm RMS) — better
    /// face → skull, worse skull → face.
    Offset,
}

/// Registration options of the head fit to an offset (§4.3): the head PCA fit (with its own
/// similarity steps), then the nonrigid steps of `head_fit` with at most
/// [`OFFSET_FIT_SAMPLES`] points per correspondence direction; fewer iterations when
/// `is_fast`.
///
/// No separate similarity ICP: the offset is computed in the template frame, where the head
/// model's mean already sits, so the pose is refined by the model fit alone (the same fit as an
/// ICP first, at less cost; `docs/decisions.md`, "Head fit to the offset").
pub fn head_fit_options(options: &SampleOptions, is_fast: bool) -> RegisterOptions {
    let mut nonrigid = match options.head_fit {
        HeadFit::Pruned => NonrigidOptions::default(),
        HeadFit::Offset => NonrigidOptions::offset_fit(),
    };
    nonrigid.correspondences.max_samples = OFFSET_FIT_SAMPLES;
    if is_fast {
        super::pairs::quicken(&mut nonrigid);
    }
    let mut register = RegisterOptions {
        initial: InitialAlignment::Given(Similarity::identity()),
        nonrigid: Some(nonrigid),
        ..RegisterOptions::default()
    };
    register.icp.iterations = 0;
    register.model.regularization = options.head_regularization;
    register
}

/// Correspondence samples per direction of the head fit: a 2 mm offset of a head has 50–75k
/// vertices, 2–3 per template vertex of the Bielefeld skin; more pairs do not change the fit
/// (RMS to the offset within 0.01 mm) but cost a BVH query each.
pub const OFFSET_FIT_SAMPLES: usize = 30_000;

/// What one sample needs, shared by all samples.
pub struct Generator<'a> {
    skull_faces: Vec<[u32; 3]>,
    head_template: TriMesh,
    head_model: LinearShapeModel,
    head_excluded: Vec<bool>,
    pca_skull: &'a Pca,
    pca_fstt: &'a Pca,
    outer: &'a [u32],
    options: SampleOptions,
    is_fast: bool,
    key: u64,
    cancel: Option<CancelFlag>,
}

/// FNV-1a over bytes (cache keys; not cryptographic).
fn fnv(hash: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *hash ^= u64::from(b);
        *hash = hash.wrapping_mul(0x100_0000_01b3);
    }
}

fn hash_pca(hash: &mut u64, pca: &Pca) {
    for v in &pca.mean {
        fnv(hash, &v.to_le_bytes());
    }
    for k in 0..pca.modes() {
        for r in 0..pca.dimension() {
            fnv(hash, &pca.basis[(r, k)].to_le_bytes());
        }
    }
    for v in &pca.variances {
        fnv(hash, &v.to_le_bytes());
    }
}

fn to_points(x: &[f64]) -> Vec<DVec3> {
    x.chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]))
        .collect()
}

impl<'a> Generator<'a> {
    /// # Errors
    /// [`TrainingError::Data`] when the PCA dimensions do not fit the template.
    pub fn new(
        template: &Template,
        pca_skull: &'a Pca,
        pca_head: &Pca,
        pca_fstt: &'a Pca,
        outer: &'a [u32],
        options: &SampleOptions,
        is_fast: bool,
    ) -> Result<Self, TrainingError> {
        let (n_skull, n_skin) = (template.skull.vertex_count(), template.skin.vertex_count());
        if pca_skull.dimension() != 3 * n_skull
            || pca_head.dimension() != 3 * n_skin
            || pca_fstt.dimension() != outer.len()
        {
            return Err(TrainingError::Data(
                "PCA dimensions do not match the template".into(),
            ));
        }
        let head_model = LinearShapeModel::from_pca(pca_head);
        let mut head_template = template.skin.clone();
        head_template.positions = head_model.mean.clone();
        head_template.colors = None;
        // What the offset cannot represent: nose, lips, eyes, ears (§4.3), and skin with no bone
        // within NO_BONE_DISTANCE (the neck). The skin under the chin and at the nape, with bone
        // nearby but not beneath (`fstt::bone_beneath`), stays in: it follows the mandible's cap
        // of the offset, which is not the skin, yet carries the mandible's shape into the samples
        // (leaving it out made the demo's face → skull worse; docs/decisions.md D14).
        let mut head_excluded = template.flags(
            &["skin_nose", "skin_lips", "skin_eyes", "skin_ears"],
            n_skin,
        );
        let to_skull = crate::eval::surface_distances(&template.skull, &template.skin.positions);
        for (e, d) in head_excluded.iter_mut().zip(to_skull) {
            *e |= d > NO_BONE_DISTANCE;
        }
        let mut key = 0xcbf2_9ce4_8422_2325u64;
        for pca in [pca_skull, pca_head, pca_fstt] {
            hash_pca(&mut key, pca);
        }
        for &v in outer {
            fnv(&mut key, &v.to_le_bytes());
        }
        for v in template
            .skin
            .faces
            .iter()
            .chain(&template.skull.faces)
            .flatten()
        {
            fnv(&mut key, &v.to_le_bytes());
        }
        fnv(
            &mut key,
            format!(
                "v2 {} {} {:?} fast={is_fast} excl={}",
                options.voxel,
                options.head_regularization,
                options.head_fit,
                head_excluded.iter().filter(|&&e| e).count()
            )
            .as_bytes(),
        );
        Ok(Self {
            skull_faces: template.skull.faces.clone(),
            head_template,
            head_model,
            head_excluded,
            pca_skull,
            pca_fstt,
            outer,
            options: *options,
            is_fast,
            key,
            cancel: None,
        })
    }

    /// The generator with the build's cancel flag ([`super::BuildOptions::cancel`]): its
    /// samples stop with [`TrainingError::Cancelled`] once it is set.
    pub fn with_cancel(self, cancel: Option<CancelFlag>) -> Self {
        Self { cancel, ..self }
    }

    /// `Err(Cancelled)` once the cancel flag is set.
    pub(crate) fn check_cancel(&self) -> Result<(), TrainingError> {
        super::pairs::check_cancel(self.cancel.as_ref())
    }

    /// The folder `<prefix>-<key>` under `work_dir` (created) of this generator's finished work:
    /// `samples` for the samples.
    ///
    /// # Errors
    /// [`IoError`] when it cannot be created.
    pub fn cache_dir(&self, work_dir: &Path, prefix: &str) -> Result<PathBuf, IoError> {
        let dir = work_dir.join(format!("{prefix}-{:016x}", self.key));
        std::fs::create_dir_all(&dir)
            .map_err(|e| IoError::new(dir.display().to_string(), IoErrorKind::Os(e)))?;
        Ok(dir)
    }

    /// The FSTT region of the samples (template skull vertices).
    pub fn outer(&self) -> &[u32] {
        self.outer
    }

    /// The skull mesh at skull-PCA coordinates `c` (σ units).
    pub fn skull(&self, c: &[f64]) -> TriMesh {
        let mut coordinates = vec![0.0; self.pca_skull.modes()];
        coordinates[..c.len()].copy_from_slice(c);
        TriMesh::new(
            to_points(&self.pca_skull.instance(&coordinates)),
            self.skull_faces.clone(),
        )
    }

    /// `#V_skull` radii at FSTT-PCA coordinates `c` (NaN off the outer region, ≥ the floor).
    pub fn radii(&self, c: &[f64], n_skull: usize) -> Vec<f64> {
        let mut coordinates = vec![0.0; self.pca_fstt.modes()];
        coordinates[..c.len()].copy_from_slice(c);
        let values = self.pca_fstt.instance(&coordinates);
        let mut radii = vec![f64::NAN; n_skull];
        for (&v, r) in self.outer.iter().zip(values) {
            radii[v as usize] = r.max(RADIUS_FLOOR);
        }
        radii
    }

    /// One sample: skin (template topology) fitted to the offset of `skull` with `radii`, and the
    /// head-fit RMS (mm).
    ///
    /// # Errors
    /// [`TrainingError::Sample`] when the offset or the fit fails.
    pub fn head(
        &self,
        name: &str,
        skull: &TriMesh,
        radii: &[f64],
    ) -> Result<(Vec<DVec3>, f64), TrainingError> {
        let failed = |message: String| TrainingError::Sample {
            sample: name.to_owned(),
            message,
        };
        let sphere_mesh = SphereMesh::new(skull, radii, &Default::default())
            .map_err(|e| failed(e.to_string()))?;
        let offset = offset_surface(
            &sphere_mesh,
            &OffsetOptions {
                voxel: self.options.voxel,
                ..OffsetOptions::default()
            },
        );
        let options = RegisterOptions {
            cancel: self.cancel.clone(),
            ..head_fit_options(&self.options, self.is_fast)
        };
        let fit = register(
            &self.head_template,
            &offset.mesh,
            Some(&self.head_excluded),
            Some(&self.head_model),
            &options,
            &mut |_| {},
        )
        .map_err(|e| match e {
            RegistrationError::Cancelled => TrainingError::Cancelled,
            e => failed(e.to_string()),
        })?;
        // The offset is in mm in the skull's frame: template-frame distances times the scale.
        let distances: Vec<f64> = fit
            .vertex_distances
            .iter()
            .map(|d| d * fit.target_from_template.scale)
            .collect();
        let kept: Vec<bool> = self.head_excluded.iter().map(|e| !e).collect();
        let rms = crate::eval::DistanceStats::from_distances(&distances, Some(&kept))
            .map_or(f64::NAN, |s| s.rms);
        Ok((fit.mesh.positions, rms))
    }
}

/// The generated training set in the layout of [`crate::multilinear::DataTensor`].
pub struct Generated {
    pub mean: Vec<f32>,
    pub samples: Vec<f32>,
    pub cached: usize,
    pub head_fit_rms_mean: f64,
}

/// Sample file: head-fit RMS (f64 LE) then `d_vert` f32 LE values (skin then skull, mm).
pub(crate) fn read_sample(path: &Path, d_vert: usize) -> Option<(Vec<f32>, f64)> {
    let bytes = std::fs::read(path).ok()?;
    if bytes.len() != 8 + 4 * d_vert {
        return None;
    }
    let rms = f64::from_le_bytes(bytes[..8].try_into().ok()?);
    let values = bytes[8..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Some((values, rms))
}

pub(crate) fn write_sample(path: &Path, values: &[f32], rms: f64) -> Result<(), IoError> {
    let mut bytes = Vec::with_capacity(8 + 4 * values.len());
    bytes.extend_from_slice(&rms.to_le_bytes());
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    write_atomic(path, |w| w.write_all(&bytes))
}

/// Computes (or reads) every sample of `design`; finished samples are written at once.
///
/// # Errors
/// The first failing sample, or a file that cannot be written.
pub fn generate(
    generator: &Generator<'_>,
    design: &Design,
    work_dir: &Path,
    progress: &(dyn Fn(BuildEvent) + Sync),
) -> Result<Generated, TrainingError> {
    let n_skull = generator.pca_skull.dimension() / 3;
    let n_skin = generator.head_template.vertex_count();
    let d_vert = 3 * (n_skin + n_skull);
    let dir = generator.cache_dir(work_dir, "samples")?;
    // Job list: (file name, skull row or None for the mean, FSTT row).
    let (d_skull, d_fstt) = (design.skull.len(), design.fstt.len());
    let mut jobs: Vec<(String, Option<(usize, usize)>)> = vec![("mean".into(), None)];
    for a in 0..d_skull {
        for b in 0..d_fstt {
            jobs.push((format!("s{a:04}_f{b:04}"), Some((a, b))));
        }
    }
    progress(BuildEvent::Stage {
        name: "training samples",
        total: jobs.len(),
    });
    let cached = AtomicUsize::new(0);
    let results: Vec<(Vec<f32>, f64)> = jobs
        .par_iter()
        .map(|(name, rows)| {
            generator.check_cancel()?;
            let path = dir.join(format!("{name}.bin"));
            if let Some(sample) = read_sample(&path, d_vert) {
                cached.fetch_add(1, Ordering::Relaxed);
                progress(BuildEvent::Item {
                    id: name.clone(),
                    cached: true,
                });
                return Ok(sample);
            }
            let (c_skull, c_fstt): (&[f64], &[f64]) = match rows {
                None => (&[], &[]),
                Some((a, b)) => (&design.skull[*a], &design.fstt[*b]),
            };
            let skull = generator.skull(c_skull);
            let radii = generator.radii(c_fstt, n_skull);
            let (skin, rms) = generator.head(name, &skull, &radii)?;
            let values: Vec<f32> = skin
                .iter()
                .chain(&skull.positions)
                .flat_map(|p| p.to_array())
                .map(|v| v as f32)
                .collect();
            write_sample(&path, &values, rms)?;
            progress(BuildEvent::Item {
                id: name.clone(),
                cached: false,
            });
            Ok((values, rms))
        })
        .collect::<Result<_, TrainingError>>()?;
    let head_fit_rms_mean = results.iter().map(|r| r.1).sum::<f64>() / results.len() as f64;
    let mut iter = results.into_iter();
    let (mean, _) = iter.next().expect("the mean sample is always a job");
    let mut samples = Vec::with_capacity(d_vert * d_skull * d_fstt);
    for (values, _) in iter {
        samples.extend_from_slice(&values);
    }
    Ok(Generated {
        mean,
        samples,
        cached: cached.into_inner(),
        head_fit_rms_mean,
    })
}
