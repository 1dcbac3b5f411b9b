//! Malformed input: every reader returns an `IoError` naming the file and the cause in one
//! line, and never panics — for truncation, counts that do not match the data, indices out of
//! range, non-finite coordinates, empty meshes, bad headers, unsupported variants, garbage bytes
//! and absurd counts, in each format where the case applies.

use cranio::io::{self, Encoding, Format, IoError, IoErrorKind, WriteOptions};
use cranio::rng::Rng;
use cranio::{shapes, DVec3, TriMesh};

const NAME: &str = "bad.mesh";

/// Parses `bytes`, expecting an error, and checks the error's one-line `<file>: <cause>` form.
#[track_caller]
fn error(format: Format, bytes: &[u8]) -> IoError {
    let err = format
        .parse(bytes, NAME)
        .err()
        .unwrap_or_else(|| panic!("{format:?}: malformed input was accepted"));
    let text = err.to_string();
    assert!(text.starts_with("bad.mesh: ") && text.len() > 12, "{text}");
    assert!(!text.contains('\n') && !text.contains('\r'), "{text:?}");
    err
}

fn mesh() -> TriMesh {
    shapes::icosphere(DVec3::ZERO, 1.0, 0)
}

fn written(format: Format, mesh: &TriMesh, encoding: Encoding) -> Vec<u8> {
    let mut bytes = Vec::new();
    let options = WriteOptions {
        encoding,
        ..WriteOptions::default()
    };
    format.write(&mut bytes, mesh, &options).unwrap();
    bytes
}

/// Every file variant cranio writes: format, encoding, label.
const VARIANTS: [(Format, Encoding, &str); 6] = [
    (Format::Ply, Encoding::Binary, "ply binary"),
    (Format::Ply, Encoding::Ascii, "ply ascii"),
    (Format::Obj, Encoding::Ascii, "obj"),
    (Format::Stl, Encoding::Binary, "stl binary"),
    (Format::Stl, Encoding::Ascii, "stl ascii"),
    (Format::Off, Encoding::Ascii, "off ascii"),
];

/// `OFF BINARY` little-endian, as in the authors' files, with optional faces override.
fn off_binary(positions: &[[f32; 3]], faces: &[&[i32]], counts: Option<[i32; 2]>) -> Vec<u8> {
    let mut out = b"OFF BINARY\n".to_vec();
    let [nv, nf] = counts.unwrap_or([positions.len() as i32, faces.len() as i32]);
    for c in [nv, nf, 0] {
        out.extend(c.to_le_bytes());
    }
    for p in positions {
        p.iter().for_each(|x| out.extend(x.to_le_bytes()));
    }
    for face in faces {
        out.extend((face.len() as i32).to_le_bytes());
        face.iter().for_each(|i| out.extend(i.to_le_bytes()));
    }
    out
}

const TRIANGLE: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

fn header_end(bytes: &[u8]) -> usize {
    bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11
}

#[test]
fn truncated_files() {
    // OBJ has no counts, so a cut at a line end is a valid smaller file; it is checked below.
    for (format, encoding, label) in VARIANTS.into_iter().filter(|v| v.0 != Format::Obj) {
        let bytes = written(format, &mesh(), encoding);
        // Cuts inside the data, including one byte short of the end for binary files (text
        // files may lose their final newline, or an STL the name after "endsolid", and stay
        // valid).
        let last = match (format, encoding) {
            (_, Encoding::Binary) => 1,
            (Format::Stl, _) => 20,
            _ => 3,
        };
        let start = if format == Format::Ply {
            header_end(&bytes)
        } else {
            0
        };
        let cuts = (1..8).map(|k| start + (bytes.len() - start) * k / 8);
        for cut in cuts.chain([bytes.len() - last]) {
            let err = error(format, &bytes[..cut]);
            assert!(
                matches!(
                    err.kind,
                    IoErrorKind::Truncated(_) | IoErrorKind::Malformed(_)
                ),
                "{label} cut at {cut}: {err}"
            );
        }
        // Binary data ending exactly between records is still recognised as truncated.
        let clean_cut = match (format, encoding) {
            (Format::Ply, Encoding::Binary) => Some(start + 12 * 24),
            (Format::Stl, Encoding::Binary) => Some(84 + 50 * 7),
            _ => None,
        };
        if let Some(cut) = clean_cut {
            let err = error(format, &bytes[..cut]);
            assert!(
                matches!(err.kind, IoErrorKind::Truncated(_)),
                "{label}: {err}"
            );
        }
    }
    let off = off_binary(&TRIANGLE, &[&[0, 1, 2]], None);
    for cut in [12, 20, 30, off.len() - 4, off.len() - 1] {
        let err = error(Format::Off, &off[..cut]);
        assert!(
            matches!(err.kind, IoErrorKind::Truncated(_)),
            "off binary {cut}: {err}"
        );
    }
    // OBJ has no counts: only a statement cut mid-way can be told apart.
    for text in [
        "v 0 0 0\nv 1 0 0\nv 0 1",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2",
    ] {
        let err = error(Format::Obj, text.as_bytes());
        assert!(matches!(err.kind, IoErrorKind::Malformed(_)), "{err}");
    }
}

