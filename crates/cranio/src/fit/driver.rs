//! The block-coordinate loop of §5.3 shared by the MLM and the LM (see the module docs of
//! [`crate::fit`]), and the two public entry points.

use super::blocks::{affine_rows, BlockModel, MultilinearSubset};
use super::joint::{joint_step, JointInput, JointTrust};
use super::posterior::{
    model_normals, robust_noise_sigma, vertex_sigmas, weight_covariance, with_fstt_prior,
    AtOptimum, Posterior,
};
use super::quadratic::VertexQuadratic;
use super::sample::uniform_subsample;
use super::trust::{bounded_similarity_step, centroid, check_explained, check_finite, scale_range};
use super::weights::{solve_block, BlockPrior, Pairs};
use super::{
    CancelFlag, Fit, FitError, FitOptions, FitState, FitWeights, JointStep, ModelPart, PoseUpdate,
    Step, StepEnergy,
};
use crate::mesh::cluster::cluster_vertices;
use crate::mesh::TriMesh;
use crate::model::CranioModel;
use crate::procrustes::Similarity;
use crate::registration::correspondence::{
    find_correspondences_near, CorrespondenceHints, Correspondences, Directions,
};
use crate::registration::surface::{strided_indices, TargetSurface, TemplateSurface};
use crate::registration::{
    automatic_alignment_cancellable, landmark_alignment, InitialAlignment, RegistrationError,
};
use glam::DVec3;
use rayon::prelude::*;
use std::ops::Range;

/// The fitted part of the model: its vertex range in `X`, faces (part-local) and pruning mask.
pub(crate) struct PartGeometry {
    pub first_vertex: usize,
    pub vertex_count: usize,
    pub faces: Vec<[u32; 3]>,
    pub is_excluded: Vec<bool>,
}

impl PartGeometry {
    pub fn rows(&self) -> Range<usize> {
        3 * self.first_vertex..3 * (self.first_vertex + self.vertex_count)
    }
}

/// The part's geometry, after checking the bundle's consistency.
pub(crate) fn part_geometry(
    model: &CranioModel,
    n_skin: usize,
    n_skull: usize,
    options: &FitOptions,
) -> Result<PartGeometry, FitError> {
    let check = |faces: &[[u32; 3]], n: usize, name: &str| {
        if faces.iter().flatten().any(|&v| v as usize >= n) {
            return Err(FitError::BadModel(format!(
                "a {name} face refers past the {n} {name} vertices"
            )));
        }
        Ok(())
    };
    check(&model.skin_faces, n_skin, "skin")?;
    check(&model.skull_faces, n_skull, "skull")?;
    let shifted = || {
        model
            .skull_faces
            .iter()
            .map(|f| f.map(|v| v + n_skin as u32))
    };
    let (first_vertex, vertex_count, faces): (usize, usize, Vec<[u32; 3]>) = match options.part {
        ModelPart::Skin => (0, n_skin, model.skin_faces.clone()),
        ModelPart::Skull => (n_skin, n_skull, model.skull_faces.clone()),
        ModelPart::Both => (
            0,
            n_skin + n_skull,
            model.skin_faces.iter().copied().chain(shifted()).collect(),
        ),
    };
    if faces.is_empty() {
        return Err(FitError::NoSurface(match options.part {
            ModelPart::Skull => "skull",
            _ => "skin",
        }));
    }
    let mut is_excluded = vec![false; vertex_count];
    let names = options
        .masks
        .clone()
        .unwrap_or_else(|| options.part.default_masks());
    for name in &names {
        let Some(indices) = model.masks.get(name) else {
            continue;
        };
        let (offset, n) = if name.starts_with("skull_") {
            (n_skin, n_skull)
        } else {
            (0, n_skin)
        };
        for &v in indices {
            if v as usize >= n {
                return Err(FitError::BadModel(format!(
                    "mask {name} refers to vertex {v} of {n}"
                )));
            }
            let global = offset + v as usize;
            if (first_vertex..first_vertex + vertex_count).contains(&global) {
                is_excluded[global - first_vertex] = true;
            }
        }
    }
    Ok(PartGeometry {
        first_vertex,
        vertex_count,
        faces,
        is_excluded,
    })
}

