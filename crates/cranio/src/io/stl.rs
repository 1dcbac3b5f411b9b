//! STL (stereolithography): binary and ascii triangle soups, welded into an indexed mesh.
//!
//! Binary STL is recognised by its size, `84 + 50·n` bytes for the `n` in its header, not by
//! the `solid` prefix (many binary writers start their header with `solid`); a file that starts
//! with `solid` and reads as text is ascii. Corners are welded exactly ([`weld`] with tolerance
//! 0, `-0.0` counted as `0.0`), so identical coordinates become one vertex and faces whose
//! corners coincide are dropped. Facet normals are ignored; ascii facets with more than three
//! vertices are fan-triangulated.
//!
//! Write: binary (f32, normals from the geometry) or ascii (shortest round-trip f64 digits).

use super::parse::{parse_f64, show, tokens, Cursor, Endian, Lines};
use super::{push_fan, validated, write_point, Encoding, IoError, IoErrorKind, WriteOptions};
use crate::mesh::clean::weld;
use crate::mesh::TriMesh;
use glam::DVec3;
use std::io::{Read, Write};

const HEADER_BYTES: usize = 80;
const TRIANGLE_BYTES: usize = 50;

/// Parses a whole STL file (binary or ascii); `name` is used in errors.
///
/// # Errors
/// An [`IoError`] naming `name` for a size that does not match the triangle count, a malformed
/// ascii facet, a truncated file, non-finite coordinates or no triangles.
pub fn parse(bytes: &[u8], name: &str) -> Result<TriMesh, IoError> {
    parse_kind(bytes).map_err(|kind| IoError::new(name, kind))
}

/// Reads a whole STL file from `reader`; `name` is used in errors.
pub fn read(reader: impl Read, name: &str) -> Result<TriMesh, IoError> {
    parse(&super::read_all(reader, name)?, name)
}

fn parse_kind(bytes: &[u8]) -> Result<TriMesh, IoErrorKind> {
    let binary_count = bytes
        .get(HEADER_BYTES..HEADER_BYTES + 4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]));
    let size_matches = binary_count.is_some_and(|n| {
        (HEADER_BYTES + 4) as u64 + TRIANGLE_BYTES as u64 * u64::from(n) == bytes.len() as u64
    });
    let is_ascii = bytes.trim_ascii_start().starts_with(b"solid") && looks_textual(bytes);
    let soup = match (is_ascii, binary_count) {
        (true, _) => parse_ascii(bytes)?,
        (false, Some(n)) if size_matches => parse_binary(&bytes[HEADER_BYTES + 4..], n)?,
        (false, Some(n)) => {
            let expected = (HEADER_BYTES + 4) as u64 + TRIANGLE_BYTES as u64 * u64::from(n);
            let message = format!(
                "binary STL header says {n} triangles ({expected} bytes), the file has {} bytes",
                bytes.len()
            );
            return Err(if (bytes.len() as u64) < expected {
                IoErrorKind::Truncated(message)
            } else {
                IoErrorKind::CountMismatch(message)
            });
        }
        (false, None) => {
            return Err(IoErrorKind::BadHeader(
                "neither ascii STL (\"solid\") nor long enough for binary STL".into(),
            ))
        }
    };
    let soup = validated(soup)?;
    Ok(weld(&soup, 0.0).0)
}

/// Whether the first kilobyte is text: no control bytes but whitespace (UTF-8 names allowed).
/// Binary triangle data practically always holds some.
fn looks_textual(bytes: &[u8]) -> bool {
    bytes[..bytes.len().min(1024)]
        .iter()
        .all(|&b| b >= 0x20 && b != 0x7f || b.is_ascii_whitespace())
}

/// The unwelded soup: three new vertices per triangle. `-0.0` becomes `0.0` so that welding by
/// bit pattern merges it.
fn soup_vertex(x: f64, y: f64, z: f64) -> DVec3 {
    DVec3::new(x, y, z) + DVec3::ZERO
}

fn parse_binary(data: &[u8], count: u32) -> Result<TriMesh, IoErrorKind> {
    let mut cursor = Cursor::new(data, Endian::Little);
    let mut soup = TriMesh::default();
    soup.positions.reserve(3 * count as usize);
    soup.faces.reserve(count as usize);
    for t in 0..count {
        let truncated = || IoErrorKind::Truncated(format!("the file ends in triangle {t}"));
        cursor.skip(12).ok_or_else(truncated)?; // the facet normal
        for _ in 0..3 {
            let (Some(x), Some(y), Some(z)) = (cursor.f32(), cursor.f32(), cursor.f32()) else {
                return Err(truncated());
            };
            soup.positions
                .push(soup_vertex(x.into(), y.into(), z.into()));
        }
        cursor.skip(2).ok_or_else(truncated)?; // the attribute byte count
        let first = 3 * t;
        soup.faces.push([first, first + 1, first + 2]);
    }
    Ok(soup)
}

