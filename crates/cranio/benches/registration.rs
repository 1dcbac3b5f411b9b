//! Registration benchmark: the Bielefeld mean skull (69k v) → the Yahoo skull and the mean skin
//! (24.5k v) → Lee Perry-Smith (automatic alignment, similarity ICP, nonrigid), reporting surface
//! RMS and the nonrigid time beside the similarity-ICP time of the same run and beside the
//! nonrigid time with faer's global parallelism for the Cholesky factorisations and solves (the
//! path before the sequential default), without the Anderson acceleration and with exact
//! (uncapped) correspondence searches (baselines), and the nonrigid stages: assembly + symbolic
//! analysis, one numeric factorisation, one solve (both also with global parallelism; the
//! solve also in turns with faer's sequential loop, the baseline of the two-way split), one
//! correspondence search (and on the deformed template, unbounded beside bounded by the closest
//! points of an earlier search, as the nonrigid iterations do), the template BVH build beside
//! its refit to the deformed template (and the scan → template queries on the refitted tree
//! beside a fresh build of the deformed one). The skin also with its preset
//! ([`NonrigidOptions::skin`]: template → scan pairs up to 10 mm, 10 iterations of the first
//! step, up to 5 normal-offset iterations; beside it the preset without them). The nonrigid
//! variants compared with each other run in turns ([`NONRIGID_RUNS`] rounds), so that the
//! machine's drifting speed falls on all of them alike.

use cranio::registration::correspondence::{
    find_correspondences, find_correspondences_near, target_samples, CorrespondenceHints,
};
use cranio::registration::surface::strided_indices;
use cranio::registration::{
    nonrigid_deform, register, surface_distances, InitialAlignment, NonrigidOptions,
    NonrigidResult, NonrigidSolver, RegisterOptions, TargetSurface, TemplateSurface,
};
use cranio::solve::{CholeskyOptions, Parallelism};
use cranio::spatial::Bvh;
use cranio::{DVec3, TriMesh};
use cranio_testkit::{interleaved_median_seconds, median_seconds, shared_data};

/// Rounds of the nonrigid registration and its baselines, in turns.
const NONRIGID_RUNS: usize = 5;

