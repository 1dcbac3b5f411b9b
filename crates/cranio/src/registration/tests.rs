//! Unit tests of the registration internals.

use super::align::moments;
use crate::rng::Rng;
use glam::{DMat3, DVec3};

/// Principal axes of an anisotropic point cloud in a random rotation match the rotation's
/// columns (up to sign), in descending variance; the RMS radius is the analytic one.
#[test]
fn moments_recover_random_principal_axes() {
    let mut rng = Rng::new(11);
    for _ in 0..20 {
        let axis = rng.unit_vec3();
        let rotation = DMat3::from_axis_angle(axis, rng.range(0.0, std::f64::consts::TAU));
        let sigma = DVec3::new(5.0, 3.0, 1.0);
        let points: Vec<DVec3> = [-1.0, 1.0]
            .iter()
            .flat_map(|&s| (0..3).map(move |k| (s, k)))
            .map(|(s, k)| rotation * (s * sigma[k] * DVec3::AXES[k]) + DVec3::new(1.0, 2.0, 3.0))
            .collect();
        let weights = vec![1.0; points.len()];
        let (centroid, axes, radius) = moments(&points, &weights);
        assert!(centroid.distance(DVec3::new(1.0, 2.0, 3.0)) < 1e-12);
        assert!(axes.determinant() > 0.0);
        for k in 0..3 {
            let dot = axes.col(k).dot(rotation.col(k)).abs();
            assert!((dot - 1.0).abs() < 1e-9, "axis {k}: |dot| {dot}");
        }
        // Variance per axis: 2·σ²/6; radius = sqrt(trace).
        let expected = (sigma.length_squared() / 3.0).sqrt();
        assert!((radius - expected).abs() < 1e-9, "{radius} vs {expected}");
    }
}

/// A bumpy sphere (radius ≈ 50 mm, no symmetry an affine map could exploit).
fn bumpy_sphere(subdivisions: u32) -> crate::mesh::TriMesh {
    crate::shapes::icosphere(DVec3::ZERO, 50.0, subdivisions).map_positions(|p| {
        let u = p / 50.0;
        p * (1.0 + 0.08 * (3.0 * u.x + 1.0).sin() * (2.0 * u.y).cos() + 0.05 * (4.0 * u.z).sin())
    })
}

fn nonrigid_options(stiffness: Vec<f64>, affine_iterations: usize) -> super::NonrigidOptions {
    super::NonrigidOptions {
        stiffness,
        affine_iterations,
        ..Default::default()
    }
}

/// The affine iterations alone (no stiffness step) take the template onto an anisotropically
/// scaled and sheared copy of itself, seen through a similarity of scale 1/16, each iteration
/// lowering its energy: the pairs end within 0.05 mm RMS, the vertices within 0.5 mm RMS of
/// their images (from 6 mm; closest-point pairs cannot see the last slide along the smooth
/// bumps).
#[test]
fn affine_iterations_recover_an_affine_deformation() {
    use super::{nonrigid_deform, Stage, TargetSurface, TemplateSurface};
    use crate::procrustes::Similarity;
    let template = bumpy_sphere(4);
    let m = DMat3::from_cols(
        DVec3::new(1.12, 0.04, 0.0),
        DVec3::new(0.0, 0.91, -0.03),
        DVec3::new(0.02, 0.0, 1.05),
    );
    let b = DVec3::new(2.0, -1.5, 3.0);
    let pose = Similarity {
        scale: 1.0 / 16.0,
        rotation: DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 0.7),
        translation: DVec3::new(4.0, 5.0, -6.0),
    };
    let truth: Vec<DVec3> = template.positions.iter().map(|&p| m * p + b).collect();
    let scan = template.map_positions(|p| pose.apply(m * p + b));
    let mut states = Vec::new();
    let result = nonrigid_deform(
        &TemplateSurface::new(template.clone(), None),
        &TargetSurface::new(scan),
        &pose,
        &[],
        &nonrigid_options(Vec::new(), 30),
        &mut |s| states.push(*s),
    )
    .unwrap();
    assert!(!states.is_empty() && states.iter().all(|s| s.stage == Stage::Affine));
    for s in &states {
        assert!(s.energy <= s.energy_start, "{s:?}");
    }
    let rms = |x: &[DVec3]| {
        (x.iter()
            .zip(&truth)
            .map(|(p, t)| p.distance_squared(*t))
            .sum::<f64>()
            / truth.len() as f64)
            .sqrt()
    };
    let last = states.last().unwrap();
    assert!(last.rms < 0.05, "pair RMS {} mm", last.rms);
    let (initial, fitted) = (rms(&template.positions), rms(&result.positions));
    assert!(
        initial > 5.0 && fitted < 0.5,
        "vertex RMS {initial} → {fitted} mm"
    );
    // Without the affine iterations the same schedule-free call leaves the template as it was.
    let unchanged = nonrigid_deform(
        &TemplateSurface::new(template.clone(), None),
        &TargetSurface::new(template.map_positions(|p| pose.apply(m * p + b))),
        &pose,
        &[],
        &nonrigid_options(Vec::new(), 0),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(unchanged.positions, template.positions);
}

