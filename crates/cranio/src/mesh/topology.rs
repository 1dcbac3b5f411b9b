//! Combinatorial queries on a [`TriMesh`]: boundary vertices and loops, connected components,
//! edge-manifoldness, vertex neighbourhoods (and the neighbour averaging of vertex values).

use super::TriMesh;
use rayon::prelude::*;
use std::collections::HashMap;

/// `#V`: the vertex lies on a boundary edge (an edge with exactly one incident face).
pub fn boundary_vertices(mesh: &TriMesh) -> Vec<bool> {
    // Undirected edge keys (packed low/high vertex), sorted in parallel: a key that occurs once
    // is a boundary edge. No per-edge allocation: this runs on every scan a fit or a
    // registration prepares (196k faces in ≈ 10 ms).
    let mut keys: Vec<u64> = mesh
        .faces
        .par_iter()
        .flat_map_iter(|face| {
            (0..3).map(move |k| {
                let (a, b) = (face[k], face[(k + 1) % 3]);
                (u64::from(a.min(b)) << 32) | u64::from(a.max(b))
            })
        })
        .collect();
    keys.par_sort_unstable();
    let mut is_boundary = vec![false; mesh.vertex_count()];
    for run in keys.chunk_by(|x, y| x == y) {
        if let [key] = run {
            is_boundary[(key >> 32) as usize] = true;
            is_boundary[(*key as u32) as usize] = true;
        }
    }
    is_boundary
}

/// Summary of a mesh's edge structure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ManifoldReport {
    pub edges: usize,
    /// Edges with exactly one incident face.
    pub boundary_edges: usize,
    /// Edges with three or more incident faces.
    pub non_manifold_edges: usize,
    /// Interior edges whose two faces traverse it in the same direction (inconsistent orientation).
    pub inconsistently_oriented_edges: usize,
}

impl ManifoldReport {
    /// Every edge has one or two faces, consistently oriented.
    pub fn is_edge_manifold(&self) -> bool {
        self.non_manifold_edges == 0 && self.inconsistently_oriented_edges == 0
    }

    /// Edge-manifold and without boundary (a closed, oriented surface).
    pub fn is_closed(&self) -> bool {
        self.is_edge_manifold() && self.boundary_edges == 0
    }
}

/// Counts boundary, non-manifold and inconsistently oriented edges.
pub fn edge_manifold_report(mesh: &TriMesh) -> ManifoldReport {
    let mut directed: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.faces.len() * 3);
    for face in &mesh.faces {
        for k in 0..3 {
            *directed.entry((face[k], face[(k + 1) % 3])).or_default() += 1;
        }
    }
    let mut report = ManifoldReport {
        edges: 0,
        boundary_edges: 0,
        non_manifold_edges: 0,
        inconsistently_oriented_edges: 0,
    };
    for (&(a, b), &forward) in &directed {
        let backward = directed.get(&(b, a)).copied().unwrap_or(0);
        if a > b && backward > 0 {
            continue; // counted from the (low, high) side
        }
        report.edges += 1;
        match (forward + backward, forward.max(backward)) {
            (1, _) => report.boundary_edges += 1,
            (2, 1) => {}
            (2, _) => report.inconsistently_oriented_edges += 1,
            _ => report.non_manifold_edges += 1,
        }
    }
    report
}

/// Connected components of the vertex-adjacency graph: `(component id per vertex, count)`.
/// Components are numbered by their lowest vertex index; isolated vertices are components too.
pub fn connected_components(mesh: &TriMesh) -> (Vec<u32>, usize) {
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for face in &mesh.faces {
        for k in 0..2 {
            let (ra, rb) = (find(&mut parent, face[k]), find(&mut parent, face[k + 1]));
            if ra != rb {
                // Keep the lower root so numbering follows the lowest vertex index.
                let (lo, hi) = (ra.min(rb), ra.max(rb));
                parent[hi as usize] = lo;
            }
        }
    }
    let mut id = vec![u32::MAX; n];
    let mut count = 0usize;
    let mut label = vec![u32::MAX; n];
    for (v, component) in id.iter_mut().enumerate() {
        let root = find(&mut parent, v as u32) as usize;
        if label[root] == u32::MAX {
            label[root] = count as u32;
            count += 1;
        }
        *component = label[root];
    }
    (id, count)
}

