//! `cephalometry.png`: the skull seen along the midsagittal plane's normal (face to the right),
//! the landmarks as dots with their abbreviations, the lines S-N, N-A, N-B, Go-Me and Po-Or,
//! and a table of the measurements beside the view.
//!
//! The view's frame comes from the measurements, not from the input's axes: the plane normal,
//! "up" from Menton toward Nasion within the plane, "forward" from Sella toward Nasion; so an
//! estimate in any pose is drawn the same way.

use super::font::{advance, draw_text, put};
use super::measure::Measurements;
use super::{names, Located, Surface};
use crate::mesh::TriMesh;
use crate::render::{render, screen_position, Image, RenderOptions, View};
use glam::{DMat3, DVec3};

/// Figure options.
#[derive(Clone, Debug)]
pub struct FigureOptions {
    /// Size of the (square) view in pixels; the table adds `0.75 ×` this to the width.
    pub view_size: u32,
}

impl Default for FigureOptions {
    fn default() -> Self {
        Self { view_size: 640 }
    }
}

const LANDMARK_COLOR: [u8; 3] = [200, 20, 20];
const SKIN_COLOR: [u8; 3] = [20, 90, 200];
const LINE_COLOR: [u8; 3] = [20, 140, 60];
const TEXT_COLOR: [u8; 3] = [20, 20, 20];

/// Short labels drawn beside the dots.
fn abbreviation(name: &str) -> &str {
    match name {
        names::SELLA => "S",
        names::NASION => "N",
        names::A_POINT => "A",
        names::B_POINT => "B",
        names::POGONION => "Pog",
        names::GNATHION => "Gn",
        names::MENTON => "Me",
        "Orbitale L" | "Orbitale R" => "Or",
        "Porion L" | "Porion R" => "Po",
        "Gonion L" | "Gonion R" => "Go",
        "Condylion L" | "Condylion R" => "Co",
        "Articulare L" | "Articulare R" => "Ar",
        names::GLABELLA => "G'",
        names::SOFT_NASION => "N'",
        names::PRONASALE => "Prn",
        names::SUBNASALE => "Sn",
        names::LABRALE_SUPERIUS => "Ls",
        names::LABRALE_INFERIUS => "Li",
        names::STOMION => "Sto",
        names::SOFT_POGONION => "Pog'",
        names::SOFT_MENTON => "Me'",
        names::SELLA_FLOOR | names::DORSUM_SELLAE | names::TUBERCULUM_SELLAE => "",
        other => other,
    }
}

