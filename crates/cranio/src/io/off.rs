//! OFF (Object File Format, Geomview): ascii and `OFF BINARY`.
//!
//! Ascii: a header keyword `OFF`, `COFF`, `NOFF` or `CNOFF` (optionally followed by the counts on
//! the same line), the counts `#V #F #E`, `#V` vertex lines `x y z [nx ny nz] [r g b [a]]`, and
//! `#F` face lines `k i_1 … i_k [colour]`, fan-triangulated; `#` starts a comment. `COFF`
//! colours are kept (integers 0..255, or floats 0..1 when any has a decimal point).
//!
//! `OFF BINARY`: the line `OFF BINARY`, then i32 counts `#V #F #E`, `#V × 3` f32 coordinates,
//! and per face an i32 `k` and `k` i32 indices, optionally followed (Geomview) by an i32 colour
//! count and that many f32. The byte order is detected from the counts: Geomview writes
//! big-endian, the authors' Bielefeld mean meshes are little-endian without colour counts.
//!
//! Write: ascii `OFF` (`COFF` with integer colours when the mesh has them).

use super::parse::{parse_f64, parse_i64, show, tokens, Cursor, Endian, Lines};
use super::{
    bounded_capacity, byte_to_u8, push_fan, unit_to_u8, validated, write_point, IoError,
    IoErrorKind, WriteOptions,
};
use crate::mesh::TriMesh;
use glam::DVec3;
use std::io::{Read, Write};

/// Parses a whole OFF file (ascii or binary); `name` is used in errors.
///
/// # Errors
/// An [`IoError`] naming `name` for a bad header, truncated or inconsistent data, indices out of
/// range, non-finite coordinates or no vertices.
pub fn parse(bytes: &[u8], name: &str) -> Result<TriMesh, IoError> {
    parse_kind(bytes).map_err(|kind| IoError::new(name, kind))
}

/// Reads a whole OFF file from `reader`; `name` is used in errors.
pub fn read(reader: impl Read, name: &str) -> Result<TriMesh, IoError> {
    parse(&super::read_all(reader, name)?, name)
}

/// The header keyword's variant.
#[derive(Clone, Copy)]
struct Variant {
    has_normals: bool,
    has_colors: bool,
}

fn parse_kind(bytes: &[u8]) -> Result<TriMesh, IoErrorKind> {
    let mut lines = Lines::new(bytes);
    let bad = |message: &str| IoErrorKind::BadHeader(message.into());
    // The header is the first line that is not blank or a comment.
    let (line, header) = lines
        .by_ref()
        .map(|(n, l)| (n, uncommented(l)))
        .find(|(_, l)| !l.trim_ascii().is_empty())
        .ok_or_else(|| bad("empty file"))?;
    let mut words = tokens(header);
    let keyword = words.next().unwrap_or_default();
    let variant = match keyword {
        b"OFF" => Variant {
            has_normals: false,
            has_colors: false,
        },
        b"COFF" => Variant {
            has_normals: false,
            has_colors: true,
        },
        b"NOFF" => Variant {
            has_normals: true,
            has_colors: false,
        },
        b"CNOFF" | b"NCOFF" => Variant {
            has_normals: true,
            has_colors: true,
        },
        other if other.ends_with(b"OFF") => {
            return Err(IoErrorKind::Unsupported(format!(
                "OFF variant {}",
                show(other)
            )))
        }
        _ => return Err(bad("the file does not start with \"OFF\"")),
    };
    let rest: Vec<&[u8]> = words.collect();
    match rest.as_slice() {
        [b"BINARY"] if keyword == b"OFF" => parse_binary(lines.rest()),
        [b"BINARY"] => Err(IoErrorKind::Unsupported(format!(
            "binary {}",
            show(keyword)
        ))),
        [] => AsciiOff::new(variant, lines, None).parse(),
        counts => AsciiOff::new(variant, lines, Some((line, counts.to_vec()))).parse(),
    }
}

/// `line` without its `#` comment.
fn uncommented(line: &[u8]) -> &[u8] {
    line.iter()
        .position(|&b| b == b'#')
        .map_or(line, |i| &line[..i])
}

struct AsciiOff<'a> {
    variant: Variant,
    lines: Lines<'a>,
    /// Counts given on the header line.
    header_counts: Option<(usize, Vec<&'a [u8]>)>,
}

