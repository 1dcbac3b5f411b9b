//! Eq. 5 for the viewer's sliders, with the partial contractions cached.
//!
//! A slider moves either skull or FSTT coordinates. After the first move of an FSTT slider the
//! evaluator keeps `B(w_skull) = M ×_skull w_skull` ([`SkullCache`]), so each further FSTT move
//! is `X̄ + B w_fstt` (one `d_vert × r_fstt` product); after the first move of a skull slider it
//! keeps `A(w_fstt)` ([`FsttCache`]) and each further skull move is `X̄ + A w_skull`. A change of
//! both at once (reset, random face) is one full evaluation.

use cranio::multilinear::{FsttCache, MultilinearModel, SkullCache};
use std::time::Instant;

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
}
