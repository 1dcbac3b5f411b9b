//! Structure-aware mutations of one fuzz input (1–4 stacked per call, "havoc" style).
//!
//! Every kind gets the byte-level operations (bit flips, interesting bytes, 16/32/64-bit length
//! fields in either byte order, deletions, duplications, insertions, truncation, splices with
//! another corpus input). On top:
//! - [`Kind::Text`]: number tokens replaced by boundary values, dictionary tokens inserted,
//!   lines duplicated, deleted and swapped;
//! - [`Kind::Nifti`]: edits of the 348-byte header's fields (dims, datatype, bitpix,
//!   vox_offset, scaling, sform), inside the gzip stream when the input is compressed;
//! - [`Kind::Model`]: edits of the safetensors JSON header (shapes, dtypes, offsets, metadata,
//!   tensors removed or renamed) or of tensor values, then the file resealed
//!   ([`cranio::io::model_file::reseal`]) so that the reader checks more than the checksum;
//! - DICOM members of a [`Kind::Bundle`]: edits of an element's length, VR or tag, found by
//!   walking the explicit-VR little-endian data set.

use crate::bundle;
use cranio::rng::Rng;
use std::io::{Read, Write};

/// The largest input a mutation returns (longer ones are truncated).
pub const MAX_INPUT: usize = 1 << 20;

/// What an input's bytes are, which picks the mutations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Text,
    Binary,
    Nifti,
    Model,
    Bundle,
    Dicom,
}

/// Boundary values for numbers in text formats.
const NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1",
    "3",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "255",
    "65535",
    "2147483648",
    "4294967295",
    "4294967296",
    "18446744073709551615",
    "99999999999999999999999",
    "1e9",
    "0x10",
    "",
];

/// Boundary values for binary fields.
const WORDS: &[u64] = &[
    0,
    1,
    2,
    3,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0x8000,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fff0,
    0xffff_ffff,
    0x1_0000_0000,
    u64::MAX,
    0x7ff0_0000_0000_0000, // f64 +inf
    0x7ff8_0000_0000_0000, // f64 NaN
    0x7f80_0000,           // f32 +inf
    0x7fc0_0000,           // f32 NaN
];

/// Mutates corpus inputs; `dictionary` holds the target's keywords.
pub struct Mutator {
    pub rng: Rng,
    pub kind: Kind,
    pub dictionary: &'static [&'static str],
}

impl Mutator {
    /// A mutated copy of `input`; `other` (another corpus input) is spliced in sometimes.
    pub fn mutate(&mut self, input: &[u8], other: &[u8]) -> Vec<u8> {
        let mut out = match self.kind {
            Kind::Bundle => self.bundle(input, other),
            kind => self.stacked(kind, input, other),
        };
        out.truncate(MAX_INPUT);
        out
    }

    fn chance(&mut self, n: usize) -> bool {
        self.rng.below(n) == 0
    }

    fn stacked(&mut self, kind: Kind, input: &[u8], other: &[u8]) -> Vec<u8> {
        match kind {
            Kind::Nifti if input.starts_with(&[0x1f, 0x8b]) && !self.chance(4) => {
                match gunzip(input) {
                    Some(raw) => gzip(&self.stacked(Kind::Nifti, &raw, other)),
                    None => self.stacked(Kind::Binary, input, other),
                }
            }
            Kind::Model if !self.chance(8) => {
                let edited = if self.chance(2) {
                    self.model_header(input)
                } else {
                    self.model_values(input)
                };
                let edited = edited.unwrap_or_else(|| self.stacked(Kind::Binary, input, other));
                cranio::io::model_file::reseal(&edited).unwrap_or(edited)
            }
            _ => {
                let mut bytes = input.to_vec();
                for _ in 0..1 + self.rng.below(4) {
                    self.one(kind, &mut bytes, other);
                }
                bytes
            }
        }
    }

