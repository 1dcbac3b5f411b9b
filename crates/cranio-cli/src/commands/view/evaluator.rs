//! Eq. 5 for the viewer's sliders, with the partial contractions cached.
//!
//! A slider moves either skull or FSTT coordinates. After the first move of an FSTT slider the
//! evaluator keeps `B(w_skull) = M ×_skull w_skull` ([`SkullCache`]), so each further FSTT move
//! is `X̄ + B w_fstt` (one `d_vert × r_fstt` product); after the first move of a skull slider it
//! keeps `A(w_fstt)` ([`FsttCache`]) and each further skull move is `X̄ + A w_skull`. A change of
//! both at once (reset, random face) is one full evaluation.
//!
//! [`CachedEvaluator::evaluate_along`] also returns the derivative of Eq. 5 along a change `dw`
//! of one mode's weights: with the other mode's weights fixed Eq. 5 is affine in them
//! (`X̄ + B(w_skull) w_fstt`, `X̄ + A(w_fstt) w_skull`), so the derivative is `B dw` (or `A dw`)
//! and the positions at `w + t·dw` are exactly `X + t·B dw`. The page uses it to show a slider's
//! moves without a request per move.

use cranio::multilinear::{FsttCache, MultilinearModel, SkullCache};
use rayon::prelude::*;
use std::time::Instant;

/// The mode whose weights a derivative is taken along ([`CachedEvaluator::evaluate_along`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Skull,
    Fstt,
}

/// How a [`CachedEvaluator::evaluate`] call computed its result.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EvaluationPath {
    /// `X̄ + B(w_skull) w_fstt` from the kept skull contraction.
    SkullCache,
    /// `X̄ + A(w_fstt) w_skull` from the kept FSTT contraction.
    FsttCache,
    /// The skull contraction was (re)built, then used.
    NewSkullCache,
    /// The FSTT contraction was (re)built, then used.
    NewFsttCache,
    /// Eq. 5 in one pass over the core.
    Full,
}

impl EvaluationPath {
    pub fn name(self) -> &'static str {
        match self {
            EvaluationPath::SkullCache => "skull-cache",
            EvaluationPath::FsttCache => "fstt-cache",
            EvaluationPath::NewSkullCache => "new-skull-cache",
            EvaluationPath::NewFsttCache => "new-fstt-cache",
            EvaluationPath::Full => "full",
        }
    }
}

/// One result of [`CachedEvaluator::evaluate`].
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// `d_vert` coordinates, skin first, mm.
    pub positions: Vec<f32>,
    pub path: EvaluationPath,
    /// Wall-clock seconds of the evaluation.
    pub seconds: f64,
}

/// The last weights asked for and the contractions kept (see the module doc).
#[derive(Debug, Default)]
pub struct CachedEvaluator {
    last: Option<(Vec<f64>, Vec<f64>)>,
    skull_cache: Option<SkullCache>,
    fstt_cache: Option<FsttCache>,
}

impl CachedEvaluator {
    /// Eq. 5 at `w_skull`, `w_fstt` (`r_skull` and `r_fstt` values; the caller checks).
    pub fn evaluate(
        &mut self,
        model: &MultilinearModel,
        w_skull: &[f64],
        w_fstt: &[f64],
    ) -> Evaluation {
        let start = Instant::now();
        let (same_skull, same_fstt) = match &self.last {
            Some((skull, fstt)) => (skull == w_skull, fstt == w_fstt),
            None => (false, false),
        };
        let skull_cached = self
            .skull_cache
            .as_ref()
            .is_some_and(|c| c.w_skull == w_skull);
        let fstt_cached = self.fstt_cache.as_ref().is_some_and(|c| c.w_fstt == w_fstt);
        let path = if skull_cached {
            EvaluationPath::SkullCache
        } else if fstt_cached {
            EvaluationPath::FsttCache
        } else if same_skull {
            self.skull_cache = Some(model.skull_cache(w_skull));
            EvaluationPath::NewSkullCache
        } else if same_fstt {
            self.fstt_cache = Some(model.fstt_cache(w_fstt));
            EvaluationPath::NewFsttCache
        } else {
            EvaluationPath::Full
        };
        let positions = match (path, &self.skull_cache, &self.fstt_cache) {
            (EvaluationPath::SkullCache | EvaluationPath::NewSkullCache, Some(cache), _) => {
                model.evaluate_with_skull_cache(cache, w_fstt)
            }
            (EvaluationPath::FsttCache | EvaluationPath::NewFsttCache, _, Some(cache)) => {
                model.evaluate_with_fstt_cache(cache, w_skull)
            }
            _ => model.evaluate(w_skull, w_fstt),
        };
        self.last = Some((w_skull.to_vec(), w_fstt.to_vec()));
        Evaluation {
            positions,
            path,
            seconds: start.elapsed().as_secs_f64(),
        }
    }

