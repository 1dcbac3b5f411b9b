//! Round trips through every mesh format and encoding, and reading of PLY/OFF variants that
//! cranio does not write (other scalar types, big-endian, extra elements, polygons).

use cranio::io::{self, Encoding, Format, Precision, WriteOptions};
use cranio::rng::Rng;
use cranio::{shapes, DVec3, TriMesh};

/// An icosphere with jittered, awkward f64 coordinates (far from short decimals), mixed
/// magnitudes, and random colours.
fn fixture(seed: u64) -> TriMesh {
    let mut rng = Rng::new(seed);
    let sphere = shapes::icosphere(DVec3::new(12.5, -3.0, 1e3), 87.3, 2);
    let mut mesh = sphere.clone();
    for p in &mut mesh.positions {
        *p += 0.01 * rng.normal_vec3();
    }
    mesh.positions[0] = DVec3::new(1e-7 / 3.0, -2e17 / 3.0, 0.0);
    mesh.colors = Some(
        (0..mesh.positions.len())
            .map(|_| [0, 0, 0].map(|_: u8| rng.below(256) as u8))
            .collect(),
    );
    mesh
}

fn round_f32(p: DVec3) -> DVec3 {
    p.as_vec3().as_dvec3()
}

fn bytes_of(format: Format, mesh: &TriMesh, options: &WriteOptions) -> Vec<u8> {
    let mut bytes = Vec::new();
    format.write(&mut bytes, mesh, options).unwrap();
    bytes
}

fn round_trip(format: Format, mesh: &TriMesh, options: &WriteOptions) -> TriMesh {
    format
        .parse(&bytes_of(format, mesh, options), "memory")
        .unwrap()
}

#[test]
fn f64_writers_round_trip_exactly() {
    let mesh = fixture(1);
    let binary = WriteOptions::default();
    let ascii = WriteOptions::ascii();
    for (format, options) in [
        (Format::Ply, binary),
        (Format::Ply, ascii),
        (Format::Obj, binary),
        (Format::Off, binary),
    ] {
        let back = round_trip(format, &mesh, &options);
        assert_eq!(back, mesh, "{format:?} {:?}", options.encoding);
    }
}

#[test]
fn f32_ply_rounds_positions_to_f32() {
    let mesh = fixture(2);
    for encoding in [Encoding::Binary, Encoding::Ascii] {
        let options = WriteOptions {
            encoding,
            precision: Precision::F32,
        };
        let back = round_trip(Format::Ply, &mesh, &options);
        let expected: Vec<DVec3> = mesh.positions.iter().map(|&p| round_f32(p)).collect();
        assert_eq!(back.positions, expected, "{encoding:?}");
        assert_eq!(back.faces, mesh.faces);
        assert_eq!(back.colors, mesh.colors);
    }
}

#[test]
fn stl_keeps_faces_and_positions_after_welding() {
    let mut mesh = fixture(3);
    mesh.colors = None;
    for (encoding, round) in [
        (Encoding::Binary, round_f32 as fn(DVec3) -> DVec3),
        (Encoding::Ascii, |p| p),
    ] {
        let options = WriteOptions {
            encoding,
            ..WriteOptions::default()
        };
        let back = round_trip(Format::Stl, &mesh, &options);
        assert_eq!(back.vertex_count(), mesh.vertex_count(), "{encoding:?}");
        assert_eq!(back.face_count(), mesh.face_count());
        for f in 0..mesh.face_count() {
            assert_eq!(back.triangle(f), mesh.triangle(f).map(round), "face {f}");
        }
    }
}

#[test]
fn files_chain_through_every_format() {
    let dir = tempfile::tempdir().unwrap();
    let mut mesh = fixture(4);
    mesh.colors = None;
    let mut current = mesh.clone();
    for name in ["a.ply", "b.OBJ", "c.off", "d.Ply", "e.stl", "f.ply"] {
        let path = dir.path().join(name);
        io::write_mesh(&path, &current).unwrap();
        current = io::read_mesh(&path).unwrap();
    }
    // Only the STL step rounds to f32; welding renumbers vertices in order of first use but
    // keeps the faces, their order and corner order.
    let expected = mesh.map_positions(round_f32);
    assert_eq!(current.vertex_count(), expected.vertex_count());
    assert_eq!(current.face_count(), expected.face_count());
    for f in 0..expected.face_count() {
        assert!(current.triangle(f) == expected.triangle(f), "face {f}");
    }
    let mut names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["a.ply", "b.OBJ", "c.off", "d.Ply", "e.stl", "f.ply"]
    );
}

#[test]
fn point_clouds_round_trip_through_ply() {
    let mut rng = Rng::new(5);
    let cloud = TriMesh::point_cloud((0..50).map(|_| rng.normal_vec3()).collect());
    for options in [WriteOptions::default(), WriteOptions::ascii()] {
        let back = round_trip(Format::Ply, &cloud, &options);
        assert!(back.is_point_cloud());
        assert_eq!(back, cloud);
    }
}