    /// One operation of `kind` on `bytes`.
    fn one(&mut self, kind: Kind, bytes: &mut Vec<u8>, other: &[u8]) {
        let special = match kind {
            Kind::Text => self.text(bytes),
            Kind::Nifti => self.nifti_header(bytes),
            Kind::Dicom => self.dicom(bytes),
            _ => false,
        };
        if !special {
            self.bytes(bytes, other);
        }
    }

    /// A byte-level operation.
    fn bytes(&mut self, bytes: &mut Vec<u8>, other: &[u8]) {
        let n = bytes.len();
        match self.rng.below(9) {
            0 | 1 if n > 0 => {
                let i = self.rng.below(n);
                bytes[i] ^= 1 << self.rng.below(8);
            }
            2 if n > 0 => {
                let i = self.rng.below(n);
                bytes[i] = WORDS[self.rng.below(9)] as u8;
            }
            3 | 4 if n > 0 => {
                // A length field in the first 512 bytes (headers) or anywhere.
                let span = if self.chance(2) { n.min(512) } else { n };
                let at = self.rng.below(span);
                self.write_word(bytes, at);
            }
            5 if n > 1 => {
                let (a, b) = self.range(n);
                bytes.drain(a..b);
            }
            6 if n > 1 => {
                let (a, b) = self.range(n);
                let copy = bytes[a..b].to_vec();
                let at = self.rng.below(n + 1);
                bytes.splice(at..at, copy);
            }
            7 if !other.is_empty() => {
                let cut = self.rng.below(n + 1);
                let from = self.rng.below(other.len());
                bytes.truncate(cut);
                bytes.extend_from_slice(&other[from..]);
            }
            8 if n > 0 => {
                let keep = self.rng.below(n);
                bytes.truncate(keep);
            }
            _ => {
                let at = self.rng.below(n + 1);
                let count = 1 + self.rng.below(16);
                let junk: Vec<u8> = (0..count).map(|_| self.rng.next_u64() as u8).collect();
                bytes.splice(at..at, junk);
            }
        }
    }

    /// A random sub-range `[a, b)` of `0..n` of at most 64 bytes most of the time.
    fn range(&mut self, n: usize) -> (usize, usize) {
        let a = self.rng.below(n);
        let limit = if self.chance(8) {
            n - a
        } else {
            (n - a).min(64)
        };
        (a, a + 1 + self.rng.below(limit))
    }

    /// Overwrites a 2-, 4- or 8-byte field at `at` with a boundary value in either byte order.
    fn write_word(&mut self, bytes: &mut [u8], at: usize) {
        let width = [2usize, 4, 4, 8][self.rng.below(4)];
        let mut value = WORDS[self.rng.below(WORDS.len())];
        if self.chance(4) {
            value = value.wrapping_add(self.rng.below(5) as u64).wrapping_sub(2);
        }
        let word = if self.chance(3) {
            value.to_be_bytes()[8 - width..].to_vec()
        } else {
            value.to_le_bytes()[..width].to_vec()
        };
        let end = (at + width).min(bytes.len());
        bytes[at..end].copy_from_slice(&word[..end - at]);
    }

