//! Meshes prepared for the repeated closest-point queries of ICP: the scan ([`TargetSurface`], in
//! its own frame, built once) and the deforming template ([`TemplateSurface`], template frame).

use crate::mesh::topology::boundary_vertices;
use crate::mesh::TriMesh;
use crate::spatial::{par_map_along_morton, Bvh, ClosestHit, KdTree};
use glam::DVec3;
use rayon::prelude::*;

/// Up to this many evenly strided points are used per correspondence direction by default.
pub const DEFAULT_MAX_SAMPLES: usize = 100_000;

/// `count` evenly strided indices out of `0..n` (all of them when `n ≤ count`).
pub fn strided_indices(n: usize, count: usize) -> Vec<u32> {
    if n <= count || count == 0 {
        return (0..n as u32).collect();
    }
    (0..count).map(|k| ((k * n) / count) as u32).collect()
}

/// A scan prepared for closest-point queries in its own (scan) frame.
#[derive(Clone, Debug)]
pub struct TargetSurface {
    pub mesh: TriMesh,
    /// Closest points on the triangles; `None` for a point cloud.
    bvh: Option<Bvh>,
    /// Nearest vertex for a point cloud.
    kdtree: Option<KdTree>,
    /// `#F` unit face normals (scan frame).
    pub face_normals: Vec<DVec3>,
    /// `#V` unit vertex normals (zero for a point cloud).
    pub vertex_normals: Vec<DVec3>,
    /// `#F`: the face touches a boundary vertex of the scan (hits there are pruned).
    pub is_boundary_face: Vec<bool>,
    /// `#V` vertex weights proportional to their share of the surface area (1 for a point cloud).
    pub vertex_areas: Vec<f64>,
    /// Whether the scan has an open boundary (a partial scan such as a face).
    pub has_boundary: bool,
}

/// The search radius of a query at `p` that must find a surface point at least as close as
/// `known` (a point on the surface): their distance, inflated so that rounding cannot lose it.
fn search_bound(p: DVec3, known: DVec3) -> f64 {
    p.distance(known) * (1.0 + 1e-9) + 1e-12 * p.abs().max_element()
}

/// The first search radius of a capped query and whether the cap is below its hint's bound
/// (then the capped search is the whole query).
fn capped_bound(hint_bound: Option<f64>, cap: f64) -> (Option<f64>, bool) {
    match hint_bound {
        Some(r) if r <= cap => (Some(r), false),
        _ => (cap.is_finite().then_some(cap), cap.is_finite()),
    }
}

/// The fallback query of [`capped_bound`]: none when the capped search was already the query,
/// within the cap otherwise (unbounded for an infinite cap).
fn within<T>(cap: f64, is_capped: bool, query: impl FnOnce(f64) -> Option<T>) -> Option<T> {
    if is_capped {
        None
    } else {
        query(cap)
    }
}

/// A point on a mesh: its triangle and barycentric coordinates.
pub type TrianglePoint = (u32, [f64; 3]);

/// What an earlier search found out about a query's closest scan point (scan frame), which
/// bounds the next search of a query nearby ([`TargetSurface::closest_points_near`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScanHint {
    /// A point on the scan (the query's previous closest point): the distance is at most the
    /// distance to it.
    On(DVec3),
    /// No scan point lies within `radius` of `query` (a capped search missed): a query `p` is
    /// at least `radius − |p − query|` from the scan.
    Beyond { query: DVec3, radius: f64 },
}

impl ScanHint {
    /// The hint after a search from `p` within `cap` (scan units; infinite: unbounded) that
    /// found `hit` (`None`: nothing within the cap), given the hint the search started from:
    /// the hit's point, or the stronger of the two lower bounds; `None` when nothing is known.
    pub fn after(p: DVec3, cap: f64, hit: Option<DVec3>, before: Option<ScanHint>) -> Option<Self> {
        if let Some(point) = hit {
            return Some(ScanHint::On(point));
        }
        let inherited = match before {
            Some(ScanHint::Beyond { query, radius }) => radius - p.distance(query),
            _ => f64::NEG_INFINITY,
        };
        let radius = if cap.is_finite() {
            cap.max(inherited)
        } else {
            inherited
        };
        (radius > 0.0).then_some(ScanHint::Beyond { query: p, radius })
    }

    /// Whether the hint shows that `p` has no scan point within `cap`: its lower bound exceeds
    /// the cap by more than a relative 10⁻⁹ (the rounding of the distances).
    fn excludes(self, p: DVec3, cap: f64) -> bool {
        match self {
            ScanHint::On(_) => false,
            ScanHint::Beyond { query, radius } => {
                (radius - p.distance(query)) > cap * (1.0 + 1e-9) + 1e-12 * radius
            }
        }
    }
}

/// A closest point on the scan, in the scan frame.
#[derive(Clone, Copy, Debug)]
pub struct TargetHit {
    pub point: DVec3,
    /// Unit normal there (zero for a point cloud).
    pub normal: DVec3,
    pub is_on_boundary: bool,
}

