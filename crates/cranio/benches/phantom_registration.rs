//! Registration accuracy on a phantom population (issue: registration, "on phantom
//! observations … surface RMS to the truth ≤ 0.3 mm and vertex-to-truth-vertex RMS ≤ 1 mm, for
//! skull and skin"): the coarse built-in template pair registered to the surface skull scan, the
//! CT skull and the CT skin of subjects 0–9 of two population seeds (re-meshed, noisy, posed),
//! as `tests/registration.rs` does for one subject. The skulls with the defaults from their
//! landmarks; the skin with [`NonrigidOptions::skin`] from the guided start of the CT skull's
//! registration ([`registration::guided_start`], [`registration::InitialAlignment::Guided`]),
//! beside the same preset and the defaults from the skin's landmarks (baselines, same run); all
//! with the template's mandible as an articulated part (the guided skin skips it with the
//! affine iterations).
//!
//! Per subject: surface RMS / vertex-to-truth RMS (truth mm), the latter also on the skin with
//! bone beneath it ([`cranio::fstt::bone_beneath`]: the face and cranium, not the neck), and how
//! far the subject's CT observation is from its truth skin (RMS, observation → truth; 0.16 mm
//! for most subjects: the noise and the marching cubes). Where a heavy subject's lips swell into
//! a slit deeper than the CT resolves, the observation bridges it (up to 10 mm from the truth)
//! and the vertex figures are not a fair measure — such subjects (observation ≥ 0.5 mm from the
//! truth) are marked "off the truth" and counted apart.
//!
//! `cargo bench -p cranio --bench phantom_registration`

#[path = "../tests/common/registration_fixture.rs"]
mod fixture;

use cranio::phantom;
use cranio::registration::{self, NonrigidOptions, RegisterOptions};
use cranio::{DVec3, TriMesh};
use fixture::{matched_landmarks, phantom_subject, surface_rms, vertex_rms};

/// An observation this far (RMS, mm) from its truth skin does not show the truth.
const OFF_THE_TRUTH: f64 = 0.5;

/// (surface RMS, vertex-to-truth RMS, the same on `region`) of `positions` (truth frame).
fn errors(positions: &[DVec3], truth: &TriMesh, region: &[bool]) -> (f64, f64, f64) {
    let (a, b): (Vec<DVec3>, Vec<DVec3>) = (positions.iter().zip(&truth.positions))
        .zip(region)
        .filter(|(_, &k)| k)
        .map(|((p, t), _)| (*p, *t))
        .unzip();
    (
        surface_rms(positions, truth),
        vertex_rms(positions, &truth.positions),
        vertex_rms(&a, &b),
    )
}

#[derive(Default)]
struct Tally {
    correspondence: Vec<f64>,
    surface: Vec<f64>,
    within: usize,
    fair: usize,
    fair_within: usize,
    seconds: Vec<f64>,
}

impl Tally {
    fn add(&mut self, surface: f64, correspondence: f64, is_fair: bool, seconds: f64) {
        self.surface.push(surface);
        self.correspondence.push(correspondence);
        self.within += usize::from(surface <= 0.3 && correspondence <= 1.0);
        self.fair += usize::from(is_fair);
        self.fair_within += usize::from(is_fair && surface <= 0.3 && correspondence <= 1.0);
        self.seconds.push(seconds);
    }

    fn line(&self, name: &str) -> String {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let mut seconds = self.seconds.clone();
        seconds.sort_by(f64::total_cmp);
        format!(
            "{name}: surface / vertex-to-truth RMS mean {:.3} / {:.3} mm; both targets met on \
             {}/{} subjects, on {}/{} with an observation on the truth; registration median {:.2} s",
            mean(&self.surface),
            mean(&self.correspondence),
            self.within,
            self.surface.len(),
            self.fair_within,
            self.fair,
            seconds[seconds.len() / 2]
        )
    }
}