/// Closed loops of boundary edges, each as a vertex sequence following the boundary in the
/// direction of the adjacent faces' orientation. At a vertex where several loops meet, loops are
/// split deterministically (lowest outgoing edge first).
pub fn boundary_loops(mesh: &TriMesh) -> Vec<Vec<u32>> {
    let mut directed: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.faces.len() * 3);
    for face in &mesh.faces {
        for k in 0..3 {
            *directed.entry((face[k], face[(k + 1) % 3])).or_default() += 1;
        }
    }
    // A boundary half-edge a→b has no twin b→a.
    let mut next: HashMap<u32, Vec<u32>> = HashMap::new();
    let mut starts: Vec<(u32, u32)> = directed
        .keys()
        .filter(|&&(a, b)| !directed.contains_key(&(b, a)))
        .copied()
        .collect();
    starts.sort_unstable();
    for &(a, b) in &starts {
        next.entry(a).or_default().push(b);
    }
    for targets in next.values_mut() {
        targets.sort_unstable_by(|x, y| y.cmp(x)); // pop() yields the lowest
    }
    let mut loops = Vec::new();
    for &(start, _) in &starts {
        while next.get(&start).is_some_and(|t| !t.is_empty()) {
            let mut cycle = vec![start];
            let mut current = start;
            // The chain ends when it closes, or (only on non-manifold input) when it is open.
            while let Some(to) = next.get_mut(&current).and_then(|t| t.pop()) {
                if to == start {
                    break;
                }
                cycle.push(to);
                current = to;
            }
            loops.push(cycle);
        }
    }
    loops
}

/// Euler characteristic V − E + F (2 for a sphere, 0 for a torus).
pub fn euler_characteristic(mesh: &TriMesh) -> i64 {
    let edges = edge_manifold_report(mesh).edges;
    mesh.positions.len() as i64 - edges as i64 + mesh.faces.len() as i64
}

/// Vertex adjacency as CSR: `neighbours[offsets[v]..offsets[v + 1]]`, sorted, unique.
pub fn vertex_neighbours(mesh: &TriMesh) -> (Vec<usize>, Vec<u32>) {
    let n = mesh.vertex_count();
    let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(mesh.faces.len() * 6);
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            pairs.push((a, b));
            pairs.push((b, a));
        }
    }
    pairs.sort_unstable();
    pairs.dedup();
    let mut offsets = vec![0usize; n + 1];
    for &(a, _) in &pairs {
        offsets[a as usize + 1] += 1;
    }
    for v in 0..n {
        offsets[v + 1] += offsets[v];
    }
    (offsets, pairs.into_iter().map(|(_, b)| b).collect())
}