    /// A text operation; `false` when the input offered nothing to do it on.
    fn text(&mut self, bytes: &mut Vec<u8>) -> bool {
        match self.rng.below(5) {
            0 | 1 => {
                // A number token → a boundary value.
                let starts: Vec<usize> = (0..bytes.len())
                    .filter(|&i| {
                        (bytes[i].is_ascii_digit() || bytes[i] == b'-')
                            && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric())
                    })
                    .collect();
                if starts.is_empty() {
                    return false;
                }
                let a = starts[self.rng.below(starts.len())];
                let b = (a + 1..bytes.len())
                    .find(|&i| !(bytes[i].is_ascii_alphanumeric() || b".-+".contains(&bytes[i])))
                    .unwrap_or(bytes.len());
                let number = NUMBERS[self.rng.below(NUMBERS.len())];
                bytes.splice(a..b, number.bytes());
                true
            }
            2 if !self.dictionary.is_empty() => {
                let word = self.dictionary[self.rng.below(self.dictionary.len())];
                let at = self.rng.below(bytes.len() + 1);
                let mut token = word.as_bytes().to_vec();
                token.push(if self.chance(2) { b' ' } else { b'\n' });
                bytes.splice(at..at, token);
                true
            }
            _ => {
                let mut lines: Vec<Vec<u8>> =
                    bytes.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
                if lines.len() < 2 {
                    return false;
                }
                let i = self.rng.below(lines.len());
                let j = self.rng.below(lines.len());
                match self.rng.below(3) {
                    0 => {
                        let line = lines[i].clone();
                        for _ in 0..1 + self.rng.below(3) {
                            lines.insert(j, line.clone());
                        }
                    }
                    1 => {
                        lines.remove(i);
                    }
                    _ => lines.swap(i, j),
                }
                *bytes = lines.join(&b'\n');
                true
            }
        }
    }

    /// An edit of one NIfTI-1 header field; `false` for a input shorter than the header.
    fn nifti_header(&mut self, bytes: &mut [u8]) -> bool {
        // (offset, width): sizeof_hdr, dim[0..8], intent, datatype, bitpix, pixdim, vox_offset,
        // scl_slope, scl_inter, qform_code, sform_code, quatern, srow_*, magic.
        const FIELDS: &[(usize, usize)] = &[
            (0, 4),
            (40, 2),
            (42, 2),
            (44, 2),
            (46, 2),
            (48, 2),
            (50, 2),
            (70, 2),
            (72, 2),
            (76, 4),
            (80, 4),
            (84, 4),
            (88, 4),
            (108, 4),
            (112, 4),
            (116, 4),
            (252, 2),
            (254, 2),
            (256, 4),
            (280, 4),
            (296, 4),
            (312, 4),
            (324, 4),
            (344, 4),
        ];
        if bytes.len() < 348 || self.chance(3) {
            return false;
        }
        let (at, width) = FIELDS[self.rng.below(FIELDS.len())];
        let value = WORDS[self.rng.below(WORDS.len())];
        let value = if self.chance(3) {
            value.wrapping_neg()
        } else {
            value
        };
        bytes[at..at + width].copy_from_slice(&value.to_le_bytes()[..width]);
        true
    }

    /// An edit of one DICOM element header (explicit VR little endian after the preamble and
    /// `DICM`); `false` when no element was found.
    fn dicom(&mut self, bytes: &mut Vec<u8>) -> bool {
        let elements = dicom_elements(bytes);
        if elements.is_empty() || self.chance(3) {
            return false;
        }
        let element = elements[self.rng.below(elements.len())];
        match self.rng.below(4) {
            0 => {
                // The length field (u16 after the VR, or u32 after two reserved bytes).
                let (at, width) = if element.long_length {
                    (element.offset + 8, 4)
                } else {
                    (element.offset + 6, 2)
                };
                let value = WORDS[self.rng.below(WORDS.len())];
                bytes[at..at + width].copy_from_slice(&value.to_le_bytes()[..width]);
            }
            1 => {
                const VRS: &[&[u8; 2]] = &[b"SQ", b"OB", b"OW", b"UN", b"US", b"DS", b"UI", b"UT"];
                let vr = VRS[self.rng.below(VRS.len())];
                bytes[element.offset + 4..element.offset + 6].copy_from_slice(vr);
            }
            2 => {
                // Another tag: an item, a delimiter, pixel data or a random one.
                const TAGS: &[[u8; 4]] = &[
                    [0xfe, 0xff, 0x00, 0xe0],
                    [0xfe, 0xff, 0x0d, 0xe0],
                    [0xfe, 0xff, 0xdd, 0xe0],
                    [0xe0, 0x7f, 0x10, 0x00],
                    [0x28, 0x00, 0x10, 0x00],
                    [0x28, 0x00, 0x00, 0x01],
                ];
                let tag = TAGS[self.rng.below(TAGS.len())];
                bytes[element.offset..element.offset + 4].copy_from_slice(&tag);
            }
            _ => {
                // The element repeated, as a nested sequence sometimes.
                let end = element.end.min(bytes.len());
                let copy = bytes[element.offset..end].to_vec();
                let most = if self.chance(4) { 200 } else { 3 };
                let times = 1 + self.rng.below(most);
                let mut insert = Vec::new();
                for _ in 0..times {
                    if self.chance(2) {
                        insert.extend([0x08, 0x00, 0x15, 0x11, b'S', b'Q', 0, 0]);
                        insert.extend(u32::MAX.to_le_bytes());
                        insert.extend([0xfe, 0xff, 0x00, 0xe0]);
                        insert.extend(u32::MAX.to_le_bytes());
                    }
                    insert.extend(&copy);
                }
                bytes.splice(end..end, insert);
            }
        }
        true
    }

    /// One member of a bundle mutated with the operations of its kind, sometimes a member
    /// dropped or copied from `other`, sometimes the packed bytes themselves.
    fn bundle(&mut self, input: &[u8], other: &[u8]) -> Vec<u8> {
        if self.chance(10) {
            return self.stacked(Kind::Binary, input, other);
        }
        let mut files = bundle::decode(input);
        let others = bundle::decode(other);
        if files.is_empty() {
            return self.stacked(Kind::Binary, input, other);
        }
        let i = self.rng.below(files.len());
        match self.rng.below(12) {
            0 if files.len() > 1 => {
                files.remove(i);
            }
            1 if !others.is_empty() => {
                let (name, bytes) = &others[self.rng.below(others.len())];
                files.push((format!("{name}.2"), bytes.clone()));
            }
            _ => {
                let kind = member_kind(&files[i].0, &files[i].1);
                let same = others
                    .iter()
                    .find(|(name, _)| *name == files[i].0)
                    .map_or(&files[i].1, |(_, bytes)| bytes)
                    .clone();
                files[i].1 = self.stacked(kind, &files[i].1, &same);
            }
        }
        bundle::encode(&files)
    }

    /// A JSON-header edit of a safetensors file; `None` if it has no parseable header.
    fn model_header(&mut self, bytes: &[u8]) -> Option<Vec<u8>> {
        let (mut json, data) = split_model(bytes)?;
        let entries = json.as_object_mut()?;
        let names: Vec<String> = entries.keys().cloned().collect();
        if names.is_empty() {
            return None;
        }
        let name = names[self.rng.below(names.len())].clone();
        let entry = entries.get_mut(&name)?.as_object_mut()?;
        if name == "__metadata__" {
            let keys: Vec<String> = entry.keys().cloned().collect();
            if keys.is_empty() {
                return None;
            }
            let key = keys[self.rng.below(keys.len())].clone();
            let value = NUMBERS[self.rng.below(NUMBERS.len())];
            let value = match self.rng.below(3) {
                0 => value.to_string(),
                1 => "{\"a\":[1,{}]}".to_string(),
                _ => format!("{}{value}", entry[&key].as_str().unwrap_or_default()),
            };
            entry.insert(key, value.into());
        } else {
            match self.rng.below(6) {
                0 => {
                    let dtype = ["F32", "F64", "U32", "U8", "I64", "BF16"][self.rng.below(6)];
                    entry.insert("dtype".into(), dtype.into());
                }
                1 => {
                    entries.remove(&name);
                }
                2 => {
                    let value = entries.remove(&name)?;
                    let new_name = format!("{name}{}", ["_x", "s", ""][self.rng.below(3)]);
                    let target =
                        ["mask_skin_ears", "linear_var", "pca_fstt_var", "core"][self.rng.below(4)];
                    let new_name = if self.chance(2) {
                        target.into()
                    } else {
                        new_name
                    };
                    entries.insert(new_name, value);
                }
                3 => {
                    let offsets = entry.get_mut("data_offsets")?.as_array_mut()?;
                    let k = self.rng.below(offsets.len().max(1));
                    let value = WORDS[self.rng.below(8)] as i64 - 1;
                    let current = offsets.get(k)?.as_i64()?;
                    offsets[k] = (current + value).max(0).into();
                }
                _ => {
                    let shape = entry.get_mut("shape")?.as_array_mut()?;
                    match self.rng.below(4) {
                        0 => shape.push(1.into()),
                        1 => {
                            shape.pop();
                        }
                        _ if !shape.is_empty() => {
                            let k = self.rng.below(shape.len());
                            let values = [0u64, 1, 2, 3, 7, 1 << 20, 1 << 40, u64::MAX];
                            shape[k] = values[self.rng.below(values.len())].into();
                        }
                        _ => {}
                    }
                }
            }
        }
        Some(join_model(&json, data))
    }

    /// Some tensor values overwritten (NaN, ±inf, negative, huge, out-of-range indices).
    fn model_values(&mut self, bytes: &[u8]) -> Option<Vec<u8>> {
        let (json, _) = split_model(bytes)?;
        let header_end = bytes.len() - split_model(bytes)?.1.len();
        let tensors: Vec<(usize, usize, usize)> = json
            .as_object()?
            .iter()
            .filter(|(name, _)| *name != "__metadata__")
            .filter_map(|(_, t)| {
                let width = match t.get("dtype")?.as_str()? {
                    "F64" => 8,
                    _ => 4,
                };
                let offsets = t.get("data_offsets")?.as_array()?;
                let a = offsets.first()?.as_u64()? as usize;
                let b = offsets.get(1)?.as_u64()? as usize;
                (b >= a + width).then_some((header_end + a, header_end + b, width))
            })
            .collect();
        if tensors.is_empty() {
            return None;
        }
        let (a, b, width) = tensors[self.rng.below(tensors.len())];
        let mut out = bytes.to_vec();
        if b > out.len() {
            return None;
        }
        for _ in 0..1 + self.rng.below(3) {
            let at = a + width * self.rng.below((b - a) / width);
            let value: [u8; 8] = match (width, self.rng.below(4)) {
                (8, 0) => f64::NAN.to_le_bytes(),
                (8, 1) => (-1.0f64).to_le_bytes(),
                (8, _) => f64::INFINITY.to_le_bytes(),
                (_, 0) => [0, 0, 0xc0, 0x7f, 0, 0, 0, 0],
                (_, 1) => {
                    let mut v = [0u8; 8];
                    v[..4].copy_from_slice(&(-1.0f32).to_le_bytes());
                    v
                }
                (_, _) => [0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0],
            };
            out[at..at + width].copy_from_slice(&value[..width]);
        }
        Some(out)
    }
}

