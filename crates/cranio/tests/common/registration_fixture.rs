//! Synthetic registration fixtures (shared by tests/registration.rs and the registration benches
//! through `#[path]`): a star-shaped, skull-sized bumpy ellipsoid template; a "subject" made by a
//! smooth random radial displacement field (truth in template topology); and an observation of
//! the subject re-meshed by marching cubes (different topology), with noise and a random
//! similarity pose.

#![allow(dead_code)]

use cranio::marching_cubes::{marching_cubes, Grid};
use cranio::phantom::Landmark;
use cranio::procrustes::Similarity;
use cranio::registration::InitialAlignment;
use cranio::rng::Rng;
use cranio::{shapes, DVec3, TriMesh};

/// A sum of Gaussian bumps on the unit sphere: `Σ h_k exp(−|u − c_k|² / (2 w_k²))`.
#[derive(Clone, Debug)]
pub struct Bumps(pub Vec<(DVec3, f64, f64)>);

impl Bumps {
    pub fn eval(&self, u: DVec3) -> f64 {
        self.0
            .iter()
            .map(|(c, h, w)| h * (-(u - *c).length_squared() / (2.0 * w * w)).exp())
            .sum()
    }
}

/// A star-shaped surface `r(u)·u`: an ellipsoid with bumps.
#[derive(Clone, Debug)]
pub struct StarShape {
    pub radii: DVec3,
    pub bumps: Bumps,
}

impl StarShape {
    pub fn radius(&self, u: DVec3) -> f64 {
        let e = u / self.radii;
        1.0 / e.length() + self.bumps.eval(u)
    }

    /// The template: skull-sized (mm) with fixed features (brow, nose, cheeks, occiput).
    pub fn template() -> Self {
        let bump = |x: f64, y: f64, z: f64, h: f64, w: f64| (DVec3::new(x, y, z).normalize(), h, w);
        Self {
            radii: DVec3::new(72.0, 90.0, 95.0),
            bumps: Bumps(vec![
                bump(0.0, 0.3, 1.0, 12.0, 0.18),
                bump(0.0, -0.1, 1.0, 9.0, 0.12),
                bump(0.6, -0.3, 0.8, 7.0, 0.2),
                bump(-0.6, -0.3, 0.8, 7.0, 0.2),
                bump(0.0, 0.2, -1.0, 8.0, 0.35),
                bump(0.9, 0.0, 0.0, -5.0, 0.25),
                bump(-0.9, 0.0, 0.0, -5.0, 0.25),
                bump(0.0, -1.0, 0.3, 10.0, 0.3),
            ]),
        }
    }

    /// A subject: this shape plus a smooth random radial field of a few mm.
    pub fn subject(&self, rng: &mut Rng, amplitude: f64) -> Self {
        let mut bumps = self.bumps.clone();
        for _ in 0..10 {
            bumps.0.push((
                rng.unit_vec3(),
                amplitude * rng.normal(),
                rng.range(0.35, 0.6),
            ));
        }
        Self {
            radii: self.radii,
            bumps,
        }
    }

    /// The surface sampled on the vertices of an icosphere (`subdivisions`: 4 → 2562 vertices).
    pub fn mesh(&self, subdivisions: u32) -> TriMesh {
        let sphere = shapes::icosphere(DVec3::ZERO, 1.0, subdivisions);
        sphere.map_positions(|u| self.radius(u) * u)
    }

    /// The surface re-meshed by marching cubes of `|p| − r(p/|p|)` at `spacing` mm.
    pub fn remeshed(&self, spacing: f64) -> TriMesh {
        let extent = self.radii.max_element() + 40.0;
        let cells = (2.0 * extent / spacing).ceil() as usize + 1;
        let origin = DVec3::splat(-extent);
        let grid = Grid::from_fn(origin, DVec3::splat(spacing), [cells; 3], |p| {
            let r = p.length();
            if r < 1e-9 {
                return -1.0;
            }
            (r - self.radius(p / r)) as f32
        });
        marching_cubes(&grid, 0.0)
    }
}