    /// Eq. 5 at `w_skull`, `w_fstt` and its derivative along `dw` in the weights of `mode`
    /// (`r_skull` or `r_fstt` values): `B(w_skull) dw` for [`Mode::Fstt`], `A(w_fstt) dw` for
    /// [`Mode::Skull`] (`d_vert` values, skin first, mm per unit of `dw`). Builds the partial
    /// contraction of the other mode if it is not kept; the seconds include the derivative.
    ///
    /// # Panics
    /// If a weight vector has the wrong length.
    #[track_caller]
    pub fn evaluate_along(
        &mut self,
        model: &MultilinearModel,
        w_skull: &[f64],
        w_fstt: &[f64],
        mode: Mode,
        dw: &[f64],
    ) -> (Evaluation, Vec<f32>) {
        let start = Instant::now();
        let (positions, contracted, path) = match mode {
            Mode::Fstt => {
                let is_kept = self
                    .skull_cache
                    .as_ref()
                    .is_some_and(|c| c.w_skull == w_skull);
                if !is_kept {
                    self.skull_cache = Some(model.skull_cache(w_skull));
                }
                let cache = self
                    .skull_cache
                    .as_ref()
                    .expect("the skull cache was built");
                let positions = model.evaluate_with_skull_cache(cache, w_fstt);
                let path = if is_kept {
                    EvaluationPath::SkullCache
                } else {
                    EvaluationPath::NewSkullCache
                };
                (positions, &cache.contracted, path)
            }
            Mode::Skull => {
                let is_kept = self.fstt_cache.as_ref().is_some_and(|c| c.w_fstt == w_fstt);
                if !is_kept {
                    self.fstt_cache = Some(model.fstt_cache(w_fstt));
                }
                let cache = self.fstt_cache.as_ref().expect("the FSTT cache was built");
                let positions = model.evaluate_with_fstt_cache(cache, w_skull);
                let path = if is_kept {
                    EvaluationPath::FsttCache
                } else {
                    EvaluationPath::NewFsttCache
                };
                (positions, &cache.contracted, path)
            }
        };
        let derivative = product(contracted, dw, model.d_vert());
        self.last = Some((w_skull.to_vec(), w_fstt.to_vec()));
        let evaluation = Evaluation {
            positions,
            path,
            seconds: start.elapsed().as_secs_f64(),
        };
        (evaluation, derivative)
    }
}

