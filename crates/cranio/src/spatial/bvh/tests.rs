//! Tests of [`super::Bvh`].

use super::*;
use crate::rng::Rng;
use crate::shapes::icosphere;

/// Every child box bounds, in f32 and padded by the margin, the corners of all triangles
/// below it, and so does every triangle's own box.
fn assert_boxes_bound_triangles(bvh: &Bvh) {
    let magnitude = bvh
        .triangles
        .iter()
        .map(|t| t.a.abs().max(t.b.abs()).max(t.c.abs()).max_element())
        .fold(0.0, f64::max);
    let margin = box_margin(magnitude);
    // Slot ranges per node, children after parents: sweep in reverse.
    let mut ranges = vec![(u32::MAX, 0u32); bvh.nodes.len()];
    for i in (0..bvh.nodes.len()).rev() {
        let n = &bvh.nodes[i];
        let mut whole = (u32::MAX, 0u32);
        for s in 0..4 {
            let (start, end) = if n.children[s] & LEAF_BIT != 0 {
                let start = n.children[s] & !LEAF_BIT;
                (start, start + n.counts[s])
            } else {
                ranges[n.children[s] as usize]
            };
            for t in &bvh.triangles[start as usize..end as usize] {
                for c in [t.a, t.b, t.c] {
                    let (lo, hi) = (t.lo.map(f64::from), t.hi.map(f64::from));
                    for k in 0..3 {
                        assert!(lo[k] <= c[k] - margin && c[k] + margin <= hi[k]);
                    }
                    let lo = [n.min_x[s], n.min_y[s], n.min_z[s]].map(f64::from);
                    let hi = [n.max_x[s], n.max_y[s], n.max_z[s]].map(f64::from);
                    for k in 0..3 {
                        assert!(lo[k] <= c[k] - margin && c[k] + margin <= hi[k]);
                    }
                }
            }
            if start < end {
                whole = (whole.0.min(start), whole.1.max(end));
            }
        }
        ranges[i] = whole;
    }
    // Every triangle is in exactly one leaf.
    let mut seen = vec![0u32; bvh.triangles.len()];
    for n in &bvh.nodes {
        for s in 0..4 {
            if n.children[s] & LEAF_BIT != 0 {
                let start = (n.children[s] & !LEAF_BIT) as usize;
                for count in &mut seen[start..start + n.counts[s] as usize] {
                    *count += 1;
                }
            }
        }
    }
    assert!(seen.iter().all(|&c| c == 1));
}

fn node_bits(bvh: &Bvh) -> Vec<[u32; 32]> {
    bvh.nodes
        .iter()
        .map(|n| {
            let mut bits = [0u32; 32];
            let boxes = [n.min_x, n.min_y, n.min_z, n.max_x, n.max_y, n.max_z];
            for (k, b) in boxes.iter().enumerate() {
                for s in 0..4 {
                    bits[4 * k + s] = b[s].to_bits();
                }
            }
            bits[24..28].copy_from_slice(&n.children);
            bits[28..32].copy_from_slice(&n.counts);
            bits
        })
        .collect()
}

/// A refit to unchanged positions reproduces the built nodes bit for bit; after moving the
/// vertices every box still bounds its triangles and the triangle copies are the new ones.
#[test]
fn refit_recomputes_the_built_boxes_and_bounds_moved_triangles() {
    let mut mesh = icosphere(DVec3::new(3.0, -1.0, 2.0), 40.0, 3);
    let mut bvh = Bvh::new(&mesh);
    let built = node_bits(&bvh);
    assert_boxes_bound_triangles(&bvh);
    assert_eq!(bvh.refit(&mesh), Refit::Refitted);
    assert_eq!(node_bits(&bvh), built);
    let mut rng = Rng::new(21);
    for p in &mut mesh.positions {
        *p += 0.8 * rng.normal_vec3();
    }
    assert_eq!(bvh.refit(&mesh), Refit::Refitted);
    assert_boxes_bound_triangles(&bvh);
    for t in &bvh.triangles {
        assert_eq!([t.a, t.b, t.c], mesh.triangle(t.index as usize));
    }
    assert_ne!(node_bits(&bvh), built);
}
