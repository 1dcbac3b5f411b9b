//! A counting global allocator: the live total and its peak since [`Counting::start`], so that a
//! fuzz run (or a replayed input) can be checked against the 1 GB bound. A request that
//! would take the live total beyond the limit given to [`Counting::new`] is refused (null), which
//! the caller's `handle_alloc_error` turns into an abort.
//!
//! Install it with `#[global_allocator] static A: Counting = Counting::new(limit);`.

#![allow(unsafe_code)] // GlobalAlloc is an unsafe trait

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The allocator (forwards to [`System`]).
pub struct Counting {
    limit: usize,
    live: AtomicUsize,
    peak: AtomicUsize,
}

/// The live total when a measurement started.
#[derive(Clone, Copy)]
pub struct Start(usize);

impl Counting {
    pub const fn new(limit: usize) -> Self {
        Self {
            limit,
            live: AtomicUsize::new(0),
            peak: AtomicUsize::new(0),
        }
    }

    /// Starts a measurement: the peak is reset to the live total.
    pub fn start(&self) -> Start {
        let live = self.live.load(Ordering::Relaxed);
        self.peak.store(live, Ordering::Relaxed);
        Start(live)
    }

    /// Bytes allocated beyond the live total at `start`, at the peak since then.
    pub fn peak_since(&self, start: Start) -> usize {
        self.peak.load(Ordering::Relaxed).saturating_sub(start.0)
    }

    fn add(&self, size: usize) -> bool {
        let live = self.live.fetch_add(size, Ordering::Relaxed) + size;
        if live > self.limit {
            self.live.fetch_sub(size, Ordering::Relaxed);
            return false;
        }
        self.peak.fetch_max(live, Ordering::Relaxed);
        true
    }

    fn sub(&self, size: usize) {
        self.live.fetch_sub(size, Ordering::Relaxed);
    }
}

// SAFETY: every call forwards to `System` with the caller's layout; the counters only decide
// whether to forward (a refused request returns null, which callers handle as out of memory).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !self.add(layout.size()) {
            return std::ptr::null_mut();
        }
        let p = System.alloc(layout);
        if p.is_null() {
            self.sub(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !self.add(layout.size()) {
            return std::ptr::null_mut();
        }
        let p = System.alloc_zeroed(layout);
        if p.is_null() {
            self.sub(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        self.sub(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let grow = new_size.saturating_sub(layout.size());
        if grow > 0 && !self.add(grow) {
            return std::ptr::null_mut();
        }
        let p = System.realloc(ptr, layout, new_size);
        if p.is_null() {
            self.sub(grow);
        } else if new_size < layout.size() {
            self.sub(layout.size() - new_size);
        }
        p
    }
}