/// The schedule on a bumpy sphere deformed by `deform` (a vertex's position and unit normal to
/// its true position; the scan is the deformed sphere): `(vertex RMS to the true positions,
/// final pair RMS, the states)`.
fn deformed_sphere_fit(
    options: &super::NonrigidOptions,
    deform: &dyn Fn(DVec3, DVec3) -> DVec3,
) -> (f64, f64, Vec<super::FitState>) {
    use super::{nonrigid_deform, TargetSurface, TemplateSurface};
    use crate::procrustes::Similarity;
    let template = bumpy_sphere(4);
    let truth: Vec<DVec3> = (template.positions.iter())
        .zip(template.vertex_normals())
        .map(|(&p, n)| deform(p, n))
        .collect();
    let scan = TargetSurface::new(crate::mesh::TriMesh {
        positions: truth.clone(),
        ..template.clone()
    });
    let surface = TemplateSurface::new(template, None);
    let mut states = Vec::new();
    let result = nonrigid_deform(
        &surface,
        &scan,
        &Similarity::identity(),
        &[],
        options,
        &mut |s| states.push(*s),
    )
    .unwrap();
    let vertex_rms = (result
        .positions
        .iter()
        .zip(&truth)
        .map(|(p, t)| p.distance_squared(*t))
        .sum::<f64>()
        / truth.len() as f64)
        .sqrt();
    (vertex_rms, result.rms, states)
}

/// The schedule on a bumpy sphere stretched by different factors along its axes, without the
/// affine iterations (the bending fights the stretch and the template must slide into it):
/// `(vertex RMS to the true stretched positions, final pair RMS, iterations per step)`.
fn stretched_sphere_fit(options: super::NonrigidOptions) -> (f64, f64, Vec<usize>) {
    let options = super::NonrigidOptions {
        affine_iterations: 0,
        ..options
    };
    let stretch = |p: DVec3, _| p * DVec3::new(1.08, 0.94, 1.03);
    let (vertex_rms, pair_rms, states) = deformed_sphere_fit(&options, &stretch);
    let mut per_step = vec![0; options.stiffness.len()];
    for s in states {
        if let super::Stage::Nonrigid { step, .. } = s.stage {
            per_step[step] += 1;
        }
    }
    (vertex_rms, pair_rms, per_step)
}

/// The normal offset ([`super::NonrigidOptions::normal_offset_iterations`]): a bumpy sphere
/// inflated unevenly along its normals (1 mm at the bottom to 5 mm at the top, as soft tissue
/// thickens more where it is thick) is registered nearer the true correspondence with it than
/// without it — the bending of an even inflation of a curved surface is not zero, so without
/// the offset the vertices slide to where the bending is lower — and as close to the surface;
/// each normal-offset iteration lowers its energy. Without the affine iterations: with them
/// (the default) both runs end equally far from the truth, as the affine fit takes the uneven
/// inflation as a shift and stretch that slides the vertices along the surface, which the
/// offset after it cannot undo. On the phantom's heads, whose skull
/// scale needs the affine fit, the offset still gains (`NonrigidOptions::skin`).
#[test]
fn the_normal_offset_follows_an_uneven_inflation() {
    use super::{NonrigidOptions, Stage};
    let inflate = |p: DVec3, n: DVec3| {
        let u = p / 50.0;
        p + n * (1.0 + 4.0 * (u.z * u.z - u.x * u.y).abs())
    };
    let run = |iterations: usize| {
        deformed_sphere_fit(
            &NonrigidOptions {
                normal_offset_iterations: iterations,
                affine_iterations: 0,
                ..NonrigidOptions::default()
            },
            &inflate,
        )
    };
    let (plain, plain_pairs, plain_states) = run(0);
    let (offset, offset_pairs, states) = run(5);
    eprintln!(
        "normal offset: vertex RMS {plain:.3} → {offset:.3} mm, pairs {plain_pairs:.3} → \
         {offset_pairs:.3} mm"
    );
    assert!(plain_states.iter().all(|s| s.stage != Stage::NormalOffset));
    let offset_states: Vec<_> = states
        .iter()
        .filter(|s| s.stage == Stage::NormalOffset)
        .collect();
    assert!(!offset_states.is_empty() && offset_states.len() <= 5);
    assert!(offset_states
        .iter()
        .all(|s| s.energy <= s.energy_start && s.energy.is_finite()));
    // They come first (no affine iterations here) and before the schedule.
    let first = states.iter().position(|s| s.stage == Stage::NormalOffset);
    let first_step = states
        .iter()
        .position(|s| matches!(s.stage, Stage::Nonrigid { .. }));
    assert!(states.iter().all(|s| s.stage != Stage::Affine));
    assert!(first == Some(0) && first < first_step);
    assert!(offset < 0.7 * plain, "vertex RMS {plain} → {offset} mm");
    assert!(
        offset_pairs <= 1.1 * plain_pairs + 0.01,
        "pairs {plain_pairs} → {offset_pairs} mm"
    );
}

