//! Spatial queries: closest points on triangle meshes and nearest neighbours in point sets — the
//! inner loop of every ICP, fitting and FSTT step.
//!
//! Entry points:
//! - [`closest_point_on_triangle`]: exact closest point on one triangle with barycentric
//!   coordinates (Ericson §5.1.5, robust for needles and collinear triangles), and
//!   [`closest_point_on_segment`];
//! - [`Bvh`]: closest point on a [`TriMesh`](crate::mesh::TriMesh) — [`Bvh::closest_point`],
//!   [`Bvh::closest_point_within`], batched parallel [`Bvh::closest_points`] — returning a
//!   [`ClosestHit`] (point, triangle id, barycentrics, distance);
//! - [`KdTree`]: point-to-point [`KdTree::nearest`], [`KdTree::nearest_within`],
//!   [`KdTree::k_nearest`], [`KdTree::within_radius`], batched [`KdTree::nearest_batch`].
//!
//! All answers are exact and deterministic: equal distances resolve to the lowest triangle/point
//! index, and batched results equal single-query results regardless of the thread count.

mod bvh;
mod bvh_build;
mod kdtree;
mod morton;
mod triangle;

pub use bvh::{Bvh, ClosestHit, Refit, REFIT_MAX_COST_RATIO};
pub use kdtree::KdTree;
pub use morton::par_map_along_morton;
pub use triangle::{closest_point_on_segment, closest_point_on_triangle};
