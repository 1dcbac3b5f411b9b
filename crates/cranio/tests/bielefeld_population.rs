//! Reconstruction on a population made on the authors' mean template (issue #28's yardstick,
//! small enough for CI): `cranio demo`'s pipeline as a library user runs it. The phantom's
//! `scattered-rbf` family (the variation: anisotropic scale, scattered Gaussian-RBF warps,
//! global and regional tissue change, re-meshed noisy scans in random poses) on
//! `shared/data/bielefeld-mean` (skipped, saying so, when absent): 12 subjects, 6 CT pairs train
//! a `--quick` model (3 × 2 sampled modes), the other 6 are reconstructed both ways by the MLM,
//! the LM and the mean (similarity only) with automatic alignment.
//!
//! The bounds are the aims, weakened to what six training pairs can show: in both
//! directions the model beats doing nothing (the mean's RMS), face → skull significantly (the
//! paired 95 % interval of MLM − mean below zero), and the MLM is not significantly worse than
//! the LM (the interval of MLM − LM reaches zero or below). No held-out subject may fail, and no
//! estimate may be a wrong pose (centimetres off; a right pose with wrong weights is millimetres).

use cranio::eval::reconstruction::{
    evaluate_subject, summarize, DirectionSummary, Method, TemplateLandmarks,
};
use cranio::io::dataset::Dataset;
use cranio::phantom::{write_dataset, DatasetOptions, PopulationPreset, TemplatePair};
use cranio::training::{build_model, BuildOptions, Template};
use cranio_testkit::shared_data;
use std::collections::BTreeMap;

/// An estimate farther than this (RMS on its evaluation mask, mm) is a wrong pose or a diverged
/// fit, not a poor fit: the population's own skulls and skins differ from the mean by less.
const WRONG_POSE_MM: f64 = 10.0;

fn method(
    summary: &DirectionSummary,
    method: Method,
) -> &cranio::eval::reconstruction::MethodSummary {
    summary
        .methods
        .iter()
        .find(|m| m.method == method)
        .expect("every method is summarised")
}

#[test]
fn a_quick_model_beats_the_mean_on_a_bielefeld_template_population() {
    let (Some(skull), Some(skin)) = (
        shared_data("bielefeld-mean/skull.off"),
        shared_data("bielefeld-mean/skin.off"),
    ) else {
        return;
    };
    let template = TemplatePair::from_meshes(
        cranio::io::read_mesh(&skull).expect("the Bielefeld skull reads"),
        cranio::io::read_mesh(&skin).expect("the Bielefeld skin reads"),
        BTreeMap::new(),
        Vec::new(),
        Vec::new(),
    );
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("phantom");
    let options = DatasetOptions {
        subjects: 12,
        seed: 1,
        test_fraction: 0.5,
        ..DatasetOptions::with_preset(PopulationPreset::ScatteredRbf)
    };
    write_dataset(&data, &template, &options, |_| {}).expect("the population is written");
    let dataset = Dataset::read(&data).expect("the dataset reads");
    let mut build = BuildOptions::quick(dir.path().join("work"));
    build.subjects = Some(dataset.train.clone());
    let (model, _) = build_model(&dataset, &build, &|_| {}).expect("the model builds");
    let files = Template::read(&dataset).expect("the template reads");
    let landmarks = TemplateLandmarks {
        skull: files.skull_landmarks.clone(),
        skin: files.skin_landmarks.clone(),
    };
    let results: Vec<_> = dataset
        .test
        .iter()
        .map(|subject| {
            evaluate_subject(&model, &dataset, subject, &landmarks)
                .unwrap_or_else(|e| panic!("held-out subject {subject}: {e}"))
        })
        .collect();
    for result in &results {
        for estimate in result.face_to_skull.iter().chain(&result.skull_to_face) {
            assert!(
                estimate.stats.rms < WRONG_POSE_MM,
                "subject {}: {:?} estimate {:.1} mm off",
                result.subject,
                estimate.method,
                estimate.stats.rms
            );
        }
    }
    let summary = summarize(&results);
    eprintln!("{}", summary.table());
    for direction in [&summary.face_to_skull, &summary.skull_to_face] {
        let mlm = method(direction, Method::Multilinear);
        assert!(
            mlm.ratio_to_mean < 1.0,
            "{}: MLM {:.3} mm is no better than the mean's ({:.3} of it)",
            direction.direction,
            mlm.rms_mean_mm,
            mlm.ratio_to_mean
        );
        let versus_linear = direction
            .multilinear_versus_linear
            .as_ref()
            .expect("six subjects give an interval");
        assert!(
            versus_linear.low <= 0.0,
            "{}: the MLM is significantly worse than the LM ({:+.3} [{:+.3}, {:+.3}] mm)",
            direction.direction,
            versus_linear.mean_difference,
            versus_linear.low,
            versus_linear.high
        );
    }
    let face_to_skull = method(&summary.face_to_skull, Method::Multilinear);
    let versus_mean = face_to_skull
        .versus_mean
        .as_ref()
        .expect("six subjects give an interval");
    assert!(
        versus_mean.high < 0.0,
        "face → skull: MLM − mean {:+.3} [{:+.3}, {:+.3}] mm is not significantly below zero",
        versus_mean.mean_difference,
        versus_mean.low,
        versus_mean.high
    );
}