fn parse_ascii(bytes: &[u8]) -> Result<TriMesh, IoErrorKind> {
    let mut soup = TriMesh::default();
    let mut is_in_solid = false;
    // The corners of the open facet, if any.
    let mut facet: Option<Vec<u32>> = None;
    for (line, text) in Lines::new(bytes) {
        let mut words = tokens(text);
        let unexpected =
            |what: &str| IoErrorKind::Malformed(format!("line {line}: unexpected {what}"));
        match words.next() {
            None => {}
            Some(b"solid") if !is_in_solid => is_in_solid = true,
            Some(b"facet") if is_in_solid && facet.is_none() => facet = Some(Vec::new()),
            Some(b"outer") | Some(b"endloop") if facet.is_some() => {}
            Some(b"vertex") => {
                let corners = facet.as_mut().ok_or_else(|| unexpected("vertex"))?;
                let mut coordinate = || {
                    let word = words.next().unwrap_or_default();
                    parse_f64(word).ok_or_else(|| {
                        IoErrorKind::Malformed(format!(
                            "line {line}: expected a number, found {}",
                            show(word)
                        ))
                    })
                };
                let p = soup_vertex(coordinate()?, coordinate()?, coordinate()?);
                let index = u32::try_from(soup.positions.len()).map_err(|_| {
                    IoErrorKind::Unsupported("more than 2^32 triangle corners".into())
                })?;
                soup.positions.push(p);
                corners.push(index);
            }
            Some(b"endfacet") => {
                let corners = facet.take().ok_or_else(|| unexpected("endfacet"))?;
                if corners.len() < 3 {
                    return Err(IoErrorKind::Malformed(format!(
                        "line {line}: a facet with {} vertices",
                        corners.len()
                    )));
                }
                push_fan(&mut soup.faces, &corners);
            }
            Some(b"endsolid") if is_in_solid && facet.is_none() => is_in_solid = false,
            Some(word) => return Err(unexpected(&show(word))),
        }
    }
    if facet.is_some() || is_in_solid {
        return Err(IoErrorKind::Truncated(
            "the file ends before \"endsolid\"".into(),
        ));
    }
    Ok(soup)
}

/// Writes `mesh` as STL: binary (f32) by default, ascii with [`Encoding::Ascii`]. Colours are
/// not written.
pub fn write(w: &mut dyn Write, mesh: &TriMesh, options: &WriteOptions) -> std::io::Result<()> {
    super::check_writable(mesh, super::Format::Stl.is_f32(options))?;
    let normals = mesh.face_normals();
    match options.encoding {
        Encoding::Binary => {
            let mut header = [0u8; HEADER_BYTES];
            let label = b"binary STL written by cranio";
            header[..label.len()].copy_from_slice(label);
            w.write_all(&header)?;
            let count = u32::try_from(mesh.faces.len()).map_err(std::io::Error::other)?;
            w.write_all(&count.to_le_bytes())?;
            let mut record = Vec::with_capacity(TRIANGLE_BYTES);
            for (f, normal) in normals.iter().enumerate() {
                record.clear();
                let [a, b, c] = mesh.triangle(f);
                for p in [*normal, a, b, c] {
                    for x in p.to_array() {
                        record.extend_from_slice(&(x as f32).to_le_bytes());
                    }
                }
                record.extend_from_slice(&[0, 0]);
                w.write_all(&record)?;
            }
        }
        Encoding::Ascii => {
            writeln!(w, "solid cranio")?;
            for (f, &normal) in normals.iter().enumerate() {
                w.write_all(b"  facet normal ")?;
                write_point(w, normal)?;
                w.write_all(b"\n    outer loop\n")?;
                for p in mesh.triangle(f) {
                    w.write_all(b"      vertex ")?;
                    write_point(w, p)?;
                    w.write_all(b"\n")?;
                }
                w.write_all(b"    endloop\n  endfacet\n")?;
            }
            writeln!(w, "endsolid cranio")?;
        }
    }
    Ok(())
}