/// Anderson acceleration ([`super::NonrigidOptions::acceleration`]): on the stretched sphere
/// ([`stretched_sphere_fit`]) the same schedule with the same number of iterations ends nearer
/// the true correspondence with it than without it, and as close to the surface.
#[test]
fn anderson_acceleration_slides_further_in_the_same_iterations() {
    use super::NonrigidOptions;
    let run = |acceleration: bool| {
        let (vertex, pairs, _) = stretched_sphere_fit(NonrigidOptions {
            acceleration,
            ..Default::default()
        });
        (vertex, pairs)
    };
    let (plain, plain_pairs) = run(false);
    let (accelerated, accelerated_pairs) = run(true);
    eprintln!(
        "Anderson: vertex RMS {plain:.3} → {accelerated:.3} mm, pairs {plain_pairs:.3} → \
         {accelerated_pairs:.3} mm"
    );
    assert!(
        accelerated < 0.95 * plain,
        "vertex RMS {plain} → {accelerated} mm"
    );
    assert!(
        accelerated_pairs <= 1.1 * plain_pairs + 0.01,
        "pairs {plain_pairs} → {accelerated_pairs} mm"
    );
}

/// [`super::NonrigidOptions::first_step_iterations`]: the first step runs that many iterations
/// (the others `iterations_per_step`), and on the stretched sphere the stiff template slides
/// nearer the true correspondence in them and closer to the surface (figures:
/// docs/benchmarks.md, registration unit tests).
#[test]
fn more_first_step_iterations_slide_further() {
    use super::NonrigidOptions;
    let (three, three_pairs, three_steps) = stretched_sphere_fit(NonrigidOptions::default());
    let (ten, ten_pairs, ten_steps) = stretched_sphere_fit(NonrigidOptions {
        first_step_iterations: Some(10),
        ..Default::default()
    });
    eprintln!(
        "first step 3 → 10 iterations: vertex RMS {three:.3} → {ten:.3} mm, pairs \
         {three_pairs:.3} → {ten_pairs:.3} mm"
    );
    assert_eq!(three_steps, vec![3; 5]);
    assert_eq!(ten_steps, vec![10, 3, 3, 3, 3]);
    assert!(ten < 0.5 * three, "vertex RMS {three} → {ten} mm");
    assert!(
        ten_pairs <= 1.1 * three_pairs + 0.01,
        "pairs {three_pairs} → {ten_pairs} mm"
    );
}

/// A flat template (coplanar rest points: the affine fit is singular) skips the affine
/// iterations and still registers by the stiffness schedule.
#[test]
fn a_flat_template_skips_the_affine_fit() {
    use super::{nonrigid_deform, Stage, TargetSurface, TemplateSurface};
    use crate::procrustes::Similarity;
    let template = crate::shapes::grid(12, 12, 2.0);
    let scan = template.map_positions(|p| p + DVec3::new(0.0, 0.0, 0.5));
    let mut states = Vec::new();
    let result = nonrigid_deform(
        &TemplateSurface::new(template.clone(), None),
        &TargetSurface::new(scan),
        &Similarity::identity(),
        &[],
        &nonrigid_options(vec![1.0, 0.2], 10),
        &mut |s| states.push(*s),
    )
    .unwrap();
    assert!(states.iter().all(|s| s.stage != Stage::Affine));
    assert!(result.rms < 0.1, "{}", result.rms);
}

/// Landmark pairs pull their template points: a landmark placed 3 mm along the surface from
/// where the template point is (the scan is the template itself, so the surface alone gives no
/// reason to move) ends closer with a larger landmark weight, and not at all without one.
#[test]
fn landmarks_pull_their_template_points_along_the_surface() {
    use super::{nonrigid_deform, SurfaceLandmark, TargetSurface, TemplateSurface};
    use crate::procrustes::Similarity;
    let template = bumpy_sphere(3);
    let surface = TemplateSurface::new(template.clone(), None);
    let target = TargetSurface::new(template.clone());
    let normals = template.vertex_normals();
    let ids = [0usize, 97, 311, 500];
    let pairs: Vec<(DVec3, DVec3)> = ids
        .iter()
        .map(|&i| {
            let p = template.positions[i];
            let tangent = normals[i].any_orthonormal_vector();
            (p, p + 3.0 * tangent)
        })
        .collect();
    let landmarks = SurfaceLandmark::on_template(&surface, &pairs);
    assert_eq!(landmarks.len(), ids.len());
    let distance = |weight: f64| {
        let options = super::NonrigidOptions {
            landmark_weight: weight,
            affine_iterations: 0,
            ..Default::default()
        };
        let r = nonrigid_deform(
            &surface,
            &target,
            &Similarity::identity(),
            &landmarks,
            &options,
            &mut |_| {},
        )
        .unwrap();
        ids.iter()
            .zip(&pairs)
            .map(|(&i, (_, t))| r.positions[i].distance(*t))
            .sum::<f64>()
            / ids.len() as f64
    };
    let (none, some, strong) = (distance(0.0), distance(1.0), distance(10.0));
    assert!((none - 3.0).abs() < 0.05, "without landmarks: {none} mm");
    assert!(some < none && strong < some, "{none} {some} {strong}");
}

