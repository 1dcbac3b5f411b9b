use super::*;
use crate::mesh::topology::{connected_components, edge_manifold_report, euler_characteristic};

#[test]
#[ignore]
fn print_template_stats() {
    let t0 = std::time::Instant::now();
    let pair = built_in_template(&TemplateOptions::default());
    eprintln!("template {:.2}s", t0.elapsed().as_secs_f64());
    for (name, mesh) in [("skull", &pair.skull), ("skin", &pair.skin)] {
        let b = mesh.bounding_box();
        eprintln!(
            "{name}: {} v {} f, bbox {:?} extent {:?}, {:?}, comps {}, euler {}",
            mesh.vertex_count(),
            mesh.face_count(),
            b.min,
            b.extent(),
            edge_manifold_report(mesh),
            connected_components(mesh).1,
            euler_characteristic(mesh)
        );
        debug_render(mesh, &format!("/tmp/phantom_{name}"));
    }
    for (k, m) in &pair.masks {
        eprintln!("{k}: {}", m.len());
    }
    for l in pair.skull_landmarks.iter().chain(&pair.skin_landmarks) {
        eprintln!("{} {:?}", l.name, l.position);
    }
}

/// Front and side depth images as PGM (debugging aid).
fn debug_render(mesh: &crate::mesh::TriMesh, stem: &str) {
    for (view, axis) in [("front", 2usize), ("side", 0usize), ("top", 1usize)] {
        let (w, h) = (300usize, 300usize);
        let mut depth = vec![f64::NEG_INFINITY; w * h];
        let to_px = |p: glam::DVec3| -> (f64, f64, f64) {
            let (u, v, d) = match axis {
                2 => (p.x, p.y, p.z),
                0 => (-p.z, p.y, p.x),
                _ => (p.x, -p.z, p.y),
            };
            ((u + 150.0), (150.0 - v), d)
        };
        for f in 0..mesh.face_count() {
            let t = mesh.triangle(f).map(to_px);
            let minx = t.iter().map(|q| q.0).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
            let maxx = t.iter().map(|q| q.0).fold(f64::NEG_INFINITY, f64::max).ceil().min(w as f64 - 1.0) as usize;
            let miny = t.iter().map(|q| q.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
            let maxy = t.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max).ceil().min(h as f64 - 1.0) as usize;
            for y in miny..=maxy {
                for x in minx..=maxx {
                    let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                    let e = |a: (f64, f64, f64), b: (f64, f64, f64)| (b.0 - a.0) * (py - a.1) - (b.1 - a.1) * (px - a.0);
                    let (w0, w1, w2) = (e(t[1], t[2]), e(t[2], t[0]), e(t[0], t[1]));
                    let area = w0 + w1 + w2;
                    if area.abs() < 1e-12 {
                        continue;
                    }
                    let (b0, b1, b2) = (w0 / area, w1 / area, w2 / area);
                    if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                        continue;
                    }
                    let d = b0 * t[0].2 + b1 * t[1].2 + b2 * t[2].2;
                    let slot = &mut depth[y * w + x];
                    if d > *slot {
                        *slot = d;
                    }
                }
            }
        }
        // Shade by depth derivative (fake lighting).
        let mut img = vec![0u8; w * h];
        for y in 1..h {
            for x in 1..w {
                let d = depth[y * w + x];
                if d.is_finite() {
                    let dx = d - depth[y * w + x - 1];
                    let dy = d - depth[(y - 1) * w + x];
                    let dx = if dx.is_finite() { dx } else { 0.0 };
                    let dy = if dy.is_finite() { dy } else { 0.0 };
                    let n = glam::DVec3::new(-dx, dy, 1.0).normalize();
                    img[y * w + x] = (40.0 + 200.0 * n.dot(glam::DVec3::new(-0.4, 0.5, 0.77).normalize()).max(0.0)) as u8;
                }
            }
        }
        let mut bytes = format!("P5 {w} {h} 255\n").into_bytes();
        bytes.extend(img);
        std::fs::write(format!("{stem}_{view}.pgm"), bytes).unwrap();
    }
}