/// The kind of a bundle member, from its name and content.
fn member_kind(name: &str, bytes: &[u8]) -> Kind {
    if name.ends_with(".dcm") || bytes.get(128..132) == Some(b"DICM") {
        Kind::Dicom
    } else if name.ends_with(".json") || name.ends_with(".txt") {
        Kind::Text
    } else {
        Kind::Binary
    }
}

/// A DICOM element header found by [`dicom_elements`].
#[derive(Clone, Copy)]
struct Element {
    offset: usize,
    long_length: bool,
    /// Where the value ends (the next element starts), or where an undefined-length one's value
    /// starts.
    end: usize,
}

/// The element headers of an explicit-VR little-endian file, walked from byte 132 while the
/// lengths stay in the file (sequence items are entered, not skipped).
fn dicom_elements(bytes: &[u8]) -> Vec<Element> {
    let mut out = Vec::new();
    let mut at = 132;
    while at + 8 <= bytes.len() && out.len() < 4096 {
        let vr = &bytes[at + 4..at + 6];
        let item = bytes[at..at + 2] == [0xfe, 0xff];
        let long_length = !item && matches!(vr, b"OB" | b"OW" | b"SQ" | b"UN" | b"UT" | b"OF");
        let (length, value_start) = if item {
            (
                u32::from_le_bytes(bytes[at + 4..at + 8].try_into().unwrap_or_default()),
                at + 8,
            )
        } else if long_length {
            let Some(length) = bytes.get(at + 8..at + 12) else {
                break;
            };
            (
                u32::from_le_bytes(length.try_into().unwrap_or_default()),
                at + 12,
            )
        } else {
            (
                u32::from(u16::from_le_bytes([bytes[at + 6], bytes[at + 7]])),
                at + 8,
            )
        };
        let enters = item || vr == b"SQ" || length == u32::MAX;
        let end = if enters {
            value_start
        } else {
            value_start + length as usize
        };
        if !item {
            out.push(Element {
                offset: at,
                long_length,
                end,
            });
        }
        at = end;
    }
    out
}