impl<'a> AsciiOff<'a> {
    fn new(
        variant: Variant,
        lines: Lines<'a>,
        header_counts: Option<(usize, Vec<&'a [u8]>)>,
    ) -> Self {
        Self {
            variant,
            lines,
            header_counts,
        }
    }

    /// The next line that holds anything but a comment: its number, with its tokens in `words`
    /// (a buffer reused from line to line).
    fn next_record(&mut self, words: &mut Vec<&'a [u8]>) -> Option<usize> {
        self.lines.by_ref().find_map(|(n, l)| {
            words.clear();
            words.extend(tokens(uncommented(l)));
            (!words.is_empty()).then_some(n)
        })
    }

    fn parse(mut self) -> Result<TriMesh, IoErrorKind> {
        let mut words = Vec::new();
        let (line, counts) = match self.header_counts.take() {
            Some(counts) => counts,
            None => {
                let line = self
                    .next_record(&mut words)
                    .ok_or_else(|| IoErrorKind::Truncated("no counts line".into()))?;
                (line, words.clone())
            }
        };
        let count = |i: usize| {
            counts
                .get(i)
                .and_then(|t| parse_i64(t))
                .and_then(|c| u32::try_from(c).ok())
                .ok_or_else(|| {
                    IoErrorKind::BadHeader(format!("line {line}: expected counts \"#V #F #E\""))
                })
        };
        let (vertex_count, face_count) = (count(0)?, count(1)?);
        let remaining = self.lines.rest().len();
        // Each vertex line takes at least "0 0 0\n", each face line "3 0 1 2\n".
        let mut positions = Vec::with_capacity(bounded_capacity(vertex_count.into(), remaining, 6));
        let mut colors = Vec::new();
        let mut faces = Vec::with_capacity(bounded_capacity(face_count.into(), remaining, 8));
        let coordinates = if self.variant.has_normals { 6 } else { 3 };
        for v in 0..vertex_count {
            let line = self.next_record(&mut words).ok_or_else(|| {
                IoErrorKind::Truncated(format!("the file ends at vertex {v} of {vertex_count}"))
            })?;
            let number = |i: usize| -> Result<f64, IoErrorKind> {
                let word = words.get(i).ok_or_else(|| {
                    IoErrorKind::Malformed(format!("line {line}: too few values for a vertex"))
                })?;
                parse_f64(word).ok_or_else(|| {
                    IoErrorKind::Malformed(format!(
                        "line {line}: expected a number, found {}",
                        show(word)
                    ))
                })
            };
            positions.push(DVec3::new(number(0)?, number(1)?, number(2)?));
            if self.variant.has_colors {
                let rgb = [
                    number(coordinates)?,
                    number(coordinates + 1)?,
                    number(coordinates + 2)?,
                ];
                let is_unit = words[coordinates..coordinates + 3]
                    .iter()
                    .any(|w| w.contains(&b'.'));
                colors.push(rgb.map(|c| {
                    if is_unit {
                        unit_to_u8(c)
                    } else {
                        byte_to_u8(c)
                    }
                }));
            }
        }
        let mut polygon = Vec::new();
        for f in 0..face_count {
            let line = self.next_record(&mut words).ok_or_else(|| {
                IoErrorKind::Truncated(format!("the file ends at face {f} of {face_count}"))
            })?;
            let bad = || {
                IoErrorKind::Malformed(format!(
                    "line {line}: bad face {}",
                    show(&words.join(&b' '))
                ))
            };
            let corners = parse_i64(words[0])
                .and_then(|k| usize::try_from(k).ok())
                .filter(|&k| k < words.len())
                .ok_or_else(bad)?;
            super::check_corners(f.into(), corners as u64, vertex_count)?;
            polygon.clear();
            for word in &words[1..=corners] {
                let index = parse_i64(word).ok_or_else(bad)?;
                polygon.push(checked_index(index, vertex_count, || format!("face {f}"))?);
            }
            push_fan(&mut faces, &polygon);
        }
        if let Some(line) = self.next_record(&mut words) {
            return Err(IoErrorKind::CountMismatch(format!(
                "line {line}: data after the {face_count} faces of the header"
            )));
        }
        validated(TriMesh {
            positions,
            faces,
            colors: self.variant.has_colors.then_some(colors),
        })
    }
}

/// `index` as a vertex index below `vertex_count`, or an error at `location`.
fn checked_index(
    index: i64,
    vertex_count: u32,
    location: impl Fn() -> String,
) -> Result<u32, IoErrorKind> {
    u32::try_from(index)
        .ok()
        .filter(|&i| i < vertex_count)
        .ok_or_else(|| IoErrorKind::IndexOutOfRange {
            location: location(),
            index,
            vertex_count: vertex_count as usize,
        })
}

/// The body of an `OFF BINARY` file (after its header line), trying both byte orders and both
/// face layouts (with and without Geomview's per-face colour count).
///
/// On failure, the error of the first layout whose counts fit the file is returned (it is the
/// one the file was most likely written in), else that of the first layout.
fn parse_binary(body: &[u8]) -> Result<TriMesh, IoErrorKind> {
    let mut errors = Vec::new();
    for endian in [Endian::Little, Endian::Big] {
        for has_color_count in [false, true] {
            match parse_binary_as(body, endian, has_color_count) {
                Ok(mesh) => return validated(mesh),
                Err(e) => errors.push(e),
            }
        }
    }
    let first_plausible = errors.iter().position(|(is_plausible, _)| *is_plausible);
    Err(errors.swap_remove(first_plausible.unwrap_or(0)).1)
}

/// One layout; errors say whether the counts fitted the data (`true`) before the failure.
fn parse_binary_as(
    body: &[u8],
    endian: Endian,
    has_color_count: bool,
) -> Result<TriMesh, (bool, IoErrorKind)> {
    let implausible = |kind| (false, kind);
    let mut cursor = Cursor::new(body, endian);
    let truncated = |what: String| IoErrorKind::Truncated(what);
    let (Some(nv), Some(nf), Some(_ne)) = (cursor.i32(), cursor.i32(), cursor.i32()) else {
        return Err(implausible(truncated("the file ends in the counts".into())));
    };
    let (Ok(vertex_count), Ok(face_count)) = (u32::try_from(nv), u32::try_from(nf)) else {
        return Err(implausible(IoErrorKind::BadHeader(format!(
            "negative counts {nv} {nf}"
        ))));
    };
    // Counts that cannot fit the data (12 bytes a vertex, at least 4 a face) are rejected
    // before any allocation; this also tells the byte orders apart.
    let needed = 12 * u64::from(vertex_count) + 4 * u64::from(face_count);
    if needed > cursor.remaining().len() as u64 {
        return Err(implausible(truncated(format!(
            "{vertex_count} vertices and {face_count} faces need at least {needed} bytes, {} remain",
            cursor.remaining().len()
        ))));
    }
    parse_binary_data(cursor, vertex_count, face_count, has_color_count).map_err(|e| (true, e))
}

fn parse_binary_data(
    mut cursor: Cursor<'_>,
    vertex_count: u32,
    face_count: u32,
    has_color_count: bool,
) -> Result<TriMesh, IoErrorKind> {
    let truncated = |what: String| IoErrorKind::Truncated(what);
    let mut positions = Vec::with_capacity(vertex_count as usize);
    for _ in 0..vertex_count {
        let (Some(x), Some(y), Some(z)) = (cursor.f32(), cursor.f32(), cursor.f32()) else {
            return Err(truncated("the file ends in the vertices".into()));
        };
        positions.push(DVec3::new(x.into(), y.into(), z.into()));
    }
    let mut faces = Vec::with_capacity(bounded_capacity(
        face_count.into(),
        cursor.remaining().len(),
        16,
    ));
    let mut polygon = Vec::new();
    for f in 0..face_count {
        let ends = || truncated(format!("the file ends at face {f} of {face_count}"));
        let corners = cursor.i32().ok_or_else(ends)?;
        let corners = usize::try_from(corners)
            .map_err(|_| IoErrorKind::Malformed(format!("face {f} has {corners} corners")))?;
        super::check_corners(f.into(), corners as u64, vertex_count)?;
        polygon.clear();
        for _ in 0..corners {
            let index = cursor.i32().ok_or_else(ends)?;
            polygon.push(checked_index(index.into(), vertex_count, || {
                format!("face {f}")
            })?);
        }
        if has_color_count {
            let components = cursor.i32().ok_or_else(ends)?;
            let skip = usize::try_from(components)
                .ok()
                .and_then(|c| c.checked_mul(4))
                .ok_or_else(|| {
                    IoErrorKind::Malformed(format!("face {f}: colour count {components}"))
                })?;
            cursor.skip(skip).ok_or_else(ends)?;
        }
        push_fan(&mut faces, &polygon);
    }
    if !cursor.remaining().is_empty() {
        return Err(IoErrorKind::CountMismatch(format!(
            "{} bytes after the {face_count} faces of the header",
            cursor.remaining().len()
        )));
    }
    Ok(TriMesh {
        positions,
        faces,
        colors: None,
    })
}

/// Writes `mesh` as ascii OFF (`COFF` with `r g b 255` when it has colours); `options` does not
/// apply.
pub fn write(w: &mut dyn Write, mesh: &TriMesh, _options: &WriteOptions) -> std::io::Result<()> {
    super::check_writable(mesh, false)?;
    let keyword = if mesh.colors.is_some() { "COFF" } else { "OFF" };
    writeln!(
        w,
        "{keyword}\n{} {} 0",
        mesh.positions.len(),
        mesh.faces.len()
    )?;
    for (v, &p) in mesh.positions.iter().enumerate() {
        write_point(w, p)?;
        if let Some(colors) = &mesh.colors {
            let [r, g, b] = colors[v];
            write!(w, " {r} {g} {b} 255")?;
        }
        w.write_all(b"\n")?;
    }
    for [a, b, c] in &mesh.faces {
        writeln!(w, "3 {a} {b} {c}")?;
    }
    Ok(())
}
