//! TEMPORARY "OFF BINARY" reader shared by the `laplace_solve` benchmark and the real-data
//! tests of `laplace`/`solve`, until `cranio::io::read_mesh` is merged: then delete this file and
//! use the io module in both places.

use super::TriMesh;
use glam::DVec3;

/// Reads an "OFF BINARY" file as written by the Bielefeld model: the header line
/// `OFF BINARY\n`, then little-endian i32 `nv, nf, ne`, `nv×3` f32 positions, and per face an i32
/// count (3) and the i32 indices (byte order checked with a hex dump of skull.off).
pub fn read_off_binary(bytes: &[u8]) -> Option<TriMesh> {
    let body = bytes.strip_prefix(b"OFF BINARY\n")?;
    let mut words = body.chunks_exact(4).map(|w| [w[0], w[1], w[2], w[3]]);
    let mut int = || words.next().map(i32::from_le_bytes);
    let (nv, nf, _ne) = (int()? as usize, int()? as usize, int()?);
    let mut positions = Vec::with_capacity(nv);
    for _ in 0..nv {
        let mut coordinate = || int().map(|i| f32::from_bits(i as u32) as f64);
        positions.push(DVec3::new(coordinate()?, coordinate()?, coordinate()?));
    }
    let mut faces = Vec::with_capacity(nf);
    for _ in 0..nf {
        if int()? != 3 {
            return None;
        }
        let face = [int()? as u32, int()? as u32, int()? as u32];
        if face.iter().any(|&v| v as usize >= nv) {
            return None;
        }
        faces.push(face);
    }
    Some(TriMesh::new(positions, faces))
}
