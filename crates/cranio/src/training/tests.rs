use super::*;
use crate::phantom::{built_in_template, write_dataset, DatasetOptions, TemplateOptions};

#[test]
fn design_is_the_full_factorial_plus_the_mean() {
    let design = Design::factorial(3, 2, 2.0);
    assert_eq!(design.skull.len(), 8);
    assert_eq!(design.fstt.len(), 4);
    assert_eq!(design.len(), 33, "the paper's 2^(k_s+k_f) + 1");
    // Every sign pattern once; each column sums to zero (the design is centred).
    let mut seen: Vec<&Vec<f64>> = design.skull.iter().collect();
    seen.dedup();
    assert_eq!(seen.len(), 8);
    for j in 0..3 {
        assert_eq!(design.skull.iter().map(|r| r[j]).sum::<f64>(), 0.0);
        assert!(design.skull.iter().all(|r| r[j].abs() == 2.0));
    }
}

/// A coarse phantom dataset (≈ 3k skull, 2k skin vertices) of `subjects` subjects.
pub(crate) fn coarse_dataset(dir: &std::path::Path, subjects: usize) -> Dataset {
    coarse_dataset_with(dir, subjects, None)
}

/// [`coarse_dataset`], one kind of scan per training subject when `roles` are given.
fn coarse_dataset_with(
    dir: &std::path::Path,
    subjects: usize,
    roles: Option<crate::phantom::Roles>,
) -> Dataset {
    let template = built_in_template(&TemplateOptions::coarse());
    let mut options = DatasetOptions {
        subjects,
        seed: 5,
        test_fraction: 0.0,
        roles,
        ..DatasetOptions::default()
    };
    options.observation.skull_voxel = 4.0;
    options.observation.skin_voxel = 4.0;
    write_dataset(dir, &template, &options, |_| {}).unwrap();
    Dataset::read(dir).unwrap()
}

#[test]
fn build_reproduces_its_samples_and_a_rerun_reuses_every_finished_sample() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = coarse_dataset(&dir.path().join("data"), 5);
    let mut options = BuildOptions::quick(dir.path().join("work"));
    options.skull_modes = 2;
    options.fstt_modes = 1;
    let (model, report) = build_model(&dataset, &options, &|_| {}).unwrap();
    assert_eq!(report.pairs, 5);
    assert_eq!(report.samples, 4 * 2 + 1);
    assert_eq!(report.samples_cached, 0);
    assert!(
        report.reconstruction_max_mm < 1e-3,
        "untruncated HOSVD reproduces the samples: {} mm",
        report.reconstruction_max_mm
    );
    assert!(
        report.head_fit_rms_mean_mm < 2.0,
        "head fits: {}",
        report.head_fit_rms_mean_mm
    );
    // The affine c → w map at the design corners gives (nearly) the corner samples. Exact for a
    // bilinear generator (multilinear::tests); the head fits are not exactly linear in c, which
    // shows in the interaction columns of U, whose geometric weight is small.
    let mlm = &model.multilinear;
    let design = Design::factorial(2, 1, 2.0);
    let (mut worst, mut sum, mut count) = (0.0f64, 0.0f64, 0usize);
    for (a, cs) in design.skull.iter().enumerate() {
        for (b, cf) in design.fstt.iter().enumerate() {
            let mapped = mlm.evaluate(
                &mlm.weights_skull(cs).unwrap(),
                &mlm.weights_fstt(cf).unwrap(),
            );
            let row = |u: &faer::Mat<f64>, i: usize| {
                (0..u.ncols()).map(|k| u[(i, k)]).collect::<Vec<_>>()
            };
            let sample = mlm.evaluate(&row(&mlm.u_skull, a), &row(&mlm.u_fstt, b));
            for (p, q) in mapped.chunks_exact(3).zip(sample.chunks_exact(3)) {
                let d =
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                worst = worst.max(f64::from(d));
                sum += f64::from(d * d);
                count += 1;
            }
        }
    }
    let rms = (sum / count as f64).sqrt();
    println!("X(w(c)) vs the corner samples: RMS {rms:.3} mm, max {worst:.3} mm");
    assert!(
        rms < 0.3 && worst < 3.0,
        "X(w(c)) vs the corners: RMS {rms}, max {worst} mm"
    );
    // Skull and skin of the mean/mean sample are in the template frame and near the template.
    let n_skin = mlm.n_skin;
    let skull_mean: Vec<f32> = mlm.mean[3 * n_skin..].to_vec();
    let template = Template::read(&dataset).unwrap();
    let max_offset = skull_mean
        .chunks_exact(3)
        .zip(&template.skull.positions)
        .map(|(p, q)| (glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64) - *q).length())
        .fold(0.0, f64::max);
    assert!(
        max_offset < 25.0,
        "mean skull {max_offset} mm from the template"
    );

    // A re-run reads everything; with three samples removed it recomputes exactly those.
    let (again, report) = build_model(&dataset, &options, &|_| {}).unwrap();
    assert_eq!(report.samples_cached, 9);
    assert_eq!(again, model, "a resumed build gives the same model");
    let sample_dir = std::fs::read_dir(dir.path().join("work"))
        .unwrap()
        .filter_map(Result::ok)
        .find(|e| e.file_name().to_string_lossy().starts_with("samples-"))
        .unwrap()
        .path();
    let mut files: Vec<_> = std::fs::read_dir(&sample_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    for f in files.iter().take(3) {
        std::fs::remove_file(f).unwrap();
    }
    let recomputed = std::sync::atomic::AtomicUsize::new(0);
    let (third, report) = build_model(&dataset, &options, &|e| {
        if let BuildEvent::Item { cached: false, .. } = e {
            recomputed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    })
    .unwrap();
    assert_eq!(report.samples_cached, 6);
    assert_eq!(
        recomputed.into_inner(),
        3,
        "only the missing samples are recomputed"
    );
    assert_eq!(third, model, "recomputed samples are bit-identical");

    // The offset head fit is a different training set (no sample reused) that follows the
    // offset more closely.
    options.samples.head_fit = HeadFit::Offset;
    let (_, offset_report) = build_model(&dataset, &options, &|_| {}).unwrap();
    assert_eq!(offset_report.samples_cached, 0);
    println!(
        "head fit RMS to the offset: pruned {:.3} mm, offset {:.3} mm",
        report.head_fit_rms_mean_mm, offset_report.head_fit_rms_mean_mm
    );
    assert!(
        offset_report.head_fit_rms_mean_mm < 0.8 * report.head_fit_rms_mean_mm,
        "offset {} vs pruned {} mm",
        offset_report.head_fit_rms_mean_mm,
        report.head_fit_rms_mean_mm
    );
}

#[test]
fn too_few_pairs_are_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = coarse_dataset(&dir.path().join("data"), 2);
    let mut options = BuildOptions::quick(dir.path().join("work"));
    options.subjects = Some(vec![dataset.pairs[0].subject.clone()]);
    let error = build_model(&dataset, &options, &|_| {}).unwrap_err();
    assert!(error.to_string().contains("at least 2"), "{error}");
}

