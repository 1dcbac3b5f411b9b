//! Model-building benchmarks (issue: model building):
//! 1. HOSVD (§5.2) of the paper-size training set (281,088 coordinates × 64 × 32 + mean, f32)
//!    through the mode Gram matrices, beside a dense thin SVD of the skull unfolding on a
//!    1/64 coordinate slice (the full dense SVD would need a 281,088·32 × 64 matrix per mode;
//!    the slice time is scaled linearly as the baseline), and the Eq. 9 linear model of the same
//!    2049 samples (Gram matrix through faer matmul).
//! 2. One training sample (§5.1) at the Bielefeld template size (skull 69k, skin 24.5k
//!    vertices): the sphere-mesh offset at 2 mm and the head fit to it, for both
//!    [`HeadFit`] choices (the default and the closer §4.3 fit; the paper: ≈ 90 s per sample on
//!    4 cores). Skipped with a printed reason when ../shared/data is absent.

use cranio::linear::LinearModel;
use cranio::multilinear::{DataTensor, HosvdOptions, MultilinearModel};
use cranio::pca::{Pca, PcaOptions};
use cranio::phantom::TemplatePair;
use cranio::rng::Rng;
use cranio::training::samples::{Generator, HeadFit, SampleOptions};
use cranio::training::Template;
use cranio_testkit::{format_seconds, shared_data};
use std::collections::BTreeMap;
use std::time::Instant;

/// A bilinear-plus-noise training set: sample (a, b) = mean + Σ_j s_aj S_j + Σ_l f_bl F_l + ε.
fn paper_size_data(seed: u64) -> DataTensor {
    let (n_skin, n_skull, d_skull, d_fstt) = (24_574, 69_122, 64, 32);
    let d_vert = 3 * (n_skin + n_skull);
    let mut rng = Rng::new(seed);
    let modes = 4;
    let fields: Vec<Vec<f32>> = (0..2 * modes)
        .map(|_| (0..d_vert).map(|_| rng.normal() as f32).collect())
        .collect();
    let mean: Vec<f32> = (0..d_vert).map(|_| 100.0 * rng.normal() as f32).collect();
    let cs: Vec<Vec<f32>> = (0..d_skull)
        .map(|_| (0..modes).map(|_| rng.normal() as f32).collect())
        .collect();
    let cf: Vec<Vec<f32>> = (0..d_fstt)
        .map(|_| (0..modes).map(|_| rng.normal() as f32).collect())
        .collect();
    let mut samples = vec![0.0f32; d_vert * d_skull * d_fstt];
    use rayon::prelude::*;
    samples
        .par_chunks_mut(d_vert)
        .enumerate()
        .for_each(|(i, out)| {
            let (a, b) = (i / d_fstt, i % d_fstt);
            let mut noise = Rng::new(seed ^ (i as u64 + 1));
            for (v, o) in out.iter_mut().enumerate() {
                let mut x = mean[v] + 0.01 * noise.normal() as f32;
                for j in 0..modes {
                    x += cs[a][j] * fields[j][v] + cf[b][j] * fields[modes + j][v];
                }
                *o = x;
            }
        });
    DataTensor {
        n_skin,
        n_skull,
        d_skull,
        d_fstt,
        mean,
        samples,
        c_skull: cs.iter().flatten().map(|&c| f64::from(c)).collect(),
        k_skull: modes,
        c_fstt: cf.iter().flatten().map(|&c| f64::from(c)).collect(),
        k_fstt: modes,
    }
}

fn hosvd_benchmark() {
    let started = Instant::now();
    let data = paper_size_data(3);
    println!(
        "training set: {} coordinates × {} × {} (+ mean), f32, generated in {}",
        data.d_vert(),
        data.d_skull,
        data.d_fstt,
        format_seconds(started.elapsed().as_secs_f64())
    );
    let started = Instant::now();
    let (_, report) =
        MultilinearModel::from_data_with_report(&data, &HosvdOptions::default()).unwrap();
    let hosvd = started.elapsed().as_secs_f64();
    println!(
        "HOSVD via mode Gram matrices (2049 samples): {} (reproduction max {:.2e} mm)",
        format_seconds(hosvd),
        report.max_error_mm
    );

    // Baseline: a dense thin SVD of the skull-mode unfolding T_skull (64 × d_vert·32) on a slice
    // of 1/64 of the coordinates, scaled to the full size (SVD cost is linear in the long side).
    let slice = data.d_vert() / 64;
    let d = data.d_vert();
    let unfolding = faer::Mat::from_fn(data.d_skull, slice * data.d_fstt, |a, j| {
        let (v, b) = (j / data.d_fstt, j % data.d_fstt);
        f64::from(data.samples[(a * data.d_fstt + b) * d + v] - data.mean[v])
    });
    let started = Instant::now();
    let svd = unfolding.thin_svd().unwrap();
    std::hint::black_box(svd.S());
    let dense = started.elapsed().as_secs_f64() * 64.0;
    println!(
        "  baseline: dense thin SVD of the skull unfolding, scaled from a 1/64 slice: {} per mode \
         ({:.1}× the whole Gram HOSVD)",
        format_seconds(dense),
        dense / hosvd
    );

    let started = Instant::now();
    let linear = LinearModel::from_data(&data, 96).unwrap();
    println!(
        "linear model (Eq. 9), PCA of 2049 samples, 96 modes: {}",
        format_seconds(started.elapsed().as_secs_f64())
    );
    std::hint::black_box(linear);
}