/// The per-element data of a [`TargetSurface`].
struct SurfaceElements {
    face_normals: Vec<DVec3>,
    vertex_normals: Vec<DVec3>,
    is_boundary_face: Vec<bool>,
    vertex_areas: Vec<f64>,
    has_boundary: bool,
}

impl SurfaceElements {
    fn new(mesh: &TriMesh, is_cloud: bool) -> Self {
        let face_normals = mesh.face_normals();
        let vertex_normals = if is_cloud {
            vec![DVec3::ZERO; mesh.vertex_count()]
        } else {
            mesh.vertex_normals()
        };
        let is_boundary_vertex = if is_cloud {
            vec![false; mesh.vertex_count()]
        } else {
            boundary_vertices(mesh)
        };
        let has_boundary = is_boundary_vertex.iter().any(|&b| b);
        let is_boundary_face = mesh
            .faces
            .iter()
            .map(|f| f.iter().any(|&v| is_boundary_vertex[v as usize]))
            .collect();
        let vertex_areas = if is_cloud {
            vec![1.0; mesh.vertex_count()]
        } else {
            let mut areas = vec![0.0; mesh.vertex_count()];
            for (face, area) in mesh.faces.iter().zip(mesh.face_areas()) {
                for &v in face {
                    areas[v as usize] += area / 3.0;
                }
            }
            areas
        };
        Self {
            face_normals,
            vertex_normals,
            is_boundary_face,
            vertex_areas,
            has_boundary,
        }
    }
}

impl TargetSurface {
    pub fn new(mesh: TriMesh) -> Self {
        let is_cloud = mesh.is_point_cloud();
        // The spatial index beside the per-element data (its top levels are built serially).
        let ((bvh, kdtree), elements) = rayon::join(
            || {
                if is_cloud {
                    (None, Some(KdTree::new(&mesh.positions)))
                } else {
                    (Some(Bvh::new(&mesh)), None)
                }
            },
            || SurfaceElements::new(&mesh, is_cloud),
        );
        Self {
            mesh,
            bvh,
            kdtree,
            face_normals: elements.face_normals,
            vertex_normals: elements.vertex_normals,
            is_boundary_face: elements.is_boundary_face,
            vertex_areas: elements.vertex_areas,
            has_boundary: elements.has_boundary,
        }
    }

    /// The closest scan point to each of `points` (scan frame), in parallel, deterministic; with
    /// `max_distance` (scan units) only points within it (`None` beyond). On a mesh the batched
    /// search ([`crate::spatial::Bvh::closest_points`]: each query seeded by its Morton
    /// neighbour's answer).
    pub fn closest_points(
        &self,
        points: &[DVec3],
        max_distance: Option<f64>,
    ) -> Vec<Option<TargetHit>> {
        if let Some(bvh) = &self.bvh {
            bvh.closest_points(points, max_distance)
                .into_iter()
                .map(|hit| hit.map(|h| self.mesh_hit(&h)))
                .collect()
        } else {
            let tree = self.kdtree.as_ref().expect("a point cloud has a kd-tree");
            let hits = match max_distance {
                None => tree.nearest_batch(points),
                Some(r) => points
                    .par_iter()
                    .with_min_len(256)
                    .map(|&p| tree.nearest_within(p, r))
                    .collect(),
            };
            hits.into_iter()
                .map(|hit| hit.map(|(i, _)| self.cloud_hit(i)))
                .collect()
        }
    }

    /// [`TargetSurface::closest_points`] given, per query, what an earlier search found
    /// ([`ScanHint`]): a point known to lie on the scan (the query's previous closest point)
    /// bounds the search by the distance to it, which gives the same closest point faster when
    /// the queries moved little; `None`: unbounded. With a `cap` (scan units), only points
    /// within it are looked for: a query whose closest point is farther gets `None` (a hint
    /// within the cap still finds its closest point), and a query that a
    /// [`ScanHint::Beyond`] shows to be beyond the cap is not searched at all (the template's
    /// parts that the scan lacks miss the cap in every iteration). The queries run along their
    /// Morton curve ([`par_map_along_morton`]; the same answers, better cache reuse). Figures:
    /// docs/benchmarks.md, `registration` bench, closest-point searches.
    ///
    /// # Panics
    /// If `hints` is not as long as `points`.
    #[track_caller]
    pub fn closest_points_near(
        &self,
        points: &[DVec3],
        hints: &[Option<ScanHint>],
        cap: Option<f64>,
    ) -> Vec<Option<TargetHit>> {
        assert_eq!(points.len(), hints.len(), "one hint per query");
        let cap = cap.unwrap_or(f64::INFINITY);
        par_map_along_morton(points, |i| {
            let p = points[i];
            let on_scan = match hints[i] {
                Some(hint) if hint.excludes(p, cap) => return None,
                Some(ScanHint::On(q)) => Some(q),
                _ => None,
            };
            let (bound, is_capped) = capped_bound(on_scan.map(|q| search_bound(p, q)), cap);
            // A miss within a hint's bound (rounding) falls back to the capped query.
            if let Some(bvh) = &self.bvh {
                bound
                    .and_then(|r| bvh.closest_point_within(p, r))
                    .or_else(|| within(cap, is_capped, |r| bvh.closest_point_within(p, r)))
                    .map(|h| self.mesh_hit(&h))
            } else {
                let tree = self.kdtree.as_ref().expect("a point cloud has a kd-tree");
                bound
                    .and_then(|r| tree.nearest_within(p, r))
                    .or_else(|| within(cap, is_capped, |r| tree.nearest_within(p, r)))
                    .map(|(i, _)| self.cloud_hit(i))
            }
        })
    }