/// The allocator of the `cranio` binary (`crates/cranio-cli/src/main.rs`), so that the timings
/// are those of the tool.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn case(name: &str, template: &str, target: &str, preset: Option<NonrigidOptions>) {
    let (Some(template_path), Some(target_path)) = (shared_data(template), shared_data(target))
    else {
        return;
    };
    let template = cranio::io::read_mesh(&template_path).unwrap();
    let target = cranio::io::read_mesh(&target_path).unwrap();
    let started = std::time::Instant::now();
    let similarity = register(
        &template,
        &target,
        None,
        None,
        &RegisterOptions {
            nonrigid: None,
            ..Default::default()
        },
        &mut |_| {},
    )
    .unwrap();
    let alignment_seconds = started.elapsed().as_secs_f64();
    let surface = TemplateSurface::new(template.clone(), None);
    let target_surface = TargetSurface::new(target.clone());
    let pose = similarity.target_from_template;
    // nonrigid_deform with each of `variants`, in turns (the machine's speed drifts): the
    // timings and the results, in order.
    let interleaved = |variants: &[NonrigidOptions]| {
        let mut results: Vec<Option<NonrigidResult>> = variants.iter().map(|_| None).collect();
        let timings = interleaved_median_seconds(NONRIGID_RUNS, variants.len(), |k| {
            let result = nonrigid_deform(
                &surface,
                &target_surface,
                &pose,
                &[],
                &variants[k],
                &mut |_| {},
            );
            results[k] = Some(result.unwrap());
        });
        let results: Vec<NonrigidResult> = (results.into_iter())
            .map(|r| r.expect("every variant ran"))
            .collect();
        (timings, results)
    };
    // The default and its baselines: faer's global parallelism, the previous default without
    // the Anderson acceleration, exact correspondence searches (no caps).
    let variants = [
        NonrigidOptions::default(),
        NonrigidOptions {
            parallelism: Parallelism::Global,
            ..Default::default()
        },
        NonrigidOptions {
            acceleration: false,
            ..Default::default()
        },
        NonrigidOptions {
            search_cap: None,
            ..Default::default()
        },
    ];
    let (timings, results) = interleaved(&variants);
    let mut results = results.into_iter();
    let mut next = || results.next().expect("four variants");
    let (sequential, global, plain, exact) = (next(), next(), next(), next());
    let (timing, global_timing, plain_timing, exact_timing) =
        (timings[0], timings[1], timings[2], timings[3]);
    let factorizations = sequential.factorizations;
    let sequential_positions = sequential.positions;
    assert!(
        global.positions == sequential_positions,
        "the result depends on the parallelism"
    );
    let (plain_positions, exact_positions) = (plain.positions, exact.positions);
    let distances_of = |positions: Vec<DVec3>| {
        let mut deformed = surface.clone();
        deformed.set_positions(positions);
        surface_distances(&deformed, &target_surface, &pose).0
    };
    let plain = distances_of(plain_positions);
    let exact = distances_of(exact_positions);
    let preset = preset.map(|options| {
        // Beside it, in turns: the preset without its normal-offset iterations.
        let plain = NonrigidOptions {
            normal_offset_iterations: 0,
            ..options.clone()
        };
        let (timings, results) = interleaved(&[options, plain]);
        let (timing, plain_timing) = (timings[0], timings[1]);
        let mut results = results.into_iter();
        let positions = results.next().expect("two variants").positions;
        let plain_positions = results.next().expect("two variants").positions;
        let (d, plain) = (distances_of(positions), distances_of(plain_positions));
        format!(
            "\n  with the {name} preset: {timing}; RMS scan→registered {:.3} mm, registered→scan \
             {:.3} mm\n  baseline, the preset without its normal-offset iterations: \
             {plain_timing}; {:.3} / {:.3} mm",
            d.target_to_registered_rms,
            d.registered_to_target_rms,
            plain.target_to_registered_rms,
            plain.registered_to_target_rms
        )
    });
    let mut deformed_mesh = template.clone();
    deformed_mesh.positions = sequential_positions;
    let stages = stage_timings(&surface, &target_surface, &pose, &deformed_mesh);
    let full = register(
        &template,
        &target,
        None,
        None,
        &RegisterOptions {
            initial: InitialAlignment::Given(pose),
            ..Default::default()
        },
        &mut |_| {},
    )
    .unwrap();
    println!(
        "{name}: {} template v, {} scan v; scale {:.5}\n  automatic alignment + similarity ICP: {:.2} s \
         (baseline); similarity RMS scan→template {:.3} mm, template→scan {:.3} mm\n  \
         nonrigid: {timing} ({} factorisations, sequential Cholesky: the default), baseline \
         with faer's global parallelism {global_timing}; after nonrigid RMS scan→registered {:.3} mm, \
         registered→scan {:.3} mm (template-frame mm)\n  baseline, the previous default \
         (no Anderson acceleration): {plain_timing}; RMS scan→registered {:.3} mm, registered→scan {:.3} mm\n  \
         baseline, exact searches (no caps): {exact_timing}; RMS scan→registered {:.3} mm, \
         registered→scan {:.3} mm{}\n  {stages}",
        template.vertex_count(),
        target.vertex_count(),
        pose.scale,
        alignment_seconds,
        similarity.distances.target_to_registered_rms,
        similarity.distances.registered_to_target_rms,
        factorizations,
        full.distances.target_to_registered_rms,
        full.distances.registered_to_target_rms,
        plain.target_to_registered_rms,
        plain.registered_to_target_rms,
        exact.target_to_registered_rms,
        exact.registered_to_target_rms,
        preset.unwrap_or_default(),
    );
}

