//! Offline software rendering of a mesh to an RGB image: orthographic views side by side, a
//! z-buffer, Lambert shading with a headlight, colours from the mesh (`cranio render`).
//!
//! Entry point: [`render`] with [`RenderOptions`] → [`Image`]; [`crate::io::write_png`] writes it.
//!
//! Frame (DESIGN.md): mm, +y up, +z anterior. [`View::Front`] looks at the face (camera on +z, the
//! subject's left, +x, on the image's right); [`View::Right`] is the subject's right profile
//! (camera on −x, the face pointing to the image's right); all views share one scale (mm per
//! pixel) so that they can be compared. Each view is rendered at 2× and box-filtered (anti-aliasing).
//! Shading is two-sided, so a mesh with flipped normals still shows its shape.

use crate::mesh::TriMesh;
use glam::DVec3;

/// A view direction in the model frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    /// Camera on +z looking at the face.
    Front,
    /// Camera on −x: the subject's right profile, face to the image's right.
    Right,
    /// Camera on +x: the subject's left profile, face to the image's left.
    Left,
    /// Camera on +y looking down, face to the image's bottom.
    Top,
}

impl View {
    /// `(image right, image up, toward the camera)` as model-frame unit vectors.
    fn axes(self) -> (DVec3, DVec3, DVec3) {
        match self {
            View::Front => (DVec3::X, DVec3::Y, DVec3::Z),
            View::Right => (DVec3::Z, DVec3::Y, DVec3::NEG_X),
            View::Left => (DVec3::NEG_Z, DVec3::Y, DVec3::X),
            View::Top => (DVec3::X, DVec3::NEG_Z, DVec3::Y),
        }
    }
}

/// How to render.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Size of each view in pixels (square).
    pub view_size: u32,
    /// The views, left to right.
    pub views: Vec<View>,
    pub background: [u8; 3],
    /// Colour of a mesh without vertex colours (bone white).
    pub default_color: [u8; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            view_size: 512,
            views: vec![View::Front, View::Right],
            background: [255, 255, 255],
            default_color: [225, 215, 195],
        }
    }
}

/// An RGB image, row-major from the top-left pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// `width·height` pixels.
    pub pixels: Vec<[u8; 3]>,
}

impl Image {
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        self.pixels[(y * self.width + x) as usize]
    }
}

/// Renders `mesh` in every view of `options`, side by side. A point cloud is drawn as small
/// splats shaded by depth. An empty mesh gives a blank image.
pub fn render(mesh: &TriMesh, options: &RenderOptions) -> Image {
    let size = options.view_size.max(1);
    let width = size * options.views.len().max(1) as u32;
    let mut image = Image {
        width,
        height: size,
        pixels: vec![options.background; (width * size) as usize],
    };
    if mesh.positions.is_empty() {
        return image;
    }
    let normals = mesh.vertex_normals();
    // One scale for all views: the largest bounding-box extent fills 90 % of a view.
    let bbox = mesh.bounding_box();
    let extent = bbox.extent().max_element().max(1e-12);
    let center = bbox.center();
    for (k, &view) in options.views.iter().enumerate() {
        let rendered = render_view(mesh, &normals, view, center, extent, size * 2, options);
        // 2×2 box filter into the output view.
        for y in 0..size {
            for x in 0..size {
                let mut sum = [0u32; 3];
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let p = rendered[((2 * y + dy) * 2 * size + 2 * x + dx) as usize];
                    (0..3).for_each(|c| sum[c] += p[c] as u32);
                }
                image.pixels[(y * width + k as u32 * size + x) as usize] =
                    sum.map(|s| ((s + 2) / 4) as u8);
            }
        }
    }
    image
}

/// Where [`render`] draws the point `p` in one view of `size` pixels of a mesh whose bounding
/// box has centre `center` and largest extent `extent`: `(x right, y down)` in pixels from the
/// view's top-left corner, and the depth toward the camera (larger is nearer).
pub fn screen_position(p: DVec3, view: View, center: DVec3, extent: f64, size: u32) -> DVec3 {
    let (right, up, toward) = view.axes();
    let pixels_per_mm = 0.9 * size as f64 / extent.max(1e-12);
    let half = size as f64 / 2.0;
    let d = p - center;
    DVec3::new(
        half + d.dot(right) * pixels_per_mm,
        half - d.dot(up) * pixels_per_mm,
        d.dot(toward),
    )
}

