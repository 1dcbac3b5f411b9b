//! Named population presets: a [`PopulationOptions`] and an [`ObservationOptions`] per family, so
//! that benchmarks measure on several generators and nothing is tuned to one (issue #28).
//!
//! - [`PopulationPreset::Default`]: today's phantom population ([`PopulationOptions::default`],
//!   [`ObservationOptions::default`]).
//! - [`PopulationPreset::ScatteredRbf`]: the variation of issue #28's outside generator.
//! - [`PopulationPreset::Articulated`]: mandible rotation, strong regional tissue change,
//!   partial scans.
//! - [`PopulationPreset::PlaneWaves`]: the issue's variation with a warp family cranio was not
//!   tuned against (plane waves instead of Gaussian RBFs).
//!
//! The preset's [`name`](PopulationPreset::name) is written to `dataset.json`
//! (`generator.population`) for every preset but the default, whose files stay as they were.

use super::observe::ObservationOptions;
use super::population::{PopulationOptions, Warp};

/// A named population family (module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PopulationPreset {
    #[default]
    Default,
    ScatteredRbf,
    Articulated,
    PlaneWaves,
}

impl PopulationPreset {
    pub const ALL: [Self; 4] = [
        Self::Default,
        Self::ScatteredRbf,
        Self::Articulated,
        Self::PlaneWaves,
    ];