/// Coordinates (`3n`) → points.
pub(crate) fn to_points(x: &[f64]) -> Vec<DVec3> {
    x.chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]))
        .collect()
}

/// The kept pairs in part-local corners (forward pairs: a vertex; backward: a surface point),
/// point to plane about the model's normals (vertex or face) with tangential weight `plane`.
fn pairs_of(found: &Correspondences, surface: &TemplateSurface, plane: Option<f64>) -> Pairs {
    let mut pairs = Pairs::default();
    for p in &found.forward {
        pairs.corners.push(([p.vertex; 3], [1.0, 0.0, 0.0]));
        pairs.targets.push(p.target);
        pairs.weights.push(1.0);
        if plane.is_some() {
            pairs
                .normals
                .push(surface.vertex_normals[p.vertex as usize]);
        }
    }
    for p in &found.backward {
        pairs
            .corners
            .push((surface.mesh.faces[p.triangle as usize], p.barycentric));
        pairs.targets.push(p.target);
        pairs.weights.push(p.weight);
        if plane.is_some() {
            pairs
                .normals
                .push(surface.face_normals[p.triangle as usize]);
        }
    }
    pairs.tangential = plane.unwrap_or(1.0);
    pairs
}

/// RMS over the vertices of `S_before⁻¹(S_after(x_after)) − x_before`: how far an iteration
/// moved the part relative to the scan, in the model's mm (`x` are part coordinates, `S` the
/// `scan_from_model` similarities).
fn motion_mm(x_before: &[f64], before: &Similarity, x_after: &[f64], after: &Similarity) -> f64 {
    let to_before = before.inverse().compose(after);
    let (a, b) = (to_points(x_before), to_points(x_after));
    let sum: f64 = a
        .iter()
        .zip(&b)
        .map(|(p, q)| to_before.apply(*q).distance_squared(*p))
        .sum();
    (sum / a.len().max(1) as f64).sqrt()
}

/// What the loop returns.
struct LoopResult {
    weights: Vec<Vec<f64>>,
    /// The part's coordinates at `weights`.
    x: Vec<f64>,
    scan_from_model: Similarity,
    /// The scale the trust region was centred on.
    reference_scale: f64,
    energies: Vec<f64>,
    rms: f64,
    /// `Σ_w` over its columns, the robust `σ` and the pair count ([`FitOptions::posterior`]).
    posterior: Option<LoopPosterior>,
}

/// The weights' Laplace covariance at the end of a loop (`posterior.rs`).
struct LoopPosterior {
    covariance: Vec<f64>,
    columns: Vec<(usize, usize)>,
    noise_sigma: f64,
    pairs: usize,
    seconds: f64,
}

fn check_scan(scan: &TriMesh) -> Result<(), FitError> {
    if scan.positions.is_empty() {
        return Err(FitError::EmptyScan);
    }
    if let Some(i) = scan.positions.iter().position(|p| !p.is_finite()) {
        return Err(FitError::NonFiniteScan(i));
    }
    Ok(())
}

/// What the weight-block steps of one iteration read.
struct BlockContext<'a> {
    model: &'a dyn BlockModel,
    priors: &'a [BlockPrior],
    rows: Range<usize>,
    quadratic: &'a VertexQuadratic,
    pairs: &'a Pairs,
    mean: &'a [f64],
}

