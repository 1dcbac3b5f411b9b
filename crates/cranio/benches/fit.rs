//! Model-fit benchmark (§5.3 MLM fit, §6 LM fit): a 64 × 32 multilinear model at Bielefeld size
//! (the real mean skin, 24,574 v, and skull, 69,122 v, of `bielefeld-mean/` as `X̄` and template
//! faces; the core is random noise in the Eq. 5 layout — the authors' tensor is not shipped — so
//! the figures are timings and a known answer, not the paper's accuracies; its skull rows are
//! rank one in the FSTT mode, as in every model of §5.1 data) fitted to a ≈ 100k-point skin scan
//! (a model instance, midpoint-subdivided, at a random pose and scale), from a perturbed pose.
//! The default fit (coarse stage, point-to-plane iterations, one final point-to-point
//! iteration) is timed beside two baselines in the same run — the previous default (a
//! 3000-vertex coarse stage, μ = 0.1, no step tolerance) and point-to-point iterations at full
//! resolution (§5.3 as written) — with the Eq. 6 energy each ends at and the RMS distance of the
//! estimated skull from the generating one; then the LM fit (96 modes, the paper's
//! `d = d_skull + d_fstt`) of the same scan (paper: MLM 28–30 s, LM 8–10 s). Then the MLM fitted
//! to a skull instance (skull → face), its skull rows read through their rank-one factor
//! (`multilinear/factor.rs`) beside the same fit reading them from the core. Medians over a few
//! runs.

use cranio::fit::synthetic::random_core_model;
use cranio::fit::{fit_linear, fit_multilinear, CoarseStage, FitOptions, FitWeights};
use cranio::procrustes::Similarity;
use cranio::registration::InitialAlignment;
use cranio::rng::Rng;
use cranio::{DVec3, TriMesh};
use cranio_testkit::{median_seconds, shared_data};
use std::collections::HashMap;

/// The allocator of the `cranio` binary (`crates/cranio-cli/src/main.rs`), so that the timings
/// are those of the tool.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// One midpoint subdivision (4 faces per face, a vertex per edge).
fn subdivide(mesh: &TriMesh) -> TriMesh {
    let mut positions = mesh.positions.clone();
    let mut midpoint: HashMap<(u32, u32), u32> = HashMap::new();
    let mut faces = Vec::with_capacity(4 * mesh.faces.len());
    for f in &mesh.faces {
        let mut m = [0u32; 3];
        for k in 0..3 {
            let (a, b) = (f[k].min(f[(k + 1) % 3]), f[k].max(f[(k + 1) % 3]));
            m[k] = *midpoint.entry((a, b)).or_insert_with(|| {
                positions.push(0.5 * (positions[a as usize] + positions[b as usize]));
                positions.len() as u32 - 1
            });
        }
        faces.push([f[0], m[0], m[2]]);
        faces.push([f[1], m[1], m[0]]);
        faces.push([f[2], m[2], m[1]]);
        faces.push(m);
    }
    TriMesh::new(positions, faces)
}