/// The JSON header and the data bytes of a safetensors file.
fn split_model(bytes: &[u8]) -> Option<(serde_json::Value, &[u8])> {
    let length = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?) as usize;
    let header = bytes.get(8..8usize.checked_add(length)?)?;
    Some((serde_json::from_slice(header).ok()?, &bytes[8 + length..]))
}

/// A safetensors file from its JSON header (padded to 8 bytes) and data bytes.
fn join_model(json: &serde_json::Value, data: &[u8]) -> Vec<u8> {
    let mut header = serde_json::to_vec(json).unwrap_or_default();
    while header.len() % 8 != 0 {
        header.push(b' ');
    }
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend(header);
    out.extend(data);
    out
}

/// `bytes` decompressed, or `None` for a broken stream or more than [`MAX_INPUT`] bytes.
fn gunzip(bytes: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    flate2::read::MultiGzDecoder::new(bytes)
        .take(MAX_INPUT as u64 + 1)
        .read_to_end(&mut out)
        .ok()?;
    (out.len() <= MAX_INPUT).then_some(out)
}

/// `bytes` gzip-compressed (fast level).
pub fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    encoder
        .write_all(bytes)
        .expect("writing into a Vec does not fail");
    encoder.finish().expect("writing into a Vec does not fail")
}