/// DESIGN.md "Files": a user template without masks gets `skull_outer` and `skull_eval` from
/// geometry (`template_masks`), with a warning that says so, and the build succeeds.
#[test]
fn a_template_without_masks_builds_with_masks_derived_from_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let mut dataset = coarse_dataset(&dir.path().join("data"), 3);
    dataset.template.masks.clear();
    let mut options = BuildOptions::quick(dir.path().join("work"));
    options.skull_modes = 1;
    options.fstt_modes = 1;
    let warnings = std::sync::Mutex::new(Vec::new());
    let (model, _) = build_model(&dataset, &options, &|e| {
        if let BuildEvent::Warning(w) = e {
            warnings.lock().unwrap().push(w);
        }
    })
    .unwrap();
    let template = Template::read(&dataset).unwrap();
    let expected =
        crate::template_masks::derive_missing(&template.skull, &template.skin, &Default::default());
    for name in ["skull_outer", "skull_eval"] {
        assert!(!expected[name].is_empty(), "{name} derived empty");
        assert_eq!(model.masks.get(name), Some(&expected[name]), "{name}");
    }
    let warnings = warnings.into_inner().unwrap();
    assert!(
        warnings
            .iter()
            .any(|w| w.contains("skull_eval / skull_outer") && w.contains("derived")),
        "{warnings:?}"
    );
}