/// The point-to-plane similarity ICP (μ = 0.01) takes a 6°-rotated, 6 %-scaled, shifted start to
/// the exact pose of a posed copy of a bumpy sphere within 40 iterations, each lowering its
/// energy; the point-to-point ICP (μ = 1) from the same start is still 3.3 mm away after them.
#[test]
fn point_to_plane_icp_reaches_the_pose_of_a_posed_copy() {
    use super::{similarity_icp, IcpOptions, TargetSurface, TemplateSurface};
    use crate::procrustes::Similarity;
    let template = bumpy_sphere(4);
    let pose = Similarity {
        scale: 0.5,
        rotation: DMat3::from_axis_angle(DVec3::new(-1.0, 2.0, 0.5).normalize(), 1.1),
        translation: DVec3::new(10.0, -4.0, 7.0),
    };
    let surface = TemplateSurface::new(template.clone(), None);
    let target = TargetSurface::new(template.map_positions(|p| pose.apply(p)));
    let start = pose.compose(&Similarity {
        scale: 1.06,
        rotation: DMat3::from_axis_angle(DVec3::new(0.3, 0.1, 1.0).normalize(), 0.1),
        translation: DVec3::new(1.5, -1.0, 2.0),
    });
    let error = |tangential_weight: f64| {
        let options = IcpOptions {
            iterations: 40,
            relative_tolerance: 0.0,
            tangential_weight: Some(tangential_weight),
            ..Default::default()
        };
        let mut states = Vec::new();
        let result =
            similarity_icp(&surface, &target, start, &options, &mut |s| states.push(*s)).unwrap();
        for s in &states {
            assert!(s.energy <= s.energy_start, "μ {tangential_weight}: {s:?}");
        }
        // Vertex RMS in the template frame between the fitted and the true pose.
        let back = pose.inverse();
        (template
            .positions
            .iter()
            .map(|&p| {
                back.apply(result.target_from_template.apply(p))
                    .distance_squared(p)
            })
            .sum::<f64>()
            / template.vertex_count() as f64)
            .sqrt()
    };
    let (plane, point) = (error(super::icp::AUTOMATIC_TANGENTIAL_WEIGHT), error(1.0));
    assert!(plane < 1e-3, "point-to-plane: {plane} mm from the pose");
    assert!(point > 1.0, "point-to-point: {point} mm from the pose");
}

/// Correspondence searches bounded by an earlier search's closest points
/// ([`super::correspondence::find_correspondences_near`]) find exactly the pairs of an unbounded
/// search, after the template moved and the similarity changed, and with hints of another
/// length.
#[test]
fn bounded_correspondence_searches_find_the_unbounded_pairs() {
    check_bounded_searches(super::correspondence::CorrespondenceHints::default(), true);
}

/// So do the capped hints ([`super::correspondence::CorrespondenceHints::capped`]) on a closed
/// scan, whose far queries all pass the normal test, and after a jump that takes the median
/// beyond the caps (the directions are searched again).
#[test]
fn capped_correspondence_searches_find_the_unbounded_pairs_on_a_closed_scan() {
    check_bounded_searches(
        super::correspondence::CorrespondenceHints::capped(2.0),
        false,
    );
}

