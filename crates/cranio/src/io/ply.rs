//! PLY (Stanford polygon file format): read ascii, binary little- and big-endian; write binary
//! little-endian (default) or ascii.
//!
//! Read: the `vertex` element's `x y z` (any scalar type: `char uchar short ushort int uint float
//! double` or their `int8 … float64` aliases), its `red green blue` as colours (integer types
//! 0..255, float types 0..1), and the `face` element's `vertex_indices` (or `vertex_index`) list
//! of any count/index type, fan-triangulated. Other properties, lists and elements are skipped
//! ([`parse_with_vertex_scalar`] also returns one named scalar vertex property); a file without a
//! `face` element is a point cloud.
//!
//! Write: `double` (or `float`, [`Precision::F32`]) `x y z`, `uchar` colours when the mesh has
//! them, `list uchar int vertex_indices` (no face element for a point cloud).

use super::parse::{parse_f64, show, Cursor, Endian, Lines, Tokens};
use super::{
    bounded_capacity, byte_to_u8, push_fan, unit_to_u8, validated, write_point, Encoding, IoError,
    IoErrorKind, Precision, WriteOptions,
};
use crate::mesh::TriMesh;
use glam::DVec3;
use std::io::{Read, Write};

/// Parses a whole PLY file; `name` is used in errors.
///
/// # Errors
/// An [`IoError`] naming `name` for a bad header, an unsupported format, truncated or
/// inconsistent data, bad indices, non-finite coordinates or no vertices.
pub fn parse(bytes: &[u8], name: &str) -> Result<TriMesh, IoError> {
    parse_kind(bytes, None)
        .map(|(mesh, _)| mesh)
        .map_err(|kind| IoError::new(name, kind))
}

/// [`parse`], and the values of the scalar vertex property `property` (`#V`, e.g. the
/// `sigma_mm` the uncertainty outputs write), `None` when the file has no such property.
///
/// # Errors
/// As [`parse`].
pub fn parse_with_vertex_scalar(
    bytes: &[u8],
    name: &str,
    property: &str,
) -> Result<(TriMesh, Option<Vec<f64>>), IoError> {
    parse_kind(bytes, Some(property)).map_err(|kind| IoError::new(name, kind))
}

/// Reads a whole PLY file from `reader`; `name` is used in errors.
pub fn read(reader: impl Read, name: &str) -> Result<TriMesh, IoError> {
    parse(&super::read_all(reader, name)?, name)
}

/// The scalar types of PLY.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &[u8]) -> Option<Self> {
        Some(match name {
            b"char" | b"int8" => Self::I8,
            b"uchar" | b"uint8" => Self::U8,
            b"short" | b"int16" => Self::I16,
            b"ushort" | b"uint16" => Self::U16,
            b"int" | b"int32" => Self::I32,
            b"uint" | b"uint32" => Self::U32,
            b"float" | b"float32" => Self::F32,
            b"double" | b"float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
}

impl Element {
    /// The fewest bytes one record can take: binary sizes, or two bytes (digit and separator)
    /// per ascii value.
    fn min_record_bytes(&self, is_ascii: bool) -> usize {
        self.properties
            .iter()
            .map(|p| match (p.kind, is_ascii) {
                (_, true) => 2,
                (Kind::Scalar(t), false) | (Kind::List { count: t, .. }, false) => t.size(),
            })
            .sum()
    }
}

struct Header<'a> {
    /// `None` for ascii.
    endian: Option<Endian>,
    elements: Vec<Element>,
    body: &'a [u8],
    body_first_line: usize,
}