fn flatten(points: &[cranio::DVec3]) -> Vec<f64> {
    points.iter().flat_map(|p| p.to_array()).collect()
}

fn sample_benchmark() {
    let (Some(skull_path), Some(skin_path)) = (
        shared_data("bielefeld-mean/skull.off"),
        shared_data("bielefeld-mean/skin.off"),
    ) else {
        return;
    };
    let skull = cranio::io::read_mesh(&skull_path).unwrap();
    let skin = cranio::io::read_mesh(&skin_path).unwrap();
    let pair = TemplatePair::from_meshes(skull, skin, BTreeMap::new(), Vec::new(), Vec::new());
    let template = Template {
        derived_masks: Vec::new(),
        skull: pair.skull.clone(),
        skin: pair.skin.clone(),
        masks: pair.masks.clone(),
        skull_landmarks: None,
        skin_landmarks: None,
    };
    let outer = pair.masks["skull_outer"].clone();
    let is_outer = template.flags(&["skull_outer"], template.skull.vertex_count());
    let started = Instant::now();
    let initial = cranio::fstt::initial_radii(
        &template.skull,
        &template.skin,
        &is_outer,
        None,
        &Default::default(),
    )
    .unwrap();
    println!(
        "Bielefeld template: {} skull, {} skin vertices, {} outer; initial radii in {}",
        template.skull.vertex_count(),
        template.skin.vertex_count(),
        outer.len(),
        format_seconds(started.elapsed().as_secs_f64())
    );
    let outer: Vec<u32> = outer
        .into_iter()
        .filter(|&v| initial.radii[v as usize].is_finite())
        .collect();
    // PCA models of two "subjects" (the mean and a scaled copy): one mode each, enough to run
    // the sample code path at full size.
    let scaled = |x: &[f64], s: f64| x.iter().map(|v| v * s).collect::<Vec<_>>();
    let pca = |x: Vec<f64>, s: f64| {
        Pca::fit(&[x.clone(), scaled(&x, s)], &PcaOptions::default()).unwrap()
    };
    let pca_skull = pca(flatten(&template.skull.positions), 1.02);
    let pca_head = pca(flatten(&template.skin.positions), 1.02);
    let radii: Vec<f64> = outer.iter().map(|&v| initial.radii[v as usize]).collect();
    let pca_fstt = pca(radii, 1.1);
    for head_fit in [HeadFit::Pruned, HeadFit::Offset] {
        let generator = Generator::new(
            &template,
            &pca_skull,
            &pca_head,
            &pca_fstt,
            &outer,
            &SampleOptions {
                head_fit,
                ..SampleOptions::default()
            },
            false,
        )
        .unwrap();
        let mut times = Vec::new();
        for (i, c) in [[2.0], [-2.0], [0.0]].iter().enumerate() {
            let started = Instant::now();
            let skull = generator.skull(c);
            let radii = generator.radii(c, template.skull.vertex_count());
            let (_, rms) = generator
                .head(&format!("bench{i}"), &skull, &radii)
                .unwrap();
            let seconds = started.elapsed().as_secs_f64();
            println!(
                "  {head_fit:?} head fit, sample c = {:+.0}: {} (head fit RMS to the offset {rms:.3} mm)",
                c[0],
                format_seconds(seconds)
            );
            times.push(seconds);
        }
        times.sort_by(f64::total_cmp);
        println!(
            "one training sample at Bielefeld size (offset 2 mm + {head_fit:?} head fit): median {} \
             (target ≤ 3 s; paper ≈ 90 s)",
            format_seconds(times[1])
        );
    }
}

fn main() {
    sample_benchmark();
    hosvd_benchmark();
}