/// Bounded searches with `hints` (and the scan cut open when `is_cut`) against unbounded ones:
/// four moves of the template and the similarity, other samples, a 30 mm jump and back.
fn check_bounded_searches(mut hints: super::correspondence::CorrespondenceHints, is_cut: bool) {
    use super::correspondence::{
        find_correspondences, find_correspondences_near, target_samples, CorrespondenceHints,
        CorrespondenceOptions,
    };
    use super::surface::{strided_indices, TargetSurface, TemplateSurface};
    use crate::procrustes::Similarity;
    let mut rng = Rng::new(5);
    let template_mesh = bumpy_sphere(4);
    let pose = Similarity {
        scale: 0.001,
        rotation: DMat3::from_quat(rng.rotation()),
        translation: DVec3::new(0.2, -0.1, 0.3),
    };
    // The scan: a stretched copy in another pose (metres), with some faces cut away.
    let mut scan = template_mesh.map_positions(|p| pose.apply(DVec3::new(1.05, 0.97, 1.0) * p));
    if is_cut {
        scan.faces.retain(|f| f[0] % 7 != 0);
    }
    let target = TargetSurface::new(scan);
    let mut template = TemplateSurface::new(template_mesh.clone(), None);
    let options = CorrespondenceOptions::default();
    let template_samples = strided_indices(template.mesh.vertex_count(), options.max_samples);
    let scan_samples = target_samples(&target, options.max_samples);
    // A bounded search and its pair count; it equals the unbounded one.
    let check = |template: &TemplateSurface,
                 similarity: &Similarity,
                 samples: &[u32],
                 hints: &mut CorrespondenceHints| {
        let found = find_correspondences_near(
            template,
            &target,
            similarity,
            samples,
            &scan_samples,
            &options,
            hints,
        );
        let unbounded = find_correspondences(
            template,
            &target,
            similarity,
            samples,
            &scan_samples,
            &options,
        );
        assert!(
            found.forward == unbounded.forward && found.backward == unbounded.backward,
            "{} / {} pairs found, {} / {} by the unbounded search",
            found.forward.len(),
            found.backward.len(),
            unbounded.forward.len(),
            unbounded.backward.len()
        );
        found.len()
    };
    let mut similarity = pose;
    for step in 0..4 {
        let count = check(&template, &similarity, &template_samples, &mut hints);
        assert!(count > 1000, "step {step}: {count} pairs");
        // Move the template (a smooth wave of up to 2 mm) and the similarity.
        let phase = rng.range(0.0, 6.0);
        template.set_positions(
            template_mesh
                .positions
                .iter()
                .map(|p| *p + 2.0 * (p.x / 20.0 + phase).sin() * DVec3::Z)
                .collect(),
        );
        similarity = similarity.compose(&Similarity {
            scale: 1.01,
            rotation: DMat3::from_rotation_z(0.02),
            translation: DVec3::new(0.5, 0.0, -0.5),
        });
    }
    // Hints of other samples.
    let fewer = &template_samples[..template_samples.len() / 2];
    check(&template, &similarity, fewer, &mut hints);
    // A jump of 30 mm (every pair far beyond the previous bounds) and back.
    let jumped = similarity.compose(&Similarity {
        scale: 1.0,
        rotation: DMat3::IDENTITY,
        translation: DVec3::new(30.0, 0.0, 0.0),
    });
    check(&template, &jumped, fewer, &mut hints);
    check(&template, &similarity, fewer, &mut hints);
}

/// `mesh` with a second part, a small sphere 100 mm away (its vertices after `mesh`'s), and
/// that sphere.
fn with_far_sphere(mesh: &crate::mesh::TriMesh) -> (crate::mesh::TriMesh, crate::mesh::TriMesh) {
    let mut joined = mesh.clone();
    let far = crate::shapes::icosphere(DVec3::new(100.0, 0.0, 0.0), 5.0, 2);
    let offset = joined.vertex_count() as u32;
    joined.positions.extend(&far.positions);
    joined
        .faces
        .extend(far.faces.iter().map(|f| f.map(|v| v + offset)));
    (joined, far)
}

/// The correspondence search of the far-sphere tests: a scan, the default options and
/// samples, the identity pose.
struct IdentitySearch {
    target: super::surface::TargetSurface,
    options: super::correspondence::CorrespondenceOptions,
    scan_samples: Vec<u32>,
}

impl IdentitySearch {
    fn new(scan: crate::mesh::TriMesh) -> Self {
        let target = super::surface::TargetSurface::new(scan);
        let options = super::correspondence::CorrespondenceOptions::default();
        let scan_samples = super::correspondence::target_samples(&target, options.max_samples);
        Self {
            target,
            options,
            scan_samples,
        }
    }

    /// The default template samples of `template`.
    fn template_samples(&self, template: &super::surface::TemplateSurface) -> Vec<u32> {
        super::surface::strided_indices(template.mesh.vertex_count(), self.options.max_samples)
    }

    /// The pairs of `samples`, bounded by (and updating) `hints` when given.
    fn search(
        &self,
        template: &super::surface::TemplateSurface,
        samples: &[u32],
        hints: Option<&mut super::correspondence::CorrespondenceHints>,
    ) -> super::correspondence::Correspondences {
        use super::correspondence::{find_correspondences, find_correspondences_near};
        let pose = crate::procrustes::Similarity::identity();
        let (target, options, scan) = (&self.target, &self.options, &self.scan_samples);
        match hints {
            Some(hints) => {
                find_correspondences_near(template, target, &pose, samples, scan, options, hints)
            }
            None => find_correspondences(template, target, &pose, samples, scan, options),
        }
    }
}