/// `passes` rounds of replacing each value by the mean of itself and its neighbours.
pub fn smooth_vertex_values(mesh: &TriMesh, values: &[f64], passes: usize) -> Vec<f64> {
    let (offsets, neighbours) = vertex_neighbours(mesh);
    let mut current = values.to_vec();
    for _ in 0..passes {
        current = (0..current.len())
            .map(|v| {
                let ring = &neighbours[offsets[v]..offsets[v + 1]];
                (current[v] + ring.iter().map(|&u| current[u as usize]).sum::<f64>())
                    / (ring.len() + 1) as f64
            })
            .collect();
    }
    current
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;
    use glam::DVec3;

    #[test]
    fn closed_sphere_has_no_boundary_and_euler_two() {
        let s = shapes::icosphere(DVec3::ZERO, 1.0, 3);
        let r = edge_manifold_report(&s);
        assert!(r.is_closed(), "{r:?}");
        assert_eq!(euler_characteristic(&s), 2);
        assert!(boundary_loops(&s).is_empty());
        assert_eq!(connected_components(&s).1, 1);
        assert!(!boundary_vertices(&s).contains(&true));
    }

    #[test]
    fn torus_has_euler_zero() {
        let t = shapes::torus(DVec3::ZERO, 3.0, 1.0, 24, 12);
        assert!(edge_manifold_report(&t).is_closed());
        assert_eq!(euler_characteristic(&t), 0);
    }

    #[test]
    fn grid_has_one_boundary_loop_of_the_right_length() {
        let g = shapes::grid(5, 4, 1.0);
        let loops = boundary_loops(&g);
        assert_eq!(loops.len(), 1);
        assert_eq!(loops[0].len(), 2 * (5 + 4));
        let r = edge_manifold_report(&g);
        assert_eq!(r.boundary_edges, 18);
        assert!(r.is_edge_manifold() && !r.is_closed());
        // The boundary vertices are the loop's.
        let on_loop: Vec<bool> = (0..g.vertex_count() as u32)
            .map(|v| loops[0].contains(&v))
            .collect();
        assert_eq!(boundary_vertices(&g), on_loop);
    }

    #[test]
    fn two_spheres_two_components_and_flipped_face_detected() {
        let a = shapes::icosphere(DVec3::ZERO, 1.0, 1);
        let b = shapes::icosphere(DVec3::X * 5.0, 1.0, 1);
        let mut both = a.clone();
        let offset = a.positions.len() as u32;
        both.positions.extend(&b.positions);
        both.faces
            .extend(b.faces.iter().map(|f| f.map(|i| i + offset)));
        let (ids, count) = connected_components(&both);
        assert_eq!(count, 2);
        assert_eq!(ids[0], 0);
        assert_eq!(ids[offset as usize], 1);
        both.faces[0].swap(1, 2);
        assert_eq!(edge_manifold_report(&both).inconsistently_oriented_edges, 3);
    }

    #[test]
    fn non_manifold_fin_detected() {
        let mut g = shapes::grid(1, 1, 1.0); // two triangles sharing the diagonal
        let [a, _, c] = g.faces[0];
        g.positions.push(DVec3::new(0.5, 0.5, 1.0));
        let apex = (g.positions.len() - 1) as u32;
        g.faces.push([a, c, apex]);
        assert_eq!(edge_manifold_report(&g).non_manifold_edges, 1);
        // A fin edge has three faces: not a boundary; the new faces' other edges are.
        let (a, c) = (a as usize, c as usize);
        let is_boundary = boundary_vertices(&g);
        assert!(is_boundary[a] && is_boundary[c] && is_boundary[apex as usize]);
        assert_eq!(is_boundary.iter().filter(|&&b| b).count(), 5);
    }

    /// Neighbour averaging keeps a constant, and values on two separate components never mix.
    #[test]
    fn smoothing_stays_within_components() {
        let a = crate::shapes::icosphere(DVec3::ZERO, 1.0, 2);
        let b = crate::shapes::icosphere(DVec3::new(3.0, 0.0, 0.0), 1.0, 2);
        let offset = a.vertex_count() as u32;
        let mesh = a.disjoint_union(&b);
        let values: Vec<f64> = (0..mesh.vertex_count())
            .map(|v| if v < offset as usize { 0.0 } else { 1.0 })
            .collect();
        assert_eq!(super::smooth_vertex_values(&mesh, &values, 15), values);
        let (offsets, neighbours) = super::vertex_neighbours(&mesh);
        assert_eq!(offsets.len(), mesh.vertex_count() + 1);
        for v in 0..mesh.vertex_count() {
            let ring = &neighbours[offsets[v]..offsets[v + 1]];
            assert!(ring.len() >= 5 && ring.windows(2).all(|w| w[0] < w[1]));
            assert!(ring.iter().all(|&u| (u < offset) == (v < offset as usize)));
        }
        let bumpy: Vec<f64> = (0..a.vertex_count()).map(|v| (v % 7) as f64).collect();
        let smoothed = super::smooth_vertex_values(&a, &bumpy, 30);
        let spread = |x: &[f64]| {
            x.iter().copied().fold(f64::MIN, f64::max) - x.iter().copied().fold(f64::MAX, f64::min)
        };
        assert!(
            spread(&smoothed) < 0.1 * spread(&bumpy),
            "{}",
            spread(&smoothed)
        );
    }
}