    fn mesh_hit(&self, h: &ClosestHit) -> TargetHit {
        TargetHit {
            point: h.point,
            normal: self.face_normals[h.triangle as usize],
            is_on_boundary: self.is_boundary_face[h.triangle as usize],
        }
    }

    fn cloud_hit(&self, i: u32) -> TargetHit {
        TargetHit {
            point: self.mesh.positions[i as usize],
            normal: DVec3::ZERO,
            is_on_boundary: false,
        }
    }
}

/// The template in the template frame with its current positions: faces, normals, BVH and the
/// vertices excluded from correspondences (template masks).
#[derive(Clone, Debug)]
pub struct TemplateSurface {
    pub mesh: TriMesh,
    pub bvh: Bvh,
    /// `#V` unit vertex normals of the current positions.
    pub vertex_normals: Vec<DVec3>,
    /// `#F` unit face normals of the current positions.
    pub face_normals: Vec<DVec3>,
    /// `#V`: excluded from correspondences (teeth, inner skull, ears, …).
    pub is_excluded: Vec<bool>,
}

impl TemplateSurface {
    /// # Panics
    /// If `is_excluded` is given with a length other than `#V`.
    #[track_caller]
    pub fn new(mesh: TriMesh, is_excluded: Option<&[bool]>) -> Self {
        let is_excluded = match is_excluded {
            Some(mask) => {
                assert_eq!(mask.len(), mesh.vertex_count(), "mask length is not #V");
                mask.to_vec()
            }
            None => vec![false; mesh.vertex_count()],
        };
        Self {
            bvh: Bvh::new(&mesh),
            vertex_normals: mesh.vertex_normals(),
            face_normals: mesh.face_normals(),
            mesh,
            is_excluded,
        }
    }

    /// The closest point of the template to each of `points` (template frame), in parallel,
    /// given per query a point of a previous answer (`(triangle, barycentric)`, read at the
    /// current positions): the search is bounded by the distance to it, which gives the same
    /// closest point as an unbounded search, faster when the template moved little since.
    /// `None` hints and misses fall back to the unbounded query — or, with a `cap` (template
    /// frame), to the query within the cap: a point whose closest template point is farther gets
    /// `None`. The queries run along their Morton curve, as in
    /// [`TargetSurface::closest_points_near`].
    ///
    /// # Panics
    /// If `hints` is not as long as `points`.
    #[track_caller]
    pub fn closest_points_near(
        &self,
        points: &[DVec3],
        hints: &[Option<TrianglePoint>],
        cap: Option<f64>,
    ) -> Vec<Option<ClosestHit>> {
        assert_eq!(points.len(), hints.len(), "one hint per query");
        let x = &self.mesh.positions;
        let cap = cap.unwrap_or(f64::INFINITY);
        par_map_along_morton(points, |i| {
            let (p, hint) = (points[i], hints[i]);
            let hint_bound = hint.and_then(|(triangle, b)| {
                let f = self.mesh.faces.get(triangle as usize)?;
                Some(search_bound(
                    p,
                    (0..3).map(|k| b[k] * x[f[k] as usize]).sum(),
                ))
            });
            let (bound, is_capped) = capped_bound(hint_bound, cap);
            bound
                .and_then(|r| self.bvh.closest_point_within(p, r))
                .or_else(|| within(cap, is_capped, |r| self.bvh.closest_point_within(p, r)))
        })
    }

    /// Moves the vertices to `positions` (`#V`, same faces) and updates the normals and the BVH
    /// ([`Bvh::refit`]: the tree is kept while the positions move little, rebuilt otherwise).
    ///
    /// # Panics
    /// If `positions` is not `#V` long.
    #[track_caller]
    pub fn set_positions(&mut self, positions: Vec<DVec3>) {
        assert_eq!(positions.len(), self.mesh.vertex_count());
        self.mesh.positions = positions;
        let mesh = &self.mesh;
        let bvh = &mut self.bvh;
        let (_, (vertex_normals, face_normals)) = rayon::join(
            || bvh.refit(mesh),
            || rayon::join(|| mesh.vertex_normals(), || mesh.face_normals()),
        );
        self.vertex_normals = vertex_normals;
        self.face_normals = face_normals;
    }
}
