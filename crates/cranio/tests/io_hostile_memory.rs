//! Issue #30, item 4: hostile files that made a reader allocate far beyond their size. A
//! counting allocator records the peak of live heap bytes while each is read (one test in this
//! binary, so no other thread allocates meanwhile).

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grow(bytes: usize) {
    let live = LIVE.fetch_add(bytes, Ordering::Relaxed) + bytes;
    PEAK.fetch_max(live, Ordering::Relaxed);
}

// SAFETY: defers to the system allocator; only counts the bytes.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grow(layout.size());
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > layout.size() {
            grow(new_size - layout.size());
        } else {
            LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The peak of live heap bytes above those live before, while `f` runs.
fn peak_during<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let result = f();
    (result, PEAK.load(Ordering::Relaxed) - before)
}

/// A 4 × 4 × 4 volume's NIfTI file followed by `extra` zero bytes, gzip-compressed.
fn gzip_bomb(path: &Path, extra: usize) -> cranio::ct::Volume {
    let volume = cranio::ct::Volume::new(
        [4, 4, 4],
        (0..64).map(|i| i as f32).collect(),
        glam::DAffine3::IDENTITY,
    );
    let file = std::fs::File::create(path).unwrap();
    let mut encoder = flate2::write::GzEncoder::new(file, flate2::Compression::best());
    encoder
        .write_all(&cranio::io::volume::nifti::encode_nifti(&volume))
        .unwrap();
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..extra >> 20 {
        encoder.write_all(&zeros).unwrap();
    }
    encoder.finish().unwrap();
    volume
}

const LIMIT: usize = 32 << 20;

#[test]
fn hostile_files_are_read_in_bounded_memory() {
    let dir = tempfile::tempdir().unwrap();

    // A gzip NIfTI that inflates to 256 MB beyond the voxels its header declares.
    let bomb = dir.path().join("bomb.nii.gz");
    let volume = gzip_bomb(&bomb, 1 << 28);
    assert!(std::fs::metadata(&bomb).unwrap().len() < 4 << 20);
    let (read, peak) = peak_during(|| cranio::io::volume::nifti::read_nifti(&bomb));
    let read = read.unwrap();
    assert_eq!(read.values, volume.values);
    assert!(peak < LIMIT, "gzip bomb: peak {peak} bytes");

    // A 1 KB DICOM slice declaring a 0xFFFFFFF0-byte element.
    let series = dir.path().join("series");
    std::fs::create_dir(&series).unwrap();
    let slice = cranio_testkit::hostile_dicom::declared_length(0xFFFF_FFF0, 1024);
    std::fs::write(series.join("IM1.dcm"), slice).unwrap();
    let (read, peak) = peak_during(|| cranio::io::volume::dicom::read_dicom_series(&series));
    assert!(read
        .unwrap_err()
        .to_string()
        .contains("declares a length of 4294967280 bytes"));
    assert!(peak < LIMIT, "DICOM length: peak {peak} bytes");

    // A 20 MB PLY with one polygon of 20M corners.
    let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n\
                    property float y\nproperty float z\nelement face 1\n\
                    property list int uchar vertex_indices\nend_header\n"
        .to_vec();
    ply.extend([0u8; 36]);
    ply.extend(20_000_000u32.to_le_bytes());
    ply.resize(ply.len() + 20_000_000, 1);
    let (read, peak) = peak_during(|| cranio::io::Format::Ply.parse(&ply, "polygon.ply"));
    assert!(read.unwrap_err().to_string().contains("20000000 corners"));
    assert!(peak < LIMIT, "PLY polygon: peak {peak} bytes");
}