fn parse_header(bytes: &[u8]) -> Result<Header<'_>, IoErrorKind> {
    let bad = |message: String| IoErrorKind::BadHeader(message);
    let mut lines = Lines::new(bytes);
    if lines.next().is_none_or(|(_, l)| l.trim_ascii() != b"ply") {
        return Err(bad("the file does not start with \"ply\"".into()));
    }
    let mut endian = None;
    let mut has_format = false;
    let mut elements: Vec<Element> = Vec::new();
    for (line, text) in lines.by_ref() {
        let words: Vec<&[u8]> = super::parse::tokens(text).collect();
        match words.as_slice() {
            [] | [b"comment", ..] | [b"obj_info", ..] => {}
            [b"format", format, ..] => {
                endian = match *format {
                    b"ascii" => None,
                    b"binary_little_endian" => Some(Endian::Little),
                    b"binary_big_endian" => Some(Endian::Big),
                    other => {
                        return Err(IoErrorKind::Unsupported(format!(
                            "PLY format {}",
                            show(other)
                        )))
                    }
                };
                has_format = true;
            }
            [b"element", name, count] => {
                let count = std::str::from_utf8(count)
                    .ok()
                    .and_then(|c| c.parse::<u64>().ok())
                    .ok_or_else(|| bad(format!("line {line}: element count {}", show(count))))?;
                let name = String::from_utf8_lossy(name).into_owned();
                if (name == "vertex" || name == "face") && elements.iter().any(|e| e.name == name) {
                    return Err(bad(format!("line {line}: a second \"{name}\" element")));
                }
                elements.push(Element {
                    name,
                    count,
                    properties: Vec::new(),
                });
            }
            [b"property", rest @ ..] => {
                let property = parse_property(rest)
                    .ok_or_else(|| bad(format!("line {line}: property {}", show(text))))?;
                elements
                    .last_mut()
                    .ok_or_else(|| bad(format!("line {line}: property before any element")))?
                    .properties
                    .push(property);
            }
            [b"end_header"] => {
                if !has_format {
                    return Err(bad("no format line".into()));
                }
                return Ok(Header {
                    endian,
                    elements,
                    body: lines.rest(),
                    body_first_line: line + 1,
                });
            }
            _ => return Err(bad(format!("line {line}: unexpected {}", show(text)))),
        }
    }
    Err(bad("no end_header line".into()))
}

fn parse_property(words: &[&[u8]]) -> Option<Property> {
    let (kind, name) = match words {
        [b"list", count, item, name] => (
            Kind::List {
                count: Scalar::from_name(count)?,
                item: Scalar::from_name(item)?,
            },
            name,
        ),
        [scalar, name] => (Kind::Scalar(Scalar::from_name(scalar)?), name),
        _ => return None,
    };
    Some(Property {
        name: String::from_utf8_lossy(name).into_owned(),
        kind,
    })
}

/// Why a value could not be read.
enum ValueError {
    End,
    Bad(String),
}

/// The body of a PLY file as a sequence of values.
trait Source {
    fn scalar(&mut self, ty: Scalar) -> Result<f64, ValueError>;
    fn remaining_bytes(&self) -> usize;
    /// Checks that nothing but whitespace follows the last element.
    fn finish(self) -> Result<(), IoErrorKind>;
}

impl Source for Cursor<'_> {
    fn scalar(&mut self, ty: Scalar) -> Result<f64, ValueError> {
        let value = match ty {
            Scalar::I8 => self.i8().map(f64::from),
            Scalar::U8 => self.u8().map(f64::from),
            Scalar::I16 => self.i16().map(f64::from),
            Scalar::U16 => self.u16().map(f64::from),
            Scalar::I32 => self.i32().map(f64::from),
            Scalar::U32 => self.u32().map(f64::from),
            Scalar::F32 => self.f32().map(f64::from),
            Scalar::F64 => self.f64(),
        };
        value.ok_or(ValueError::End)
    }

    fn remaining_bytes(&self) -> usize {
        self.remaining().len()
    }

    fn finish(self) -> Result<(), IoErrorKind> {
        let rest = self.remaining();
        if rest.iter().all(u8::is_ascii_whitespace) {
            Ok(())
        } else {
            Err(IoErrorKind::CountMismatch(format!(
                "{} bytes after the last element",
                rest.len()
            )))
        }
    }
}

impl Source for Tokens<'_> {
    fn scalar(&mut self, ty: Scalar) -> Result<f64, ValueError> {
        let line = self.line();
        let token = self.next().ok_or(ValueError::End)?;
        let value = parse_f64(token).ok_or_else(|| {
            ValueError::Bad(format!(
                "line {line}: expected a number, found {}",
                show(token)
            ))
        })?;
        // An ascii `float` is the f32 nearest to the decimal, as a binary file would hold.
        Ok(if ty == Scalar::F32 {
            f64::from(value as f32)
        } else {
            value
        })
    }

    fn remaining_bytes(&self) -> usize {
        Tokens::remaining_bytes(self)
    }

    fn finish(mut self) -> Result<(), IoErrorKind> {
        let line = self.line();
        match self.next() {
            None => Ok(()),
            Some(token) => Err(IoErrorKind::CountMismatch(format!(
                "line {line}: {} after the last element",
                show(token)
            ))),
        }
    }
}