/// The scalar types of PLY with their names and little/big-endian encoders.
#[derive(Clone, Copy)]
struct Type {
    name: &'static str,
    encode: fn(f64, bool) -> Vec<u8>,
}

macro_rules! ty {
    ($name:literal, $t:ty) => {
        Type {
            name: $name,
            encode: |x, big| {
                let v = x as $t;
                if big {
                    v.to_be_bytes().to_vec()
                } else {
                    v.to_le_bytes().to_vec()
                }
            },
        }
    };
}

const TYPES: [Type; 16] = [
    ty!("char", i8),
    ty!("uchar", u8),
    ty!("short", i16),
    ty!("ushort", u16),
    ty!("int", i32),
    ty!("uint", u32),
    ty!("float", f32),
    ty!("double", f64),
    ty!("int8", i8),
    ty!("uint8", u8),
    ty!("int16", i16),
    ty!("uint16", u16),
    ty!("int32", i32),
    ty!("uint32", u32),
    ty!("float32", f32),
    ty!("float64", f64),
];

/// A PLY of a square (two triangles as one quad) plus an extra property with a list in the
/// vertex element, and an extra element with lists before the faces.
fn square_ply(coordinate: Type, count: Type, index: Type, format: &str) -> Vec<u8> {
    let corners = [
        [0.0, 0.0, 0.0],
        [2.0, 0.0, 0.0],
        [2.0, 3.0, 0.0],
        [0.0, 3.0, 1.0],
    ];
    let c = coordinate.name;
    let mut out = format!(
        "ply\nformat {format} 1.0\ncomment a square\nobj_info made by hand\n\
         element vertex 4\nproperty {c} x\nproperty uchar flag\nproperty {c} y\n\
         property list uchar float extra\nproperty {c} z\n\
         element material 2\nproperty list int uint ids\nproperty double shine\n\
         element face 1\nproperty uchar kind\nproperty list {} {} vertex_indices\n\
         property list uchar int other\nend_header\n",
        count.name, index.name
    )
    .into_bytes();
    let big = format == "binary_big_endian";
    let mut push = |ty: Type, x: f64| {
        if format == "ascii" {
            out.extend_from_slice(format!("{x} ").as_bytes());
        } else {
            out.extend((ty.encode)(x, big));
        }
    };
    let uchar = TYPES[1];
    let (int, uint, float, double) = (TYPES[4], TYPES[5], TYPES[6], TYPES[7]);
    for p in corners {
        push(coordinate, p[0]);
        push(uchar, 7.0);
        push(coordinate, p[1]);
        push(uchar, 2.0);
        push(float, 0.5);
        push(float, -0.5);
        push(coordinate, p[2]);
    }
    for material in 0..2 {
        push(int, 3.0);
        for i in 0..3 {
            push(uint, f64::from(material * 10 + i));
        }
        push(double, 0.25);
    }
    push(uchar, 9.0);
    push(count, 4.0);
    for i in [0.0, 1.0, 2.0, 3.0] {
        push(index, i);
    }
    push(uchar, 1.0);
    push(int, 42.0);
    out
}

#[test]
fn ply_reads_every_scalar_type_order_and_skips_extras() {
    let expected = TriMesh::new(
        vec![
            DVec3::ZERO,
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(2.0, 3.0, 0.0),
            DVec3::new(0.0, 3.0, 1.0),
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    );
    let integer = |t: &Type| !t.name.starts_with("float") && !t.name.starts_with("double");
    for format in ["ascii", "binary_little_endian", "binary_big_endian"] {
        for coordinate in TYPES {
            for count in TYPES.iter().filter(|t| integer(t)) {
                for index in TYPES.iter().filter(|t| integer(t)) {
                    let bytes = square_ply(coordinate, *count, *index, format);
                    let mesh = io::ply::parse(&bytes, "square.ply").unwrap_or_else(|e| {
                        panic!(
                            "{format} {} {} {}: {e}",
                            coordinate.name, count.name, index.name
                        )
                    });
                    assert_eq!(mesh, expected, "{format} {}", coordinate.name);
                }
            }
        }
    }
}

#[test]
fn ply_float_colours_and_vertex_index_name() {
    let text = "ply\r\nformat ascii 1.0\r\nelement vertex 3\r\nproperty float x\r\n\
                property float y\r\nproperty float z\r\nproperty float red\r\n\
                property float green\r\nproperty float blue\r\nelement face 1\r\n\
                property list uint8 int32 vertex_index\r\nend_header\r\n\
                0 0 0 1 0 0.5\r\n1 0 0 0 1 0\r\n0 1 0 0.2 0.2 2\r\n3 0 1 2\r\n";
    let mesh = io::ply::parse(text.as_bytes(), "t.ply").unwrap();
    assert_eq!(mesh.faces, [[0, 1, 2]]);
    assert_eq!(
        mesh.colors.unwrap(),
        [[255, 0, 128], [0, 255, 0], [51, 51, 255]]
    );
}

#[test]
fn off_ascii_variants_polygons_comments_and_colours() {
    let text = "# a comment\nOFF\n# counts next\n5 2 0\n0 0 0\n1 0 0 # trailing\n1 1 0\n0 1 0\n\
                2 2 2\n\n4 0 1 2 3 255 0 0\n3 2 3 4\n";
    let mesh = io::off::parse(text.as_bytes(), "t.off").unwrap();
    assert_eq!(mesh.faces, [[0, 1, 2], [0, 2, 3], [2, 3, 4]]);
    let same_line = "OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    assert_eq!(
        io::off::parse(same_line.as_bytes(), "t.off").unwrap().faces,
        [[0, 1, 2]]
    );
    let noff = "NOFF\n3 1 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n";
    let mesh = io::off::parse(noff.as_bytes(), "t.off").unwrap();
    assert_eq!(mesh.positions[1], DVec3::X);
    // Float channels are 0..1, integer channels 0..255.
    let coff = "COFF\n3 1 0\n0 0 0 1.0 0 0 1\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n3 0 1 2\n";
    let mesh = io::off::parse(coff.as_bytes(), "t.off").unwrap();
    assert_eq!(
        mesh.colors.unwrap(),
        [[255, 0, 0], [0, 255, 0], [0, 0, 255]]
    );
}