/// Capped searches skip the far queries: a scan with a far second part (a small sphere 40 mm
/// beside an exact copy of the template), the template moved by 0.1 mm after a first search.
/// The far part's samples are beyond the cap (2 × the 1 mm bound) and count as infinitely far,
/// and the pairs are still those of an unbounded search (the bound stays at its 1 mm floor).
#[test]
fn capped_correspondence_searches_skip_far_queries() {
    use super::correspondence::CorrespondenceHints;
    use super::surface::TemplateSurface;
    let template_mesh = bumpy_sphere(3);
    let (scan, far) = with_far_sphere(&template_mesh);
    let setup = IdentitySearch::new(scan);
    let mut template = TemplateSurface::new(template_mesh.clone(), None);
    let template_samples = setup.template_samples(&template);
    let scan_samples = &setup.scan_samples;
    let search =
        |template: &TemplateSurface, samples: &[u32], hints: Option<&mut CorrespondenceHints>| {
            setup.search(template, samples, hints)
        };
    let mut hints = CorrespondenceHints::capped(2.0);
    search(&template, &template_samples, Some(&mut hints));
    template.set_positions(
        template_mesh
            .positions
            .iter()
            .map(|p| *p + 0.1 * DVec3::Z)
            .collect(),
    );
    let capped = search(&template, &template_samples, Some(&mut hints));
    let exact = search(&template, &template_samples, None);
    assert_eq!(capped.forward, exact.forward);
    assert_eq!(capped.backward, exact.backward);
    // The far sphere's samples were searched and dropped.
    assert!(exact.backward.len() + far.vertex_count() <= scan_samples.len());
    assert!(exact.backward.len() > template_mesh.vertex_count() / 2);
    // Hints of other template samples are dropped: that direction is searched by the batched
    // search within the cap, with the same pairs.
    let half = &template_samples[..template_samples.len() / 2];
    let capped = search(&template, half, Some(&mut hints));
    let exact = search(&template, half, None);
    assert_eq!(capped.forward, exact.forward);
    assert_eq!(capped.backward, exact.backward);
    assert!(capped.forward.len() > half.len() / 2);
}

/// A template part the scan lacks (a small sphere 100 mm beside the template, whose copy is the
/// scan) misses the cap in every search. The template starts 3 mm off the scan and comes back
/// in steps, so the bounds and caps shrink and the far queries' [`ScanHint::Beyond`] balls of
/// one search exclude the next cap: those queries are not searched again, and the pairs stay
/// those of an unbounded search. A ball is trusted as it is (a query it excludes gets no
/// answer, even from a lying hint), one that does not exclude the cap is searched.
#[test]
fn queries_known_to_be_beyond_the_cap_are_not_searched_again() {
    use super::correspondence::CorrespondenceHints;
    use super::surface::{ScanHint, TemplateSurface};
    let scan_mesh = bumpy_sphere(3);
    let offset = scan_mesh.vertex_count() as u32;
    let (template_mesh, _) = with_far_sphere(&scan_mesh);
    let setup = IdentitySearch::new(scan_mesh);
    let target = &setup.target;
    let mut template = TemplateSurface::new(template_mesh.clone(), None);
    let template_samples = setup.template_samples(&template);
    let mut hints = CorrespondenceHints::capped(2.0);
    let mut near =
        |template: &TemplateSurface| setup.search(template, &template_samples, Some(&mut hints));
    let shifted = |offset: f64| {
        (template_mesh.positions.iter())
            .map(|p| *p + offset * DVec3::new(0.0, 0.6, 0.8))
            .collect::<Vec<_>>()
    };
    template.set_positions(shifted(3.0));
    near(&template);
    for (step, shift) in [2.0, 1.0, 0.5, 0.4].into_iter().enumerate() {
        template.set_positions(shifted(shift));
        let capped = near(&template);
        let exact = setup.search(&template, &template_samples, None);
        assert_eq!(capped.forward, exact.forward, "step {step}");
        assert_eq!(capped.backward, exact.backward, "step {step}");
        assert!(capped.forward.iter().all(|p| p.vertex < offset));
        assert!(capped.forward.len() > offset as usize / 2);
    }
    let query = [DVec3::new(0.0, 0.0, 1.0) * 60.0];
    let lying = [Some(ScanHint::Beyond {
        query: query[0],
        radius: 1e3,
    })];
    assert!(target.closest_points_near(&query, &lying, Some(100.0))[0].is_none());
    let small = [Some(ScanHint::Beyond {
        query: query[0],
        radius: 1.0,
    })];
    assert!(target.closest_points_near(&query, &small, Some(100.0))[0].is_some());
    // The hints' bookkeeping: a hit is remembered as its point, a miss as the ball of the cap
    // or the ball it inherits, whichever reaches farther; nothing is known after an unbounded
    // miss (an empty scan).
    let p = DVec3::new(1.0, 2.0, 3.0);
    let q = DVec3::new(1.0, 2.0, 5.0);
    assert_eq!(
        ScanHint::after(p, 1.0, Some(q), None),
        Some(ScanHint::On(q))
    );
    assert_eq!(
        ScanHint::after(p, 1.0, None, None),
        Some(ScanHint::Beyond {
            query: p,
            radius: 1.0
        })
    );
    let inherited = ScanHint::Beyond {
        query: q,
        radius: 10.0,
    };
    assert_eq!(
        ScanHint::after(p, 1.0, None, Some(inherited)),
        Some(ScanHint::Beyond {
            query: p,
            radius: 8.0
        })
    );
    assert_eq!(ScanHint::after(p, f64::INFINITY, None, None), None);
}