/// The skin correction (`skin_bias`) moves every training skin by the same displacement and
/// leaves the skulls alone: the corrected model's mean skin is the uncorrected one plus the
/// pairs' mean residual, its mean skull the same.
#[test]
fn the_skin_correction_moves_the_skins_by_the_pairs_mean_residual() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = coarse_dataset(&dir.path().join("data"), 3);
    let mut options = BuildOptions::quick(dir.path().join("work"));
    options.skull_modes = 1;
    options.fstt_modes = 1;
    options.skin_correction = SkinCorrection::Off;
    let (plain, _) = build_model(&dataset, &options, &|_| {}).unwrap();
    options.skin_correction = SkinCorrection::PairMean;
    let (corrected, _) = build_model(&dataset, &options, &|_| {}).unwrap();
    let n_skin = plain.multilinear.n_skin;
    let (a, b) = (&plain.multilinear.mean, &corrected.multilinear.mean);
    assert_eq!(
        a[3 * n_skin..],
        b[3 * n_skin..],
        "the mean skull is unchanged"
    );
    let shift: Vec<f64> = a[..3 * n_skin]
        .iter()
        .zip(&b[..3 * n_skin])
        .map(|(p, q)| f64::from(q - p))
        .collect();
    let rms = (shift.iter().map(|d| d * d).sum::<f64>() / n_skin as f64).sqrt();
    println!("skin correction: {rms:.3} mm RMS");
    assert!(rms > 0.0, "the correction moves the mean skin");
    // Every sample moves by the same displacement: the corrected core equals the plain one
    // (the centred data do not change), up to f32 rounding of the shifted values.
    let largest = plain
        .multilinear
        .core
        .iter()
        .map(|v| v.abs())
        .fold(0.0f32, f32::max);
    let differs = plain
        .multilinear
        .core
        .iter()
        .zip(&corrected.multilinear.core)
        .map(|(p, q)| (p - q).abs())
        .fold(0.0f32, f32::max);
    assert!(
        differs <= 1e-4 * largest,
        "the core changed by {differs} (largest entry {largest})"
    );
}

/// A head scan in other units and another pose is placed where the same head in the template
/// frame would be: `place_heads` depends on the head's shape only.
#[test]
fn a_head_scan_is_placed_whatever_its_units_and_pose() {
    use crate::procrustes::Similarity;
    use glam::{DMat3, DVec3};
    let template = built_in_template(&TemplateOptions::coarse());
    let skin = &template.skin.positions;
    let n = skin.len();
    // Two pair skins: the template's, and one stretched 4 % along x.
    let stretched: Vec<DVec3> = skin
        .iter()
        .map(|p| *p * DVec3::new(1.04, 1.0, 1.0))
        .collect();
    let pair_skins: Vec<&[DVec3]> = vec![skin, &stretched];
    // A head: the template's skin with a bump, seen on its front half only.
    let head: Vec<DVec3> = skin
        .iter()
        .map(|p| *p + DVec3::new(0.0, 0.0, 3.0 * (-(p.y * p.y) / 900.0).exp()))
        .collect();
    let is_seen: Vec<bool> = skin.iter().map(|p| p.z > 0.0).collect();
    let metres = Similarity {
        scale: 0.001,
        rotation: DMat3::from_euler(glam::EulerRot::XYZ, 0.3, -1.2, 2.0),
        translation: DVec3::new(0.4, -2.0, 1.5),
    };
    let registered = |positions: Vec<DVec3>| pairs::RegisteredHead {
        id: "h1".into(),
        skin: positions,
        is_seen: is_seen.clone(),
        rms: 0.0,
    };
    let excluded = vec![false; n];
    let moved: Vec<DVec3> = head.iter().map(|&p| metres.apply(p)).collect();
    let a = pairs::place_heads(&[registered(head)], &pair_skins, &excluded).unwrap();
    let b = pairs::place_heads(&[registered(moved)], &pair_skins, &excluded).unwrap();
    let worst = a[0]
        .iter()
        .zip(&b[0])
        .map(|(p, q)| p.distance(*q))
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "placements differ by {worst} mm");
    // Placed at the pairs' size: its centroid size is within 1 % of the pairs' mean's.
    let size = |points: &[DVec3]| {
        let c = points.iter().copied().sum::<DVec3>() / points.len() as f64;
        (points.iter().map(|p| p.distance_squared(c)).sum::<f64>() / points.len() as f64).sqrt()
    };
    let mean_size = 0.5 * (size(skin) + size(&stretched));
    assert!((size(&b[0]) / mean_size - 1.0).abs() < 0.01);
}

/// A build with head scans registers them and adds them to the head PCA, one sample each.
#[test]
fn head_scans_join_the_head_pca() {
    let dir = tempfile::tempdir().unwrap();
    let roles = crate::phantom::Roles {
        pairs: 3,
        skull_scans: 0,
        head_scans: 2,
        held_out: 0,
    };
    let dataset = coarse_dataset_with(&dir.path().join("data"), 0, Some(roles));
    let mut build = BuildOptions::quick(dir.path().join("work"));
    build.skull_modes = 1;
    build.fstt_modes = 1;
    build.use_head_scans = true;
    let (_, with) = build_model(&dataset, &build, &|_| {}).unwrap();
    assert_eq!((with.pairs, with.head_scans), (3, 2));
    assert_eq!(
        with.head_pca_modes, 4,
        "3 skins and 2 scans give 4 modes, 3 skins 2"
    );
}