    /// The name on the command line and in `dataset.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Default => "default",
            Self::ScatteredRbf => "scattered-rbf",
            Self::Articulated => "articulated",
            Self::PlaneWaves => "plane-waves",
        }
    }

    /// The preset named `name` ([`Self::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The preset's subjects:
    /// - `Default`: [`PopulationOptions::default`];
    /// - `ScatteredRbf`: anisotropic scale σ = 3.5 % per axis, 12 Gaussian RBFs at random centres
    ///   with widths uniform in 25–60 mm and amplitudes σ = 2.5 mm per axis, no mandible
    ///   rotation, body-weight factor σ = 18 % (log), regional log-thickness σ = 12 %;
    /// - `Articulated`: scale σ = 3.5 %, lattice RBFs on a finer 4³ lattice with σ = 2 mm, mandible
    ///   rotation σ = 4° in [−1.5°, 8°], body weight σ = 22 %, regional σ = 20 % on a 5³ lattice;
    /// - `PlaneWaves`: `ScatteredRbf` with the displacement replaced by 6 plane waves of
    ///   wavelengths uniform in 150–400 mm, per-axis spread 2.5 mm.
    ///
    /// All keep the tissue-change safeguards (floor, cap, clearance, unfolding).
    pub fn population(self) -> PopulationOptions {
        let scattered = PopulationOptions {
            scale_sigma: 0.035,
            displacement_sigma: 2.5,
            warp: Warp::ScatteredRbf {
                centers: 12,
                width_range: [25.0, 60.0],
            },
            mandible_sigma_degrees: 0.0,
            weight_sigma: 0.18,
            regional_sigma: 0.12,
            ..PopulationOptions::default()
        };
        match self {
            Self::Default => PopulationOptions::default(),
            Self::ScatteredRbf => scattered,
            Self::Articulated => PopulationOptions {
                displacement_sigma: 2.0,
                displacement_lattice: 4,
                warp: Warp::Lattice,
                mandible_sigma_degrees: 4.0,
                mandible_range_degrees: [-1.5, 8.0],
                weight_sigma: 0.22,
                regional_sigma: 0.20,
                regional_lattice: 5,
                ..PopulationOptions::default()
            },
            Self::PlaneWaves => PopulationOptions {
                warp: Warp::PlaneWaves {
                    waves: 6,
                    wavelength_range: [150.0, 400.0],
                },
                ..scattered
            },
        }
    }

    /// The preset's scans:
    /// - `Default`: [`ObservationOptions::default`];
    /// - `ScatteredRbf` and `PlaneWaves`: every scan re-meshed to ~45 % of its truth's vertices,
    ///   0.15 mm noise along the normals, random rigid poses (up to 30°, ±100 mm), all CT skulls
    ///   complete, face scans in mm at scale 1;
    /// - `Articulated`: re-meshed to ~35 %, 0.2 mm noise, half the CT skulls without calvaria,
    ///   face scans narrowed to a 75° cone (less of the cheeks and jaw), the default's scale mix.
    pub fn observation(self) -> ObservationOptions {
        let issue = ObservationOptions {
            noise_sigma: 0.15,
            vertex_fraction: Some(0.45),
            calvaria_cut_fraction: 0.0,
            metre_fraction: 0.0,
            rescaled_fraction: 0.0,
            ..ObservationOptions::default()
        };
        match self {
            Self::Default => ObservationOptions::default(),
            Self::ScatteredRbf | Self::PlaneWaves => issue,
            Self::Articulated => ObservationOptions {
                noise_sigma: 0.2,
                vertex_fraction: Some(0.35),
                calvaria_cut_fraction: 0.5,
                face_cone_degrees: 75.0,
                ..ObservationOptions::default()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::TriMesh;
    use crate::phantom::population::{Displacement, Population};
    use crate::phantom::TemplatePair;
    use crate::phantom::{built_in_template, observe, LandmarkVertices, TemplateOptions};
    use glam::DVec3;
    use std::sync::OnceLock;

    fn coarse() -> &'static TemplatePair {
        static PAIR: OnceLock<TemplatePair> = OnceLock::new();
        PAIR.get_or_init(|| built_in_template(&TemplateOptions::coarse()))
    }

    /// The fraction of `truth`'s vertex count that `scan` has.
    fn vertex_ratio(scan: &TriMesh, truth: &TriMesh) -> f64 {
        scan.vertex_count() as f64 / truth.vertex_count() as f64
    }

    #[test]
    fn names_round_trip() {
        for preset in PopulationPreset::ALL {
            assert_eq!(PopulationPreset::from_name(preset.name()), Some(preset));
        }
        assert_eq!(PopulationPreset::from_name("none"), None);
    }

    #[test]
    fn scattered_rbf_has_the_issues_variation_and_scans() {
        let pair = coarse();
        let preset = PopulationPreset::ScatteredRbf;
        let options = preset.population();
        let population = Population::new(pair, &options);
        let k = 4.0;
        for index in 0..24 {
            let subject = population.subject(7, index);
            let s = subject.parameters.scale;
            assert!(
                (s - DVec3::ONE).abs().max_element() <= k * 0.035,
                "scale {s} beyond ±{k}·3.5 %"
            );
            assert_eq!(subject.parameters.mandible_degrees, 0.0);
            let Displacement::ScatteredRbf(field) = population.deformation(7, index).displacement
            else {
                panic!("not a scattered RBF field");
            };
            assert_eq!(field.centers.len(), 12);
            assert!(field.widths.iter().all(|w| (25.0..=60.0).contains(w)));
        }
        let subject = population.subject(7, 0);
        let seen = observe(
            &subject,
            &LandmarkVertices::new(pair),
            &preset.observation(),
            7,
            0,
        );
        for (scan, truth) in [
            (&seen.pair_skull.mesh, &subject.skull),
            (&seen.pair_skin.mesh, &subject.skin),
            (&seen.skull.mesh, &subject.skull),
        ] {
            let ratio = vertex_ratio(scan, truth);
            assert!((0.40..=0.50).contains(&ratio), "re-meshed to {ratio}");
        }
        assert!(!seen.has_calvaria_cut);
        assert_eq!(seen.head.scan_from_truth.scale, 1.0);
    }

    #[test]
    fn articulated_rotates_the_mandible_within_its_range() {
        let pair = coarse();
        let options = PopulationPreset::Articulated.population();
        let population = Population::new(pair, &options);
        let angles: Vec<f64> = (0..40)
            .map(|i| population.subject(3, i).parameters.mandible_degrees)
            .collect();
        assert!(angles.iter().all(|a| (-1.5..=8.0).contains(a)));
        let mean = angles.iter().sum::<f64>() / angles.len() as f64;
        let sd = (angles.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / 39.0).sqrt();
        // Wider than the default's 2° spread (clamped at −1.5°, so below 4°).
        assert!(sd > 2.0, "mandible spread {sd}°");
    }

    #[test]
    fn plane_waves_are_smooth_and_skull_and_skin_share_them() {
        let pair = coarse();
        let options = PopulationOptions {
            // No tissue change: the skin is the deformed template skin.
            weight_sigma: 0.0,
            regional_sigma: 0.0,
            ..PopulationPreset::PlaneWaves.population()
        };
        let population = Population::new(pair, &options);
        let skull_weights = &pair.mandible.as_ref().unwrap().skull_weights;
        let skin_weights = pair.skin_mandible_weights().unwrap();
        let mut squares = 0.0;
        let subjects = 8;
        for index in 0..subjects {
            let subject = population.subject(5, index);
            let phi = population.deformation(5, index);
            assert!(matches!(phi.displacement, Displacement::PlaneWaves(_)));
            for (mesh, weights, truth) in [
                (&pair.skull, skull_weights, &subject.skull),
                (&pair.skin, &skin_weights, &subject.skin),
            ] {
                for ((p, w), q) in mesh.positions.iter().zip(weights).zip(&truth.positions) {
                    assert!(phi.apply(*p, *w).distance(*q) < 1e-9);
                }
            }
            // Smooth: the displacement's Jacobian (central differences) is far from folding.
            let h = 0.5;
            for p in pair.skin.positions.iter().step_by(7) {
                let d = phi.displacement.at(*p);
                squares += d.length_squared() / 3.0;
                for axis in [DVec3::X, DVec3::Y, DVec3::Z] {
                    let column = (phi.displacement.at(*p + h * axis)
                        - phi.displacement.at(*p - h * axis))
                        / (2.0 * h);
                    assert!(column.length() < 0.3, "gradient {column} at {p}");
                }
            }
        }
        let samples = subjects * pair.skin.positions.iter().step_by(7).count();
        let spread = (squares / samples as f64).sqrt();
        assert!((1.0..5.0).contains(&spread), "per-axis spread {spread} mm");
    }
}