/// Median times of the nonrigid stages (see the module docs).
fn stage_timings(
    surface: &TemplateSurface,
    target: &TargetSurface,
    pose: &cranio::procrustes::Similarity,
    deformed: &TriMesh,
) -> String {
    let mut solver = None;
    let assembly = median_seconds(3, || {
        solver = Some(NonrigidSolver::new(&surface.mesh, Parallelism::Sequential).unwrap());
    });
    let n = surface.mesh.vertex_count();
    let coefficients = vec![1.0; n];
    let rest = surface.mesh.positions.clone();
    let factor_and_solve = |solver: &mut NonrigidSolver| {
        let factor = median_seconds(3, || solver.set_weights(1.0, &coefficients).unwrap());
        let solve = median_seconds(3, || {
            solver.solve(&rest, &rest).unwrap();
        });
        (factor, solve)
    };
    let mut solver = solver.unwrap();
    let (factor, solve) = factor_and_solve(&mut solver);
    let (global_factor, global_solve) =
        factor_and_solve(&mut NonrigidSolver::new(&surface.mesh, Parallelism::Global).unwrap());
    // The two-way split solve against faer's sequential loop, in turns.
    let mut unsplit = NonrigidSolver::with_options(
        &surface.mesh,
        CholeskyOptions {
            parallelism: Parallelism::Sequential,
            split_solves: false,
            ..Default::default()
        },
    )
    .unwrap();
    unsplit.set_weights(1.0, &coefficients).unwrap();
    let timings = interleaved_median_seconds(9, 2, |k| {
        let solver = if k == 0 { &mut solver } else { &mut unsplit };
        solver.solve(&rest, &rest).unwrap();
    });
    let (split_solve, unsplit_solve) = (timings[0], timings[1]);
    let options = NonrigidOptions::default().correspondences;
    let template_samples = strided_indices(n, options.max_samples);
    let scan_samples = target_samples(target, options.max_samples);
    let search = median_seconds(3, || {
        find_correspondences(
            surface,
            target,
            pose,
            &template_samples,
            &scan_samples,
            &options,
        );
    });
    // The same search on the deformed template bounded by the closest points of a search on the
    // rest shape (the whole nonrigid motion: the worst case) and on the deformed shape itself
    // (a converged iteration): the pairs are those of the unbounded search.
    let deformed_surface = TemplateSurface::new(deformed.clone(), None);
    let search_on = |surface: &TemplateSurface, hints: &mut CorrespondenceHints| {
        find_correspondences_near(
            surface,
            target,
            pose,
            &template_samples,
            &scan_samples,
            &options,
            hints,
        )
    };
    let bounded = |from: &TemplateSurface| {
        let mut hints = CorrespondenceHints::default();
        search_on(from, &mut hints);
        let mut pairs = None;
        let timing = median_seconds(3, || {
            pairs = Some(search_on(&deformed_surface, &mut hints.clone()));
        });
        (timing, pairs.unwrap())
    };
    let mut unbounded_pairs = None;
    let unbounded = median_seconds(3, || {
        unbounded_pairs = Some(find_correspondences(
            &deformed_surface,
            target,
            pose,
            &template_samples,
            &scan_samples,
            &options,
        ));
    });
    let (from_rest, rest_pairs) = bounded(surface);
    let (from_same, same_pairs) = bounded(&deformed_surface);
    let unbounded_pairs = unbounded_pairs.unwrap();
    for pairs in [&rest_pairs, &same_pairs] {
        assert!(
            pairs.rms() == unbounded_pairs.rms() && pairs.len() == unbounded_pairs.len(),
            "bounded searches found other pairs"
        );
    }
    let bvh = median_seconds(3, || {
        Bvh::new(&surface.mesh);
    });
    // The rest-shape tree refitted to the deformed template (repeated refits redo the same work).
    let mut refitted = surface.bvh.clone();
    let refit = median_seconds(3, || refitted.refit(deformed));
    let fresh = Bvh::new(deformed);
    let template_from_target = pose.inverse();
    let scan: Vec<DVec3> = scan_samples
        .iter()
        .map(|&i| template_from_target.apply(target.mesh.positions[i as usize]))
        .collect();
    let on_refitted = median_seconds(3, || refitted.closest_points(&scan, None));
    let on_fresh = median_seconds(3, || fresh.closest_points(&scan, None));
    format!(
        "stages: assembly + analysis {assembly}; factorisation {factor} (global parallelism \
         {global_factor}); solve {solve} (global parallelism {global_solve}; in turns, the \
         two-way split solve {split_solve} vs faer's sequential loop {unsplit_solve}); \
         correspondences {search}; on the deformed template {unbounded}, bounded by the \
         points of a search on the rest shape {from_rest} or on the deformed shape \
         {from_same} (same pairs); template BVH build {bvh}, refit to the deformed template \
         {refit}; scan → deformed template queries on the refitted tree {on_refitted}, on a \
         fresh build {on_fresh}"
    )
}

fn main() {
    case(
        "skull",
        "bielefeld-mean/skull.off",
        "yahoo-skull/skull.obj",
        None,
    );
    case(
        "skin",
        "bielefeld-mean/skin.off",
        "lee-perry-smith/LeePerrySmith.obj",
        Some(NonrigidOptions::skin()),
    );
}