/// The median of a capped search counts the queries beyond the cap as infinitely far.
#[test]
fn distance_bounds_count_the_queries_beyond_the_cap() {
    use super::correspondence::{distance_bound, CorrespondenceOptions};
    let options = CorrespondenceOptions {
        keep_fraction: 1.0,
        ..Default::default()
    };
    let bound =
        |distances: &[f64], beyond| distance_bound(&mut distances.to_vec(), beyond, &options);
    // 4 × the median, never below 1 mm.
    assert_eq!(bound(&[0.5, 2.0, 3.0], 0), 8.0);
    assert_eq!(bound(&[0.1, 0.2, 0.3], 0), 1.0);
    // Two far queries move the median from the second to the third distance.
    assert_eq!(bound(&[0.5, 2.0, 3.0], 2), 12.0);
    // Half of them far: no finite bound.
    assert_eq!(bound(&[0.5, 2.0], 2), f64::INFINITY);
    assert_eq!(bound(&[], 0), 0.0);
    // Trimming to the closest 60 % of 5 queries keeps the third distance.
    let trimmed = CorrespondenceOptions {
        keep_fraction: 0.6,
        ..options
    };
    assert_eq!(distance_bound(&mut [0.5, 2.0, 3.0], 2, &trimmed), 3.0);
}

/// A factorisation begun on its own thread ([`super::NonrigidSolver::begin_weights`]) while the
/// current factor solves gives the solves of [`super::NonrigidSolver::set_weights`], bit for
/// bit, and the previous weights keep solving until it is finished.
#[test]
fn background_refactorisation_matches_set_weights() {
    use super::NonrigidSolver;
    use crate::solve::Parallelism;
    let mesh = bumpy_sphere(3);
    let n = mesh.vertex_count();
    let mut rng = Rng::new(11);
    let targets: Vec<DVec3> = mesh
        .positions
        .iter()
        .map(|p| *p + DVec3::new(rng.normal(), rng.normal(), rng.normal()))
        .collect();
    let first: Vec<f64> = (0..n).map(|i| 0.05 + (i % 3) as f64 * 0.4).collect();
    let second: Vec<f64> = (0..n).map(|i| 1.0 - (i % 5) as f64 * 0.15).collect();
    let mut reference = NonrigidSolver::new(&mesh, Parallelism::Sequential).unwrap();
    let mut pipelined = reference.clone();
    reference.set_weights(20.0, &first).unwrap();
    let (before, _, _) = reference.solve(&mesh.positions, &targets).unwrap();
    reference.set_weights(1.0, &second).unwrap();
    let (after, _, _) = reference.solve(&mesh.positions, &targets).unwrap();
    pipelined.set_weights(20.0, &first).unwrap();
    for _ in 0..2 {
        let pending = pipelined.begin_weights(1.0, second.clone());
        let (solved, _, _) = pipelined.solve(&mesh.positions, &targets).unwrap();
        assert!(
            solved == before,
            "the current weights solve while the next factor"
        );
        pipelined.finish_weights(pending).unwrap();
        let (solved, _, _) = pipelined.solve(&mesh.positions, &targets).unwrap();
        assert!(
            solved == after,
            "the new weights solve as after set_weights"
        );
        // Back to the first weights, through the spare factor.
        let pending = pipelined.begin_weights(20.0, first.clone());
        pipelined.finish_weights(pending).unwrap();
        let (solved, _, _) = pipelined.solve(&mesh.positions, &targets).unwrap();
        assert!(solved == before);
    }
    assert_eq!(pipelined.factorizations, 5);
    assert!(after != before);
}