#[test]
fn counts_that_do_not_match_the_data() {
    let is_mismatch = |e: &IoError| matches!(e.kind, IoErrorKind::CountMismatch(_));
    let is_truncated = |e: &IoError| matches!(e.kind, IoErrorKind::Truncated(_));
    // Extra data after what the counts describe.
    for (format, encoding, label) in VARIANTS {
        if matches!(format, Format::Obj) || (format, encoding) == (Format::Stl, Encoding::Ascii) {
            continue; // no counts
        }
        let mut bytes = written(format, &mesh(), encoding);
        bytes.extend_from_slice(b"3 0 1 2 and more");
        assert!(is_mismatch(&error(format, &bytes)), "{label}");
    }
    let mut off = off_binary(&TRIANGLE, &[&[0, 1, 2]], None);
    off.extend_from_slice(&[0; 8]);
    assert!(is_mismatch(&error(Format::Off, &off)));
    // Counts larger than the data.
    let ply = String::from_utf8(written(Format::Ply, &mesh(), Encoding::Ascii)).unwrap();
    let more = ply.replace("element face 20", "element face 21");
    assert!(is_truncated(&error(Format::Ply, more.as_bytes())));
    let mut binary = written(Format::Ply, &mesh(), Encoding::Binary);
    let at = binary
        .windows(15)
        .position(|w| w == b"element face 20")
        .unwrap();
    binary[at..at + 15].copy_from_slice(b"element face 21");
    assert!(is_truncated(&error(Format::Ply, &binary)));
    let off_text = String::from_utf8(written(Format::Off, &mesh(), Encoding::Ascii)).unwrap();
    assert!(is_truncated(&error(
        Format::Off,
        off_text.replace("12 20 0", "12 21 0").as_bytes()
    )));
    assert!(is_truncated(&error(
        Format::Off,
        off_text.replace("12 20 0", "13 20 0").as_bytes()
    )));
    let off = off_binary(&TRIANGLE, &[&[0, 1, 2]], Some([3, 2]));
    assert!(is_truncated(&error(Format::Off, &off)));
    let mut stl = written(Format::Stl, &mesh(), Encoding::Binary);
    stl[80..84].copy_from_slice(&21u32.to_le_bytes());
    assert!(is_truncated(&error(Format::Stl, &stl)));
}

#[test]
fn face_indices_out_of_range() {
    let is_range = |e: &IoError| matches!(e.kind, IoErrorKind::IndexOutOfRange { .. });
    let ply = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
               property float z\nelement face 1\nproperty list uchar int vertex_indices\n\
               end_header\n0 0 0\n1 0 0\n0 1 0\n";
    for face in ["3 0 1 3", "3 0 -1 2", "3 7 1 2"] {
        let err = error(Format::Ply, format!("{ply}{face}\n").as_bytes());
        assert!(is_range(&err), "{face}: {err}");
    }
    // More corners than the file has vertices (issue #30: fans of huge polygons).
    let err = error(Format::Ply, format!("{ply}4 0 1 2 0\n").as_bytes());
    assert!(
        err.to_string()
            .ends_with("face 0 has 4 corners, more than the 3 vertices"),
        "{err}"
    );
    let err = error(Format::Ply, format!("{ply}3 0 1 1.5\n").as_bytes());
    assert!(
        err.to_string()
            .ends_with("face 0: vertex index 1.5 is not an integer"),
        "{err}"
    );
    let mut binary = written(Format::Ply, &mesh(), Encoding::Binary);
    let n = binary.len();
    binary[n - 4..].copy_from_slice(&12i32.to_le_bytes());
    let err = error(Format::Ply, &binary);
    assert_eq!(
        err.to_string(),
        "bad.mesh: face 19: vertex index 12 out of range (the file has 12 vertices)"
    );
    for face in ["f 1 2 4", "f 1 2 0", "f -4 1 2", "f 1/1/1 2/1/1 9/1/1"] {
        let err = error(
            Format::Obj,
            format!("v 0 0 0\nv 1 0 0\nv 0 1 0\n{face}\n").as_bytes(),
        );
        assert!(is_range(&err), "{face}: {err}");
    }
    for face in ["3 0 1 3", "3 0 1 -1", "3 0 1 99999999999"] {
        let text = format!("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n{face}\n");
        let err = error(Format::Off, text.as_bytes());
        assert!(
            is_range(&err) || matches!(err.kind, IoErrorKind::Malformed(_)),
            "{err}"
        );
    }
    let err = error(Format::Off, &off_binary(&TRIANGLE, &[&[0, 1, 3]], None));
    assert!(is_range(&err), "{err}");
}

