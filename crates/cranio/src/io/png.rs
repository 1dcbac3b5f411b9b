//! PNG output of rendered images (8-bit RGB), written atomically.

use super::{write_atomic, IoError};
use crate::render::Image;
use std::path::Path;

/// Writes `image` as an 8-bit RGB PNG at `path` (temporary file, then rename).
///
/// # Errors
/// An [`IoError`] naming `path` when the file cannot be written.
pub fn write_png(path: &Path, image: &Image) -> Result<(), IoError> {
    let bytes: Vec<u8> = image.pixels.iter().flatten().copied().collect();
    write_atomic(path, |out| {
        let mut encoder = png::Encoder::new(out, image.width, image.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer
            .write_image_data(&bytes)
            .map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_keeps_size_and_pixels() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        let image = Image {
            width: 3,
            height: 2,
            pixels: vec![
                [1, 2, 3],
                [4, 5, 6],
                [7, 8, 9],
                [10, 11, 12],
                [13, 14, 15],
                [16, 17, 18],
            ],
        };
        write_png(&path, &image).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buffer = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buffer).unwrap();
        assert_eq!((info.width, info.height), (3, 2));
        let expected: Vec<u8> = image.pixels.iter().flatten().copied().collect();
        assert_eq!(&buffer[..info.buffer_size()], &expected[..]);
    }
}
