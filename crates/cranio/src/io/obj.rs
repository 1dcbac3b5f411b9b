//! Wavefront OBJ: geometry only.
//!
//! Read: `v x y z` (a fourth `w` or further values are ignored, except that `v x y z r g b` with
//! colours in 0..1 on *every* vertex gives vertex colours) and `f` with `v`, `v/vt`, `v//vn` or
//! `v/vt/vn` corners, 1-based or negative (relative to the vertices so far), fan-triangulated.
//! Comments and all other statements (`vt vn g o s usemtl mtllib l p …`) are ignored.
//!
//! Write: `v x y z` (plus `r g b` in 0..1 when the mesh has colours) with shortest round-trip
//! digits, and `f a b c`.

use super::parse::{parse_f64, parse_i64, show, tokens, Lines};
use super::{bounded_capacity, WriteOptions};
use super::{push_fan, unit_to_u8, validated, write_f64, write_point, IoError, IoErrorKind};
use crate::mesh::TriMesh;
use glam::DVec3;
use std::io::{Read, Write};

/// Parses a whole OBJ file; `name` is used in errors.
///
/// # Errors
/// An [`IoError`] naming `name` for a malformed `v`/`f` statement, an index out of range,
/// non-finite coordinates or no vertices.
pub fn parse(bytes: &[u8], name: &str) -> Result<TriMesh, IoError> {
    parse_kind(bytes).map_err(|kind| IoError::new(name, kind))
}

/// Reads a whole OBJ file from `reader`; `name` is used in errors.
pub fn read(reader: impl Read, name: &str) -> Result<TriMesh, IoError> {
    parse(&super::read_all(reader, name)?, name)
}

fn parse_kind(bytes: &[u8]) -> Result<TriMesh, IoErrorKind> {
    // A vertex line takes at least `v 0 0 0\n` (8 bytes), a face line `f 1 2 3\n`.
    let capacity = bounded_capacity(u64::MAX, bytes.len(), 8 * 4);
    let mut positions: Vec<DVec3> = Vec::with_capacity(capacity);
    let mut colors: Vec<[u8; 3]> = Vec::new();
    let mut is_colored = true;
    let mut faces: Vec<[u32; 3]> = Vec::with_capacity(capacity);
    let mut polygon: Vec<u32> = Vec::new();
    // The largest positive index and its line, checked once all vertices are known.
    let mut largest: Option<(i64, usize)> = None;
    let mut face_count = 0u64;
    // The number of `v` statements in the whole file, once a polygon needs it.
    let mut vertex_total: Option<u32> = None;
    for (line, text) in Lines::new(bytes) {
        let mut words = tokens(text);
        match words.next() {
            Some(b"v") => {
                let mut values = [0.0f64; 7];
                let mut n = 0;
                for word in words.take(7) {
                    values[n] = parse_f64(word).ok_or_else(|| number_error(line, word))?;
                    n += 1;
                }
                if n < 3 {
                    return Err(IoErrorKind::Malformed(format!(
                        "line {line}: a vertex needs three coordinates"
                    )));
                }
                positions.push(DVec3::new(values[0], values[1], values[2]));
                is_colored &= n == 6;
                if is_colored {
                    colors.push([3, 4, 5].map(|i| unit_to_u8(values[i])));
                }
            }
            Some(b"f") => {
                polygon.clear();
                for corner in words {
                    let vertex = corner.split(|&b| b == b'/').next().unwrap_or(corner);
                    let index = parse_i64(vertex).ok_or_else(|| {
                        IoErrorKind::Malformed(format!(
                            "line {line}: bad face corner {}",
                            show(corner)
                        ))
                    })?;
                    let out_of_range = || IoErrorKind::IndexOutOfRange {
                        location: format!("line {line}"),
                        index,
                        vertex_count: positions.len(),
                    };
                    let resolved = match index {
                        0 => return Err(out_of_range()),
                        i if i < 0 => positions.len() as i64 + i,
                        i => {
                            if largest.is_none_or(|(l, _)| i > l) {
                                largest = Some((i, line));
                            }
                            i - 1
                        }
                    };
                    polygon.push(u32::try_from(resolved).map_err(|_| out_of_range())?);
                }
                if polygon.len() < 3 {
                    return Err(IoErrorKind::Malformed(format!(
                        "line {line}: a face needs at least three corners"
                    )));
                }
                if polygon.len() > positions.len() {
                    // Counted only for such a polygon: faces may name later vertices.
                    let total = *vertex_total.get_or_insert_with(|| count_vertex_lines(bytes));
                    super::check_corners(face_count, polygon.len() as u64, total)
                        .map_err(|e| IoErrorKind::Malformed(format!("line {line}: {e}")))?;
                }
                face_count += 1;
                push_fan(&mut faces, &polygon);
            }
            _ => {}
        }
    }
    if let Some((index, line)) = largest.filter(|&(i, _)| i > positions.len() as i64) {
        return Err(IoErrorKind::IndexOutOfRange {
            location: format!("line {line}"),
            index,
            vertex_count: positions.len(),
        });
    }
    let colors = (is_colored && !positions.is_empty()).then_some(colors);
    validated(TriMesh {
        positions,
        faces,
        colors,
    })
}