/// `bytes` with every encoding of `from` (f64 and f32 little-endian, shortest text) replaced by
/// that of `to` (text: Rust's `NaN`, `inf`, `-inf`).
fn replace_sentinel(bytes: &[u8], from: f64, to: f64) -> Vec<u8> {
    let mut out = bytes.to_vec();
    let pairs: [(Vec<u8>, Vec<u8>); 2] = [
        (from.to_le_bytes().to_vec(), to.to_le_bytes().to_vec()),
        (
            (from as f32).to_le_bytes().to_vec(),
            (to as f32).to_le_bytes().to_vec(),
        ),
    ];
    for (old, new) in &pairs {
        while let Some(at) = out.windows(old.len()).position(|w| w == old.as_slice()) {
            out[at..at + old.len()].copy_from_slice(new);
        }
    }
    let text = String::from_utf8_lossy(&out).into_owned();
    if text.contains(&format!(" {from}")) {
        return text
            .replace(&format!(" {from}"), &format!(" {to}"))
            .into_bytes();
    }
    out
}

#[test]
fn non_finite_coordinates() {
    let is_non_finite = |e: &IoError| matches!(e.kind, IoErrorKind::NonFinite { vertex: 3 });
    // Writers refuse non-finite coordinates, so the files are written with a sentinel that is
    // then replaced by the non-finite value's encoding.
    const SENTINEL: f64 = 1234.5;
    let mut marked = mesh();
    marked.positions[3].y = SENTINEL;
    for value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut bad = marked.clone();
        bad.positions[3].y = value;
        for (format, encoding, label) in VARIANTS {
            let options = WriteOptions {
                encoding,
                ..WriteOptions::default()
            };
            let refused = format.write(&mut Vec::new(), &bad, &options).unwrap_err();
            assert_eq!(refused.to_string(), "vertex 3 has a non-finite coordinate");
            let bytes = replace_sentinel(&written(format, &marked, encoding), SENTINEL, value);
            let err = error(format, &bytes);
            // STL welding renumbers vertices, so only the kind is checked there.
            let ok = if format == Format::Stl {
                matches!(err.kind, IoErrorKind::NonFinite { .. })
            } else {
                is_non_finite(&err)
            };
            assert!(ok, "{label} {value}: {err}");
        }
    }
    let mut positions = TRIANGLE.to_vec();
    positions.push([0.0, f32::NAN, 0.0]);
    let err = error(Format::Off, &off_binary(&positions, &[&[0, 1, 2]], None));
    assert!(is_non_finite(&err), "{err}");
}

#[test]
fn empty_meshes() {
    let is_empty = |e: &IoError| matches!(e.kind, IoErrorKind::Empty);
    let empty = TriMesh::default();
    for (format, encoding, label) in VARIANTS {
        let err = error(format, &written(format, &empty, encoding));
        assert!(is_empty(&err), "{label}: {err}");
    }
    for text in ["", "# nothing\n", "vt 0 0\nvn 0 0 1\n"] {
        assert!(is_empty(&error(Format::Obj, text.as_bytes())));
    }
    assert!(is_empty(&error(Format::Off, &off_binary(&[], &[], None))));
    assert!(is_empty(&error(Format::Off, b"OFF\n0 0 0\n")));
}

#[test]
fn bad_headers_and_unsupported_variants() {
    let is_header = |e: &IoError| matches!(e.kind, IoErrorKind::BadHeader(_));
    let is_unsupported = |e: &IoError| matches!(e.kind, IoErrorKind::Unsupported(_));
    let body = "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n";
    for header in [
        format!("plx\nformat ascii 1.0\n{body}end_header\n0 0 0\n"),
        format!("ply\n{body}end_header\n0 0 0\n"),
        format!("ply\nformat ascii 1.0\nproperty float x\n{body}end_header\n0 0 0\n"),
        format!("ply\nformat ascii 1.0\n{body}property float128 w\nend_header\n0 0 0\n"),
        format!("ply\nformat ascii 1.0\nelement vertex -1\n{body}end_header\n"),
        format!("ply\nformat ascii 1.0\n{body}0 0 0\n"),
        format!("ply\nformat ascii 1.0\n{body}bogus line\nend_header\n0 0 0\n"),
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n".into(),
        "ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n0\n".into(),
        format!(
            "ply\nformat ascii 1.0\n{body}element face 0\nproperty int id\nend_header\n0 0 0\n"
        ),
    ] {
        let err = error(Format::Ply, header.as_bytes());
        assert!(is_header(&err), "{header:?}: {err}");
    }
    let err = error(
        Format::Ply,
        format!("ply\nformat binary_middle_endian 1.0\n{body}end_header\n").as_bytes(),
    );
    assert!(is_unsupported(&err), "{err}");
    for text in ["OFX\n3 1 0\n", "3 1 0\n0 0 0\n", "OFF\nthree 1 0\n"] {
        assert!(is_header(&error(Format::Off, text.as_bytes())), "{text}");
    }
    for text in ["4OFF\n3 1 0\n", "COFF BINARY\n", "nOFF\n3\n"] {
        assert!(
            is_unsupported(&error(Format::Off, text.as_bytes())),
            "{text}"
        );
    }
    assert!(is_header(&error(Format::Stl, b"not an stl")));
}