/// The articulated part ([`super::NonrigidOptions::part_weights`]): a template of two bumpy
/// spheres (a body and a smaller part beside it, like a cranium and its mandible) seen through
/// an affine map and a similarity of scale 1/16, the part turned by 6° about a hinge between
/// them. The affine iterations alone leave the part's vertices 1.48 mm RMS from their images;
/// with the part's weights its rigid motion follows, each iteration lowering its pairs' energy,
/// and the part ends within 0.3 mm RMS (0.21 mm; the body no farther than before).
#[test]
fn the_part_fit_recovers_a_rotated_part() {
    use super::{nonrigid_deform, NonrigidOptions, Stage, TargetSurface, TemplateSurface};
    use crate::mesh::TriMesh;
    use crate::procrustes::Similarity;
    let body = bumpy_sphere(3);
    let small = bumpy_sphere(3).map_positions(|p| 0.5 * p + DVec3::new(85.0, 0.0, 0.0));
    let offset = body.vertex_count() as u32;
    let template = body.disjoint_union(&small);
    let weights: Vec<f64> = (0..template.vertex_count())
        .map(|v| if v < offset as usize { 0.0 } else { 1.0 })
        .collect();
    let hinge = DVec3::new(55.0, 0.0, 0.0);
    let turn = DMat3::from_axis_angle(DVec3::new(0.2, 1.0, 0.3).normalize(), 6f64.to_radians());
    let m = DMat3::from_cols(
        DVec3::new(1.05, 0.02, 0.0),
        DVec3::new(0.0, 0.96, -0.02),
        DVec3::new(0.01, 0.0, 1.02),
    );
    let b = DVec3::new(1.0, -2.0, 0.5);
    let pose = Similarity {
        scale: 1.0 / 16.0,
        rotation: DMat3::from_axis_angle(DVec3::new(3.0, 1.0, -2.0).normalize(), 1.1),
        translation: DVec3::new(-4.0, 2.0, 7.0),
    };
    let truth: Vec<DVec3> = (template.positions.iter().zip(&weights))
        .map(|(&p, &w)| {
            m * if w > 0.0 {
                hinge + turn * (p - hinge)
            } else {
                p
            } + b
        })
        .collect();
    let scan = TriMesh {
        positions: truth.iter().map(|&p| pose.apply(p)).collect(),
        ..template.clone()
    };
    let run = |part_weights: Option<Vec<f64>>, states: &mut Vec<super::FitState>| {
        let options = NonrigidOptions {
            stiffness: Vec::new(),
            affine_iterations: 30,
            part_weights,
            ..Default::default()
        };
        nonrigid_deform(
            &TemplateSurface::new(template.clone(), None),
            &TargetSurface::new(scan.clone()),
            &pose,
            &[],
            &options,
            &mut |s| states.push(*s),
        )
        .unwrap()
        .positions
    };
    let rms = |x: &[DVec3], range: std::ops::Range<usize>| {
        let n = range.len() as f64;
        (range.map(|i| x[i].distance_squared(truth[i])).sum::<f64>() / n).sqrt()
    };
    let (body_range, part_range) = (0..offset as usize, offset as usize..template.vertex_count());
    let mut affine_states = Vec::new();
    let affine_only = run(None, &mut affine_states);
    let mut states = Vec::new();
    let with_part = run(Some(weights), &mut states);
    assert!(states.len() > affine_states.len());
    for s in &states {
        assert!(
            s.stage == Stage::Affine && s.energy <= s.energy_start,
            "{s:?}"
        );
    }
    let (part_before, part_after) = (
        rms(&affine_only, part_range.clone()),
        rms(&with_part, part_range),
    );
    assert!(
        part_before > 1.0 && part_after < 0.3,
        "part vertex RMS {part_before} → {part_after} mm"
    );
    let body_after = rms(&with_part, body_range.clone());
    assert!(
        body_after <= rms(&affine_only, body_range) + 0.05,
        "body vertex RMS {body_after} mm"
    );
}

/// A cancel flag set before [`super::register`] stops it before any work; set from the state
/// observer at the first alignment, similarity-ICP or nonrigid iteration, it stops the
/// registration with `Cancelled` right after that iteration: no state is reported after it.
#[test]
fn a_cancelled_registration_stops_after_the_iteration_it_is_in() {
    use super::{register, RegisterOptions, RegistrationError, Stage};
    use crate::fit::CancelFlag;
    let template = bumpy_sphere(3);
    let rotation = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 0.4);
    let scan = template.map_positions(|p| 1.1 * (rotation * p) + DVec3::new(3.0, -2.0, 1.0));
    let cancelled = |flag: CancelFlag| RegisterOptions {
        cancel: Some(flag),
        ..RegisterOptions::default()
    };
    let flag = CancelFlag::default();
    flag.cancel();
    let mut states = 0;
    let result = register(&template, &scan, None, None, &cancelled(flag), &mut |_| {
        states += 1
    });
    assert!(matches!(result, Err(RegistrationError::Cancelled)));
    assert_eq!(states, 0);
    let stages: [fn(&Stage) -> bool; 3] = [
        |s| matches!(s, Stage::Alignment),
        |s| matches!(s, Stage::Similarity),
        |s| matches!(s, Stage::Nonrigid { .. }),
    ];
    for (k, is_stage) in stages.into_iter().enumerate() {
        let flag = CancelFlag::default();
        let mut after = None;
        let options = cancelled(flag.clone());
        let result = register(
            &template,
            &scan,
            None,
            None,
            &options,
            &mut |s| match after.as_mut() {
                Some(count) => *count += 1,
                None if is_stage(&s.stage) => {
                    flag.cancel();
                    after = Some(0);
                }
                None => {}
            },
        );
        assert!(
            matches!(result, Err(RegistrationError::Cancelled)),
            "stage {k}: {result:?}"
        );
        assert_eq!(after, Some(0), "stage {k}: states after the cancel");
    }
    // Unset, the same registration runs to its end.
    let flag = CancelFlag::default();
    assert!(register(&template, &scan, None, None, &cancelled(flag), &mut |_| {}).is_ok());
}