/// One view at `size × size` pixels.
fn render_view(
    mesh: &TriMesh,
    normals: &[DVec3],
    view: View,
    center: DVec3,
    extent: f64,
    size: u32,
    options: &RenderOptions,
) -> Vec<[u8; 3]> {
    let (_, up, toward) = view.axes();
    let project = |p: DVec3| screen_position(p, view, center, extent, size);
    let screen: Vec<DVec3> = mesh.positions.iter().map(|&p| project(p)).collect();
    let n = size as usize;
    let mut depth = vec![f64::NEG_INFINITY; n * n];
    let mut color = vec![options.background; n * n];
    let vertex_color = |v: usize| -> DVec3 {
        let c = mesh
            .colors
            .as_ref()
            .map_or(options.default_color, |colors| colors[v]);
        DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64)
    };
    // Headlight from the camera, tilted slightly from above for relief.
    let light = (toward + 0.35 * up).normalize();
    let shade = |normal: DVec3| 0.25 + 0.75 * normal.normalize_or_zero().dot(light).abs();

    if mesh.faces.is_empty() {
        let near = screen.iter().map(|s| s.z).fold(f64::NEG_INFINITY, f64::max);
        let far = screen.iter().map(|s| s.z).fold(f64::INFINITY, f64::min);
        let span = (near - far).max(1e-12);
        for (v, s) in screen.iter().enumerate() {
            let intensity = 0.35 + 0.65 * (s.z - far) / span;
            let c = vertex_color(v) * intensity;
            let (x0, y0) = (s.x.floor() as i64, s.y.floor() as i64);
            for (x, y) in [(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)] {
                if (0..n as i64).contains(&x) && (0..n as i64).contains(&y) {
                    let i = y as usize * n + x as usize;
                    if s.z > depth[i] {
                        depth[i] = s.z;
                        color[i] = c.to_array().map(|x| x.round().clamp(0.0, 255.0) as u8);
                    }
                }
            }
        }
        return color;
    }

    for face in &mesh.faces {
        let [a, b, c] = face.map(|v| v as usize);
        let (sa, sb, sc) = (screen[a], screen[b], screen[c]);
        let area = (sb.x - sa.x) * (sc.y - sa.y) - (sb.y - sa.y) * (sc.x - sa.x);
        if area.abs() < 1e-12 {
            continue;
        }
        let x_min = sa.x.min(sb.x).min(sc.x).floor().max(0.0) as usize;
        let x_max = (sa.x.max(sb.x).max(sc.x).ceil() as usize).min(n - 1);
        let y_min = sa.y.min(sb.y).min(sc.y).floor().max(0.0) as usize;
        let y_max = (sa.y.max(sb.y).max(sc.y).ceil() as usize).min(n - 1);
        if x_min > x_max || y_min > y_max {
            continue;
        }
        for y in y_min..=y_max {
            let py = y as f64 + 0.5;
            for x in x_min..=x_max {
                let px = x as f64 + 0.5;
                // Barycentric coordinates by edge functions.
                let wa = ((sb.x - px) * (sc.y - py) - (sb.y - py) * (sc.x - px)) / area;
                let wb = ((sc.x - px) * (sa.y - py) - (sc.y - py) * (sa.x - px)) / area;
                let wc = 1.0 - wa - wb;
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                let z = wa * sa.z + wb * sb.z + wc * sc.z;
                let i = y * n + x;
                if z <= depth[i] {
                    continue;
                }
                depth[i] = z;
                let normal = wa * normals[a] + wb * normals[b] + wc * normals[c];
                let base = wa * vertex_color(a) + wb * vertex_color(b) + wc * vertex_color(c);
                color[i] = (base * shade(normal))
                    .to_array()
                    .map(|x| x.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    color
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;

    #[test]
    fn sphere_fills_the_middle_and_is_brightest_facing_the_light() {
        let sphere = shapes::icosphere(DVec3::new(10.0, -5.0, 3.0), 40.0, 4);
        let options = RenderOptions {
            view_size: 128,
            ..RenderOptions::default()
        };
        let image = render(&sphere, &options);
        assert_eq!((image.width, image.height), (256, 128));
        for view in 0..2 {
            let x0 = view * 128;
            assert_eq!(
                image.pixel(x0 + 2, 2),
                options.background,
                "corner is background"
            );
            let centre = image.pixel(x0 + 64, 64);
            assert_ne!(centre, options.background);
            // Lambert: the rim (normal ⟂ light) is darker than the centre (normal ∥ light).
            let rim = image.pixel(x0 + 64, 64 + 55);
            assert!(centre[0] > rim[0], "centre {centre:?} rim {rim:?}");
        }
        // Same input, same pixels.
        assert_eq!(image, render(&sphere, &options));
    }

    #[test]
    fn vertex_colours_are_used_and_nearer_surfaces_win() {
        // Two spheres one behind the other in the front view: the nearer (red) one is seen.
        let mut near = shapes::icosphere(DVec3::new(0.0, 0.0, 50.0), 10.0, 3);
        near.colors = Some(vec![[255, 0, 0]; near.vertex_count()]);
        let mut far = shapes::icosphere(DVec3::ZERO, 20.0, 3);
        far.colors = Some(vec![[0, 0, 255]; far.vertex_count()]);
        let offset = near.vertex_count() as u32;
        let mut both = near.clone();
        both.positions.extend(&far.positions);
        both.faces
            .extend(far.faces.iter().map(|f| f.map(|v| v + offset)));
        both.colors.as_mut().unwrap().extend(far.colors.unwrap());
        let options = RenderOptions {
            view_size: 96,
            views: vec![View::Front],
            ..RenderOptions::default()
        };
        let image = render(&both, &options);
        let centre = image.pixel(48, 48);
        assert!(centre[0] > 150 && centre[2] < 30, "{centre:?}");
    }

    #[test]
    fn point_clouds_and_empty_meshes_render() {
        let sphere = shapes::icosphere(DVec3::ZERO, 5.0, 3);
        let cloud = TriMesh::point_cloud(sphere.positions);
        let options = RenderOptions {
            view_size: 64,
            ..RenderOptions::default()
        };
        let image = render(&cloud, &options);
        let drawn = image
            .pixels
            .iter()
            .filter(|&&p| p != options.background)
            .count();
        assert!(drawn > 100, "{drawn} pixels drawn");
        let blank = render(&TriMesh::default(), &options);
        assert!(blank.pixels.iter().all(|&p| p == options.background));
    }
}