/// The mesh and, when `scalar` names a scalar vertex property of the file, its values.
fn parse_kind(
    bytes: &[u8],
    scalar: Option<&str>,
) -> Result<(TriMesh, Option<Vec<f64>>), IoErrorKind> {
    let header = parse_header(bytes)?;
    match header.endian {
        Some(endian) => read_body(&header, Cursor::new(header.body, endian), false, scalar),
        None => read_body(
            &header,
            Tokens::new(header.body, header.body_first_line),
            true,
            scalar,
        ),
    }
}

/// What a vertex property is used for.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Slot {
    Coordinate(usize),
    Color(usize),
    /// The scalar property asked for by name.
    Scalar,
    Skip,
}

fn read_body<S: Source>(
    header: &Header<'_>,
    mut source: S,
    is_ascii: bool,
    scalar: Option<&str>,
) -> Result<(TriMesh, Option<Vec<f64>>), IoErrorKind> {
    let vertex_count = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .ok_or_else(|| IoErrorKind::BadHeader("no vertex element".into()))?
        .count;
    let vertex_count = u32::try_from(vertex_count)
        .map_err(|_| IoErrorKind::Unsupported(format!("{vertex_count} vertices (over 2^32)")))?;
    let mut mesh = TriMesh::default();
    let mut scalars = None;
    for element in &header.elements {
        if element.properties.is_empty() {
            // Records without properties hold no data, whatever their count.
            continue;
        }
        let remaining = source.remaining_bytes();
        let min_record = element.min_record_bytes(is_ascii);
        // Ascii values are separated, so the last one may lack its separator.
        let needed = element.count.saturating_mul(min_record as u64);
        if needed > remaining as u64 + u64::from(is_ascii) {
            return Err(IoErrorKind::Truncated(format!(
                "{} {} records need at least {needed} bytes, {remaining} remain",
                element.count, element.name
            )));
        }
        let capacity = bounded_capacity(element.count, remaining, min_record);
        let context = |record: u64, e: ValueError| match e {
            ValueError::End => IoErrorKind::Truncated(format!(
                "the data ends in {} {record} of {}",
                element.name, element.count
            )),
            ValueError::Bad(message) => {
                IoErrorKind::Malformed(format!("{} {record}: {message}", element.name))
            }
        };
        match element.name.as_str() {
            "vertex" => {
                let vertices = Vertices {
                    capacity,
                    scalar,
                    mesh: &mut mesh,
                };
                scalars = read_vertices(&mut source, element, vertices, context)?;
            }
            "face" => read_faces(
                &mut source,
                element,
                capacity,
                vertex_count,
                &mut mesh,
                context,
            )?,
            _ => {
                for record in 0..element.count {
                    for property in &element.properties {
                        read_value(&mut source, property.kind).map_err(|e| context(record, e))?;
                    }
                }
            }
        }
    }
    source.finish()?;
    Ok((validated(mesh)?, scalars))
}

/// Where [`read_vertices`] puts what it reads: `capacity` vertices reserved in `mesh`, and the
/// scalar property named `scalar` if any.
struct Vertices<'a> {
    capacity: usize,
    scalar: Option<&'a str>,
    mesh: &'a mut TriMesh,
}