/// A random similarity with scale `scale`, a uniformly random rotation and translation ≤ 500.
pub fn random_pose(rng: &mut Rng, scale: f64) -> Similarity {
    let rotation = glam::DMat3::from_quat(rng.rotation());
    Similarity {
        scale,
        rotation,
        translation: rng.in_box(DVec3::splat(-500.0), DVec3::splat(500.0)) * scale,
    }
}

/// An observation: `truth_shape` re-meshed at `spacing`, Gaussian noise `noise` mm per vertex,
/// then moved by `scan_from_truth`.
pub fn observe(
    truth_shape: &StarShape,
    spacing: f64,
    noise: f64,
    scan_from_truth: &Similarity,
    rng: &mut Rng,
) -> TriMesh {
    let mut mesh = truth_shape.remeshed(spacing);
    add_noise_and_pose(&mut mesh, noise, scan_from_truth, rng);
    mesh
}

/// Adds Gaussian noise `noise` (mm) to every vertex, then moves the mesh by `scan_from_truth`.
pub fn add_noise_and_pose(
    mesh: &mut TriMesh,
    noise: f64,
    scan_from_truth: &Similarity,
    rng: &mut Rng,
) {
    for p in &mut mesh.positions {
        *p = scan_from_truth.apply(*p + noise * rng.normal_vec3());
    }
}

/// Keeps the vertices with `z > z_min` (a front-only "face scan") and the faces among them.
pub fn front_part(mesh: &TriMesh, z_min: f64) -> TriMesh {
    let keep: Vec<bool> = mesh.positions.iter().map(|p| p.z > z_min).collect();
    cranio::mesh::clean::submesh(mesh, &keep).0
}

/// RMS of the distances from `points` to the surface `mesh`.
pub fn surface_rms(points: &[DVec3], mesh: &TriMesh) -> f64 {
    let bvh = cranio::spatial::Bvh::new(mesh);
    let hits = bvh.closest_points(points, None);
    let sum: f64 = hits.iter().map(|h| h.unwrap().distance.powi(2)).sum();
    (sum / points.len() as f64).sqrt()
}

/// RMS of `|a_i − b_i|`.
pub fn vertex_rms(a: &[DVec3], b: &[DVec3]) -> f64 {
    let sum: f64 = a.iter().zip(b).map(|(p, q)| p.distance_squared(*q)).sum();
    (sum / a.len() as f64).sqrt()
}

/// The landmark start from the `template` landmarks that `scan` has too (matched by name).
pub fn matched_landmarks(template: &[Landmark], scan: &[Landmark]) -> InitialAlignment {
    let (t, s): (Vec<DVec3>, Vec<DVec3>) = template
        .iter()
        .filter_map(|l| {
            let m = scan.iter().find(|m| m.name == l.name)?;
            Some((l.position, m.position))
        })
        .unzip();
    InitialAlignment::Landmarks {
        template: t,
        target: s,
    }
}

/// Subject `id` of population `seed` made from `pair` and its observations at the voxel sizes
/// the phantom registration tests and bench use (surface skull scan 3.5 mm, CT 4 mm).
pub fn phantom_subject(
    pair: &cranio::phantom::TemplatePair,
    landmark_vertices: &cranio::phantom::LandmarkVertices,
    seed: u64,
    id: usize,
) -> (cranio::phantom::Subject, cranio::phantom::Observations) {
    use cranio::phantom;
    let subject = phantom::generate_subject(pair, &phantom::PopulationOptions::default(), seed, id);
    let options = phantom::ObservationOptions {
        skull_voxel: 3.5,
        skin_voxel: 4.0,
        ..Default::default()
    };
    let observations = phantom::observe(&subject, landmark_vertices, &options, seed, id);
    (subject, observations)
}
