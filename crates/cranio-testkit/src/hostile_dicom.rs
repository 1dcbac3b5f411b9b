//! Hostile DICOM files for the reader's tests (issue #30): the bytes of a file with a preamble,
//! a file meta group naming explicit VR little endian (or deflated, [`deflate`]), and a data set
//! that attacks the parser.

/// An undefined length.
const UNDEFINED: u32 = 0xFFFF_FFFF;

/// One explicit VR little-endian element: a 16-bit length, or the 32-bit form for `OB` and `SQ`.
fn element(group: u16, element: u16, vr: &[u8; 2], value: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::new();
    bytes.extend(group.to_le_bytes());
    bytes.extend(element.to_le_bytes());
    bytes.extend(vr);
    if matches!(vr, b"OB" | b"SQ") {
        bytes.extend([0, 0]);
        bytes.extend((value.len() as u32).to_le_bytes());
    } else {
        bytes.extend((value.len() as u16).to_le_bytes());
    }
    bytes.extend(value);
    bytes
}

/// A UID value padded to an even length.
fn uid(text: &str) -> Vec<u8> {
    let mut bytes = text.as_bytes().to_vec();
    if bytes.len() % 2 == 1 {
        bytes.push(0);
    }
    bytes
}

/// Explicit VR little endian, the syntax of every file here but [`deflate`]'s.
const EXPLICIT_VR_LITTLE_ENDIAN: &str = "1.2.840.10008.1.2.1";
/// Deflated explicit VR little endian: the data set after the meta group is a raw deflate
/// stream.
const DEFLATED_EXPLICIT_VR_LITTLE_ENDIAN: &str = "1.2.840.10008.1.2.1.99";

/// The preamble, `DICM` and a file meta group (CT image storage, `transfer_syntax`).
fn preamble_and_meta(transfer_syntax: &str) -> Vec<u8> {
    let mut meta = element(0x0002, 0x0001, b"OB", &[0, 1]);
    meta.extend(element(
        0x0002,
        0x0002,
        b"UI",
        &uid("1.2.840.10008.5.1.4.1.1.2"),
    ));
    meta.extend(element(0x0002, 0x0003, b"UI", &uid("2.25.30")));
    meta.extend(element(0x0002, 0x0010, b"UI", &uid(transfer_syntax)));
    let mut bytes = vec![0u8; 128];
    bytes.extend(b"DICM");
    bytes.extend(element(
        0x0002,
        0x0000,
        b"UL",
        &(meta.len() as u32).to_le_bytes(),
    ));
    bytes.extend(meta);
    bytes
}

/// The preamble and meta group (explicit VR little endian), then the elements Modality = CT
/// and SeriesInstanceUID.
fn start() -> Vec<u8> {
    let mut bytes = preamble_and_meta(EXPLICIT_VR_LITTLE_ENDIAN);
    bytes.extend(element(0x0008, 0x0060, b"CS", b"CT"));
    bytes.extend(element(0x0020, 0x000E, b"UI", &uid("2.25.31")));
    bytes
}

/// `file` (one of this module's) under the deflated transfer syntax: its data set (what follows
/// the meta group) as a raw deflate stream.
pub fn deflate(file: &[u8]) -> Vec<u8> {
    let group_length = u32::from_le_bytes([file[140], file[141], file[142], file[143]]);
    deflated_data_set(&mut &file[144 + group_length as usize..])
}

/// A file under the deflated transfer syntax whose data set is what `data_set` reads, deflated.
pub fn deflated_data_set(data_set: &mut dyn std::io::Read) -> Vec<u8> {
    let mut encoder = flate2::write::DeflateEncoder::new(
        preamble_and_meta(DEFLATED_EXPLICIT_VR_LITTLE_ENDIAN),
        flate2::Compression::fast(),
    );
    std::io::copy(data_set, &mut encoder).expect("writing to memory");
    encoder.finish().expect("writing to memory")
}

/// A file whose data set nests `depth` sequences, each of undefined length holding one item of
/// undefined length that holds the next (3000 levels are 108 KB; 30000 overflowed the dicom
/// crate's recursion on a rayon worker's stack).
pub fn nested_sequences(depth: usize) -> Vec<u8> {
    let mut bytes = start();
    for _ in 0..depth {
        bytes.extend([0x08, 0x00, 0x15, 0x11, b'S', b'Q', 0, 0]);
        bytes.extend(UNDEFINED.to_le_bytes());
        bytes.extend([0xFE, 0xFF, 0x00, 0xE0]);
        bytes.extend(UNDEFINED.to_le_bytes());
    }
    bytes.extend(element(0x0010, 0x0010, b"PN", b"Doe^J "));
    for _ in 0..depth {
        bytes.extend([0xFE, 0xFF, 0x0D, 0xE0, 0, 0, 0, 0]);
        bytes.extend([0xFE, 0xFF, 0xDD, 0xE0, 0, 0, 0, 0]);
    }
    bytes
}

/// A `size`-byte file whose PixelData declares `length` bytes (zeros follow it up to `size`).
pub fn declared_length(length: u32, size: usize) -> Vec<u8> {
    let mut bytes = start();
    bytes.extend([0xE0, 0x7F, 0x10, 0x00, b'O', b'B', 0, 0]);
    bytes.extend(length.to_le_bytes());
    bytes.resize(size.max(bytes.len()), 0);
    bytes
}

/// `depth` sequences of defined length nested as in [`nested_sequences`], for the pre-scan's
/// acceptance of valid nesting.
pub fn defined_nested_sequences(depth: usize) -> Vec<u8> {
    let mut inner = element(0x0010, 0x0010, b"PN", b"Doe^J ");
    for _ in 0..depth {
        let mut item = vec![0xFE, 0xFF, 0x00, 0xE0];
        item.extend((inner.len() as u32).to_le_bytes());
        item.extend(inner);
        inner = element(0x0008, 0x1115, b"SQ", &item);
    }
    let mut bytes = start();
    bytes.extend(inner);
    bytes.extend(element(0x0028, 0x0010, b"US", &12u16.to_le_bytes()));
    bytes
}