/// The lateral figure of `skull` (any pose) with `landmarks` on it and the values of
/// `measurements`; `None` when the measurements have no midsagittal plane.
pub fn lateral_figure(
    skull: &TriMesh,
    landmarks: &[Located],
    measurements: &Measurements,
    options: &FigureOptions,
) -> Option<Image> {
    let (centre, normal) = measurements.plane?;
    let at = |name: &str| {
        measurements
            .projected
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, p)| *p)
    };
    // Rows of `view_from_input`: the subject's left (normal), up, forward.
    let up_hint = match (at(names::NASION), at(names::MENTON)) {
        (Some(n), Some(me)) => n - me,
        _ => DVec3::Y,
    };
    let mut up = (up_hint - up_hint.dot(normal) * normal).normalize_or_zero();
    if up == DVec3::ZERO {
        up = normal.any_orthonormal_vector();
    }
    let mut forward = normal.cross(up);
    let mut left = normal;
    if let (Some(s), Some(n)) = (at(names::SELLA), at(names::NASION)) {
        if forward.dot(n - s) < 0.0 {
            forward = -forward;
            left = -left;
        }
    }
    let rotation = DMat3::from_cols(left, up, forward).transpose();
    let to_view = |p: DVec3| rotation * (p - centre);
    // The landmarks as unreferenced vertices, so that the view's box holds the skin's too.
    let mut mesh = skull.map_positions(to_view);
    mesh.positions
        .extend(landmarks.iter().map(|l| to_view(l.position)));
    let size = options.view_size.max(64);
    let view = render(
        &mesh,
        &RenderOptions {
            view_size: size,
            views: vec![View::Right],
            ..RenderOptions::default()
        },
    );
    let table_width = size * 3 / 4;
    let mut image = Image {
        width: size + table_width,
        height: size,
        pixels: vec![[255, 255, 255]; ((size + table_width) * size) as usize],
    };
    for y in 0..size {
        for x in 0..size {
            image.pixels[(y * image.width + x) as usize] = view.pixel(x, y);
        }
    }
    let bounds = mesh.bounding_box();
    let extent = bounds.extent().max_element();
    let screen = |p: DVec3| {
        let s = screen_position(to_view(p), View::Right, bounds.center(), extent, size);
        (s.x, s.y)
    };
    let scale = (size / 320).max(1);
    for (a, b) in [
        ("Sella", "Nasion"),
        ("Nasion", "A-point"),
        ("Nasion", "B-point"),
        ("Gonion", "Menton"),
        ("Porion", "Orbitale"),
    ] {
        if let (Some(pa), Some(pb)) = (at(a), at(b)) {
            draw_line(&mut image, screen(pa), screen(pb), scale, LINE_COLOR, size);
        }
    }
    for l in landmarks {
        let color = match l.surface {
            Surface::Skull => LANDMARK_COLOR,
            Surface::Skin => SKIN_COLOR,
        };
        let (x, y) = screen(l.position);
        draw_dot(&mut image, x, y, 2.5 * scale as f64, color, size);
        let label = abbreviation(&l.name);
        let x = x as i64 + 4 * scale as i64;
        if (x as u32) < size {
            draw_text(
                &mut image,
                x,
                y as i64 - 3 * scale as i64,
                label,
                scale,
                color,
            );
        }
    }
    draw_table(&mut image, size, measurements, scale);
    Some(image)
}

fn draw_table(image: &mut Image, left: u32, measurements: &Measurements, scale: u32) {
    let x = left as i64 + 12;
    let line = 11 * scale as i64;
    let mut y = 16i64;
    draw_text(image, x, y, "CEPHALOMETRY", scale + 1, TEXT_COLOR);
    y += 2 * line;
    for m in &measurements.items {
        let value = match (m.value, m.units) {
            (Some(v), "deg") => format!("{v:7.1}°"),
            (Some(v), "mm") => format!("{v:7.1} MM"),
            (Some(v), _) => format!("{v:7.3}"),
            (None, _) => "      -".to_owned(),
        };
        draw_text(image, x, y, &format!("{:<12}", m.name), scale, TEXT_COLOR);
        draw_text(image, x + 12 * advance(scale), y, &value, scale, TEXT_COLOR);
        y += line;
    }
    y += line;
    let class = measurements
        .skeletal_class
        .map_or("-", |c| c.name())
        .to_owned();
    draw_text(
        image,
        x,
        y,
        &format!("SKELETAL CLASS {class}"),
        scale,
        TEXT_COLOR,
    );
    y += 2 * line;
    for text in ["SIGMA: NOT YET", "(NO POSTERIOR SAMPLES)"] {
        draw_text(image, x, y, text, scale, TEXT_COLOR);
        y += line;
    }
}

/// A line of `width` pixels from `a` to `b`, clipped to the view (`x < size`).
fn draw_line(
    image: &mut Image,
    a: (f64, f64),
    b: (f64, f64),
    width: u32,
    color: [u8; 3],
    size: u32,
) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for i in 0..=steps {
        let t = i as f64 / steps as f64;
        let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
        draw_dot(image, x, y, 0.5 * width as f64, color, size);
    }
}

/// A filled disc of `radius` pixels, clipped to the view.
fn draw_dot(image: &mut Image, x: f64, y: f64, radius: f64, color: [u8; 3], size: u32) {
    let r = radius.ceil() as i64;
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    for dy in -r..=r {
        for dx in -r..=r {
            let inside = ((dx * dx + dy * dy) as f64) <= radius * radius + 0.5;
            if inside && cx + dx < size as i64 {
                put(image, cx + dx, cy + dy, color);
            }
        }
    }
}
