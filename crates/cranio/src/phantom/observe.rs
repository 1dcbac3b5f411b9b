//! Scanner-like observations of a subject, the way real data arrives: re-meshed to a new topology
//! ([`super::remesh`]), Gaussian noise along the normals, a random similarity pose, a missing
//! calvaria for some CT skulls, face scans that cover only the front of the head.
//!
//! Every observation carries `scan_from_truth`: the similarity that maps the truth (template frame)
//! onto the scan, so `scan_from_truth.inverse()` maps the scan back onto the truth.

use super::population::Subject;
use super::remesh::remesh;
use super::template::nearest_vertex;
use super::{Landmark, TemplatePair};
use crate::mesh::{clean, TriMesh};
use crate::procrustes::Similarity;
use crate::rng::Rng;
use glam::{DMat3, DQuat, DVec3};

/// How observations are made.
#[derive(Clone, Debug)]
pub struct ObservationOptions {
    /// Re-meshing voxel of CT and surface skulls, mm.
    pub skull_voxel: f64,
    /// Re-meshing voxel of skins and face scans, mm.
    pub skin_voxel: f64,
    /// Standard deviation of the Gaussian noise along vertex normals, mm.
    pub noise_sigma: f64,
    /// Fraction of CT pairs whose skull misses the calvaria above a random plane.
    pub calvaria_cut_fraction: f64,
    /// Largest rotation angle of a random pose, degrees (about a uniformly random axis).
    pub max_rotation_degrees: f64,
    /// Largest translation per axis of a random pose, mm.
    pub max_translation: f64,
    /// Fraction of face scans stored in metres (scale 0.001).
    pub metre_fraction: f64,
    /// Fraction of face scans with a random scale in `[0.8, 1.25]` (log-uniform).
    pub rescaled_fraction: f64,
    /// Face scans keep faces whose normal is within this angle of +z (anterior), degrees.
    pub face_cone_degrees: f64,
    /// Re-mesh every scan to about this fraction of its truth's vertex count (the voxel is
    /// found per mesh, [`remesh_to_fraction`]) instead of at `skull_voxel` / `skin_voxel`.
    pub vertex_fraction: Option<f64>,
}

impl Default for ObservationOptions {
    fn default() -> Self {
        Self {
            skull_voxel: 2.0,
            skin_voxel: 2.0,
            noise_sigma: 0.1,
            calvaria_cut_fraction: 0.3,
            max_rotation_degrees: 30.0,
            max_translation: 100.0,
            metre_fraction: 0.15,
            rescaled_fraction: 0.25,
            face_cone_degrees: 100.0,
            vertex_fraction: None,
        }
    }
}

/// One scan: a mesh in its own frame, the pose that made it, and its landmarks (scan frame).
#[derive(Clone, Debug)]
pub struct Scan {
    pub mesh: TriMesh,
    pub scan_from_truth: Similarity,
    pub landmarks: Vec<Landmark>,
}

/// All observations of one subject.
#[derive(Clone, Debug)]
pub struct Observations {
    /// CT pair: skull and skin in one frame (one pose, scale 1).
    pub pair_skull: Scan,
    pub pair_skin: Scan,
    /// Whether the pair's skull misses its calvaria.
    pub has_calvaria_cut: bool,
    /// Face scan (front of the head only; any scale).
    pub head: Scan,
    /// Surface scan of the skull alone (complete, scale 1).
    pub skull: Scan,
}

/// Template landmarks as vertex indices (each landmark's nearest template vertex).
#[derive(Clone, Debug)]
pub struct LandmarkVertices {
    pub skull: Vec<(String, u32)>,
    pub skin: Vec<(String, u32)>,
}

impl LandmarkVertices {
    pub fn new(template: &TemplatePair) -> Self {
        let of = |mesh: &TriMesh, landmarks: &[Landmark]| {
            landmarks
                .iter()
                .map(|l| (l.name.clone(), nearest_vertex(mesh, l.position)))
                .collect()
        };
        Self {
            skull: of(&template.skull, &template.skull_landmarks),
            skin: of(&template.skin, &template.skin_landmarks),
        }
    }
}