#[test]
fn garbage_bytes_never_panic() {
    let mut rng = Rng::new(11);
    for trial in 0..200 {
        let len = [0, 5, 84, 134, 300, 4096][trial % 6] + rng.below(3);
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.below(256) as u8).collect();
        // Also garbage behind each format's own magic, so that the body parsers are reached.
        let magic: &[u8] = match trial % 5 {
            0 => b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n",
            1 => b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
            2 => b"OFF BINARY\n\x03\0\0\0\x01\0\0\0\0\0\0\0",
            3 => b"solid x\nfacet normal 0 0 1\n",
            _ => b"",
        };
        bytes.splice(0..0, magic.iter().copied());
        for format in [Format::Ply, Format::Obj, Format::Stl, Format::Off] {
            if let Err(err) = format.parse(&bytes, NAME) {
                let text = err.to_string();
                assert!(
                    text.starts_with("bad.mesh: ") && !text.contains('\n'),
                    "{text:?}"
                );
            }
        }
    }
    let err = error(
        Format::Ply,
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 \xff\xfe 0\n",
    );
    assert!(matches!(err.kind, IoErrorKind::Malformed(_)), "{err}");
    assert!(error(Format::Obj, b"v 0 \xff 0\n")
        .to_string()
        .contains("line 1"));
}

#[test]
fn absurd_counts_fail_fast() {
    let big = 1u64 << 31;
    let body = "property float x\nproperty float y\nproperty float z\n";
    for format in ["ascii", "binary_little_endian"] {
        let text =
            format!("ply\nformat {format} 1.0\nelement vertex {big}\n{body}end_header\n0 0 0\n");
        assert!(matches!(
            error(Format::Ply, text.as_bytes()).kind,
            IoErrorKind::Truncated(_)
        ));
        let faces = format!(
            "ply\nformat {format} 1.0\nelement vertex 1\n{body}element face {big}\n\
             property list uint uint vertex_indices\nend_header\n0 0 0 4000000000 0 0\n"
        );
        let _ = error(Format::Ply, faces.as_bytes());
    }
    let huge = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\n{body}end_header\n",
        1u64 << 40
    );
    assert!(matches!(
        error(Format::Ply, huge.as_bytes()).kind,
        IoErrorKind::Unsupported(_)
    ));
    let off = "OFF\n2147483647 2147483647 0\n0 0 0\n";
    assert!(matches!(
        error(Format::Off, off.as_bytes()).kind,
        IoErrorKind::Truncated(_)
    ));
    let off = off_binary(&TRIANGLE, &[&[0, 1, 2]], Some([i32::MAX, i32::MAX]));
    assert!(matches!(
        error(Format::Off, &off).kind,
        IoErrorKind::Truncated(_)
    ));
    let mut stl = vec![0u8; 100];
    stl[80..84].copy_from_slice(&(big as u32).to_le_bytes());
    assert!(matches!(
        error(Format::Stl, &stl).kind,
        IoErrorKind::Truncated(_)
    ));
}

#[test]
fn unknown_extensions_and_missing_files() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["mesh.vtk", "mesh", "mesh.ply.bak"] {
        let path = dir.path().join(name);
        let err = io::read_mesh(&path).unwrap_err();
        assert!(
            matches!(err.kind, IoErrorKind::UnknownFormat { .. }),
            "{err}"
        );
        assert!(err.to_string().starts_with(&path.display().to_string()));
        assert!(io::write_mesh(&path, &mesh()).is_err());
        assert!(!path.exists());
    }
    let path = dir.path().join("absent.ply");
    let err = io::read_mesh(&path).unwrap_err();
    assert!(matches!(err.kind, IoErrorKind::Os(_)), "{err}");
    assert!(err
        .to_string()
        .starts_with(&format!("{}: ", path.display())));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