/// Keywords of a target's text format (inserted by the text mutations).
pub fn dictionary(target: crate::Target) -> &'static [&'static str] {
    use crate::Target;
    match target {
        Target::Ply => &[
            "ply",
            "format ascii 1.0",
            "format binary_little_endian 1.0",
            "format binary_big_endian 1.0",
            "element vertex",
            "element face",
            "element junk 18446744073709551615",
            "property float x",
            "property double y",
            "property uchar red",
            "property float red",
            "property list uchar int vertex_indices",
            "property list uint uint vertex_index",
            "property list int int vertex_indices",
            "end_header",
            "comment",
        ],
        Target::Obj => &[
            "v", "f", "vn", "vt", "o", "g", "1/1/1", "1//1", "-1", "-99999", "#",
        ],
        Target::Off | Target::OffBinary => &["OFF", "COFF", "NOFF", "CNOFF", "OFF BINARY", "#"],
        Target::LandmarksPp => &[
            "<point",
            "/>",
            "x=\"1\"",
            "y=\"nan\"",
            "z=\"1e308\"",
            "name=\"a\"",
            "active=\"0\"",
            "<PickedPoints>",
            "<!--",
        ],
        Target::Stl => &[
            "solid",
            "facet normal 0 0 1",
            "outer loop",
            "vertex",
            "endloop",
            "endfacet",
            "endsolid",
        ],
        _ => &[
            "{",
            "}",
            "[",
            "]",
            ",",
            ":",
            "null",
            "true",
            "\"\"",
            "\"name\"",
            "\"position\"",
            "\"landmarks\"",
            "\"markups\"",
            "\"controlPoints\"",
            "\"label\"",
            "\"id\"",
            "\"..\"",
            "\"/\"",
            "\"mesh\"",
        ],
    }
}
