//! # cranio — bidirectional craniofacial reconstruction
//!
//! A Rust implementation of Achenbach et al., *A Multilinear Model for Bidirectional Craniofacial
//! Reconstruction* (VCBM 2018): a multilinear model of skull shape × facial soft-tissue thickness
//! (FSTT), fitted to a face scan to estimate the skull, or to a skull to estimate plausible faces.
//!
//! The pipeline and one line per module are in `ARCHITECTURE.md` at the repository root.
//!
//! Pipeline stages:
//! - [`ct`]: CT extraction (§3): a head CT volume → cleaned skull and outer-skin meshes.
//! - [`registration`]: template-to-scan fitting — initial alignment, similarity ICP, PCA-model fit,
//!   nonrigid deformation with bending regularisation (§3, §4.3).
//!
//! Foundations (used by every stage):
//! - [`mesh`]: indexed triangle mesh, normals, areas, topology queries and cleaning.
//! - [`io`]: the only module that touches files — mesh formats, atomic writes.
//! - [`spatial`]: BVH closest point (triangle id + barycentric coordinates), kd-tree.
//! - [`laplace`]: cotangent Laplacian and mixed Voronoi areas.
//! - [`solve`]: prepared sparse least squares on faer (factor once, solve many).
//! - [`marching_cubes`]: watertight iso-surfaces with shared vertices.
//! - [`procrustes`]: weighted rigid / similarity alignment (Umeyama).
//! - [`rng`]: a small deterministic random number generator (fixed seeds everywhere).
//! - [`shapes`]: analytic fixture meshes (icosphere, torus, grid) for tests and benchmarks.
//! - [`render`]: offline software rendering (z-buffer, Lambert) of meshes to images.
//!
//! Data:
//! - [`phantom`]: built-in template pair, synthetic subjects with known truth, scanner-like
//!   observations, the dataset folder (`cranio phantom`).
//! - [`template_masks`]: the masks of a template that brings none, derived from geometry.
//!
//! FSTT (§4):
//! - [`sphere_mesh`]: exact wedge distance (Eq. 1), sphere-mesh / union-of-spheres SDF and
//!   offset surface (§4.1).
//! - [`fstt`]: outer-skull region, initial radii, harmonic fill and the Eq. 2 radii
//!   optimisation (§4.2).
//!
//! Models (§3, §5, §6):
//! - [`pca`]: PCA models of skulls, heads and FSTT radii (Gram-matrix eigen-decomposition).
//! - [`multilinear`]: the data tensor, HOSVD and Eq. 5 evaluation of the multilinear model.
//! - [`linear`]: the Eq. 9 linear baseline.
//! - [`model`]: the model bundle (`cranio build` output) read by every model-taking command.
//! - [`fit`]: fitting the MLM (§5.3, Eq. 6–8) or the LM (Eq. 9) to a face/skin or skull scan, and
//!   the §6.3 weight-change transfer onto a user mesh.
//! - [`eval`]: surface distances on a mask, distance colours, paired intervals (§6).
//! - [`cephalometry`]: landmarks on the template by geometric rules, carried to estimates as
//!   barycentric points, and the lateral-cephalogram measurements (§1's application).

pub mod archive;
pub mod cephalometry;
pub mod ct;
pub mod eval;
pub mod fit;
pub mod fstt;
pub mod io;
pub mod laplace;
pub mod linear;
pub mod marching_cubes;
pub mod mesh;
pub mod model;
pub mod multilinear;
pub mod pca;
pub mod phantom;
pub mod procrustes;
pub mod registration;
pub mod render;
pub mod rng;
pub mod shapes;
pub mod solve;
pub mod spatial;
pub mod sphere_mesh;
pub mod template_masks;
pub mod training;

pub use glam::DVec3;
pub use mesh::TriMesh;