/// An `OFF BINARY` file of a quad and a triangle, in the given byte order, with or without
/// Geomview's per-face colour counts.
fn binary_off(big: bool, has_color_count: bool) -> Vec<u8> {
    let i32s = |v: i32| {
        if big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    };
    let f32s = |v: f32| {
        if big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    };
    let mut out = b"OFF BINARY\n".to_vec();
    [5, 2, 0].iter().for_each(|&c| out.extend(i32s(c)));
    for p in [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
        [2.0, 2.0, 0.5],
    ] {
        p.iter().for_each(|&x| out.extend(f32s(x)));
    }
    for face in [&[0, 1, 2, 3][..], &[2, 3, 4]] {
        out.extend(i32s(face.len() as i32));
        face.iter().for_each(|&i| out.extend(i32s(i)));
        if has_color_count {
            out.extend(i32s(3));
            [0.5f32, 0.5, 0.5].iter().for_each(|&c| out.extend(f32s(c)));
        }
    }
    out
}

#[test]
fn off_binary_in_both_byte_orders_and_layouts() {
    for big in [false, true] {
        for has_color_count in [false, true] {
            let mesh = io::off::parse(&binary_off(big, has_color_count), "b.off").unwrap();
            assert_eq!(mesh.faces, [[0, 1, 2], [0, 2, 3], [2, 3, 4]], "big {big}");
            assert_eq!(mesh.positions[4], DVec3::new(2.0, 2.0, 0.5));
        }
    }
}

#[test]
fn binary_stl_with_a_solid_header_is_read_as_binary() {
    let mesh = fixture(6);
    let mut bytes = bytes_of(Format::Stl, &mesh, &WriteOptions::default());
    bytes[..12].copy_from_slice(b"solid header");
    let back = io::stl::parse(&bytes, "s.stl").unwrap();
    assert_eq!(back.face_count(), mesh.face_count());
}

#[test]
fn readers_from_std_io_readers() {
    let mesh = fixture(7);
    let bytes = bytes_of(Format::Ply, &mesh, &WriteOptions::default());
    let back = io::ply::read(std::io::Cursor::new(bytes), "r.ply").unwrap();
    assert_eq!(back, mesh);
    let text = bytes_of(Format::Obj, &mesh, &WriteOptions::default());
    assert_eq!(io::obj::read(&text[..], "r.obj").unwrap(), mesh);
}

/// A scalar vertex property written beside the mesh (`sigma_mm`) is read back per vertex, in
/// both encodings; a property the file lacks is `None`, and the mesh is the one `parse` reads.
#[test]
fn ply_vertex_scalars_round_trip() {
    let mesh = fixture(5);
    let sigma: Vec<f64> = (0..mesh.positions.len())
        .map(|i| 0.25 * i as f64 + 0.5)
        .collect();
    for encoding in [Encoding::Binary, Encoding::Ascii] {
        let options = WriteOptions {
            encoding,
            ..WriteOptions::default()
        };
        let mut bytes = Vec::new();
        io::ply::write_with_scalars(&mut bytes, &mesh, &options, &[("sigma_mm", &sigma)]).unwrap();
        let (read, values) =
            io::ply::parse_with_vertex_scalar(&bytes, "memory", "sigma_mm").unwrap();
        assert_eq!(read, io::ply::parse(&bytes, "memory").unwrap());
        assert_eq!(read.positions.len(), mesh.positions.len());
        let values = values.expect("the sigma_mm values");
        assert_eq!(values.len(), sigma.len());
        let error = values
            .iter()
            .zip(&sigma)
            .map(|(a, b)| (a - b).abs() / b)
            .fold(0.0, f64::max);
        assert!(error < 1e-6, "{encoding:?}: relative error {error}");
        let (_, missing) = io::ply::parse_with_vertex_scalar(&bytes, "memory", "other").unwrap();
        assert!(missing.is_none());
    }
}
