//! Anderson acceleration of the iterations within a nonrigid stiffness step (a deviation from
//! the paper, docs/decisions.md D5; Zhang, Yao & Deng, *Fast and Robust Iterative Closest
//! Point*, 2021).

use glam::DVec3;

/// The lower clamp of the Anderson coefficient `γ` ([`anderson_step`]): at −1 the next start
/// moves on by at most the last change again (an iteration that converges at a rate `ρ ≤ ½`
/// is extrapolated to its limit). The stiff step's slide along the scan converges slowly
/// (`ρ > ⅓`, where a clamp of −½ bound it), and the slide is where the phantom skins'
/// correspondences were lost (docs/decisions.md D5).
const ANDERSON_MIN_GAMMA: f64 = -1.0;

/// Anderson acceleration with one step of memory of the fixed-point iteration `X ← G(X)` (new
/// pairs, then the solve) within a stiffness step: from `g = G(X)`, `f = g − X` and the step's
/// previous `(g', f')`, `X_next = g − γ (g − g')` with `γ = ⟨f − f', f⟩ / ‖f − f'‖²` (the
/// combination of the last two residuals of least norm), clamped to `[γ_min, ½]`
/// ([`ANDERSON_MIN_GAMMA`]). For a linearly converging iteration (`f ≈ ρ f'`)
/// `γ = ρ / (ρ − 1) < 0`: the next start moves on along the last change.
pub(super) fn anderson_step(
    solved: &[DVec3],
    change: &[DVec3],
    previous: &(Vec<DVec3>, Vec<DVec3>),
) -> Vec<DVec3> {
    let (previous_solved, previous_change) = previous;
    let (mut numerator, mut denominator) = (0.0, 0.0);
    for (f, f_previous) in change.iter().zip(previous_change) {
        let difference = *f - *f_previous;
        numerator += difference.dot(*f);
        denominator += difference.length_squared();
    }
    let gamma = if denominator > 0.0 {
        (numerator / denominator).clamp(ANDERSON_MIN_GAMMA, 0.5)
    } else {
        0.0
    };
    solved
        .iter()
        .zip(previous_solved)
        .map(|(g, g_previous)| *g - gamma * (*g - *g_previous))
        .collect()
}