/// `C w` for a partial contraction `C` (`rows × w.len()`, row-major, f32), accumulated in f64.
///
/// # Panics
/// If `C` is not `rows × w.len()`.
#[track_caller]
fn product(contracted: &[f32], w: &[f64], rows: usize) -> Vec<f32> {
    let r = w.len();
    assert_eq!(contracted.len(), rows * r, "a rows × w.len() contraction");
    if r == 0 {
        return vec![0.0; rows];
    }
    contracted
        .par_chunks(r)
        .with_min_len(4096)
        .map(|row| {
            row.iter()
                .zip(w)
                .map(|(&c, &w)| f64::from(c) * w)
                .sum::<f64>() as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cranio::multilinear::{DataTensor, HosvdOptions};
    use cranio::rng::Rng;

    /// A random 3 × 3 training set of 6 vertices (no structure: every row depends on both
    /// modes).
    fn random_model() -> MultilinearModel {
        let mut rng = Rng::new(11);
        let (n_skin, n_skull, d) = (3, 3, 3);
        let d_vert = 3 * (n_skin + n_skull);
        let mean: Vec<f32> = (0..d_vert).map(|_| 50.0 * rng.normal() as f32).collect();
        let samples = (0..d * d * d_vert)
            .map(|i| mean[i % d_vert] + rng.normal() as f32)
            .collect();
        let design = vec![-1.0, 0.0, 1.0];
        let data = DataTensor {
            n_skin,
            n_skull,
            d_skull: d,
            d_fstt: d,
            mean,
            samples,
            c_skull: design.clone(),
            k_skull: 1,
            c_fstt: design,
            k_fstt: 1,
        };
        MultilinearModel::from_data(&data, &HosvdOptions::default()).unwrap()
    }

    #[test]
    fn slider_moves_use_the_cached_contraction_and_match_eq5() {
        let model = random_model();
        let weights = |cs: f64, cf: f64| {
            (
                model.weights_skull(&[cs]).unwrap(),
                model.weights_fstt(&[cf]).unwrap(),
            )
        };
        let mut evaluator = CachedEvaluator::default();
        let moves = [
            (0.0, 0.0, EvaluationPath::Full),
            (0.0, 0.5, EvaluationPath::NewSkullCache),
            (0.0, 1.5, EvaluationPath::SkullCache),
            (0.7, 1.5, EvaluationPath::NewFsttCache),
            (-0.3, 1.5, EvaluationPath::FsttCache),
            (-0.3, 1.0, EvaluationPath::NewSkullCache),
            (-0.3, -2.0, EvaluationPath::SkullCache),
            (1.0, 1.0, EvaluationPath::Full),
        ];
        for (cs, cf, expected) in moves {
            let (w_skull, w_fstt) = weights(cs, cf);
            let result = evaluator.evaluate(&model, &w_skull, &w_fstt);
            assert_eq!(result.path, expected, "move to ({cs}, {cf})");
            let reference = model.evaluate_naive(&w_skull, &w_fstt);
            let error = result
                .positions
                .iter()
                .zip(&reference)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(error < 1e-3, "move to ({cs}, {cf}): error {error}");
        }
    }

    /// Eq. 5 is affine in one mode's weights while the other's stay, so `X + t·D` from
    /// `evaluate_along` is Eq. 5 at `w + t·dw` for any `t`.
    #[test]
    fn the_derivative_along_one_mode_gives_eq5_along_that_line() {
        let model = random_model();
        let mut evaluator = CachedEvaluator::default();
        let (w_skull, w_fstt) = (
            model.weights_skull(&[0.4]).unwrap(),
            model.weights_fstt(&[-0.6]).unwrap(),
        );
        let cases = [
            (Mode::Fstt, EvaluationPath::NewSkullCache),
            (Mode::Fstt, EvaluationPath::SkullCache),
            (Mode::Skull, EvaluationPath::NewFsttCache),
            (Mode::Skull, EvaluationPath::FsttCache),
        ];
        for (mode, expected) in cases {
            let (at_zero, at_one) = match mode {
                Mode::Fstt => (model.weights_fstt(&[]), model.weights_fstt(&[1.0])),
                Mode::Skull => (model.weights_skull(&[]), model.weights_skull(&[1.0])),
            };
            let dw: Vec<f64> = at_one
                .unwrap()
                .iter()
                .zip(at_zero.unwrap())
                .map(|(a, b)| a - b)
                .collect();
            let (evaluation, derivative) =
                evaluator.evaluate_along(&model, &w_skull, &w_fstt, mode, &dw);
            assert_eq!(evaluation.path, expected);
            assert!(
                derivative.iter().any(|d| d.abs() > 0.1),
                "a derivative that moves vertices"
            );
            for t in [-2.5, 0.0, 1.75] {
                let (mut ws, mut wf) = (w_skull.clone(), w_fstt.clone());
                let moved = if mode == Mode::Fstt { &mut wf } else { &mut ws };
                moved.iter_mut().zip(&dw).for_each(|(w, d)| *w += t * d);
                let reference = model.evaluate_naive(&ws, &wf);
                let error = evaluation
                    .positions
                    .iter()
                    .zip(&derivative)
                    .zip(&reference)
                    .map(|((x, d), r)| (x + t as f32 * d - r).abs())
                    .fold(0.0f32, f32::max);
                assert!(error < 1e-3, "{mode:?} at t = {t}: error {error}");
            }
        }
    }
}
