//! FSTT radii (§4.2) on phantom pairs with known thickness: the truth skull (template topology)
//! against the pair's own CT skin (re-meshed, noisy, posed; mapped back to the truth frame), with
//! the pair's raw skull for a subject whose calvaria is cut. Truth: the exact minimum distance
//! from each outer-skull vertex of the true skull to the true skin (`truth/<id>/radii.txt`,
//! [`cranio::phantom::Subject::radii`]). Initial radii (min distance + harmonic fill) and
//! optimised radii (Eq. 2) are compared with the truth: mean and max absolute error, printed.

use cranio::fstt::{estimate_radii, FsttOptions, FsttRadii, InitialOptions};
use cranio::phantom::{self, LandmarkVertices, ObservationOptions, Population, TemplatePair};
use cranio::TriMesh;

/// Mean, 95th percentile and max of `|radius − truth|` over vertices where `select` holds and
/// both are finite, and how many there are.
fn errors(radii: &[f64], truth: &[f64], select: impl Fn(usize) -> bool) -> [f64; 4] {
    let mut e: Vec<f64> = radii
        .iter()
        .zip(truth)
        .enumerate()
        .filter(|(v, (r, t))| select(*v) && r.is_finite() && t.is_finite())
        .map(|(_, (r, t))| (r - t).abs())
        .collect();
    e.sort_by(f64::total_cmp);
    let n = e.len();
    let mean = e.iter().sum::<f64>() / n.max(1) as f64;
    let p95 = e.get(n * 95 / 100).copied().unwrap_or(0.0);
    [mean, p95, e.last().copied().unwrap_or(0.0), n as f64]
}

struct Case {
    truth: Vec<f64>,
    initial: FsttRadii,
    optimised: FsttRadii,
    has_cut: bool,
}

/// Subject `index`: truth skull, its pair skin (and raw skull when `is_cut`) in the truth frame,
/// radii initial and optimised over the template's `skull_outer` region.
fn case(template: &TemplatePair, population: &Population, index: usize, is_cut: bool) -> Case {
    let subject = population.subject(11, index);
    let options = ObservationOptions {
        skull_voxel: 3.0,
        skin_voxel: 3.0,
        calvaria_cut_fraction: if is_cut { 1.0 } else { 0.0 },
        ..Default::default()
    };
    let observations = phantom::observe(
        &subject,
        &LandmarkVertices::new(template),
        &options,
        11,
        index,
    );
    assert_eq!(observations.has_calvaria_cut, is_cut);
    let back = |scan: &phantom::Scan| -> TriMesh {
        let inverse = scan.scan_from_truth.inverse();
        scan.mesh.map_positions(|p| inverse.apply(p))
    };
    let skin = back(&observations.pair_skin);
    let raw_skull = back(&observations.pair_skull);
    let mut is_outer = vec![false; subject.skull.vertex_count()];
    for &v in &template.masks["skull_outer"] {
        is_outer[v as usize] = true;
    }
    let raw = is_cut.then_some(&raw_skull);
    let run = |is_initial_only: bool| {
        // The truth is the unrestricted minimum distance, so the initial radii are measured the
        // same way ([GBA*18]) rather than over the skin in front of the bone (the default, which
        // differs where the nearest skin point lies behind the bone's tangent plane: up to 8 mm at
        // a few vertices facing nostrils and lips).
        let options = FsttOptions {
            is_initial_only,
            initial: InitialOptions {
                is_front_only: false,
                ..Default::default()
            },
            ..Default::default()
        };
        estimate_radii(&subject.skull, &skin, raw, Some(&is_outer), &options).unwrap()
    };
    Case {
        truth: subject.radii.clone(),
        initial: run(true),
        optimised: run(false),
        has_cut: is_cut,
    }
}

#[test]
fn phantom_radii_match_the_true_thickness_with_and_without_a_calvaria() {
    let template = phantom::built_in_template(&phantom::TemplateOptions::coarse());
    let population = Population::new(&template, &Default::default());
    let cases = [
        case(&template, &population, 0, false),
        case(&template, &population, 1, false),
        case(&template, &population, 2, true),
    ];
    for (index, c) in cases.iter().enumerate() {
        let region = c.truth.iter().filter(|t| t.is_finite()).count();
        let mean_truth = c.truth.iter().filter(|t| t.is_finite()).sum::<f64>() / region as f64;
        println!(
            "subject {index} ({}): {region} outer vertices, mean true thickness {mean_truth:.2} mm",
            if c.has_cut {
                "calvaria cut"
            } else {
                "complete"
            }
        );
        let measured = |v: usize| c.initial.is_measured[v];
        let filled = |v: usize| !c.initial.is_measured[v];
        let mut mean_filled = [0.0; 2];
        for (k, (label, radii)) in [
            ("initial", &c.initial.radii),
            ("optimised", &c.optimised.radii),
        ]
        .into_iter()
        .enumerate()
        {
            let [mean, p95, max, n] = errors(radii, &c.truth, measured);
            println!(
                "  {label:<9} measured: |error| mean {mean:.3}, p95 {p95:.3}, max {max:.3} mm ({n} v)"
            );
            // The pair skin is re-meshed at 3 mm with 0.1 mm noise: most radii are within a few
            // tenths of a millimetre; a handful of vertices (< 1 %) facing thin features the
            // re-meshing rounds off (nostrils, lips) are off by up to ≈ 6 mm. Eq. 2 fits the
            // sphere-mesh surface rather than the min distance (the truth's definition), so it
            // moves radii slightly away from the truth where the skin is matched already.
            let (mean_bound, p95_bound) = [(0.2, 0.8), (0.25, 0.8)][k];
            assert!(mean < mean_bound, "subject {index} {label}: mean {mean}");
            assert!(p95 < p95_bound, "subject {index} {label}: p95 {p95}");
            assert!(max < 7.0, "subject {index} {label}: max {max}");
            if c.has_cut {
                let [mean, p95, max, n] = errors(radii, &c.truth, filled);
                println!(
                    "  {label:<9} filled:   |error| mean {mean:.3}, p95 {p95:.3}, max {max:.3} mm ({n} v)"
                );
                assert!(n > 500.0, "the cut leaves radii to fill: {n}");
                mean_filled[k] = mean;
            }
        }
        if c.has_cut {
            // Harmonic fill is within 0.5 mm on average; Eq. 2 (the skin is complete) improves it.
            assert!(mean_filled[0] < 0.5, "filled, initial: {}", mean_filled[0]);
            assert!(
                mean_filled[1] < 0.6 * mean_filled[0],
                "Eq. 2 improves filled radii: {mean_filled:?}"
            );
        }
        assert!(!c.optimised.states.is_empty());
    }
}
