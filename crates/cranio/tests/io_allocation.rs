//! Headers that claim absurd counts must not make a reader allocate for them: preallocation is
//! bounded by the file size. A counting allocator records the largest single request while
//! small files claiming 2^31 elements are parsed (one test in this binary, so no other thread
//! allocates meanwhile).

use cranio::io::Format;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: defers to the system allocator; only records request sizes.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn absurd_counts_allocate_by_file_size() {
    let claim = 1u64 << 31;
    let xyz = "property float x\nproperty float y\nproperty float z\n";
    let faces = "property list uchar int vertex_indices\n";
    let mut files: Vec<(Format, Vec<u8>)> = Vec::new();
    for format in ["ascii", "binary_little_endian", "binary_big_endian"] {
        files.push((
            Format::Ply,
            format!(
                "ply\nformat {format} 1.0\nelement vertex {claim}\n{xyz}end_header\n0 0 0 1 1 1\n"
            )
            .into_bytes(),
        ));
        files.push((
            Format::Ply,
            format!(
                "ply\nformat {format} 1.0\nelement vertex 3\n{xyz}element face {claim}\n{faces}\
                 end_header\n0 0 0 1 0 0 0 1 0 3 0 1 2\n"
            )
            .into_bytes(),
        ));
    }
    files.push((
        Format::Off,
        b"OFF\n2147483647 2147483647 0\n0 0 0\n".to_vec(),
    ));
    files.push((
        Format::Off,
        b"OFF\n3 2147483647 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n".to_vec(),
    ));
    let mut off = b"OFF BINARY\n".to_vec();
    [3, i32::MAX, 0]
        .iter()
        .for_each(|c: &i32| off.extend(c.to_le_bytes()));
    off.extend([0u8; 36 + 16]);
    files.push((Format::Off, off));
    let mut stl = vec![0u8; 134];
    stl[80..84].copy_from_slice(&(claim as u32).to_le_bytes());
    files.push((Format::Stl, stl));

    let before = LARGEST.swap(0, Ordering::Relaxed);
    assert!(before > 0, "the counting allocator is active");
    for (format, bytes) in &files {
        assert!(format.parse(bytes, "absurd").is_err());
    }
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(largest < 64 * 1024, "largest allocation {largest} bytes");
}