fn main() {
    let (Some(skin_path), Some(skull_path)) = (
        shared_data("bielefeld-mean/skin.off"),
        shared_data("bielefeld-mean/skull.off"),
    ) else {
        println!("fit: skipped (no ../shared/data/bielefeld-mean)");
        return;
    };
    let skin = cranio::io::read_mesh(&skin_path).unwrap();
    let skull = cranio::io::read_mesh(&skull_path).unwrap();
    let started = std::time::Instant::now();
    let model = random_core_model(&skin, &skull, 64, 32, 96, 0.5, 7);
    let build_seconds = started.elapsed().as_secs_f64();
    let mlm = &model.multilinear;

    // The scan: X(w) at prior draws, subdivided, at a random pose and scale.
    let mut rng = Rng::new(8);
    let draw = |mean: &[f64], sd: &[f64], rng: &mut Rng| -> Vec<f64> {
        mean.iter()
            .zip(sd)
            .map(|(m, s)| m + s * rng.normal())
            .collect()
    };
    let w_s = draw(&mlm.w_mean_skull, &mlm.w_sd_skull, &mut rng);
    let w_f = draw(&mlm.w_mean_fstt, &mlm.w_sd_fstt, &mut rng);
    let x = mlm.evaluate(&w_s, &w_f);
    let instance: Vec<DVec3> = x[..3 * mlm.n_skin]
        .chunks_exact(3)
        .map(|c| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64))
        .collect();
    let pose = Similarity {
        scale: 0.001,
        rotation: glam::DMat3::from_quat(rng.rotation()),
        translation: DVec3::new(0.1, -0.2, 0.05),
    };
    let scan =
        subdivide(&TriMesh::new(instance, skin.faces.clone())).map_positions(|p| pose.apply(p));
    // Start 2 mm / 2° / 2 % off.
    let start = pose.compose(&Similarity {
        scale: 1.02,
        rotation: glam::DMat3::from_rotation_y(2f64.to_radians()),
        translation: DVec3::new(2.0, -1.0, 1.0),
    });
    let options = FitOptions {
        initial: InitialAlignment::Given(start),
        ..Default::default()
    };

    // The generating skull in the scan's frame: what a skull-from-face fit should estimate.
    let truth_skull: Vec<DVec3> = x[3 * mlm.n_skin..]
        .chunks_exact(3)
        .map(|c| pose.apply(DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64)))
        .collect();
    let skull_error_mm = |skull: &TriMesh| {
        let sum: f64 = skull
            .positions
            .iter()
            .zip(&truth_skull)
            .map(|(p, q)| p.distance_squared(*q))
            .sum();
        (sum / truth_skull.len() as f64).sqrt() / pose.scale
    };

    // (iterations, coarse iterations, pair RMS, Eq. 6 energy, scale ratio, skull RMS to the
    // generating skull in mm) of the last run.
    let run = |options: &FitOptions, linear: bool| {
        let mut summary = (0, 0, 0.0, 0.0, 0.0, 0.0);
        let timing = median_seconds(3, || {
            let fit = if linear {
                fit_linear(&model, &scan, options, &mut |_| {})
            } else {
                fit_multilinear(&model, &scan, options, &mut |_| {})
            }
            .unwrap();
            if let FitWeights::Multilinear { skull, .. } = &fit.weights {
                std::hint::black_box(skull.len());
            }
            summary = (
                fit.iterations,
                fit.coarse_iterations,
                fit.rms_mm,
                *fit.energies.last().unwrap(),
                fit.scan_from_model.scale / pose.scale,
                skull_error_mm(&fit.skull),
            );
        });
        (timing, summary)
    };
    let (mlm_timing, fitted) = run(&options, false);
    // Baselines in the same run: the previous default (a 3000-vertex coarse stage, μ = 0.1, the
    // energy test alone), and point-to-point pairs at full resolution throughout (§5.3 as
    // written, with the joint step).
    let previous = FitOptions {
        coarse: Some(CoarseStage {
            vertices: 3000,
            scan_points: 12_000,
            ..CoarseStage::default()
        }),
        point_to_plane: Some(0.1),
        step_tolerance_mm: 0.0,
        ..options.clone()
    };
    let (previous_timing, previous_fit) = run(&previous, false);
    let paper = FitOptions {
        coarse: None,
        point_to_plane: None,
        step_tolerance_mm: 0.0,
        ..options.clone()
    };
    let (paper_timing, old) = run(&paper, false);
    let (lm_timing, lm) = run(&options, true);
    let single_iteration = FitOptions {
        max_iterations: 1,
        coarse: None,
        ..options.clone()
    };
    let one_iteration = median_seconds(3, || {
        fit_multilinear(&model, &scan, &single_iteration, &mut |_| {}).unwrap();
    });

    // Skull → face: the MLM fitted to a skull instance (69k vertices, same pose), with the
    // skull rows read through their rank-one factor (the default, `multilinear/factor.rs`) and,
    // as the baseline in the same run, from the core (1.7 GB per pass).
    let skull_scan = TriMesh::new(
        x[3 * mlm.n_skin..]
            .chunks_exact(3)
            .map(|c| pose.apply(DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64)))
            .collect(),
        skull.faces.clone(),
    );
    let skull_options = FitOptions {
        part: cranio::fit::ModelPart::Skull,
        ..options.clone()
    };
    let unfactored = {
        let mut m = model.clone();
        m.multilinear.skull_factor = None;
        m
    };
    let skull_fit = |model: &cranio::model::CranioModel| {
        let mut summary = (0, 0.0);
        let timing = median_seconds(3, || {
            let fit = fit_multilinear(model, &skull_scan, &skull_options, &mut |_| {}).unwrap();
            summary = (fit.iterations, fit.rms_mm);
        });
        (timing, summary)
    };
    assert!(model.multilinear.skull_factor.is_some());
    let (skull_timing, skull_summary) = skull_fit(&model);
    let (core_timing, core_summary) = skull_fit(&unfactored);
    drop(unfactored);
    println!(
        "fit: MLM 64 × 32 on the Bielefeld mean skin ({} v) + skull ({} v), d_vert {}; RANDOM \
         core (timing and known answer; built in {build_seconds:.2} s); scan {} points (metres, \
         random pose)\n  MLM fit (default): {mlm_timing} ({} coarse + {} full iterations, Eq. 6 \
         E {:.5}, pair RMS {:.3} mm, scale ratio {:.4}, skull {:.4} mm RMS from the generating \
         one)\n  baseline, previous default (3000-vertex coarse stage, μ = 0.1, energy test \
         only): {previous_timing} ({} coarse + {} full iterations, E {:.5}, skull {:.4} mm); \
         ratio {:.2}×\n  baseline, §5.3 (point to point, full resolution): {paper_timing} ({} \
         iterations, E {:.5}, pair RMS {:.3} mm, skull {:.4} mm); ratio {:.2}×\n  one \
         full-resolution iteration incl. setup: {one_iteration}\n  LM fit (96 modes, default): \
         {lm_timing} ({} coarse + {} full iterations, E {:.5}, pair RMS {:.3} mm)   [paper: MLM \
         28–30 s, LM 8–10 s]",
        skin.vertex_count(),
        skull.vertex_count(),
        model.multilinear.d_vert(),
        scan.vertex_count(),
        fitted.1,
        fitted.0,
        fitted.3,
        fitted.2,
        fitted.4,
        fitted.5,
        previous_fit.1,
        previous_fit.0,
        previous_fit.3,
        previous_fit.5,
        previous_timing.median / mlm_timing.median,
        old.0,
        old.3,
        old.2,
        old.5,
        paper_timing.median / mlm_timing.median,
        lm.1,
        lm.0,
        lm.3,
        lm.2,
    );
    println!(
        "  MLM fit to a skull ({} v): {skull_timing} ({} iterations, pair RMS {:.3} mm)\n  \
         baseline, skull rows from the core: {core_timing} ({} iterations, pair RMS {:.3} mm); \
         ratio {:.2}×",
        skull.vertex_count(),
        skull_summary.0,
        skull_summary.1,
        core_summary.0,
        core_summary.1,
        core_timing.median / skull_timing.median,
    );
}