/// The §5.3 block steps for fixed pairs: each weight block by its exact Tikhonov solve;
/// updates `weights`, `x` and appends to `steps`.
fn block_steps(
    context: &BlockContext<'_>,
    weights: &mut [Vec<f64>],
    x: &mut Vec<f64>,
    steps: &mut Vec<StepEnergy>,
) -> Result<(), FitError> {
    for (block, prior) in context.priors.iter().enumerate() {
        let jacobian = context.model.jacobian(block, weights, context.rows.clone());
        weights[block] = solve_block(
            context.quadratic,
            context.pairs,
            context.mean,
            &jacobian,
            prior,
            &weights[block],
        )?;
        *x = affine_rows(context.mean, &jacobian, &weights[block]);
        let regularization: f64 = context
            .priors
            .iter()
            .zip(weights.iter())
            .map(|(p, w)| p.energy(w))
            .sum();
        steps.push(StepEnergy {
            step: context.model.step(block),
            energy: context.pairs.fit_energy(x) + regularization,
        });
    }
    Ok(())
}

/// Which loop of a fit runs, and the scale its trust region is centred on.
#[derive(Clone, Copy, Debug)]
struct LoopStage {
    is_coarse: bool,
    /// The initial alignment's scale (`None`: this loop's own initial similarity's).
    reference_scale: Option<f64>,
}