/// Seed salt separating observation streams from subject streams.
const OBSERVATION_STREAM: u64 = 0x0B5E_47A7_1035;

/// The observations of `subject` (index `index` of the population with seed `seed`).
pub fn observe(
    subject: &Subject,
    landmarks: &LandmarkVertices,
    options: &ObservationOptions,
    seed: u64,
    index: usize,
) -> Observations {
    let mut rng = Rng::new(seed ^ OBSERVATION_STREAM).fork(index as u64);
    let resample = |mesh: &TriMesh, voxel: f64| match options.vertex_fraction {
        Some(fraction) => remesh_to_fraction(mesh, fraction),
        None => remesh(mesh, voxel),
    };
    let skull = resample(&subject.skull, options.skull_voxel);
    let skin = resample(&subject.skin, options.skin_voxel);
    let truth_landmarks = |mesh: &TriMesh, list: &[(String, u32)]| -> Vec<Landmark> {
        list.iter()
            .map(|(name, v)| Landmark {
                name: name.clone(),
                position: mesh.positions[*v as usize],
            })
            .collect()
    };
    let skull_landmarks = truth_landmarks(&subject.skull, &landmarks.skull);
    let skin_landmarks = truth_landmarks(&subject.skin, &landmarks.skin);

    // CT pair: one rigid pose, optional missing calvaria.
    let pair_pose = random_pose(&mut rng, options, 1.0);
    let has_calvaria_cut = rng.uniform() < options.calvaria_cut_fraction;
    let mut pair_skull_mesh = add_normal_noise(&skull, options.noise_sigma, &mut rng);
    if has_calvaria_cut {
        pair_skull_mesh = cut_calvaria(&pair_skull_mesh, &mut rng);
    }
    let pair_skin_mesh = add_normal_noise(&skin, options.noise_sigma, &mut rng);
    let pair_skull = posed(pair_skull_mesh, pair_pose, &skull_landmarks);
    let pair_skin = posed(pair_skin_mesh, pair_pose, &skin_landmarks);

    // Face scan: front of the head, any scale.
    let u = rng.uniform();
    let scale = if u < options.metre_fraction {
        0.001
    } else if u < options.metre_fraction + options.rescaled_fraction {
        rng.range(0.8f64.ln(), 1.25f64.ln()).exp()
    } else {
        1.0
    };
    let head_pose = random_pose(&mut rng, options, scale);
    let ear_z = ["porion_left", "porion_right"]
        .iter()
        .filter_map(|name| skin_landmarks.iter().find(|l| l.name == *name))
        .map(|l| l.position.z)
        .fold(None, |acc: Option<f64>, z| {
            Some(acc.map_or(z, |a| a.max(z)))
        })
        .unwrap_or_else(|| subject.skin.bounding_box().center().z);
    let noisy_skin = add_normal_noise(&skin, options.noise_sigma, &mut rng);
    let face = front_of_head(&skin, &noisy_skin, options.face_cone_degrees, ear_z + 15.0);
    let head = posed(face, head_pose, &skin_landmarks);

    // Surface scan of the skull.
    let skull_pose = random_pose(&mut rng, options, 1.0);
    let skull_scan = posed(
        add_normal_noise(&skull, options.noise_sigma, &mut rng),
        skull_pose,
        &skull_landmarks,
    );

    Observations {
        pair_skull,
        pair_skin,
        has_calvaria_cut,
        head,
        skull: skull_scan,
    }
}

/// Relative vertex-count error at which [`remesh_to_fraction`] stops.
const FRACTION_TOLERANCE: f64 = 0.04;
/// Voxel corrections [`remesh_to_fraction`] tries after the first re-meshing.
const FRACTION_ROUNDS: usize = 3;

