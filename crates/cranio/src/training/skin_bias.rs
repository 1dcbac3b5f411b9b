//! The skin correction of the training set — a deviation from §5.1, whose training skins are the
//! head fits to the sphere-mesh offsets as they come (`docs/decisions.md`, "Training skins
//! corrected by the pairs' mean residual").
//!
//! The offset of §4.1 is a thickness over the bone; it cannot represent the skin where the skin is
//! not a thickness over bone (nose, lips, eyelids, the throat), and the head fit of §4.3 fills
//! those regions from the head PCA and the bending prior. The training skins, and with them the
//! model's mean skin, are then off the real skins by a systematic residual that a fit to a real
//! face compensates by bending the skull. The CT pairs show that residual: each pair `p` has a
//! real skin `K_p` and a skull `S_p` with radii `r_p`, so
//!
//! `D = (1 / P) Σ_p (K_p − head(offset(S_p, r_p)))`  (`#V_skin` displacements, template frame)
//!
//! is what the pipeline misses on average, and every training sample's skin gets `+ D` (the
//! skulls are unchanged). At the mean skull with the mean FSTT the model's skin is then close to
//! the pairs' mean skin.
//!
//! Entry point: [`pair_skin_bias`]; the pairs' head fits are cached beside the samples
//! (`pair-heads-<key>/`).

use super::pairs::RegisteredPair;
use super::samples::{read_sample, write_sample, Generator};
use super::{BuildEvent, TrainingError};
use crate::sphere_mesh::RADIUS_FLOOR;
use glam::DVec3;
use rayon::prelude::*;
use std::path::Path;

/// `D` of the module docs: `#V_skin` displacements, the mean over `pairs` of the real skin minus
/// the head fitted to the offset of the pair's own skull and radii.
///
/// # Errors
/// [`TrainingError::Sample`] when a pair's offset or head fit fails, or a cache file cannot be
/// written.
pub fn pair_skin_bias(
    generator: &Generator<'_>,
    pairs: &[RegisteredPair],
    skull_faces: &[[u32; 3]],
    work_dir: &Path,
    progress: &(dyn Fn(BuildEvent) + Sync),
) -> Result<Vec<DVec3>, TrainingError> {
    let dir = generator.cache_dir(work_dir, "pair-heads")?;
    let n_skin = pairs.first().map_or(0, |p| p.skin.len());
    progress(BuildEvent::Stage {
        name: "skin correction",
        total: pairs.len(),
    });
    let residuals: Vec<Vec<DVec3>> = pairs
        .par_iter()
        .map(|pair| {
            generator.check_cancel()?;
            let path = dir.join(format!("pair-{}.bin", file_stem(&pair.id)));
            // Cached or computed, the fit is used at its f32 rounding either way.
            let values = match read_sample(&path, 3 * n_skin) {
                Some((values, _)) => {
                    progress(BuildEvent::Item {
                        id: pair.id.clone(),
                        cached: true,
                    });
                    values
                }
                None => {
                    let (skin, rms) = pair_head(generator, pair, skull_faces)?;
                    let values: Vec<f32> = skin
                        .iter()
                        .flat_map(|p| p.to_array())
                        .map(|v| v as f32)
                        .collect();
                    write_sample(&path, &values, rms)?;
                    progress(BuildEvent::Item {
                        id: pair.id.clone(),
                        cached: false,
                    });
                    values
                }
            };
            let fitted = values
                .chunks_exact(3)
                .map(|c| DVec3::new(c[0].into(), c[1].into(), c[2].into()));
            Ok(pair
                .skin
                .iter()
                .zip(fitted)
                .map(|(real, fit)| *real - fit)
                .collect())
        })
        .collect::<Result<_, TrainingError>>()?;
    let mut mean = vec![DVec3::ZERO; n_skin];
    for residual in &residuals {
        mean.iter_mut().zip(residual).for_each(|(m, r)| *m += *r);
    }
    let count = residuals.len().max(1) as f64;
    mean.iter_mut().for_each(|m| *m /= count);
    Ok(mean)
}

/// The head fitted to the offset of the pair's registered skull with its own radii (the FSTT
/// region of the samples, at least the radius floor).
fn pair_head(
    generator: &Generator<'_>,
    pair: &RegisteredPair,
    skull_faces: &[[u32; 3]],
) -> Result<(Vec<DVec3>, f64), TrainingError> {
    let skull = crate::mesh::TriMesh::new(pair.skull.clone(), skull_faces.to_vec());
    let mut radii = vec![f64::NAN; pair.skull.len()];
    for &v in generator.outer() {
        radii[v as usize] = pair.radii[v as usize].max(RADIUS_FLOOR);
    }
    generator.head(&format!("pair {}", pair.id), &skull, &radii)
}

/// A pair id as a file-name component (anything but `[A-Za-z0-9_-]` becomes `_`).
fn file_stem(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Adds `bias` to the skin part (the first `3 #V_skin` values) of every `d_vert`-long sample in
/// `values` (f32, xyz interleaved).
pub fn add_to_skins(values: &mut [f32], d_vert: usize, bias: &[DVec3]) {
    for sample in values.chunks_exact_mut(d_vert) {
        for (p, b) in sample.chunks_exact_mut(3).zip(bias) {
            p[0] += b.x as f32;
            p[1] += b.y as f32;
            p[2] += b.z as f32;
        }
    }
}
