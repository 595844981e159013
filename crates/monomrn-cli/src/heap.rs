//! The binary's global allocator: the system's, counting the heap bytes in use and their peak.
//!
//! The resident set cannot say what one pass needs: `main` keeps freed blocks in the heap (see
//! `keep_large_blocks_in_the_heap`), so the resident set only grows, and its high-water mark is the largest
//! pass the process ever ran. `bench model` resets the peak before each measurement and reads the bytes the
//! model held at once. Every call goes to [`System`] unchanged, so `calloc` keeps its pages that are already zero
//! and `realloc` still grows in place; the counters cost two relaxed atomics per call.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

/// [`System`], counted.
pub struct CountedSystem;

static IN_USE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(bytes: usize) {
    let now = IN_USE.fetch_add(bytes, Ordering::Relaxed) + bytes;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

fn shrank(bytes: usize) {
    IN_USE.fetch_sub(bytes, Ordering::Relaxed);
}

// SAFETY: every method forwards to `System` with the caller's arguments, and only counts what succeeded.
unsafe impl GlobalAlloc for CountedSystem {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc`.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc_zeroed`.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract for `dealloc`.
        unsafe { System.dealloc(ptr, layout) };
        shrank(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller's contract for `realloc`.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            if new_size >= layout.size() {
                grew(new_size - layout.size());
            } else {
                shrank(layout.size() - new_size);
            }
        }
        p
    }
}

/// Starts a new peak at the bytes in use now.
pub fn reset_peak() {
    PEAK.store(IN_USE.load(Ordering::Relaxed), Ordering::Relaxed);
}

/// The most heap bytes in use at once since the last [`reset_peak`] (or since the start), MiB.
pub fn peak_mib() -> f64 {
    PEAK.load(Ordering::Relaxed) as f64 / f64::from(1 << 20)
}

/// Heap bytes in use now, MiB.
pub fn in_use_mib() -> f64 {
    IN_USE.load(Ordering::Relaxed) as f64 / f64::from(1 << 20)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A block held across a reset is in use but not new; a block allocated and freed after it is the peak.
    #[test]
    fn the_peak_counts_what_was_held_at_once() {
        let held = std::hint::black_box(vec![0u8; 8 << 20]);
        reset_peak();
        let base = in_use_mib();
        // Other test threads allocate too, but not 32 MiB between two loads.
        assert!(peak_mib() - base < 32.0, "the reset left the old peak");
        let big = std::hint::black_box(vec![1u8; 64 << 20]);
        drop(big);
        assert!(
            peak_mib() - base >= 64.0,
            "the 64 MiB block is not in the peak"
        );
        drop(held);
    }
}