/// Block-coordinate descent (similarity, then each block) alternated with new pairs.
fn fit_blocks(
    model: &dyn BlockModel,
    part: &PartGeometry,
    initial_weights: Vec<Vec<f64>>,
    target: &TargetSurface,
    options: &FitOptions,
    stage: LoopStage,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<LoopResult, FitError> {
    let is_coarse = stage.is_coarse;
    let scan = &target.mesh;
    let rows = part.rows();
    let priors: Vec<BlockPrior> = (0..model.block_count())
        .map(|b| {
            let (mean, mut spread) = model.prior(b);
            // A skull says nothing about the soft tissue: w_fstt stays at its prior mean (the
            // mean FSTT, §6.1), so that the skin of a skull fit is the mean-FSTT face.
            if options.part == ModelPart::Skull && model.step(b) == Step::FsttWeights {
                spread.iter_mut().for_each(|s| *s = 0.0);
            }
            BlockPrior::new(mean, spread, options.regularization, options.fixed_spread)
        })
        .collect();
    let regularization =
        |w: &[Vec<f64>]| -> f64 { priors.iter().zip(w).map(|(p, w)| p.energy(w)).sum() };
    let mut weights = initial_weights;
    let mean = model.mean(rows.clone());
    let initial_jacobians = model.jacobians(&weights, rows.clone());
    let mut x = affine_rows(&mean, &initial_jacobians[0], &weights[0]);
    let mut surface = TemplateSurface::new(
        TriMesh::new(to_points(&x), part.faces.clone()),
        Some(&part.is_excluded),
    );
    let mut similarity = match &options.initial {
        InitialAlignment::Automatic => {
            automatic_alignment_cancellable(
                &surface,
                target,
                &options.automatic,
                options.cancel.as_ref(),
                &mut |_| {},
            )
            .map_err(|e| match e {
                RegistrationError::Cancelled => FitError::Cancelled,
                e => FitError::Alignment(e.to_string()),
            })?
            .target_from_template
        }
        InitialAlignment::Landmarks { template, target } => {
            landmark_alignment(template, target).map_err(|e| FitError::Alignment(e.to_string()))?
        }
        InitialAlignment::Given(s) => *s,
        InitialAlignment::Guided(_) => {
            unreachable!("fit_stages turns a guided start into its similarity")
        }
    };
    let reference_scale = stage.reference_scale.unwrap_or(similarity.scale);
    let (start, scale_range) = scale_range(&similarity, reference_scale, centroid(&x), options);
    similarity = start;
    let mut correspondence_options = options.correspondences;
    if scan.is_point_cloud() && correspondence_options.directions == Directions::Both {
        correspondence_options.directions = Directions::TargetToTemplate;
    }
    let template_samples = strided_indices(part.vertex_count, correspondence_options.max_samples);
    let scan_samples = uniform_subsample(&scan.positions, options.max_scan_points);

    // The blocks' Jacobians at the current weights, when known (joint steps carry them along).
    let mut jacobians: Option<Vec<Vec<f64>>> = Some(initial_jacobians);
    let mut energies = Vec::new();
    let mut rms = f64::NAN;
    let mut previous = f64::INFINITY;
    // Point-to-plane pairs until converged, then point to point (module docs); the pose
    // update of point-to-plane pairs is the joint step's.
    let mut plane = options
        .point_to_plane
        .filter(|_| options.joint != JointStep::Off);
    let mut is_final = false;
    // Each iteration's closest points bound the next one's searches (same pairs, faster).
    let mut hints = CorrespondenceHints::default();
    // The last iteration's pairs (the posterior is taken at them).
    let mut last_pairs: Option<Pairs> = None;
    for iteration in 0..options.max_iterations {
        if !is_coarse && iteration + 1 == options.max_iterations {
            // The last iteration is point to point even if point to plane has not converged.
            plane = None;
        }
        if iteration > 0 {
            surface.set_positions(to_points(&x));
        }
        let found = find_correspondences_near(
            &surface,
            target,
            &similarity,
            &template_samples,
            &scan_samples,
            &correspondence_options,
            &mut hints,
        );
        if found.len() < 3 {
            return Err(FitError::NoCorrespondences {
                iteration,
                count: found.len(),
            });
        }
        let mut pairs = pairs_of(&found, &surface, plane);
        let (x_before, similarity_before) = (x.clone(), similarity);
        let mut steps = vec![StepEnergy {
            step: Step::Correspondences,
            energy: pairs.fit_energy(&x) + regularization(&weights),
        }];

        if options.pose == PoseUpdate::Similarity && plane.is_none() {
            let model_points = pairs.model_points(&x);
            // Γ multiplies the targets' scale, so scan_from_model's scale s becomes s / s_Γ.
            let gamma_range = (
                similarity.scale / scale_range.1,
                similarity.scale / scale_range.0,
            );
            let gamma = bounded_similarity_step(&pairs, &model_points, gamma_range)?;
            pairs.targets.iter_mut().for_each(|y| *y = gamma.apply(*y));
            similarity = similarity.compose(&gamma.inverse());
            steps.push(StepEnergy {
                step: Step::Similarity,
                energy: pairs.fit_energy(&x) + regularization(&weights),
            });
        }

        let quadratic = VertexQuadratic::new(&pairs, part.vertex_count);
        let context = BlockContext {
            model,
            priors: &priors,
            rows: rows.clone(),
            quadratic: &quadratic,
            pairs: &pairs,
            mean: &mean,
        };
        let mut blocks_done = false;
        if options.joint != JointStep::Only {
            block_steps(&context, &mut weights, &mut x, &mut steps)?;
            jacobians = None;
            blocks_done = true;
        }
        if options.joint != JointStep::Off {
            let mut current = match jacobians.take() {
                Some(j) => j,
                None => model.jacobians(&weights, rows.clone()),
            };
            let energy = steps.last().map_or(f64::INFINITY, |s| s.energy);
            let update = joint_step(&JointInput {
                model,
                rows: rows.clone(),
                pairs: &pairs,
                quadratic: &quadratic,
                x: &x,
                jacobians: &current,
                priors: &priors,
                weights: &weights,
                has_pose: options.pose == PoseUpdate::Similarity,
                energy,
                trust: JointTrust {
                    // log s_new = log s − δs must stay in log(scale_range).
                    log_scale_step: (
                        (similarity.scale / scale_range.1).ln().min(0.0),
                        (similarity.scale / scale_range.0).ln().max(0.0),
                    ),
                    max_step_sigma: options.trust.max_step_sigma,
                },
            })?;
            match update {
                Some(update) => {
                    weights = update.weights;
                    x = update.x;
                    pairs
                        .targets
                        .iter_mut()
                        .for_each(|y| *y = update.gamma.apply(*y));
                    similarity = similarity.compose(&update.gamma.inverse());
                    if let Some(terms) = update.terms {
                        for (j, change) in current.iter_mut().zip(&terms.jacobian_changes) {
                            j.par_iter_mut()
                                .zip(change.par_iter())
                                .for_each(|(j, c)| *j += update.t * c);
                        }
                    }
                    jacobians = Some(current);
                    steps.push(StepEnergy {
                        step: Step::Joint,
                        energy: update.energy,
                    });
                }
                None if !blocks_done => {
                    // Far from the optimum (e.g. no prior, the bilinear model at its mean) the
                    // Gauss–Newton step may not lower E at any length; the block steps always do.
                    block_steps(&context, &mut weights, &mut x, &mut steps)?;
                }
                None => {
                    jacobians = Some(current);
                    steps.push(StepEnergy {
                        step: Step::Joint,
                        energy,
                    });
                }
            }
        }
        let fit = pairs.fit_energy(&x);
        let energy = fit + regularization(&weights);
        check_finite(iteration, &weights, &similarity, energy)?;
        let step_mm = motion_mm(&x_before, &similarity_before, &x, &similarity);
        rms = fit.sqrt();
        energies.push(energy);
        on_state(&FitState {
            iteration,
            is_coarse,
            is_point_to_plane: plane.is_some(),
            correspondences: pairs.len(),
            steps,
            energy,
            rms,
            step_mm,
            scan_from_model: similarity,
            weights: weights.clone(),
        });
        if options
            .cancel
            .as_ref()
            .is_some_and(CancelFlag::is_cancelled)
        {
            return Err(FitError::Cancelled);
        }
        let stop = is_final;
        last_pairs = Some(pairs);
        if stop {
            break;
        }
        let is_converged = (previous - energy).abs()
            <= options.relative_tolerance * energy.max(f64::MIN_POSITIVE)
            || step_mm <= options.step_tolerance_mm;
        if is_converged {
            if plane.is_none() || is_coarse {
                break;
            }
            // Converged point to plane: one point-to-point iteration ends the fit (module docs).
            plane = None;
            is_final = true;
        }
        previous = energy;
    }
    let posterior = match last_pairs {
        Some(pairs) if options.posterior && !is_coarse => {
            let started = std::time::Instant::now();
            let quadratic = VertexQuadratic::new(&pairs, part.vertex_count);
            let jacobians = match jacobians {
                Some(j) => j,
                None => model.jacobians(&weights, rows.clone()),
            };
            let noise_sigma = robust_noise_sigma(&pairs, &x);
            let (covariance, columns) = weight_covariance(
                &AtOptimum {
                    pairs: &pairs,
                    quadratic: &quadratic,
                    x: &x,
                    jacobians: &jacobians,
                    priors: &priors,
                    has_pose: options.pose == PoseUpdate::Similarity,
                },
                noise_sigma,
            )?;
            Some(LoopPosterior {
                covariance,
                columns,
                noise_sigma,
                pairs: pairs.len(),
                seconds: started.elapsed().as_secs_f64(),
            })
        }
        _ => None,
    };
    Ok(LoopResult {
        weights,
        x,
        scan_from_model: similarity,
        reference_scale,
        energies,
        rms,
        posterior,
    })
}

/// What [`fit_stages`] returns: the full-resolution loop's result and the coarse iterations.
struct StagesResult {
    full: LoopResult,
    coarse_iterations: usize,
}

/// The coarse stage's model: `model` restricted to a vertex clustering of the part's mean shape.
fn coarse_model<'a>(
    model: &dyn BlockModel,
    select: &SelectVertices<'a>,
    part: &PartGeometry,
    stage: &super::CoarseStage,
) -> (Box<dyn BlockModel + 'a>, PartGeometry) {
    let mean = TriMesh::new(to_points(&model.mean(part.rows())), part.faces.clone());
    let clustered = cluster_vertices(&mean, stage.vertices);
    let global: Vec<usize> = clustered
        .vertices
        .iter()
        .map(|&v| part.first_vertex + v as usize)
        .collect();
    let coarse_part = PartGeometry {
        first_vertex: 0,
        vertex_count: clustered.vertices.len(),
        faces: clustered.faces,
        is_excluded: clustered
            .vertices
            .iter()
            .map(|&v| part.is_excluded[v as usize])
            .collect(),
    };
    (select(&global), coarse_part)
}