/// The number of `v` statements in `bytes` (saturating at `u32::MAX`).
fn count_vertex_lines(bytes: &[u8]) -> u32 {
    let count = Lines::new(bytes)
        .filter(|(_, text)| tokens(text).next() == Some(b"v"))
        .count();
    u32::try_from(count).unwrap_or(u32::MAX)
}

fn number_error(line: usize, word: &[u8]) -> IoErrorKind {
    IoErrorKind::Malformed(format!(
        "line {line}: expected a number, found {}",
        show(word)
    ))
}

/// Writes `mesh` as OBJ (always text; `options` does not apply).
pub fn write(w: &mut dyn Write, mesh: &TriMesh, _options: &WriteOptions) -> std::io::Result<()> {
    super::check_writable(mesh, false)?;
    writeln!(w, "# written by cranio")?;
    for (v, &p) in mesh.positions.iter().enumerate() {
        w.write_all(b"v ")?;
        write_point(w, p)?;
        if let Some(colors) = &mesh.colors {
            for channel in colors[v] {
                w.write_all(b" ")?;
                write_f64(w, f64::from(channel) / 255.0)?;
            }
        }
        w.write_all(b"\n")?;
    }
    for [a, b, c] in &mesh.faces {
        writeln!(w, "f {} {} {}", a + 1, b + 1, c + 1)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_str(text: &str) -> Result<TriMesh, IoError> {
        parse(text.as_bytes(), "t.obj")
    }

    #[test]
    fn corner_forms_negative_indices_and_fans() {
        let text =
            "# square and a triangle\nmtllib x.mtl\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0\nv 0 1 0\n\
                    vt 0 0\nvn 0 0 1\ng part\nf 1/1 2/1/1 3//1 4\nv 2 2 2\nf -1 -2 -3\n";
        let mesh = parse_str(text).unwrap();
        assert_eq!(mesh.positions.len(), 5);
        assert_eq!(mesh.faces, [[0, 1, 2], [0, 2, 3], [4, 3, 2]]);
        assert!(mesh.colors.is_none());
    }

    #[test]
    fn colours_only_when_every_vertex_has_them() {
        let colored =
            parse_str("v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 0.5\nf 1 2 3\n").unwrap();
        assert_eq!(
            colored.colors.unwrap(),
            [[255, 0, 0], [0, 255, 0], [0, 0, 128]]
        );
        let mixed = parse_str("v 0 0 0 1 0 0\nv 1 0 0\nv 0 1 0 0 0 1\nf 1 2 3\n").unwrap();
        assert!(mixed.colors.is_none());
    }

    #[test]
    fn index_errors_name_the_line() {
        let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n";
        let err = parse_str(text).unwrap_err();
        assert_eq!(
            err.to_string(),
            "t.obj: line 5: vertex index 9 out of range (the file has 3 vertices)"
        );
        assert!(parse_str("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n").is_err());
        assert!(parse_str("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 1 2\n").is_err());
        assert!(parse_str("v 0 0 0\nv 1 0 0\nf 1 2\n").is_err());
        assert!(parse_str("v 0 0 0\nf 1 a 2\n").is_err());
    }
}