fn main() {
    let pair = phantom::built_in_template(&phantom::TemplateOptions::coarse());
    let landmark_vertices = phantom::LandmarkVertices::new(&pair);
    let beneath = cranio::fstt::bone_beneath(&pair.skin, &pair.skull, 25.0);
    let everywhere = vec![true; pair.skull.vertex_count()];
    let skull_part = pair.mandible.as_ref().map(|m| m.skull_weights.clone());
    let skin_part = pair.skin_mandible_weights();
    // Which scan a case registers to, and how it starts.
    #[derive(Clone, Copy, PartialEq)]
    enum Scan {
        /// The surface skull scan, from its landmarks.
        Skull,
        /// The CT's skull, from its landmarks.
        PairSkull,
        /// The CT's skin, from the guided start of the `PairSkull` case's registration.
        GuidedSkin,
        /// The CT's skin, from its landmarks.
        Skin,
    }
    let cases = [
        (
            "skull, defaults",
            Scan::Skull,
            NonrigidOptions {
                part_weights: skull_part.clone(),
                ..Default::default()
            },
        ),
        (
            "CT skull, defaults",
            Scan::PairSkull,
            NonrigidOptions {
                part_weights: skull_part,
                ..Default::default()
            },
        ),
        (
            "skin, skin preset, guided by the CT skull",
            Scan::GuidedSkin,
            NonrigidOptions::skin(),
        ),
        (
            "skin, skin preset from landmarks (baseline)",
            Scan::Skin,
            NonrigidOptions {
                part_weights: skin_part.clone(),
                ..NonrigidOptions::skin()
            },
        ),
        (
            "skin, defaults from landmarks (baseline)",
            Scan::Skin,
            NonrigidOptions {
                part_weights: skin_part,
                ..Default::default()
            },
        ),
    ];
    for seed in [21u64, 5] {
        let mut tallies: Vec<Tally> = cases.iter().map(|_| Tally::default()).collect();
        for id in 0..10 {
            let (subject, observations) = phantom_subject(&pair, &landmark_vertices, seed, id);
            let skin_scan = &observations.pair_skin;
            let truth_from_skin_scan = skin_scan.scan_from_truth.inverse();
            let observed: Vec<DVec3> = (skin_scan.mesh.positions.iter())
                .map(|&p| truth_from_skin_scan.apply(p))
                .collect();
            let off = surface_rms(&observed, &subject.skin);
            let is_fair = off < OFF_THE_TRUTH;
            let mut line = format!(
                "seed {seed} subject {id}: observation → truth skin {off:.3} mm{}",
                if is_fair { "" } else { " (off the truth)" }
            );
            // The CT skull's registration (scan frame), for the guided skin.
            let mut pair_skull: Option<Vec<DVec3>> = None;
            for ((name, kind, nonrigid), tally) in cases.iter().zip(&mut tallies) {
                let is_skull = matches!(kind, Scan::Skull | Scan::PairSkull);
                let (template, truth, scan, template_landmarks, region) = match kind {
                    Scan::Skull => (
                        &pair.skull,
                        &subject.skull,
                        &observations.skull,
                        &pair.skull_landmarks,
                        &everywhere,
                    ),
                    Scan::PairSkull => (
                        &pair.skull,
                        &subject.skull,
                        &observations.pair_skull,
                        &pair.skull_landmarks,
                        &everywhere,
                    ),
                    Scan::GuidedSkin | Scan::Skin => (
                        &pair.skin,
                        &subject.skin,
                        skin_scan,
                        &pair.skin_landmarks,
                        &beneath,
                    ),
                };
                let started = std::time::Instant::now();
                let mut options = RegisterOptions::default();
                options.icp.iterations = 20;
                options.initial = if *kind == Scan::GuidedSkin {
                    let guide = pair_skull.as_ref().expect("the CT skull comes first");
                    registration::InitialAlignment::Guided(
                        registration::guided_start(
                            &pair.skull,
                            guide,
                            &pair.skin,
                            &Default::default(),
                        )
                        .unwrap(),
                    )
                } else {
                    matched_landmarks(template_landmarks, &scan.landmarks)
                };
                options.nonrigid = Some(nonrigid.clone());
                let r =
                    registration::register(template, &scan.mesh, None, None, &options, &mut |_| {})
                        .unwrap();
                let seconds = started.elapsed().as_secs_f64();
                if *kind == Scan::PairSkull {
                    pair_skull = Some(r.mesh.positions.clone());
                }
                let back = scan.scan_from_truth.inverse();
                let registered: Vec<DVec3> =
                    r.mesh.positions.iter().map(|&p| back.apply(p)).collect();
                let (surface, correspondence, on_region) = errors(&registered, truth, region);
                tally.add(surface, correspondence, is_skull || is_fair, seconds);
                line += &format!("\n  {name}: {surface:.3} / {correspondence:.3} mm");
                if !is_skull {
                    line += &format!(" (bone beneath: {on_region:.3} mm)");
                }
            }
            println!("{line}");
        }
        for ((name, _, _), tally) in cases.iter().zip(&tallies) {
            println!("seed {seed}, {}", tally.line(name));
        }
    }
}