/// Restricts a model to a list of model vertices.
type SelectVertices<'a> = dyn Fn(&[usize]) -> Box<dyn BlockModel + 'a> + Sync + 'a;

/// The coarse stage ([`super::CoarseStage`]) when it applies, then the full-resolution loop
/// from its pose and weights. `select` restricts the model to a list of model vertices.
fn fit_stages(
    model: &dyn BlockModel,
    select: &SelectVertices<'_>,
    part: &PartGeometry,
    initial_weights: Vec<Vec<f64>>,
    scan: &TriMesh,
    options: &FitOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<StagesResult, FitError> {
    check_scan(scan)?;
    // A deformed start gives the fit its pose only (the shape comes from the model): the
    // similarity of the part's mean shape to it, for the coarse stage's subset too.
    let guided;
    let options = match &options.initial {
        InitialAlignment::Guided(start) => {
            if start.len() != part.vertex_count {
                return Err(FitError::Alignment(format!(
                    "the guided start has {} vertices but the model part {}",
                    start.len(),
                    part.vertex_count
                )));
            }
            let mean = to_points(&model.mean(part.rows()));
            let pose = crate::procrustes::fit_similarity(&mean, start, None)
                .map_err(|e| FitError::Alignment(e.to_string()))?;
            guided = FitOptions {
                initial: InitialAlignment::Given(pose),
                ..options.clone()
            };
            &guided
        }
        _ => options,
    };
    let coarse = options
        .coarse
        .filter(|c| c.vertices > 0 && part.vertex_count >= c.min_part_vertices.max(2 * c.vertices));
    // The scan's BVH and the coarse model (a vertex clustering of the mean) side by side.
    let (target, coarse_setup) = rayon::join(
        || TargetSurface::new(scan.clone()),
        || coarse.map(|stage| coarse_model(model, select, part, &stage)),
    );
    let (Some(stage), Some((coarse_model, coarse_part))) = (coarse, coarse_setup) else {
        let full = fit_blocks(
            model,
            part,
            initial_weights,
            &target,
            options,
            LoopStage {
                is_coarse: false,
                reference_scale: None,
            },
            on_state,
        )?;
        return Ok(StagesResult {
            full,
            coarse_iterations: 0,
        });
    };
    let coarse_options = FitOptions {
        max_iterations: stage.max_iterations,
        relative_tolerance: stage.relative_tolerance,
        max_scan_points: stage.scan_points.min(options.max_scan_points),
        point_to_plane: options.point_to_plane.map(|_| stage.tangential_weight),
        ..options.clone()
    };
    let coarse_result = fit_blocks(
        coarse_model.as_ref(),
        &coarse_part,
        initial_weights,
        &target,
        &coarse_options,
        LoopStage {
            is_coarse: true,
            reference_scale: None,
        },
        on_state,
    )?;
    let full_options = FitOptions {
        initial: InitialAlignment::Given(coarse_result.scan_from_model),
        ..options.clone()
    };
    let full = fit_blocks(
        model,
        part,
        coarse_result.weights,
        &target,
        &full_options,
        LoopStage {
            is_coarse: false,
            reference_scale: Some(coarse_result.reference_scale),
        },
        on_state,
    )?;
    Ok(StagesResult {
        full,
        coarse_iterations: coarse_result.energies.len(),
    })
}

/// Skin and skull meshes of `X` (model frame coordinates `x`, all rows) in the scan's frame.
fn meshes(
    model: &CranioModel,
    n_skin: usize,
    x: &[f64],
    s: &Similarity,
) -> (Vec<DVec3>, TriMesh, TriMesh) {
    let points = to_points(x);
    let mapped: Vec<DVec3> = points.iter().map(|&p| s.apply(p)).collect();
    let skin = TriMesh::new(mapped[..n_skin].to_vec(), model.skin_faces.clone());
    let skull = TriMesh::new(mapped[n_skin..].to_vec(), model.skull_faces.clone());
    (points, skin, skull)
}

/// The [`Posterior`] of a loop's covariance: for a skull fit of the MLM with the FSTT prior
/// (`posterior.rs`), and the per-vertex σ of every vertex of `X` (model frame `positions`).
fn posterior_of(
    block_model: &dyn BlockModel,
    model: &CranioModel,
    found: Option<LoopPosterior>,
    weights: &[Vec<f64>],
    positions: &[DVec3],
    options: &FitOptions,
) -> Option<Posterior> {
    let found = found?;
    let started = std::time::Instant::now();
    let is_fstt_prior = options.part == ModelPart::Skull && weights.len() == 2;
    let (covariance, columns) = if is_fstt_prior {
        with_fstt_prior(
            &model.multilinear,
            found.covariance,
            found.columns,
            options.fixed_spread,
        )
    } else {
        (found.covariance, found.columns)
    };
    let n_skin = model.multilinear.n_skin;
    let normals = model_normals(positions, n_skin, &model.skin_faces, &model.skull_faces);
    let mut sigmas = vertex_sigmas(block_model, weights, &normals, &covariance, &columns);
    let skull_sigma_mm = sigmas.split_off(n_skin.min(sigmas.len()));
    Some(Posterior {
        columns,
        covariance,
        noise_sigma_mm: found.noise_sigma,
        pairs: found.pairs,
        is_fstt_prior,
        skin_sigma_mm: sigmas,
        skull_sigma_mm,
        seconds: found.seconds + started.elapsed().as_secs_f64(),
    })
}

fn check_multilinear(model: &CranioModel) -> Result<(), FitError> {
    let m = &model.multilinear;
    let d = m.d_vert();
    let problem = if m.r_skull == 0 || m.r_fstt == 0 {
        Some(format!("ranks {} × {}", m.r_skull, m.r_fstt))
    } else if m.mean.len() != d {
        Some(format!("mean has {} values, expected {d}", m.mean.len()))
    } else if m.core.len() != d * m.r_skull * m.r_fstt {
        Some(format!(
            "core has {} values, expected {d}·{}·{}",
            m.core.len(),
            m.r_skull,
            m.r_fstt
        ))
    } else if m.w_mean_skull.len() != m.r_skull
        || m.w_sd_skull.len() != m.r_skull
        || m.w_mean_fstt.len() != m.r_fstt
        || m.w_sd_fstt.len() != m.r_fstt
    {
        Some("prior means/spreads do not match the core's ranks".to_owned())
    } else {
        None
    };
    problem.map_or(Ok(()), |p| Err(FitError::BadModel(p)))
}

/// Fits the multilinear model (Eq. 5) of `model` to `scan` (any frame, units, topology; a mesh
/// or a point cloud), starting from the prior mean `(w̄_skull, w̄_fstt)`.
///
/// # Errors
/// [`FitError`] for an empty or non-finite scan, an inconsistent model, a failed alignment, too
/// few correspondences, or a singular weight system.
pub fn fit_multilinear(
    model: &CranioModel,
    scan: &TriMesh,
    options: &FitOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<Fit, FitError> {
    let started = std::time::Instant::now();
    check_multilinear(model)?;
    let mlm = &model.multilinear;
    let part = part_geometry(model, mlm.n_skin, mlm.n_skull, options)?;
    let initial = vec![mlm.w_mean_skull.clone(), mlm.w_mean_fstt.clone()];
    let select = |v: &[usize]| -> Box<dyn BlockModel + '_> {
        Box::new(MultilinearSubset {
            model: mlm,
            vertices: v.to_vec(),
        })
    };
    let StagesResult {
        full: result,
        coarse_iterations,
    } = fit_stages(mlm, &select, &part, initial, scan, options, on_state)?;
    check_explained(result.rms, options)?;
    // The fitted part's rows from the loop, the others by the fast Eq. 5 (f32, ≪ 1 µm).
    let rows = part.rows();
    let rest = |range: Range<usize>| -> Vec<f64> {
        mlm.evaluate_rows(range, &result.weights[0], &result.weights[1])
            .iter()
            .map(|&v| f64::from(v))
            .collect()
    };
    let mut x = rest(0..rows.start);
    x.extend_from_slice(&result.x);
    x.extend(rest(rows.end..mlm.d_vert()));
    let (model_positions, skin, skull) = meshes(model, mlm.n_skin, &x, &result.scan_from_model);
    let posterior = posterior_of(
        mlm,
        model,
        result.posterior,
        &result.weights,
        &model_positions,
        options,
    );
    let mut weights = result.weights.into_iter();
    let (w_skull, w_fstt) = (
        weights.next().unwrap_or_default(),
        weights.next().unwrap_or_default(),
    );
    Ok(Fit {
        coordinates: FitWeights::Multilinear {
            skull: mlm.coordinates_skull(&w_skull),
            fstt: mlm.coordinates_fstt(&w_fstt),
        },
        weights: FitWeights::Multilinear {
            skull: w_skull,
            fstt: w_fstt,
        },
        scan_from_model: result.scan_from_model,
        iterations: result.energies.len(),
        coarse_iterations,
        energies: result.energies,
        rms_mm: result.rms,
        seconds: started.elapsed().as_secs_f64(),
        model_positions,
        skin,
        skull,
        posterior,
    })
}

/// Fits the linear model (Eq. 9, `model.linear`) to `scan`, starting from `w = 0` (its mean);
/// one weight solve per iteration with the eigenvalues as prior variances.
///
/// # Errors
/// [`FitError::NoLinearModel`], and as [`fit_multilinear`].
pub fn fit_linear(
    model: &CranioModel,
    scan: &TriMesh,
    options: &FitOptions,
    on_state: &mut dyn FnMut(&FitState),
) -> Result<Fit, FitError> {
    let started = std::time::Instant::now();
    let lm = model.linear.as_ref().ok_or(FitError::NoLinearModel)?;
    let d = lm.d_vert();
    if lm.mean.len() != d || lm.basis.len() != d * lm.modes() {
        return Err(FitError::BadModel(format!(
            "linear model: mean {} / basis {} values for d_vert {d} and {} modes",
            lm.mean.len(),
            lm.basis.len(),
            lm.modes()
        )));
    }
    let part = part_geometry(model, lm.n_skin, lm.n_skull, options)?;
    let select = |v: &[usize]| -> Box<dyn BlockModel + '_> { Box::new(lm.select_vertices(v)) };
    let StagesResult {
        full: result,
        coarse_iterations,
    } = fit_stages(
        lm,
        &select,
        &part,
        vec![vec![0.0; lm.modes()]],
        scan,
        options,
        on_state,
    )?;
    check_explained(result.rms, options)?;
    let x: Vec<f64> = lm
        .evaluate(result.weights.first().map_or(&[][..], Vec::as_slice))
        .iter()
        .map(|&v| f64::from(v))
        .collect();
    let (model_positions, skin, skull) = meshes(model, lm.n_skin, &x, &result.scan_from_model);
    let posterior = posterior_of(
        lm,
        model,
        result.posterior,
        &result.weights,
        &model_positions,
        options,
    );
    let w = result.weights.into_iter().next().unwrap_or_default();
    let c = w
        .iter()
        .zip(&lm.variances)
        .map(|(w, v)| if *v > 0.0 { w / v.sqrt() } else { 0.0 })
        .collect();
    Ok(Fit {
        coordinates: FitWeights::Linear(c),
        weights: FitWeights::Linear(w),
        scan_from_model: result.scan_from_model,
        iterations: result.energies.len(),
        coarse_iterations,
        energies: result.energies,
        rms_mm: result.rms,
        seconds: started.elapsed().as_secs_f64(),
        model_positions,
        skin,
        skull,
        posterior,
    })
}