/// Reads the `vertex` element into `into.mesh`; returns the values of `into.scalar` when the
/// element has that scalar property.
fn read_vertices<S: Source>(
    source: &mut S,
    element: &Element,
    into: Vertices<'_>,
    context: impl Fn(u64, ValueError) -> IoErrorKind,
) -> Result<Option<Vec<f64>>, IoErrorKind> {
    let Vertices {
        capacity,
        scalar,
        mesh,
    } = into;
    let slot = |name: &str, kind: Kind| match (name, kind) {
        (name, Kind::Scalar(_)) if Some(name) == scalar => Slot::Scalar,
        ("x", Kind::Scalar(_)) => Slot::Coordinate(0),
        ("y", Kind::Scalar(_)) => Slot::Coordinate(1),
        ("z", Kind::Scalar(_)) => Slot::Coordinate(2),
        ("red", Kind::Scalar(_)) => Slot::Color(0),
        ("green", Kind::Scalar(_)) => Slot::Color(1),
        ("blue", Kind::Scalar(_)) => Slot::Color(2),
        _ => Slot::Skip,
    };
    let slots: Vec<Slot> = element
        .properties
        .iter()
        .map(|p| slot(&p.name, p.kind))
        .collect();
    let has = |s: Slot| slots.contains(&s);
    if !(0..3).all(|i| has(Slot::Coordinate(i))) {
        return Err(IoErrorKind::BadHeader(
            "the vertex element lacks scalar x, y or z".into(),
        ));
    }
    let has_colors = (0..3).all(|i| has(Slot::Color(i)));
    let has_scalar = has(Slot::Scalar);
    let mut scalars = Vec::with_capacity(if has_scalar { capacity } else { 0 });
    mesh.positions.reserve(capacity);
    let mut colors = Vec::with_capacity(if has_colors { capacity } else { 0 });
    for record in 0..element.count {
        let mut position = [0.0; 3];
        let mut color = [0u8; 3];
        for (property, &slot) in element.properties.iter().zip(&slots) {
            let value = read_value(source, property.kind).map_err(|e| context(record, e))?;
            match (slot, property.kind) {
                (Slot::Coordinate(i), _) => position[i] = value,
                (Slot::Color(i), Kind::Scalar(t)) if t.is_float() => color[i] = unit_to_u8(value),
                (Slot::Color(i), _) => color[i] = byte_to_u8(value),
                (Slot::Scalar, _) => scalars.push(value),
                (Slot::Skip, _) => {}
            }
        }
        mesh.positions.push(DVec3::from_array(position));
        if has_colors {
            colors.push(color);
        }
    }
    mesh.colors = has_colors.then_some(colors);
    // One value per vertex (a property named twice gives none).
    Ok((has_scalar && scalars.len() == mesh.positions.len()).then_some(scalars))
}

/// Reads the `face` element: the `vertex_indices` (or `vertex_index`) list of each record,
/// fan-triangulated into `mesh.faces`; a polygon may not have more corners than the file has
/// vertices ([`super::check_corners`]).
fn read_faces<S: Source>(
    source: &mut S,
    element: &Element,
    capacity: usize,
    vertex_count: u32,
    mesh: &mut TriMesh,
    context: impl Fn(u64, ValueError) -> IoErrorKind,
) -> Result<(), IoErrorKind> {
    let indices = element
        .properties
        .iter()
        .position(|p| {
            matches!(p.kind, Kind::List { .. })
                && (p.name == "vertex_indices" || p.name == "vertex_index")
        })
        .ok_or_else(|| {
            IoErrorKind::BadHeader("the face element has no vertex_indices list".into())
        })?;
    mesh.faces.reserve(capacity);
    let mut polygon: Vec<u32> = Vec::new();
    for record in 0..element.count {
        for (p, property) in element.properties.iter().enumerate() {
            let (count, item) = match property.kind {
                Kind::List { count, item } if p == indices => (count, item),
                kind => {
                    read_value(source, kind).map_err(|e| context(record, e))?;
                    continue;
                }
            };
            let corners = list_length(source, count).map_err(|e| context(record, e))?;
            super::check_corners(record, corners, vertex_count)?;
            polygon.clear();
            for _ in 0..corners {
                let index = source.scalar(item).map_err(|e| context(record, e))?;
                if index.fract() != 0.0 {
                    return Err(IoErrorKind::Malformed(format!(
                        "face {record}: vertex index {index} is not an integer"
                    )));
                }
                polygon.push(checked_index(index, vertex_count).ok_or_else(|| {
                    IoErrorKind::IndexOutOfRange {
                        location: format!("face {record}"),
                        index: index as i64,
                        vertex_count: vertex_count as usize,
                    }
                })?);
            }
            push_fan(&mut mesh.faces, &polygon);
        }
    }
    Ok(())
}

/// The length of a list: a non-negative integer of type `count`.
fn list_length<S: Source>(source: &mut S, count: Scalar) -> Result<u64, ValueError> {
    let length = source.scalar(count)?;
    if !(length >= 0.0 && length.fract() == 0.0) {
        return Err(ValueError::Bad(format!("list length {length}")));
    }
    Ok(length as u64)
}

/// Reads one property: a scalar's value, or a list's length (its items are skipped).
fn read_value<S: Source>(source: &mut S, kind: Kind) -> Result<f64, ValueError> {
    match kind {
        Kind::Scalar(t) => source.scalar(t),
        Kind::List { count, item } => {
            let length = list_length(source, count)?;
            for _ in 0..length {
                source.scalar(item)?;
            }
            Ok(length as f64)
        }
    }
}

/// An integer-valued `index` as a vertex index below `vertex_count`, if it is one.
fn checked_index(index: f64, vertex_count: u32) -> Option<u32> {
    (index >= 0.0 && index < f64::from(vertex_count)).then_some(index as u32)
}