/// `mesh` re-meshed ([`remesh`]) to about `fraction` of its vertex count: starting at the voxel
/// `√(area / target)` (marching cubes gives about one vertex per voxel² of area), the voxel is
/// corrected by `√(count / target)` until the count is within 4 % of the target or after three
/// corrections.
pub fn remesh_to_fraction(mesh: &TriMesh, fraction: f64) -> TriMesh {
    let target = fraction * mesh.vertex_count() as f64;
    let mut voxel = (mesh.area() / target.max(1.0)).sqrt();
    let mut out = remesh(mesh, voxel);
    for _ in 0..FRACTION_ROUNDS {
        let count = out.vertex_count() as f64;
        if target <= 0.0 || count <= 0.0 || (count / target - 1.0).abs() < FRACTION_TOLERANCE {
            break;
        }
        voxel *= (count / target).sqrt();
        out = remesh(mesh, voxel);
    }
    out
}

fn posed(mesh: TriMesh, pose: Similarity, landmarks: &[Landmark]) -> Scan {
    Scan {
        mesh: mesh.map_positions(|p| pose.apply(p)),
        scan_from_truth: pose,
        landmarks: landmarks
            .iter()
            .map(|l| Landmark {
                name: l.name.clone(),
                position: pose.apply(l.position),
            })
            .collect(),
    }
}

/// A random similarity: rotation by a uniform angle in `[0, max]` about a uniform axis,
/// translation uniform in the box `±max_translation` (times `scale`), the given scale.
pub fn random_pose(rng: &mut Rng, options: &ObservationOptions, scale: f64) -> Similarity {
    let axis = rng.unit_vec3();
    let angle = rng.range(0.0, options.max_rotation_degrees).to_radians();
    let t = DVec3::splat(options.max_translation);
    Similarity {
        scale,
        rotation: DMat3::from_quat(DQuat::from_axis_angle(axis, angle)),
        translation: scale * rng.in_box(-t, t),
    }
}

/// Each vertex moved along its normal by `N(0, σ²)`.
pub fn add_normal_noise(mesh: &TriMesh, sigma: f64, rng: &mut Rng) -> TriMesh {
    if sigma <= 0.0 {
        return mesh.clone();
    }
    let normals = mesh.vertex_normals();
    let mut out = mesh.clone();
    for (p, n) in out.positions.iter_mut().zip(normals) {
        *p += n * (sigma * rng.normal());
    }
    out
}

/// The skull without the part above a random plane 35–60 mm below its top, tilted up to 15°.
fn cut_calvaria(mesh: &TriMesh, rng: &mut Rng) -> TriMesh {
    let top = mesh.bounding_box().max.y;
    let tilt = DQuat::from_axis_angle(
        DVec3::new(rng.range(-1.0, 1.0), 0.0, rng.range(-1.0, 1.0)).normalize_or(DVec3::X),
        rng.range(0.0, 15.0f64).to_radians(),
    );
    let normal = tilt * DVec3::Y;
    let point = DVec3::new(0.0, top - rng.range(35.0, 60.0), 0.0);
    let keep: Vec<bool> = mesh
        .positions
        .iter()
        .map(|&p| (p - point).dot(normal) < 0.0)
        .collect();
    super::meshing::drop_small_components(&clean::submesh(mesh, &keep).0, 0.01)
}

/// The front of a head, selected on the clean `mesh` and cut from `noisy` (same topology): faces
/// whose three vertices have a (smoothed) normal within `cone_degrees` of +z, lie in front of
/// `z > z_min` (ears and back cut) and are not on the flat neck cap; largest component.
fn front_of_head(mesh: &TriMesh, noisy: &TriMesh, cone_degrees: f64, z_min: f64) -> TriMesh {
    let cos = cone_degrees.to_radians().cos();
    let normals = mesh.vertex_normals();
    let smooth = |values: Vec<f64>| crate::mesh::topology::smooth_vertex_values(mesh, &values, 4);
    let nz = smooth(normals.iter().map(|n| n.z).collect());
    let ny = smooth(normals.iter().map(|n| n.y).collect());
    let keep: Vec<bool> = (0..mesh.vertex_count())
        .map(|v| nz[v] > cos && ny[v] > -0.9 && mesh.positions[v].z > z_min)
        .collect();
    let (cut, _) = clean::submesh(noisy, &keep);
    super::meshing::largest_component(&cut)
}