/// Writes `mesh` as PLY: binary little-endian or ascii ([`WriteOptions::encoding`]), `double`
/// or `float` coordinates ([`WriteOptions::precision`]).
pub fn write(w: &mut dyn Write, mesh: &TriMesh, options: &WriteOptions) -> std::io::Result<()> {
    write_with_scalars(w, mesh, options, &[])
}

/// [`write`] with extra `float` vertex properties after the colours: `(name, one value per
/// vertex)` (e.g. `sigma_mm`).
///
/// # Errors
/// As [`write`]; `InvalidInput` if a property has not one value per vertex or a name is not a
/// plain word.
pub fn write_with_scalars(
    w: &mut dyn Write,
    mesh: &TriMesh,
    options: &WriteOptions,
    scalars: &[(&str, &[f64])],
) -> std::io::Result<()> {
    super::check_writable(mesh, super::Format::Ply.is_f32(options))?;
    for (name, values) in scalars {
        let is_word =
            !name.is_empty() && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_');
        if values.len() != mesh.positions.len() || !is_word {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "vertex property {name:?}: {} values for {} vertices",
                    values.len(),
                    mesh.positions.len()
                ),
            ));
        }
    }
    let format = match options.encoding {
        Encoding::Binary => "binary_little_endian",
        Encoding::Ascii => "ascii",
    };
    let scalar = match options.precision {
        Precision::F64 => "double",
        Precision::F32 => "float",
    };
    writeln!(w, "ply\nformat {format} 1.0\ncomment written by cranio")?;
    writeln!(w, "element vertex {}", mesh.positions.len())?;
    for axis in ["x", "y", "z"] {
        writeln!(w, "property {scalar} {axis}")?;
    }
    if mesh.colors.is_some() {
        writeln!(
            w,
            "property uchar red\nproperty uchar green\nproperty uchar blue"
        )?;
    }
    for (name, _) in scalars {
        writeln!(w, "property float {name}")?;
    }
    if !mesh.faces.is_empty() {
        writeln!(w, "element face {}", mesh.faces.len())?;
        writeln!(w, "property list uchar int vertex_indices")?;
    }
    writeln!(w, "end_header")?;
    let colors = mesh.colors.as_deref();
    match options.encoding {
        Encoding::Binary => write_binary_body(w, mesh, colors, scalars, options.precision),
        Encoding::Ascii => write_ascii_body(w, mesh, colors, scalars, options.precision),
    }
}

fn write_binary_body(
    w: &mut dyn Write,
    mesh: &TriMesh,
    colors: Option<&[[u8; 3]]>,
    scalars: &[(&str, &[f64])],
    precision: Precision,
) -> std::io::Result<()> {
    let mut record = Vec::with_capacity(32);
    for (v, p) in mesh.positions.iter().enumerate() {
        record.clear();
        for x in p.to_array() {
            match precision {
                Precision::F64 => record.extend_from_slice(&x.to_le_bytes()),
                Precision::F32 => record.extend_from_slice(&(x as f32).to_le_bytes()),
            }
        }
        if let Some(colors) = colors {
            record.extend_from_slice(&colors[v]);
        }
        for (_, values) in scalars {
            record.extend_from_slice(&(values[v] as f32).to_le_bytes());
        }
        w.write_all(&record)?;
    }
    for face in &mesh.faces {
        record.clear();
        record.push(3);
        for &i in face {
            record.extend_from_slice(&(i as i32).to_le_bytes());
        }
        w.write_all(&record)?;
    }
    Ok(())
}

fn write_ascii_body(
    w: &mut dyn Write,
    mesh: &TriMesh,
    colors: Option<&[[u8; 3]]>,
    scalars: &[(&str, &[f64])],
    precision: Precision,
) -> std::io::Result<()> {
    for (v, &p) in mesh.positions.iter().enumerate() {
        match precision {
            Precision::F64 => write_point(w, p)?,
            Precision::F32 => write!(w, "{} {} {}", p.x as f32, p.y as f32, p.z as f32)?,
        }
        if let Some(colors) = colors {
            let [r, g, b] = colors[v];
            write!(w, " {r} {g} {b}")?;
        }
        for (_, values) in scalars {
            write!(w, " {}", values[v] as f32)?;
        }
        w.write_all(b"\n")?;
    }
    for [a, b, c] in &mesh.faces {
        writeln!(w, "3 {a} {b} {c}")?;
    }
    Ok(())
}
